"""PassSimulator's interface: :meth:`PassSimulator.run_interval` is :meth:`PassSimulator.advance`
with named statistics, the accessors the env reads, :meth:`PassSimulator.reset` is the equilibrium
solve plus the state fill, a snapshot replays bit for bit, and the force scale scales the cutting
force."""

from __future__ import annotations

import math

import numpy as np
import pytest

import millenv  # noqa: F401
from millenv.sim import kernel as K
from millenv.sim.simulate import IntervalStats, PassSimulator, SpanStats, merge_stats
from millenv.sim.workpiece import Workpiece


def _sim(drive="traditional", depth=0.5, length_mm=10.0, **kw) -> PassSimulator:
    sim = PassSimulator(drive, Workpiece.flat(depth, 300.0), length_mm=length_mm, admissible_deviation_um=20.0,
                        **kw)
    sim.reset(2.0, seed=3)
    return sim


@pytest.mark.parametrize("drive", ["traditional", "dual"])
def test_run_interval_is_advance_with_named_statistics(drive):
    sim = _sim(drive)
    rec_n = sim.rec_n
    snap = sim.snapshot()
    iv = sim.run_interval(250, 3.0)
    after = sim.state.copy()
    # the same interval through the raw interface
    sim.restore(snap)
    st, rec = sim.new_stats(), np.zeros((1, K.REC_SIZE))
    status, _, pos = sim.advance(250, np.array([3.0e-3]), stats=st, record=rec, record_n=250)
    assert np.array_equal(sim.state, after) and pos == 1 and status == K.STATUS_OK
    assert sim.rec_n == rec_n                      # the record window is an argument, not a mutation
    assert isinstance(iv, IntervalStats) and iv.recorded and not iv.finished and not iv.diverged
    dt = st[K.ST_TIME]
    assert iv.duration_s == dt and iv.peak_abs_deviation_m == st[K.ST_MAX_ABS]
    assert iv.mean_abs_deviation_m == st[K.ST_INT_ABS] / dt and iv.mean_deviation_m == st[K.ST_INT_DY] / dt
    assert iv.time_over_adm_s == st[K.ST_TIME_OVER] and iv.mean_force_y_n == st[K.ST_INT_FY] / dt
    assert iv.mean_speed_mm_s == st[K.ST_INT_S] / dt * 1e3 and iv.max_torque_ratio == st[K.ST_MAX_TORQ]
    assert (iv.chip_load_over_s, iv.spindle_power_over_s, iv.tool_force_over_s) == \
        (st[K.ST_TIME_CHIP], st[K.ST_TIME_POWER], st[K.ST_TIME_FORCE])
    assert iv.s_start_mm == pytest.approx(0.0) and iv.s_end_mm == sim.s_mm
    r = rec[0]
    cols = [K.R_JOINT0 + j * K.R_JSTRIDE for j in range(4)]
    np.testing.assert_array_equal(iv.motor_error_rad, r[[c + K.RJ_MOTOR_ERR for c in cols]])
    np.testing.assert_array_equal(iv.link_error_rad, r[[c + K.RJ_LINK_ERR for c in cols]])
    np.testing.assert_array_equal(iv.motor_torque_nm, r[[c + K.RJ_TAU_M for c in cols]])
    np.testing.assert_array_equal(iv.motor_torque_ratio, iv.motor_torque_nm / sim.rated_torque_nm)
    assert iv.spindle_power_w == r[K.R_POWER] > 0
    assert iv.fraction(iv.time_over_adm_s) == (iv.time_over_adm_s / dt)
    # the pass statistics are the merged intervals
    sim.restore(snap)
    sim.stats = sim.new_stats()
    merged = sim.new_stats()
    for feed in (3.0, 4.0, 2.5):
        part = sim.new_stats()
        sim.advance(100, np.array([feed * 1e-3]), stats=part)
        merge_stats(merged, part)
    sim.restore(snap)
    sim.stats = sim.new_stats()
    for feed in (3.0, 4.0, 2.5):
        sim.run_interval(100, feed)
    assert sim.pass_stats == SpanStats.from_stats(merged)


