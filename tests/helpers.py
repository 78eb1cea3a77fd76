"""Checks shared by several test modules."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: one thread per subprocess: the suite runs them beside the other xdist worker
SUBPROCESS_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run_command(cmd: list[str]) -> str:
    """Run a command from the repository root; its output (the tail of it in a failure)."""
    r = subprocess.run(cmd, cwd=REPO, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=1800)
    out = r.stdout + r.stderr
    assert r.returncode == 0, f"{' '.join(cmd)} failed ({r.returncode}):\n{out[-3000:]}"
    return out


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
