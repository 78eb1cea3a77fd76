"""The action types (:mod:`millenv.envs.actions`) that the env, :class:`agents.base.FeedEnvSpec` and
:class:`agents.shield.DeviationShield` share: they reproduce, bit for bit, the mappings each of
them had on its own (the reference copies below), and keep their round-trip invariants.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents.base import FeedEnvSpec
from agents.shield import DeviationShield
from millenv.envs.actions import (ACTION_TYPES, ActionState, MrrAction, RelativeAction, action_type,
                                  held_quantity)
from millenv.envs.milling_feed import ACTION_MODES, MillingFeedEnv

LO, HI, MFC, WIDTH = 0.5, 8.0, 0.07, 12.0
ID = "millenv/RoboticMilling-Traditional-v0"


# ---------------------------------------------------------------------------- the reference mappings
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
def test_action_types_map_exactly_as_the_reference_mappings(mode, gamma):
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
def test_env_mapping_is_the_reference_mapping_on_its_state(mode):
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
def test_spec_and_shield_map_exactly_as_the_reference_mappings(mode, threshold, gain):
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


@pytest.mark.parametrize("mode", ["absolute", "relative", "mrr"])
def test_action_mapping_roundtrip(mode):
    e = gym.make(ID, task={"length_mm": 20.0, "workpiece": "ramp"},
                 action={"mode": mode, "max_feed_change": 0.2}).unwrapped
    e.reset(seed=0)
    for _ in range(3):
        e.step([0.3])
    for a in (-0.7, 0.0, 0.4):
        feed, _ = e.feed_for_action(a)
        assert e.action_for_feed(feed) == pytest.approx(a, abs=1e-9)
    # pure: mapping does not move the env's held quantity or feed
    q, s = e.held_quantity, e.feed_mm_s
    e.feed_for_action(1.0)
    assert (e.held_quantity == q or (math.isnan(q) and math.isnan(e.held_quantity))) and e.feed_mm_s == s
