"""A start without a stable equilibrium is a ValueError at reset, a divergence ends an env episode
(a large penalty and cost, never an exception out of ``step``), and the env's lower bounds keep the
reward finite."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the env ids)
from agents.base import run_episode
from agents.fixed import FixedFeed
from millenv.envs.milling_feed import MillingFeedEnv

TRAD = "millenv/RoboticMilling-Traditional-v0"


def test_env_reset_at_an_impossible_start_is_a_value_error():
    env = gym.make(TRAD, action={"feed_max_mm_s": 100, "initial_feed_mm_s": 50})
    with pytest.raises(ValueError, match=r"initial_feed_mm_s = 50 mm/s.*no stable static equilibrium"):
        env.reset(seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.array([0.0], np.float32))      # not ready: no stale episode


def _diverge(env) -> tuple[list, dict, float]:
    env.reset(seed=0)
    rewards = []
    for _ in range(50):
        _, r, term, trunc, info = env.step(np.array([1.0], np.float32))   # S_max = 100 mm/s
        rewards.append(r)
        if term:
            return rewards, info, r
    raise AssertionError("did not terminate")


def test_env_step_ends_the_episode_on_divergence():
    # used to raise SimulationDivergedError out of step() after a few steps at 100 mm/s
    env = gym.make(TRAD, action={"feed_max_mm_s": 100}, task={"length_mm": 10})
    rewards, info, r = _diverge(env)
    w = env.unwrapped.w["w_overload"]
    assert info["diverged"] and info["terminated_by"] == "diverged" and not info["is_success"]
    assert info["reward_diverged"] == -w and info["reward_overload"] == 0.0
    assert r == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
    assert r <= -w and math.isfinite(r)
    assert info["cost_diverged"] == 1.0 and info["cost"] >= 1.0 + info["cost_deviation"]
    assert math.isfinite(info["cost"]) and math.isfinite(info["d_um"])
    assert all(math.isfinite(x) for x in rewards)
    with pytest.raises(RuntimeError, match="episode is over"):
        env.unwrapped.step(np.array([0.0], np.float32))
    obs, _ = env.reset(seed=1)                                # a new episode starts normally
    _, _, _, _, info = env.step(np.array([-1.0], np.float32))
    assert not info["diverged"] and info["cost_diverged"] == 0.0 and info["reward_diverged"] == 0.0


def test_run_episode_marks_an_env_divergence():
    env = gym.make(TRAD, action={"feed_max_mm_s": 100}, task={"length_mm": 10})
    res = run_episode(env, FixedFeed(env, 100.0))             # on_diverge="raise": nothing raised
    assert res.diverged and not res.finished and not res.is_success
    assert res.steps >= 1 and res.episode_return <= -env.unwrapped.w["w_overload"]


def test_env_lower_bounds_refuse_denormals_and_keep_the_reward_finite():
    # a denormal pass length gave an OverflowError in step; a denormal delta_ADM a NaN reward
    with pytest.raises(ValueError, match=r"length_mm must lie in \[0.001, 300.0\]"):
        MillingFeedEnv(task={"length_mm": 5e-324})
    with pytest.raises(ValueError, match=r"admissible_deviation_um must lie in \[0.001, 10000.0\]"):
        MillingFeedEnv(task={"admissible_deviation_um": 2.2e-309})
    env = MillingFeedEnv(reward={"w_excess": 1e6}, task={"length_mm": 1e-3, "admissible_deviation_um": 1e-3})
    env.reset(seed=0)
    _, r, term, _, info = env.step(np.array([1.0], np.float32))
    assert term and math.isfinite(r) and math.isfinite(info["cost"])
