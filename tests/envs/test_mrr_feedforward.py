"""The "mrr" mode's depth feed-forward options (the interface of
``millenv/RoboticMilling-Traditional-MRR-v2``): the iso-deviation mapping over the steady deviation
map, the rise limit, the hold on a depth change, and the env's depth lookups and kwargs."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import MRR_TASK
from millenv.envs.actions import ActionState, MrrAction, action_type
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.params import preset
from millenv.sim.steady import SteadyDeviationMap
from millenv.sim.workpiece import Workpiece
from millenv.envs.config import override

V2 = "millenv/RoboticMilling-Traditional-MRR-v2"
#: the iso-deviation feed-forward's settings (the retired MRR-v1 interface; MRR-v2 adds the hold and the shaper)
ISO_FF = {"action": {k: MRR_TASK["action"][k] for k in ("mode", "max_feed_change", "mrr_feedforward",
                                                       "mrr_max_feed_rise", "mrr_lookahead_mm")}}
LO, HI, MFC = 0.5, 8.0, 0.04


@pytest.fixture(scope="module")
def dmap() -> SteadyDeviationMap:
    return SteadyDeviationMap("traditional", preset("paper"), (LO, HI), 200.0)


def test_iso_deviation_holds_the_steady_deviation_across_a_depth_change(dmap):
    at = action_type("mrr", LO, HI, MFC, feedforward="iso_deviation", deviation_map=dmap)
    st = ActionState(2.0, at.held_quantity(2.0, 0.5), 0.5)
    # an unchanged depth: the same relative feed change as the removal-rate mode
    for a in (-1.0, -0.3, 0.0, 0.5, 1.0):
        assert at.to_feed(a, st)[0] == pytest.approx(2.0 * (1 + a * MFC), rel=1e-9)
        assert at.to_action(at.to_feed(a, st)[0], st) == pytest.approx(a, abs=1e-7)
    # a deeper cut ahead: the feed whose steady deviation there is the held one
    deeper = ActionState(2.0, st.q, 1.2)
    feed, new = at.to_feed(0.0, deeper)
    assert dmap.deviation_um(1.2, feed) == pytest.approx(st.q, rel=1e-9) and new.q == pytest.approx(st.q, rel=1e-9)
    rr = action_type("mrr", LO, HI, MFC)             # holding the removal rate instead
    assert feed != pytest.approx(rr.to_feed(0.0, ActionState(2.0, rr.held_quantity(2.0, 0.5), 1.2))[0], rel=0.02)
    # saturation at the feed range resets the held deviation (no wind-up)
    f_hi, n_hi = at.to_feed(1.0, ActionState(HI, at.held_quantity(HI, 0.3), 0.3))
    assert f_hi == HI and n_hi.q == pytest.approx(dmap.deviation_um(0.3, HI))


def test_rise_limit_spreads_the_feed_forward_jump_and_keeps_its_target():
    at = action_type("mrr", LO, HI, MFC, max_feed_rise=1.25)
    assert isinstance(at, MrrAction)
    # the stock halves: the removal-rate target doubles the feed; it comes at <= 25 % per interval
    st = ActionState(2.0, at.held_quantity(2.0, 1.0), 0.5)
    feeds = []
    for _ in range(6):
        feed, st = at.to_feed(0.0, st)
        feeds.append(feed)
    assert feeds[0] == pytest.approx(2.5) and feeds[1] == pytest.approx(3.125)
    assert feeds[-1] == pytest.approx(4.0) and max(b / a for a, b in zip([2.0] + feeds, feeds)) <= 1.25 + 1e-12
    # the policy's own change is not limited below 1 + max_feed_change, and braking is immediate
    st = ActionState(2.0, at.held_quantity(2.0, 0.5), 0.5)
    assert at.to_feed(1.0, st)[0] == pytest.approx(2.08) and at.to_feed(-1.0, st)[0] == pytest.approx(1.92)
    assert at.reach_feed_mm_s(2.0) == pytest.approx(2.5) and at.reach_feed_mm_s(7.0) == HI
    assert action_type("mrr", LO, HI, MFC).reach_feed_mm_s(2.0) == HI


def _step_pass(h0: float, h1: float, feed: float, **kw) -> tuple[float, float, float, float]:
    """A pass whose stock changes from h0 to h1 mm at x = 8 mm, at action 0 throughout (the
    feed-forward alone): the steady deviation before (x 5-6.5 mm), and as fractions of it the
    lowest deviation just before the change (x 6.5-8 mm), the peak after it and the last one."""
    wp = {"x_mm": [0.0, 8.0, 8.2, 16.0], "depth_mm": [h0, h0, h1, h1]}
    env = MillingFeedEnv("traditional", **override({}, action_mode="mrr", max_feed_change=MFC, length_mm=16.0,
                                                   workpiece=wp, initial_feed_mm_s=feed, check_feasibility=False, **kw))
    env.reset(seed=0)
    rows, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        done = term or trunc
        rows.append((info["x_mm"], info["deviation_um"]))
    x, d = np.array(rows).T
    steady = float(d[(x > 5.0) & (x < 6.5)].mean())
    return (steady, float(d[(x > 6.5) & (x < 8.0)].min()) / steady, float(d[x > 8.0].max()) / steady,
            float(d[-10:].mean()) / steady)


def test_iso_deviation_feed_forward_holds_the_deviation_where_removal_rate_dips_and_overshoots():
    kw = {k: v for k, v in ISO_FF["action"].items() if k.startswith("mrr_")}
    # a rise 0.5 -> 1.0 mm at 2 mm/s.  v0 slows down 0.9 mm early: the deviation dips 10 %
    # before the rise (where a policy speeds up, and meets the rise too fast); v1 slows down
    # over the interval's own travel (measured: dip 0.903 vs 0.960)
    _, dip0, _, _ = _step_pass(0.5, 1.0, 2.0)
    _, dip1, peak1, end1 = _step_pass(0.5, 1.0, 2.0, **kw)
    assert dip0 < 0.92 < 0.94 < dip1 and peak1 < 1.03
    assert end1 == pytest.approx(1.0, abs=0.02)                 # iso-deviation: the same steady deviation
    # a drop 0.6 -> 0.3 mm at 4 mm/s: v0 doubles the feed within one interval and the acceleration
    # transient overshoots 22 %; v1's rise limit spreads it (measured: 1.223 vs 1.086)
    _, _, peak0, _ = _step_pass(0.6, 0.3, 4.0)
    _, _, peak1, end1 = _step_pass(0.6, 0.3, 4.0, **kw)
    assert peak0 > 1.15 > 1.10 > peak1
    assert end1 == pytest.approx(1.0, abs=0.02)


def test_env_kwargs_validation_and_interface():
    for kw, name in (({"action": {"mrr_feedforward": "force"}}, "mrr_feedforward"), ({"action": {"mrr_max_feed_rise": 1.0}}, "mrr_max_feed_rise"),
                     ({"action": {"mrr_max_feed_rise": math.nan}}, "mrr_max_feed_rise"), ({"action": {"mrr_lookahead_mm": -0.1}}, "mrr_lookahead_mm"),
                     ({"action": {"mrr_feedforward": "iso_deviation", "mrr_depth_exponent": 1.5}}, "mrr_depth_exponent")):
        with pytest.raises(ValueError, match=name):
            MillingFeedEnv(**override(kw, action_mode="mrr"))
    env = gym.make(V2)
    u = env.unwrapped
    assert (u.mrr_feedforward, u.mrr_max_feed_rise, u.mrr_lookahead_mm) == ("iso_deviation", 1.25, 0.1)
    assert isinstance(u.deviation_map, SteadyDeviationMap)
    assert u.deviation_map.params == u.base_params               # the nominal model, never the episode's
    env.reset(seed=0)
    e2 = pickle.loads(pickle.dumps(env.unwrapped))
    o1, *_ = env.step(np.array([0.5], np.float32))
    o2, *_ = e2.step(np.array([0.5], np.float32))
    np.testing.assert_array_equal(o1, o2)
    assert MillingFeedEnv(action={"mode": "mrr"}).deviation_map is None


def test_depth_ahead_equals_its_numpy_form():
    # the env's per-step lookup on Python lists against the numpy expression it replaced
    steps = Workpiece(np.array([0.0, 40.0, 40.1, 90.0, 90.2, 200.0]), np.array([0.4, 0.4, 1.1, 1.1, 0.6, 0.6]))
    for options in ({"workpiece": steps}, None):           # steps; then the id's random stock
        env = gym.make("millenv/RoboticMilling-Traditional-v0", **override(ISO_FF, preview_points=10)).unwrapped
        env.reset(seed=4, options=options)
        assert (env._wp_x.size == 6) == (options is not None)
        _check_depth_ahead(env)


def _check_depth_ahead(env) -> None:
    xs, hs = env._wp_x, env._wp_h
    for x0 in np.linspace(0.0, 199.0, 400):
        for feed in (0.5, 2.0, 8.0):
            reach = env.action_type.reach_feed_mm_s(feed)
            x1 = x0 + reach * env.control_interval_s + env.mrr_lookahead_mm
            h = max(float(np.interp(x0, xs, hs)), float(np.interp(x1, xs, hs)))
            i0, i1 = np.searchsorted(xs, [x0, x1], side="right")
            if i1 > i0:
                h = max(h, float(hs[i0:i1].max()))
            assert env._depth_ahead(float(x0), feed) == max(h, 0.01)


def test_hold_on_change_holds_the_action_while_the_tool_is_short_of_the_deeper_stock(dmap):
    at = action_type("mrr", LO, HI, MFC, feedforward="iso_deviation", deviation_map=dmap, max_feed_rise=1.25,
                     hold_on_change=0.05)
    q = dmap.deviation_um(0.5, 2.0)
    rising = ActionState(2.0, q, 0.9, 0.5)            # the feed is set for 0.9 mm, the tool cuts 0.5 mm
    f0, s0 = at.to_feed(0.0, rising)
    assert at.holds(rising) and at.to_feed(1.0, rising) == (f0, s0) and at.to_feed(0.3, rising)[0] == f0
    fm, sm = at.to_feed(-1.0, rising)                 # braking is not held
    assert fm == pytest.approx(f0 * (1 - MFC)) and sm.q < s0.q
    assert at.to_action(f0 * 1.02, rising) == 0.0 and at.to_action(f0 * 1.02, rising, clip=False) == 0.0
    assert at.to_action(fm, rising) == pytest.approx(-1.0)
    # within the fraction (a gentle ramp up or down), level, or no tool depth known: the action acts
    for st in (ActionState(2.0, q, 0.52, 0.5), ActionState(2.0, q, 0.5, 0.5), ActionState(2.0, q, 0.49, 0.5),
               ActionState(2.0, q, 0.9)):
        assert not at.holds(st)
        assert at.to_feed(1.0, st)[0] == pytest.approx(at.to_feed(0.0, st)[0] * (1 + MFC))
    # the stock falls ahead (the feed-forward raises the feed): held as well
    assert at.holds(ActionState(2.0, q, 0.45, 0.5))
    # anti-windup: at the tool's own depth, but the held target lies beyond the rise limit
    far = ActionState(2.0, dmap.deviation_um(0.5, 4.0), 0.5, 0.5)
    assert at.target_feed(far) > 2.5 and at.holds(far) and at.to_feed(1.0, far) == at.to_feed(0.0, far)
    assert at.to_feed(0.0, far)[0] == pytest.approx(2.5)
    # without the option nothing is held, bit for bit the v1 mapping
    v1 = action_type("mrr", LO, HI, MFC, feedforward="iso_deviation", deviation_map=dmap, max_feed_rise=1.25)
    assert not v1.holds(rising) and v1.to_feed(1.0, rising)[0] > f0
    assert v1.to_feed(0.7, ActionState(2.0, q, 0.9)) == at.to_feed(0.7, ActionState(2.0, q, 0.9))


def test_env_hold_on_change_reads_the_depth_at_the_tool():
    kw = dict(ISO_FF)
    wp = {"x_mm": [0.0, 8.0, 8.2, 16.0], "depth_mm": [0.5, 0.5, 1.0, 1.0]}
    env = MillingFeedEnv("traditional", **override(kw, mrr_hold_on_change=0.05, length_mm=16.0, workpiece=wp, initial_feed_mm_s=2.0, check_feasibility=False))
    assert millenv.envs.config.SETTINGS["mrr_hold_on_change"] in millenv.envs.config.INTERFACE_CONFIGS
    env.reset(seed=0)
    held = free = 0
    while env.simulator.s_mm < 9.0:
        s = env.simulator.s_mm
        up, _ = env.feed_for_action(1.0)
        zero, _ = env.feed_for_action(0.0)
        # the twin's form (an explicit position) agrees with the env's own state
        assert env.feed_for_action(1.0, s_mm=s, feed_mm_s=env.feed_mm_s, q=env.held_quantity)[0] == up
        # the window the feed is set for: the next interval's reach plus the lookahead
        x1 = s + env.action_type.reach_feed_mm_s(env.feed_mm_s) * env.control_interval_s + env.mrr_lookahead_mm
        if x1 > 8.03 and s < 8.0:                     # deeper than 0.5 x 1.05 mm ahead, 0.5 mm at the tool
            assert up == zero
            held += 1
        elif x1 < 8.0:
            assert up > zero
            free += 1
        env.step(np.zeros(1, np.float32))
    assert held >= 1 and free >= 10
    for bad in (0.0, -0.1, math.nan, 11.0):
        with pytest.raises(ValueError, match="mrr_hold_on_change"):
            MillingFeedEnv(action={"mode": "mrr", "mrr_hold_on_change": bad})
