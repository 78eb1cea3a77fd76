"""The CNC's load-torque observers (traditional drive): an estimator that feeds no loop, and the
link angle it implies, written into a twin's state by a gain."""

from __future__ import annotations

import numpy as np
import pytest

import millenv  # noqa: F401
from millenv import params as P
from millenv.sim import kernel as K
from millenv.sim.simulate import PassSimulator
from millenv.sim.workpiece import Workpiece

OBSERVER_FIELDS = [K.S_JOINT0 + j * K.S_JSTRIDE + f for j in range(K.N_JOINTS)
                   for f in (K.J_DTH, K.J_DOM, K.J_DLD, K.J_DLR)]
COLUMN = K.S_JOINT0          # joint 0: the vertical column, the only joint that moves the tool along Y
TAB = np.array([6e-3])       # 6 mm/s


def _plant(hz: float, drive: str = "traditional", seed: int = 0) -> PassSimulator:
    p = P.replace(P.preset("realistic"), {"effects.load_observer_hz": hz})
    sim = PassSimulator(drive, Workpiece.flat(3.2, 60.0), p, length_mm=60.0, admissible_deviation_um=500.0)
    sim.reset(6.0, seed=seed)
    return sim


def test_the_realistic_preset_runs_the_observer_and_the_paper_preset_does_not():
    assert P.preset("realistic").effects.load_observer_hz == P.LOAD_OBSERVER_HZ > 0
    assert P.preset("paper").effects.load_observer_hz == 0.0
    assert _plant(P.LOAD_OBSERVER_HZ).load_observer_on
    assert not _plant(0.0).load_observer_on and not _plant(40.0, "dual").load_observer_on
    with pytest.raises(ValueError, match="load_observer_hz"):
        P.replace(P.preset("realistic"), {"effects.load_observer_hz": -1.0})


def test_the_load_observer_feeds_no_loop():
    """Switching the observer on changes its own states and nothing else, bit for bit."""
    off, on = _plant(0.0), _plant(40.0)
    off.advance(20000, TAB)
    on.advance(20000, TAB)
    rest = np.ones(K.STATE_SIZE, bool)
    rest[OBSERVER_FIELDS] = False
    assert np.array_equal(off.state[rest], on.state[rest])
    assert not np.array_equal(off.state[OBSERVER_FIELDS], on.state[OBSERVER_FIELDS])


def test_the_observed_gear_torque_and_link_track_the_column():
    """The column's observed gear torque averages to the true one (the rotor model is exact but
    for the resolver's quantisation and noise), and the link angle it implies follows the
    column's wind-up, which the motor angle alone does not show: it explains more than 60 % of
    the wind-up's variance at a constant feed (measured: 74 %, 10 um rms at the tool)."""
    sim = _plant(P.LOAD_OBSERVER_HZ)
    sim.advance(10000, TAB)                          # past the start
    dp = sim.dp
    N, C, B = dp[0, K.D_N], dp[0, K.D_C], dp[0, K.D_B]
    est, true, err, windup = [], [], [], []
    for _ in range(60):
        sim.advance(500, TAB)
        st = sim.state
        x = st[COLUMN + K.J_THP] / N - st[COLUMN + K.J_Q]
        true.append(C * (x - B * np.sign(x)) / N)     # the gear's torque on the rotor (loaded: outside the gap)
        est.append(st[COLUMN + K.J_DLD])
        q, _ = sim.link_estimate()
        err.append(q[0] - st[COLUMN + K.J_Q])
        windup.append(x)
    assert np.mean(est) == pytest.approx(np.mean(true), rel=0.02)
    assert np.mean(np.square(err)) < 0.4 * np.var(windup)
    assert abs(np.mean(err)) < 0.1 * np.std(windup)


def test_write_measured_moves_the_links_by_the_gain_toward_the_estimate():
    sim = _plant(P.LOAD_OBSERVER_HZ)
    sim.advance(4000, TAB)
    twin = sim.state.copy()
    twin[COLUMN + K.J_Q] += 2e-4                    # a twin whose column link strayed
    q_hat, _ = sim.link_estimate()
    for g in (0.0, 0.4, 1.0):
        s = twin.copy()
        sim.write_measured(s, link_gain=g)
        for j in range(K.N_JOINTS):
            b = K.S_JOINT0 + j * K.S_JSTRIDE
            assert s[b + K.J_Q] == pytest.approx(twin[b + K.J_Q] + g * (q_hat[j] - twin[b + K.J_Q]), abs=1e-15)
            assert s[b + K.J_QD] == twin[b + K.J_QD]     # the speeds stay the twin's own
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="link_gain"):
            sim.write_measured(twin.copy(), link_gain=bad)
    # the CNC interprets the observed torque with the gears it knows: a softer model gear winds
    # up further under the same torque, so it puts the link further behind the rotor
    soft = PassSimulator("traditional", Workpiece.flat(3.2, 60.0),
                         P.replace(P.preset("realistic"), {"joints.0.gear.stiffness_nm_per_rad": 0.5 * sim.dp[0, K.D_C]}),
                         length_mm=60.0, admissible_deviation_um=500.0)
    q_soft, _ = sim.link_estimate(model=soft)
    wind = sim.state[COLUMN + K.J_DTH] / sim.dp[0, K.D_N] - q_hat[0]
    assert q_soft[0] != q_hat[0] and abs(sim.state[COLUMN + K.J_DTH] / sim.dp[0, K.D_N] - q_soft[0]) > abs(wind)
    with pytest.raises(ValueError, match="model"):
        sim.link_estimate(model=_plant(0.0, "dual"))
    with pytest.raises(ValueError, match="load-torque observer"):
        _plant(0.0).write_measured(twin.copy(), link_gain=0.4)
    with pytest.raises(ValueError, match="load-torque observer"):
        _plant(40.0, "dual").link_estimate()
