"""The CNC interpolator's feed ramp (``feed_ramp_s``) and the hold's settle intervals
(``mrr_hold_settle_intervals``)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import MRR_TASK
from millenv.envs.config import INTERFACE_CONFIGS, SETTINGS
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.params import preset
from millenv.sim.linear import LinearModel
from millenv.sim.simulate import PassSimulator
from millenv.sim.workpiece import Workpiece
from millenv.envs.config import override



@pytest.fixture(scope="module")
def mode_hz() -> float:
    return LinearModel("traditional").dominant_mode_hz()


def test_dominant_mode_is_the_compliance_peak(mode_hz):
    lm = LinearModel("traditional")
    fs = np.linspace(5.0, 40.0, 3501)                 # 0.01 Hz grid
    mags = [abs(lm.compliance_y(2 * np.pi * f)) for f in fs]
    assert mode_hz == pytest.approx(fs[int(np.argmax(mags))], abs=0.02)
    # a resonance, not a plateau: the peak stands well above the static compliance
    assert max(mags) > 3.0 * abs(lm.compliance_y(0.0))
    assert 12.0 < mode_hz < 15.0
    with pytest.raises(ValueError, match="f_lo_hz"):
        lm.dominant_mode_hz(10.0, 5.0)


def _peaks(feeds, ramp_s, depth_mm=0.9, zv=(0.0, 0.0)):
    p = preset("paper")
    sim = PassSimulator("traditional", Workpiece.flat(depth_mm), p, length_mm=200.0, feed_ramp_s=ramp_s,
                        feed_zv_period_s=zv[0], feed_zv_damping=zv[1])
    sim.reset(feeds[0], s0_mm=60.0)
    n = int(round(0.05 / sim.dt))
    return np.array([sim.run_interval(n, f).peak_abs_deviation_m * 1e6 for f in feeds])


def test_a_ramp_of_one_mode_period_does_not_ring_the_structure(mode_hz):
    feeds = [1.0] * 4 + [1.45] * 36                  # a 45 % feed step at 0.9 mm, after 0.2 s
    step, ramp = _peaks(feeds, 0.0), _peaks(feeds, 1.0 / mode_hz)
    steady = ramp[-1]
    assert step[-1] == pytest.approx(steady, rel=0.003)   # the same cut once settled
    # the step rings the 13 Hz mode: the next intervals' peaks stand > 5 % above the steady value
    assert step[4:10].max() > 1.05 * steady
    # the ramp over one period of it: within 1.5 % (the rest is the slow creep of the backlash)
    assert ramp[4:10].max() < 1.015 * steady
    # a ramp half a period long still rings (the null is at the period, not "any slower ramp")
    half = _peaks(feeds, 0.5 / mode_hz)
    assert half[4:10].max() > ramp[4:10].max() + 0.01 * steady


def test_ramp_is_linear_in_time_and_zero_is_the_old_interpolator():
    p = preset("paper")
    sim = PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=200.0, feed_ramp_s=0.08)
    sim.reset(2.0, s0_mm=50.0)
    n = int(round(0.02 / sim.dt))
    speeds = []
    for _ in range(5):                               # 0.1 s at a commanded 4 mm/s
        sim.run_interval(n, 4.0)
        speeds.append(sim.path_speed_mm_s)
    # 2 -> 4 mm/s over 0.08 s: 2.5, 3.0, 3.5, 4.0, then held
    assert speeds == pytest.approx([2.5, 3.0, 3.5, 4.0, 4.0], abs=2e-3)
    assert sim.feed_ramp_s == 0.08
    # a new command mid-ramp starts a new ramp from the speed reached
    sim.run_interval(n, 2.0)
    assert sim.path_speed_mm_s == pytest.approx(4.0 - 2.0 * 0.02 / 0.08, abs=2e-3)
    # the twin's copy: a snapshot carries the ramp under way
    snap = sim.snapshot()
    a = [sim.run_interval(n, 2.0).mean_speed_mm_s for _ in range(3)]
    sim.restore(snap)
    assert [sim.run_interval(n, 2.0).mean_speed_mm_s for _ in range(3)] == a
    # ramp 0: the path-acceleration limit alone (0.5 m/s^2: 2 -> 4 mm/s within 4 ms)
    fast = PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=200.0)
    fast.reset(2.0, s0_mm=50.0)
    fast.run_interval(int(round(0.004 / fast.dt)) + 1, 4.0)
    assert fast.path_speed_mm_s == pytest.approx(4.0) and fast.feed_ramp_s == 0.0


@pytest.mark.parametrize("bad", [-0.01, 1.5, math.nan, math.inf, "0.1x"])
def test_bad_ramp_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="feed_ramp_s"):
        PassSimulator("traditional", Workpiece.flat(0.5), preset("paper"), length_mm=20.0, feed_ramp_s=bad)
    with pytest.raises(ValueError, match="feed_ramp_s"):
        MillingFeedEnv(action={"feed_ramp_s": bad})


def _v1(**kw) -> dict:
    """The MRR task's iso-deviation feed-forward alone, with the hold and ``kw`` (settings by name)."""
    base = {k: MRR_TASK["action"][k] for k in ("mode", "max_feed_change", "mrr_feedforward", "mrr_max_feed_rise",
                                               "mrr_lookahead_mm")}
    return override({"action": base}, mrr_hold_on_change=0.05, **kw)


