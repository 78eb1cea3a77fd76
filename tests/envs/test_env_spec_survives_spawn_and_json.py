"""The registered ids resolve in spawn workers that import nothing from millenv (the ``millenv:``
prefix, a pickled ``EnvSpec``), and ``params`` survive the ``EnvSpec`` JSON round trip."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids in this process)

ENV = "millenv/RoboticMilling-Traditional-v0"
MRR = "millenv/RoboticMilling-Traditional-MRR-v2"


def test_envs_resolve_in_spawn_workers_without_importing_millenv():
    """The factories import nothing from millenv: the ``millenv:`` prefix (or a pickled
    ``EnvSpec``) makes the worker import it; the interface id and a preset-name ``params``
    resolve there too."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from millenv.envs.wrappers import SafetyGymnasiumVectorWrapper
    venv = SubprocVecEnv([functools.partial(gym.make, f"millenv:{MRR}", task={"length_mm": 2.0}, params="realistic")],
                         start_method="spawn")
    try:
        assert venv.reset().shape == (1, 20)
        assert venv.get_attr("physics") == ["realistic"]
    finally:
        venv.close()
    spec = gym.spec(ENV)       # an EnvSpec pickles by value; its entry point imports millenv
    avenv = SafetyGymnasiumVectorWrapper(gym.vector.AsyncVectorEnv(
        [functools.partial(gym.make, spec, task={"length_mm": 2.0})], context="spawn", shared_memory=False))
    try:
        avenv.reset(seed=0)
        _, _, costs, _, _, infos = avenv.step(np.ones((1, 1), np.float32))
        assert costs.shape == (1,) and costs[0] == pytest.approx(infos["cost"][0])
    finally:
        avenv.close()


@pytest.mark.parametrize("params", ["realistic", {"preset": "paper", "joints.*.gear.backlash_rad": 0.0},
                                    "object"])
def test_params_survive_the_env_spec_json_round_trip(params):
    from gymnasium.envs.registration import EnvSpec

    from millenv import params as P
    if params == "object":
        params = P.replace(P.preset("realistic"), {"cutter.teeth": 4})
    env = gym.make(ENV, params=params, task={"length_mm": 2.0})
    spec = EnvSpec.from_json(env.spec.to_json())
    again = gym.make(spec)
    assert again.unwrapped.base_params == env.unwrapped.base_params
    assert again.unwrapped.physics == env.unwrapped.physics
    with pytest.raises(ValueError, match="params"):
        gym.make(ENV, params=3)
    with pytest.raises(ValueError, match="physics"):
        gym.make(ENV, params="realistic", physics="paper")
