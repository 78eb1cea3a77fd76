"""The "realistic" preset: switchable effects, their physics (sensor counts, cutter deflection), and
the process-limit costs."""

import math

import numpy as np
import pytest

from millenv import params, simulate_pass
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.cutting import cutter_overload_force_n, cutter_stiffness_n_per_m
from millenv.sim.simulate import PassSimulator, simulate_fixed_pose
from millenv.sim.workpiece import Workpiece

P = params.preset("paper")
R = params.preset("realistic")


def test_realistic_switches_on_the_papers_sensors_and_the_mechanistic_model():
    e = R.effects
    assert (e.resolver_counts, e.encoder_counts) == (2047, 250000)
    assert e.cutter_compliance and e.torque_saturation and e.current_loop_hz > 0
    assert R.process.force_model == "mechanistic"
    assert P.effects == params.EffectParams() and P.process.force_model == "empirical"


@pytest.mark.parametrize("drive", ["traditional", "dual"])
def test_every_effect_off_gives_the_paper_preset_exactly(drive):
    off = params.effects_off(R)
    a = simulate_pass(drive, 4.0, 1.0, length_mm=5.0, params=off)
    b = simulate_pass(drive, 4.0, 1.0, length_mm=5.0, params=P)
    assert a.d_um == b.d_um and a.dd_max_um == b.dd_max_um
    np.testing.assert_array_equal(a.deviation_um, b.deviation_um)


def test_realistic_pass_runs_and_is_deterministic():
    a = simulate_pass("dual", 5.0, 1.0, length_mm=5.0, params=R, record=False)
    b = simulate_pass("dual", 5.0, 1.0, length_mm=5.0, params=R, record=False)
    assert np.isfinite(a.d_um) and a.d_um == b.d_um
    assert a.torque_saturation_time_s == 0.0
    sim = PassSimulator("dual", Workpiece.flat(1.0), R, length_mm=5.0)
    sim.reset(5.0, seed=1)
    st1 = sim.new_stats()
    sim.advance(20000, np.array([5e-3]), stats=st1)
    sim.reset(5.0, seed=2)
    st2 = sim.new_stats()
    sim.advance(20000, np.array([5e-3]), stats=st2)
    assert st1[0] != st2[0]          # the seed drives the sensor noise


def _floor(counts):
    p = params.replace(P, {"effects.encoder_counts": counts, "sim.record_dt_s": 1e-3})
    # a slow load sweep: the integral link loop only acts once the error exceeds half a count
    return simulate_fixed_pose("dual", (0.0, 40.0, 0.0), amplitude_n=40.0, frequency_hz=0.05,
                               duration_s=20.0, x_mm=100.0, params=p).peak_deviation_um


def test_dual_deviation_floor_is_set_by_the_link_encoder_count():
    reach = P.cell.reach_mid_m
    half_count_um = 0.5 * 2 * math.pi / 250000 * reach * 1e6          # 11.1 um at the tool
    ideal, paper_enc, fine = _floor(0), _floor(250000), _floor(500000)
    assert ideal < 0.3 * half_count_um
    assert 0.8 * half_count_um < paper_enc < 1.6 * half_count_um
    assert fine < 0.7 * paper_enc                                     # halving the count size


def test_cutter_deflection_matches_cantilever_formula():
    f = 100.0
    on = params.replace(P, {"effects.cutter_compliance": True, "effects.backlash": False})
    off = params.replace(P, {"effects.backlash": False})
    a = simulate_fixed_pose("traditional", (0.0, f, 0.0), duration_s=0.2, params=on)
    b = simulate_fixed_pose("traditional", (0.0, f, 0.0), duration_s=0.2, params=off)
    c = P.cutter
    d = c.core_diameter_ratio * c.diameter_m
    lever = c.stickout_m - P.process.width_m / 2
    k_hand = 3 * c.youngs_modulus_pa * (math.pi * d**4 / 64) / lever**3     # 3 E I / L^3
    assert cutter_stiffness_n_per_m(P) == pytest.approx(k_hand, rel=1e-12)
    assert 3e6 < k_hand < 1.4e7                                            # a D6 carbide cutter
    assert (a.deviation_um.mean() - b.deviation_um.mean()) * 1e-6 == pytest.approx(f / k_hand, rel=1e-6)
    assert a.cutter_deflection_mean_um * 1e-6 == pytest.approx(f / k_hand, rel=1e-6)


def test_chip_load_limit_is_flagged():
    limit_mm_s = P.cutter.max_chip_load_m * P.cutter.teeth * P.cutter.spindle_rpm / 60 * 1e3
    over = simulate_pass("dual", 1.2 * limit_mm_s, 0.5, length_mm=5.0, params=R, record=False)
    under = simulate_pass("dual", 0.8 * limit_mm_s, 0.5, length_mm=5.0, params=R, record=False)
    assert over.chip_load_violation_time_s == pytest.approx(over.duration_s, rel=0.02)
    assert under.chip_load_violation_time_s == 0.0
    assert over.chip_load_mm > P.cutter.max_chip_load_m * 1e3 > under.chip_load_mm


def test_process_costs_in_passresult_and_env_info():
    r = simulate_pass("traditional", 5.0, 1.5, length_mm=3.0, params=R, record=False)
    assert 0 < r.spindle_power_max_w < R.process.spindle_power_w
    assert 0 < r.force_max_n < cutter_overload_force_n(R)
    env = MillingFeedEnv("dual", physics="realistic", action={"feed_max_mm_s": 45.0}, task={"length_mm": 5.0})
    assert env.admissible_um == 20.0
    env.reset(seed=0)
    info = {}
    for _ in range(10):
        _, _, term, _, info = env.step(np.array([1.0], np.float32))   # 45 mm/s > 33.3 limit
        if term:
            break
    for k in ("cost_deviation", "cost_overload", "cost_chip_load", "cost_spindle_power", "cost_tool_overload"):
        assert k in info
    assert info["cost_chip_load"] > 0.5
    assert info["cost"] >= info["cost_chip_load"]


def test_tool_overload_is_flagged():
    p = params.replace(R, {"cutter.allowed_stress_pa": 1e8})        # a weak cutter: 57 N limit
    r = simulate_pass("traditional", 5.0, 1.5, length_mm=2.0, params=p, record=False)
    assert r.overload_time_s == pytest.approx(r.duration_s, rel=0.02)