def _env(wp: dict, **interface) -> MillingFeedEnv:
    """A reset v1 env with the hold (and ``interface``) on the profile ``wp``, from 2 mm/s."""
    env = MillingFeedEnv("traditional", **override(_v1(**interface), length_mm=wp["x_mm"][-1], workpiece=wp, initial_feed_mm_s=2.0, check_feasibility=False))
    env.reset(seed=0)
    return env


def test_env_ramp_reaches_the_simulator_and_the_depth_window():
    assert SETTINGS["feed_ramp_s"] in INTERFACE_CONFIGS and SETTINGS["mrr_hold_settle_intervals"] in INTERFACE_CONFIGS
    wp = {"x_mm": [0.0, 8.0, 8.2, 16.0], "depth_mm": [0.5, 0.5, 1.0, 1.0]}
    env, plain = _env(wp, feed_ramp_s=0.075), _env(wp)
    assert env.simulator.feed_ramp_s == 0.075 and plain.simulator.feed_ramp_s == 0.0
    # the feed is set for the deepest stock over the travel during the ramp too: the drop for the
    # deeper stock at 8 mm comes earlier
    first = lambda e: next(i for i in range(400) if e.step(np.zeros(1, np.float32))[-1]["feed_mm_s"] < 1.9)  # noqa: E731
    assert first(env) < first(plain)
    env2 = pickle.loads(pickle.dumps(env))
    assert env2.simulator.feed_ramp_s == 0.075
    assert env.shaper_kwargs == {"feed_ramp_s": 0.075, "feed_zv_period_s": 0.0, "feed_zv_damping": 0.0}


def test_settle_holds_the_first_interval_and_the_one_after_a_transient():
    wp = {"x_mm": [0.0, 4.0, 4.2, 12.0], "depth_mm": [0.5, 0.5, 1.0, 1.0]}
    env, ref = _env(wp, mrr_hold_settle_intervals=1), _env(wp)
    # no reading yet: +1 maps to the action-0 feed; without the settle it speeds up
    assert env.feed_for_action(1.0) == env.feed_for_action(0.0)
    assert ref.feed_for_action(1.0)[0] > ref.feed_for_action(0.0)[0]
    # a prediction (explicit state) is not settling
    s, f, q = env.simulator.s_mm, env.feed_mm_s, env.held_quantity
    assert env.feed_for_action(1.0, s_mm=s, feed_mm_s=f, q=q)[0] > env.feed_for_action(0.0)[0]
    at = env.action_type
    was_held, after = False, []
    while env.simulator.s_mm < 6.0:
        transient = at.holds(env._action_state(settling=False))
        settling = env.feed_for_action(1.0) == env.feed_for_action(0.0) and not transient
        if was_held and not transient:
            after.append(settling)                   # the interval right after a transient: held
        elif not was_held and not transient and env.simulator.s_mm > 1.0:
            assert not settling                      # elsewhere: free
        was_held = transient
        env.step(np.zeros(1, np.float32))
    assert after and all(after)
    for bad in (-1, 1.5, True, 101):
        with pytest.raises(ValueError, match="mrr_hold_settle_intervals"):
            MillingFeedEnv("traditional", **_v1(mrr_hold_settle_intervals=bad))
    with pytest.raises(ValueError, match="mrr_hold_settle_intervals"):
        MillingFeedEnv("traditional", action={"mode": "mrr", "mrr_hold_settle_intervals": 1})


