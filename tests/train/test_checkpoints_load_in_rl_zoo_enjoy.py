"""``rl_zoo3.enjoy --load-checkpoint N`` / ``--load-last-checkpoint`` find a ``python -m train``
run's checkpoints: every checkpoint is mirrored where RL Zoo looks, and RL Zoo's statistics follow
the newest one."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

import millenv  # noqa: F401  (registers the ids)
from tests.helpers import SUBPROCESS_ENV, run_command  # noqa: F401

REPO = Path(__file__).resolve().parents[2]
ENV = "millenv/RoboticMilling-Traditional-v0"
SLUG = "millenv-RoboticMilling-Traditional-v0"


_run = run_command


class _FakeVecNormalize:
    def __init__(self, tag: int):
        self.tag = tag

    def save(self, path: str) -> None:
        with open(path, "wb") as f:
            pickle.dump({"tag": self.tag}, f)


class _FakeModel:
    """What AtomicCheckpointCallback uses of a model: its step count, statistics and save."""

    def __init__(self) -> None:
        self.num_timesteps = 0

    def get_vec_normalize_env(self) -> _FakeVecNormalize:
        return _FakeVecNormalize(self.num_timesteps)

    def save(self, path: str) -> None:
        Path(path).write_bytes(f"model {self.num_timesteps}".encode())


def test_checkpoints_are_mirrored_where_rl_zoo_looks(tmp_path):
    """Every checkpoint appears in the run folder (hard links into checkpoints/), and RL Zoo's
    statistics follow the newest checkpoint (a run stopped before its end replays too)."""
    from train.checkpoints import AtomicCheckpointCallback
    run = tmp_path / "run"
    cb = AtomicCheckpointCallback(1, run / "checkpoints", save_vecnormalize=True, save_replay_buffer=False,
                                  mirror_dir=run, zoo_stats_dir=run / SLUG)
    cb.model = _FakeModel()
    for n in (64, 128):
        cb.model.num_timesteps = n
        cb.save_now()
        for name in (f"rl_model_{n}_steps.zip", f"rl_model_vecnormalize_{n}_steps.pkl"):
            mirror, own = run / name, run / "checkpoints" / name
            assert mirror.read_bytes() == own.read_bytes()
            assert os.path.samefile(mirror, own) or mirror.stat().st_nlink == 1      # a link, or a copy
        with open(run / SLUG / "vecnormalize.pkl", "rb") as f:
            assert pickle.load(f) == {"tag": n}
    assert not list(run.glob(".*")) and not list((run / SLUG).glob(".*"))          # no temp files left
    # checkpoints/ keeps every file: what --resume reads
    assert sorted(f.name for f in (run / "checkpoints").iterdir()) == [
        "rl_model_128_steps.zip", "rl_model_64_steps.zip", "rl_model_vecnormalize_128_steps.pkl",
        "rl_model_vecnormalize_64_steps.pkl"]


def test_rl_zoo_enjoy_loads_a_train_runs_checkpoints(tmp_path, monkeypatch, capsys):
    """``rl_zoo3.enjoy --load-checkpoint N`` / ``--load-last-checkpoint`` on a python -m train run
    (they looked for ``rl_model_*_steps.zip`` in the run folder and found none)."""
    from rl_zoo3.enjoy import enjoy
    from rl_zoo3.utils import get_model_path

    from train.cli import main
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", "--env", ENV, "--env-kwargs", "task.length_mm:2.0", "-params", "n_steps:64",
                 "n_envs:2", "batch_size:64", "n_epochs:1", "-n", "256", "--save-freq", "128", "--eval-freq", "0",
                 "--no-progress", "-f", str(logs)]) == 0
    run = logs / "ppo" / f"{SLUG}_1"
    _, path, _ = get_model_path(1, str(logs), "ppo", _zoo_name(ENV), load_last_checkpoint=True)
    assert os.path.samefile(path, run / "checkpoints" / "rl_model_256_steps.zip")
    _, path, _ = get_model_path(1, str(logs), "ppo", _zoo_name(ENV), load_checkpoint="128")
    assert os.path.samefile(path, run / "checkpoints" / "rl_model_128_steps.zip")
    for flag in (["--load-last-checkpoint"], ["--load-checkpoint", "128"]):
        monkeypatch.setattr(sys, "argv", ["enjoy", "--algo", "ppo", "--env", ENV, "-f", str(logs), "--exp-id", "1",
                                          "--gym-packages", "millenv", "--no-render", "-n", "50", "--device", "cpu",
                                          *flag])
        enjoy()
        out = capsys.readouterr().out
        assert "rl_model_" in out and "Loading running average" in out


def _zoo_name(env_id: str):
    from rl_zoo3.utils import EnvironmentName
    return EnvironmentName(env_id)


@pytest.mark.slow
def test_train_10k_run_replays_its_last_checkpoint_in_rl_zoo_enjoy(tmp_path):
    """The user's round trip: ``python -m train`` for 10k steps with checkpoints, then
    ``python -m rl_zoo3.enjoy --load-last-checkpoint`` and ``--load-checkpoint``."""
    logs = tmp_path / "logs"
    _run([sys.executable, "-m", "train", "--algo", "ppo", "--env", ENV, "-n", "10000", "--save-freq", "4096",
          "--eval-freq", "0", "--n-threads", "1", "-f", str(logs), "--seed", "0", "--no-progress", "-tb", ""])
    for flag in (["--load-last-checkpoint"], ["--load-checkpoint", "4096"]):
        out = _run([sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", ENV, "--gym-packages", "millenv",
                    "-f", str(logs), "--exp-id", "1", "-n", "200", "--no-render", "--device", "cpu", *flag])
        assert "rl_model_" in out and "Loading running average" in out
