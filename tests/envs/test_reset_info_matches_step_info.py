"""The env's reset ``info`` has every key of a step's, with the same types, and a vector env's
``info`` carries the cost on every step, across an autoreset."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import ENV_IDS

ENV = "millenv/RoboticMilling-Traditional-v0"


@pytest.mark.parametrize("env_id", list(ENV_IDS))
@pytest.mark.parametrize("mode", ["privileged", "sensors"])
def test_reset_info_has_every_key_of_a_step(env_id, mode):
    """Reset and every non-final step share one key set, with the same types; no interval has
    run at reset (costs and rewards 0); the final step adds only the episode keys."""
    env = gym.make(env_id, observation={"mode": mode}, task={"length_mm": 5.0})
    _, reset_info = env.reset(seed=0)
    steps, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.ones(env.action_space.shape, dtype=np.float32))
        steps.append(info)
        done = term or trunc
    env.close()
    assert len(steps) >= 2
    for info in steps[:-1]:
        assert set(info) == set(reset_info)
    assert set(reset_info) <= set(steps[-1])
    assert set(steps[-1]) - set(reset_info) >= {"is_success", "cycle_time_s", "terminated_by"}
    for k, v in steps[0].items():
        assert type(reset_info[k]) is type(v), (k, type(reset_info[k]), type(v))
    for k in reset_info:
        if k.startswith(("cost", "reward_")) or k in ("interval_s", "mrr_mm3_s", "deviation_um"):
            assert reset_info[k] == 0.0, k
    assert reset_info["diverged"] is False and reset_info["x_mm"] == 0.0 and reset_info["time_s"] == 0.0


def test_vector_env_autoreset_info_has_the_cost():
    """Naive vector code reads ``info["cost"]`` on every step, across an autoreset."""
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(ENV, task={"length_mm": 1.0})])
    envs.reset(seed=0)
    costs, ends = [], 0
    for _ in range(60):
        _, _, term, trunc, info = envs.step(np.ones((1, 1), dtype=np.float32))
        costs.append(float(info["cost"][0]))
        ends += int(term[0] or trunc[0])
    envs.close()
    assert ends >= 2 and all(c >= 0.0 for c in costs)