def test_filter_twin_predicts_the_ramped_plant():
    from agents import PredictiveSafetyFilter

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(1, np.float32), state

    env = MillingFeedEnv("traditional", **override(_v1(feed_ramp_s=0.075), length_mm=10.0, depth_mm=0.5, initial_feed_mm_s=2.0, check_feasibility=False))
    obs, _ = env.reset(seed=0)
    filt = PredictiveSafetyFilter(Zero(), env, horizon_s=0.1, margin=1.0)
    filt.predict(obs)
    for a in (1.0, -1.0, 1.0, 0.0):                  # ramps under way across intervals
        env.step(np.array([a], np.float32))
    # the twin, from the plant's snapshot and with the nominal (= true) plant, predicts the
    # interval the plant then runs, ramp and all
    twin = filt._episode_twin()
    assert twin.feed_ramp_s == env.simulator.feed_ramp_s == 0.075
    feed = env.feed_for_action(1.0)[0]
    twin.restore(env.simulator.snapshot())
    pred = twin.run_interval(int(round(env.control_interval_s / twin.dt)), feed).peak_abs_deviation_m
    got = env.step(np.ones(1, np.float32))[-1]["deviation_um"] * 1e-6
    assert pred == pytest.approx(got, rel=1e-9)


def test_zv_shaper_cancels_the_mode_and_lands_in_half_the_ramps_time():
    period, zeta = LinearModel("traditional").dominant_mode()
    assert period == pytest.approx(1.0 / LinearModel("traditional").dominant_mode_hz(), rel=0.01)
    assert 0.02 < zeta < 0.1                          # lightly damped: it rings for ~1 s
    feeds = [1.0] * 4 + [1.45] * 36
    zv = _peaks(feeds, 0.0, zv=(period, zeta))
    steady = zv[-1]
    assert zv[4:10].max() < 1.015 * steady
    down = _peaks([1.45] * 4 + [1.0] * 36, 0.0, zv=(period, zeta))
    ramp_down = _peaks([1.45] * 4 + [1.0] * 36, 1.0 / LinearModel("traditional").dominant_mode_hz())
    # the second interval after a drop (the first one's peak is its start, at the old feed): the
    # ZV shaper (done after 37 ms) is nearer the new steady value than the ramp (done after 75 ms)
    assert down[5] - down[-1] < 0.6 * (ramp_down[5] - ramp_down[-1])
    # the shaped command: 1/(1+K) of the change at once, the rest half a damped period later
    p = preset("paper")
    sim = PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=200.0, feed_zv_period_s=0.08,
                        feed_zv_damping=0.0)
    sim.reset(2.0, s0_mm=50.0)
    assert sim.feed_zv_half_s == pytest.approx(0.04)
    sim.run_interval(int(round(0.03 / sim.dt)), 4.0)
    assert sim.path_speed_mm_s == pytest.approx(3.0, abs=1e-6)      # K = 1 for zeta = 0: half
    sim.run_interval(int(round(0.02 / sim.dt)), 4.0)
    assert sim.path_speed_mm_s == pytest.approx(4.0, abs=1e-6)
    with pytest.raises(ValueError, match="feed_ramp_s .* feed_zv_period_s"):
        PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=20.0, feed_ramp_s=0.05, feed_zv_period_s=0.07)
    with pytest.raises(ValueError, match="feed_ramp_s .* feed_zv_period_s"):
        MillingFeedEnv(action={"feed_ramp_s": 0.05, "feed_zv_period_s": 0.07})
    for bad in (1.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="feed_zv_damping"):
            MillingFeedEnv(action={"feed_zv_period_s": 0.07, "feed_zv_damping": bad})
    with pytest.raises(ValueError, match="feed_zv_period_s"):
        PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=20.0, feed_zv_period_s=-1.0)


def test_settle_holds_after_the_depth_at_the_tool_moved():
    # a fall of the stock: the feed-forward raises the feed, the mapping itself holds nothing (the
    # depth ahead is the depth at the tool), but the reading of an interval that cut through the
    # fall mixes two cuts: the next interval holds
    wp = {"x_mm": [0.0, 4.0, 4.3, 12.0], "depth_mm": [1.0, 1.0, 0.6, 0.6]}
    env = _env(wp, mrr_hold_settle_intervals=1)
    at = env.action_type
    h = lambda x: float(np.interp(x, wp["x_mm"], wp["depth_mm"]))  # noqa: E731
    seen = []
    while env.simulator.s_mm < 6.0:
        x0 = env.simulator.s_mm
        settling = env.feed_for_action(1.0) == env.feed_for_action(0.0)
        if not at.holds(env._action_state(settling=False)) and x0 > 1.0:
            seen.append((moved_before, settling))
        env.step(np.zeros(1, np.float32))
        moved_before = abs(h(env.simulator.s_mm) - h(x0)) > 0.05 * max(h(x0), h(env.simulator.s_mm))
    assert any(m for m, _ in seen), "the tool never cut through the fall in one interval"
    assert all(s == m for m, s in seen)
