"""Drive physics against hand calculations and the linear model (eqs. 5, 8)."""

import numpy as np
import pytest

from millenv import params
from millenv.sim.linear import LinearModel
from millenv import simulate_pass
from millenv.sim.simulate import simulate_fixed_pose

P = params.preset("paper")
NO_PLAY = params.replace(P, {"effects.backlash": False, "sim.record_dt_s": 5e-5})
X_MM = 100.0                         # mid-path
REACH = P.cell.reach_mid_m


def _settled(r, tail_s=0.5):
    return r.deviation_um[r.time_s > r.time_s[-1] - tail_s].mean() * 1e-6


def test_traditional_static_deviation_matches_hand_calculation_and_eq8():
    f = 50.0
    r = simulate_fixed_pose("traditional", (0.0, f, 0.0), x_mm=X_MM, duration_s=4.0,
                            params=NO_PLAY, start="rest")
    hand = f * REACH**2 / P.joints[0].gear.stiffness_nm_per_rad   # column gear, Y = reach * q1
    eq8 = f * LinearModel("traditional", NO_PLAY, x_mm=X_MM).compliance_y(0.0).real
    assert _settled(r) == pytest.approx(hand, rel=0.02)
    assert _settled(r) == pytest.approx(eq8, rel=0.02)


def test_dual_integral_loop_drives_static_error_to_zero():
    f = 50.0
    r = simulate_fixed_pose("dual", (0.0, f, 0.0), x_mm=X_MM, duration_s=4.0, params=NO_PLAY, start="rest")
    trad = f * REACH**2 / P.joints[0].gear.stiffness_nm_per_rad
    # a step load first deflects the gears, then W_PC = 1/(T p) removes the error
    assert np.abs(r.deviation_um).max() * 1e-6 > 0.1 * trad
    assert abs(_settled(r)) < 1e-4 * trad
    assert np.isinf(LinearModel("dual", NO_PLAY).static_stiffness()[0, 0])


@pytest.mark.parametrize("drive", ["traditional", "dual"])
@pytest.mark.parametrize("freq", [1.0, 10.0, 100.0, 10000 * 5 / 60])
def test_frequency_response_matches_linear_model(drive, freq):
    w = 2 * np.pi * freq
    amp = 2.0
    dur = max(3.0, 10 / freq)
    r = simulate_fixed_pose(drive, (0.0, 20.0, 0.0), amplitude_n=amp, frequency_hz=freq,
                            duration_s=dur, x_mm=X_MM, params=NO_PLAY)
    t, y = r.time_s, r.deviation_um * 1e-6
    periods = max(1, int(np.floor(0.5 * t[-1] * freq)))
    m = t >= t[-1] - periods / freq
    tt, yy = t[m], y[m] - y[m].mean()
    td = np.hypot(np.mean(yy * np.sin(w * tt)), np.mean(yy * np.cos(w * tt))) * 2 / amp
    lin = abs(LinearModel(drive, NO_PLAY, x_mm=X_MM).compliance_y(w))
    assert td == pytest.approx(lin, rel=0.05)


def _square_load_response(drive: str, f: float, period_s: float):
    """Deviation under a +-f square load along Y (two periods, 1 ms records): the mean deviation
    over the last 0.5 s of the second period's + half and of its - half, and the result."""
    p = params.replace(P, {"sim.record_dt_s": 1e-3})
    r = simulate_fixed_pose(drive, (0.0, f, 0.0), waveform="square", frequency_hz=1.0 / period_s,
                            duration_s=2 * period_s, x_mm=X_MM, params=p)
    t, y = r.time_s, r.deviation_um * 1e-6
    half = period_s / 2
    plus = y[(t > period_s + half - 0.5) & (t < period_s + half)].mean()    # F = +f in [T, T + T/2)
    minus = y[(t > 2 * period_s - 0.5) & (t < 2 * period_s)].mean()         # F = -f in [T + T/2, 2T)
    return plus, minus, r


def test_backlash_lost_motion_traditional_equals_play_times_reach():
    f = 40.0
    plus, minus, _ = _square_load_response("traditional", f, 2.0)
    elastic = 2 * f * REACH**2 / P.joints[0].gear.stiffness_nm_per_rad
    lost = (plus - minus) - elastic
    assert lost == pytest.approx(P.joints[0].gear.backlash_rad * REACH, rel=0.03)


def test_backlash_no_lost_motion_dual_preloaded():
    f = 40.0
    # 2 s per half-period: the integral link loop settles (~20 T) after each reversal
    plus, minus, r = _square_load_response("dual", f, 4.0)
    play = P.joints[0].gear.backlash_rad * REACH
    assert abs(plus - minus) < 1e-3 * play
    # the loader keeps the primary gear on one flank: its torque never changes sign
    gp = r.gear_torque_nm[:, 0]
    assert np.all(gp > 0) or np.all(gp < 0)
    assert np.all(np.abs(r.loader_gear_torque_nm[:, 0] + r.preload_nm[0]) < 0.2 * abs(r.preload_nm[0]))


@pytest.mark.parametrize("preset", ["paper", "realistic"])
@pytest.mark.parametrize("drive", ["traditional", "dual"])
@pytest.mark.parametrize("x_mm", [0.0, 100.0, 200.0])
def test_closed_loop_is_stable_along_the_path(preset, drive, x_mm):
    poles = LinearModel(drive, params.preset(preset), x_mm=x_mm).closed_loop_poles()
    assert poles.real.max() < -0.5


def test_column_impedance_gain_on_every_joint_would_be_unstable():
    # why the arm joints have their own (assumed) dual gains: the light wrist cannot take the
    # column's calibrated impedance gain; the coupled linear model shows it, the kernel agrees
    k = P.joints[0].dual.impedance_gain
    assert k > 2.0
    bad = params.replace(P, {"joints.*.dual.impedance_gain": k})
    assert LinearModel("dual", bad).closed_loop_poles().real.max() > 0


@pytest.mark.parametrize("drive", ["traditional", "dual"])
def test_long_pass_keeps_every_joint_bounded(drive):
    # 100 s of machine time (the paper's slowest pass): no joint may drift or blow up
    r = simulate_pass(drive, 2.0, 0.5, params=params.replace(P, {"sim.record_dt_s": 0.05}))
    assert np.all(np.isfinite(r.link_error_rad))
    assert np.abs(r.link_error_rad).max() < 1e-2
    assert r.max_torque_ratio < 1.0
