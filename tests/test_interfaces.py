"""Interfaces between the env, the simulator and the agents.

* the action types (:mod:`millenv.envs.actions`) reproduce, bit for bit, the mappings the env,
  :class:`agents.base.FeedEnvSpec` and :class:`agents.shield.DeviationShield` had before they
  shared them (verbatim copies below), and keep their round-trip invariants;
* :meth:`PassSimulator.run_interval` is :meth:`PassSimulator.advance` with named statistics,
  and the env reaches the simulator through public accessors only;
* :meth:`PassSimulator.reset` is the equilibrium solve plus the state fill.
"""

from __future__ import annotations

import inspect
import math
import re

import numpy as np
import pytest

import millenv  # noqa: F401
from agents.base import FeedEnvSpec
from agents.shield import DeviationShield
from millenv.envs import milling_feed
from millenv.envs.actions import (ACTION_TYPES, ActionState, MrrAction, RelativeAction, action_type,
                                  held_quantity)
from millenv.envs.milling_feed import ACTION_MODES, FORCE_SCALE_N, SLOG_X0_RAD, MillingFeedEnv
from millenv.sim import kernel as K
from millenv.sim.simulate import IntervalStats, PassSimulator, SpanStats, merge_stats
from millenv.sim.workpiece import Workpiece

LO, HI, MFC, WIDTH = 0.5, 8.0, 0.07, 12.0


# ---------------------------------------------------------------------------- the old mappings
# Verbatim copies of the code the action types replaced (MillingFeedEnv.feed_for_action /
# action_for_feed / reset's held quantity, FeedEnvSpec.feed_to_action, DeviationShield._feed_of
# and its mrr cap), with the env's attributes as arguments.
def _old_feed_for_action(mode, lo, hi, mfc, a, cur, q, width, depth, gamma):
    a0 = min(1.0, max(-1.0, float(a)))
    span = hi - lo
    if mode == "absolute":
        return lo + 0.5 * (a0 + 1.0) * span, q
    if mode == "mrr":
        area = width * depth ** gamma
        feed = min(hi, max(lo, q * (1.0 + a0 * mfc) / area))
        return feed, feed * area
    else:
        feed = min(hi, max(lo, cur + a0 * mfc * span))
    return feed, q


def _old_action_for_feed(mode, lo, hi, mfc, feed_mm_s, cur, q, width, depth, gamma):
    s = min(hi, max(lo, float(feed_mm_s)))
    span = hi - lo
    if mode == "absolute":
        a = 2.0 * (s - lo) / span - 1.0
    elif mode == "mrr":
        area = width * depth ** gamma
        a = (s * area / q - 1.0) / mfc
    else:
        a = (s - cur) / (mfc * span)
    return min(1.0, max(-1.0, a))


def _old_spec_feed_to_action(mode, lo, hi, mfc, feed_mm_s, feed_obs):
    s = min(hi, max(lo, float(feed_mm_s)))
    if mode == "absolute":
        a = 2.0 * (s - lo) / (hi - lo) - 1.0
    else:
        cur = float(feed_obs) * hi
        a = (s - cur) / (mfc * (hi - lo))
    return np.array([min(1.0, max(-1.0, a))], dtype=np.float32)


def _old_shield_action(mode, lo, hi, mfc, threshold, gain, action, obs, i_dev, i_feed):
    """The old DeviationShield.predict for one row: (action, intervened)."""
    def feed_of(act, o):
        a = float(np.clip(np.asarray(act, float).reshape(-1)[0], -1, 1))
        span = hi - lo
        if mode == "absolute":
            return lo + 0.5 * (a + 1) * span
        cur = float(o[i_feed]) * hi
        if mode == "mrr":
            return cur * (1.0 + a * mfc)
        return cur + a * mfc * span
    act = np.array(action, dtype=np.float32).reshape(1, -1)[0]
    dev = float(obs[i_dev])
    if dev > threshold:
        cur = float(obs[i_feed]) * hi
        cap = cur * max(0.0, 1.0 - gain * (dev - threshold))
        if feed_of(act, obs) > cap:
            if mode == "mrr":
                act[0] = max(-1.0, (cap / max(cur, 1e-12) - 1.0) / mfc)
            else:
                act[0] = _old_spec_feed_to_action(mode, lo, hi, mfc, cap, obs[i_feed])[0]
            return act, True
    return act, False


def _draw_action(rng):
    return float(rng.choice([-1.0, 0.0, 1.0, -1.0000001, 1.5])) if rng.random() < 0.1 else float(rng.uniform(-1.5, 1.5))


