"""Checks shared by several test modules."""

from __future__ import annotations


def assert_recorded_recipe(meta: dict) -> None:
    """A shipped policy's recorded hyperparameters are its task's ppo.yml entry; the env kwargs it
    was trained with are its task id's registered kwargs now."""
    import json

    import gymnasium as gym

    from train.cli import load_hyperparams
    recorded = json.loads(json.dumps(meta["hyperparams"]))
    trained = recorded.pop("env_kwargs", {})
    hp = json.loads(json.dumps(load_hyperparams("ppo", meta["env"])))
    assert "env_kwargs" not in hp or hp["env_kwargs"] == {}
    hp.pop("env_kwargs", None)
    registered = gym.spec(meta["env"]).kwargs
    assert recorded == hp and all(registered[c][k] == v for c, d in trained.items() for k, v in d.items())
    assert "-conf train/hyperparams/ppo.yml" in meta["command"] and "/work" not in meta["command"]