def test_run_interval_reports_the_end_and_a_divergence_without_raising():
    sim = _sim(length_mm=0.3)
    ivs = [sim.run_interval(250, 8.0) for _ in range(5)]
    ends = [iv.finished for iv in ivs]
    assert ends[-1] and ends.index(True) > 0
    last = ivs[ends.index(True)]
    assert not last.recorded and np.isnan(last.motor_error_rad).all() and math.isnan(last.spindle_power_w)
    # past the critical feed the traditional drive's technological spring runs away
    sim = _sim(length_mm=100.0)
    for _ in range(200):
        iv = sim.run_interval(250, 100.0)
        if iv.diverged:
            break
    assert iv.diverged and not iv.finished and not iv.recorded
    assert math.isfinite(iv.peak_abs_deviation_m) and iv.duration_s >= 0
    for bad in ((0, 2.0), (10, -1.0), (10, math.nan), (10, 101.0)):
        with pytest.raises(ValueError):
            sim.run_interval(*bad)


def test_simulator_accessors():
    sim = _sim("dual")
    assert sim.path_speed_mm_s == pytest.approx(2.0)
    t = sim.tables
    for s in (0.0, 3.3, 9.99, 1e3):
        k = min(int(s / (t.ds * 1e3)), len(t.reach) - 1)
        assert sim.reach_m_at(s) == t.reach[k]
    iv_idx = [K.S_JOINT0 + j * K.S_JSTRIDE + K.J_IV for j in range(4)]
    np.testing.assert_array_equal(sim.integrator_torque_nm,
                                  sim.state[iv_idx] * sim.dp[:, K.D_KV] / sim.dp[:, K.D_TIV])
    # at the equilibrium start the integrators hold (nearly) the whole motor torque
    tq = sim.state[[K.S_JOINT0 + j * K.S_JSTRIDE + K.J_TQ for j in range(4)]]
    np.testing.assert_allclose(sim.integrator_torque_nm, tq, rtol=1e-3, atol=1e-6)
    assert sim.rated_torque_nm.shape == (4,) and np.all(sim.rated_torque_nm > 0)


def test_reset_is_the_equilibrium_plus_the_state_fill():
    sim = _sim()
    sim.reset(3.0, s0_mm=2.0)
    k = int(round(2e-3 / sim.tables.ds))
    eq = sim._equilibrium(3e-3, 2e-3, k)
    np.testing.assert_array_equal(sim._initial_state(3e-3, 2e-3, k, eq), sim.state)
    np.testing.assert_array_equal(sim.fp[K.F_INIT_X:K.F_INIT_Z + 1], eq.force_n)
    before = sim.state.copy()
    with pytest.raises(ValueError) as e:
        sim.reset(50.0, s0_mm=2.0)
    # the message the unsplit reset gave (recorded from it)
    assert str(e.value) == (
        "feed_mm_s = 50 mm/s has no stable static equilibrium at the start of the pass (traditional drive, "
        "depth 0.5 mm at x = 2 mm): the deviation would exceed sim.divergence_m = 0.05 m.  The deviation deepens "
        "the cut and the deeper cut's force deepens it further (the technological spring); above about 40.1 mm/s "
        "here it runs away.  Lower the feed or the depth, or use the dual drive")
    assert np.array_equal(sim.state, before)      # nothing half-reset


def test_snapshot_restore_replays_bit_for_bit():
    sim = PassSimulator("traditional", Workpiece.flat(0.8, 20.0), length_mm=20.0)
    sim.reset(2.0)
    tab = np.array([3e-3])
    sim.advance(2000, tab)
    snap = sim.snapshot()
    sim.advance(3000, tab)
    a, sa = sim.state.copy(), sim.stats.copy()
    sim.restore(snap)
    assert np.array_equal(sim.state, snap.state) and sim.state is not snap.state
    sim.advance(3000, tab)
    assert np.array_equal(sim.state, a) and np.array_equal(sim.stats, sa)
    with pytest.raises(ValueError, match="SimSnapshot"):
        sim.restore(a)


def test_force_scale_scales_the_cutting_force():
    def mean_force(scale):
        sim = PassSimulator("traditional", Workpiece.flat(0.8, 20.0), length_mm=20.0)
        sim.set_force_scale(scale)
        sim.reset(2.0)
        st = sim.new_stats()
        sim.advance(4000, np.array([2e-3]), stats=st)
        return st[millenv.sim.kernel.ST_INT_FY] / st[millenv.sim.kernel.ST_TIME]
    # proportional, plus the depth feedback: the larger force pushes the tool a few um deeper
    # into the 0.8 mm cut (delta_T ~ +180 um here), which adds ~1 %
    assert 1.15 < mean_force(1.15) / mean_force(1.0) < 1.15 * 1.02
    sim = PassSimulator("traditional", Workpiece.flat(0.8, 20.0), length_mm=20.0)
    for bad in (0.0, -1.0, math.nan, 1e3):
        with pytest.raises(ValueError, match="force scale"):
            sim.set_force_scale(bad)