@pytest.mark.parametrize("mode", ACTION_MODES)
@pytest.mark.parametrize("gamma", [1.0, 1.52])
def test_action_types_equal_the_old_mappings(mode, gamma):
    rng = np.random.default_rng([3, ACTION_MODES.index(mode), int(gamma * 100)])
    at = action_type(mode, LO, HI, MFC, width_mm=WIDTH, depth_exponent=gamma)
    assert at.mode == mode
    for _ in range(3000):
        a, cur = _draw_action(rng), float(rng.uniform(0.9 * LO, HI))
        q, depth = float(rng.uniform(0.5, 400.0)), float(rng.uniform(0.01, 3.0))
        f = float(rng.choice([LO, HI, cur])) if rng.random() < 0.1 else float(rng.uniform(-2.0, 40.0))
        state = ActionState(cur, q, depth)
        feed, new = at.to_feed(a, state)
        assert (feed, new.q) == _old_feed_for_action(mode, LO, HI, MFC, a, cur, q, WIDTH, depth, gamma)
        assert at.to_action(f, state) == _old_action_for_feed(mode, LO, HI, MFC, f, cur, q, WIDTH, depth, gamma)
    # reset's held quantity
    assert held_quantity(2.0, WIDTH, 0.7, gamma) == 2.0 * WIDTH * 0.7 ** gamma


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_env_mapping_equals_the_old_mapping_on_its_state(mode):
    env = MillingFeedEnv("traditional", action={"mode": mode, "max_feed_change": MFC, "mrr_depth_exponent": 1.3}, task={"length_mm": 20.0, "workpiece": "ramp", "check_feasibility": False})
    env.reset(seed=0)
    for _ in range(3):
        env.step([0.4])
    rng = np.random.default_rng(ACTION_MODES.index(mode))
    w, g = env.base_params.process.width_m * 1e3, env.mrr_depth_exponent
    for _ in range(300):
        a, cur = _draw_action(rng), float(rng.uniform(LO, HI))
        q, s = float(rng.uniform(1, 300)), float(rng.uniform(0, 25))
        want = _old_feed_for_action(mode, LO, HI, MFC, a, cur, q if mode != "absolute" else env.held_quantity, w,
                                    env._depth_ahead(s), g)
        assert env.feed_for_action(a, s_mm=s, feed_mm_s=cur, q=q) == want
        f = float(rng.uniform(-2.0, 40.0))
        assert env.action_for_feed(f) == _old_action_for_feed(mode, LO, HI, MFC, f, env.feed_mm_s, env.held_quantity,
                                                              w, env._depth_ahead(), g)


@pytest.mark.parametrize("mode", ACTION_MODES)
@pytest.mark.parametrize("threshold,gain", [(0.95, 5.0), (0.97, 0.0), (1.2, 30.0)])
def test_spec_and_shield_equal_the_old_mappings(mode, threshold, gain):
    env = MillingFeedEnv("traditional", action={"mode": mode, "max_feed_change": MFC}, task={"length_mm": 5.0, "check_feasibility": False})
    spec = FeedEnvSpec.from_env(env)

    class Const:
        a = np.zeros(1, np.float32)

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return self.a.copy(), state

    pol = Const()
    sh = DeviationShield(pol, spec, threshold=threshold, gain=gain)
    i_dev, i_feed = spec.index("dev_peak"), spec.index("feed_cmd")
    rng = np.random.default_rng([ACTION_MODES.index(mode), int(gain)])
    n_old = 0
    for _ in range(2000):
        o = rng.uniform(0, 1, len(spec.obs_names)).astype(np.float32)
        o[i_dev] = np.float32(rng.uniform(0.5, 1.6))
        if rng.random() < 0.1:                 # the edges: no feed, S_max, S_min
            o[i_feed] = np.float32(rng.choice([0.0, 1.0, LO / HI]))
        pol.a = np.array([np.nan if rng.random() < 0.03 else _draw_action(rng)], np.float32)
        want, hit = _old_shield_action(mode, LO, HI, MFC, threshold, gain, pol.a, o, i_dev, i_feed)
        n_old += hit
        np.testing.assert_array_equal(sh.predict(o)[0], want)
        if mode != "mrr":
            f = float(rng.uniform(-2.0, 40.0))
            np.testing.assert_array_equal(spec.feed_to_action(f, o),
                                          _old_spec_feed_to_action(mode, LO, HI, MFC, f, o[i_feed]))
    assert sh.interventions == n_old > 0


