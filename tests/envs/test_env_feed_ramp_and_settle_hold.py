"""The feed ramp through the env (``feed_ramp_s`` reaches the simulator and the depth window)
and the hold's settle intervals (``mrr_hold_settle_intervals``)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import MRR_TASK
from millenv.envs.config import INTERFACE_CONFIGS, SETTINGS
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.envs.config import override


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