# ---------------------------------------------------------------------------- invariants
@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_feed_action_round_trip(mode):
    at = action_type(mode, LO, HI, MFC)
    rng = np.random.default_rng(5)
    for _ in range(2000):
        st = ActionState(float(rng.uniform(LO, HI)))
        reach = at.span * MFC if mode == "relative" else at.span
        s = float(np.clip(st.feed_mm_s + rng.uniform(-reach, reach), LO, HI))
        assert at.to_feed(at.to_action(s, st), st)[0] == pytest.approx(s, rel=1e-12, abs=1e-12)
        a = float(rng.uniform(-1, 1))
        feed = at.to_feed(a, st)[0]
        if LO < feed < HI:                 # not saturated at the feed range
            assert at.to_action(feed, st) == pytest.approx(a, abs=1e-9)
    # beyond one step's reach the action saturates
    st = ActionState(4.0)
    assert at.to_action(HI, st) == 1.0 and at.to_action(-5.0, st) == -1.0


@pytest.mark.parametrize("gamma", [1.0, 1.52])
def test_mrr_round_trip_at_the_same_depth(gamma):
    at = action_type("mrr", LO, HI, MFC, width_mm=WIDTH, depth_exponent=gamma)
    assert isinstance(at, MrrAction)
    rng = np.random.default_rng(6)
    for _ in range(2000):
        depth, cur = float(rng.uniform(0.05, 3.0)), float(rng.uniform(LO, HI))
        st = ActionState(cur, at.held_quantity(cur, depth), depth)
        s = float(np.clip(cur * (1.0 + rng.uniform(-MFC, MFC)), LO, HI))
        feed, new = at.to_feed(at.to_action(s, st), st)
        assert feed == pytest.approx(s, rel=1e-12)
        assert new.q == pytest.approx(at.held_quantity(feed, depth), rel=1e-12)   # no wind-up
    # a deeper cut ahead lowers the feed at the same action (and Q)
    st = ActionState(4.0, at.held_quantity(4.0, 0.5), 0.5)
    assert at.to_feed(0.0, ActionState(4.0, st.q, 1.0))[0] < at.to_feed(0.0, st)[0] == pytest.approx(4.0)


def test_action_type_factory_and_env_wiring():
    assert ACTION_MODES == tuple(ACTION_TYPES) == ("absolute", "relative", "mrr")
    with pytest.raises(ValueError, match="action_mode must be one of"):
        action_type("velocity", LO, HI)
    env = MillingFeedEnv("dual", action={"mode": "relative"}, task={"length_mm": 5.0, "check_feasibility": False})
    assert isinstance(env.action_type, RelativeAction) and env.action_type.feed_max == env.feed_max
    assert FeedEnvSpec.from_env(env).action_type.mode == "relative"
    # absolute maps before the first reset (no state), the others need one
    assert MillingFeedEnv(task={"length_mm": 5.0}).feed_for_action(1.0)[0] == pytest.approx(8.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.feed_for_action(0.0)


# ---------------------------------------------------------------------------- run_interval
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


# ---------------------------------------------------------------------------- reset split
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


# ---------------------------------------------------------------------------- the env's side
def test_env_uses_no_kernel_internals():
    src = inspect.getsource(milling_feed)
    assert not re.search(r"^\s*(from|import) .*\bkernel\b", src, re.M)
    assert not re.search(r"\bK\.", src) and "rec_n" not in src
    for name in (".dp", ".tables", ".state[", ".fp", ".eff"):
        assert f"sim{name}" not in src and f"_sim{name}" not in src, name
    assert len(inspect.getsource(MillingFeedEnv.step).splitlines()) <= 50


def test_env_observation_scales_are_public():
    env = MillingFeedEnv("traditional", task={"length_mm": 3.0, "check_feasibility": False})
    obs, _ = env.reset(seed=0)
    rec_n = env.simulator.rec_n
    obs, *_, info = env.step([0.0])
    assert env.simulator.rec_n == rec_n            # the env no longer sets the record window
    assert env.force_scale_n == FORCE_SCALE_N and env.slog_x0_rad == SLOG_X0_RAD
    assert obs[env.obs_names.index("force_y")] == np.float32(info["force_y_n"] / FORCE_SCALE_N)
    sens = MillingFeedEnv("dual", observation={"mode": "sensors"}, task={"length_mm": 3.0, "check_feasibility": False})
    sens.reset(seed=0)
    obs, *_, info = sens.step([0.0])
    assert obs[sens.obs_names.index("spindle_power")] == \
        np.float32(info["spindle_power_w"] / sens.spindle_power_scale_w)
    assert sens.spindle_power_scale_w == sens.base_params.process.spindle_power_w
    assert obs[sens.obs_names.index("motor_error_0")] == \
        np.float32(milling_feed.slog(sens._last["motor"][0], SLOG_X0_RAD))
    from agents.adaptive import FORCE_SCALE_N as adaptive_scale
    assert adaptive_scale == FORCE_SCALE_N
