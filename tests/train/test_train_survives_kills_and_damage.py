"""Training runs that survive kills, damage and bad input: SIGTERM, atomic and verified
checkpoints, failed starts and crashed runs recorded as such, -params on --resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import pytest

from train.cli import main

ENV = "millenv/RoboticMilling-Traditional-v0"
ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--env", ENV, "--env-kwargs", "task.length_mm:2.0", "-params", "n_steps:64", "n_envs:2", "batch_size:64",
         "--eval-freq", "0", "--no-progress"]


def _run(logs: Path, algo: str = "ppo") -> Path:
    return logs / algo / "millenv-RoboticMilling-Traditional-v0_1"


def test_resume_falls_back_to_the_newest_intact_checkpoint(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-n", "512", "--save-freq", "256", "-f", str(logs)]) == 0
    ck = _run(logs) / "checkpoints"
    assert (ck / "rl_model_512_steps.zip").is_file() and (ck / "rl_model_256_steps.zip").is_file()
    assert not list(ck.glob(".*"))                                       # atomic writes leave no temp files
    data = (ck / "rl_model_512_steps.zip").read_bytes()
    (ck / "rl_model_512_steps.zip").write_bytes(data[: len(data) // 2])  # truncated by a kill
    capsys.readouterr()
    assert main(["--algo", "ppo", "--env", ENV, "-n", "768", "-f", str(logs), "--resume", "--eval-freq", "0",
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "skipping the damaged checkpoint at 512 steps" in err and "from the checkpoint at 256 steps" in err
    meta = json.loads((_run(logs) / "run.json").read_text())
    assert meta["segments"][-1]["start_timesteps"] == 256 and meta["status"] == "finished"
    # a damaged VecNormalize pickle disqualifies its checkpoint too
    (ck / "rl_model_vecnormalize_768_steps.pkl").write_bytes(b"\x80\x04garbage")
    capsys.readouterr()
    assert main(["--algo", "ppo", "--env", ENV, "-n", "800", "-f", str(logs), "--resume", "--eval-freq", "0",
                 "--no-progress"]) == 0
    assert "skipping the damaged checkpoint at 768 steps" in capsys.readouterr().err


def test_failed_start_leaves_no_run_folder(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-n", "256", "-f", str(logs), "--env-kwargs", "task.depth_mm:-1"]) == 2
    assert "depth_mm" in capsys.readouterr().err
    assert not _run(logs).exists()
    with pytest.raises(SystemExit, match="no run"):
        main(["--algo", "ppo", "--env", ENV, "-f", str(logs), "--resume", "--no-progress"])


class _Crash(gym.Wrapper):
    """Raises after ``after`` steps (a simulation that blows up mid-run)."""

    def __init__(self, env, after: int = 100):
        super().__init__(env)
        self.after, self.n = after, 0

    def step(self, action):
        self.n += 1
        if self.n > self.after:
            raise RuntimeError("boom: the plant diverged")
        return self.env.step(action)


def test_crashed_run_is_recorded_as_failed(tmp_path):
    logs = tmp_path / "logs"
    with pytest.raises(RuntimeError, match="boom"):
        main(["--algo", "ppo", *SHORT, "-n", "2048", "-f", str(logs),
              "-params", "env_wrapper:tests.train.test_train_survives_kills_and_damage._Crash"])
    run = _run(logs)
    meta = json.loads((run / "run.json").read_text())
    assert meta["status"] == "failed" and "boom" in meta["segments"][-1]["error"]
    assert not (run / "millenv-RoboticMilling-Traditional-v0.zip").exists()     # no "final" model
    assert list((run / "checkpoints").glob("rl_model_*_steps.zip"))             # but its last state


def test_params_on_resume_are_applied_or_refused(tmp_path, capsys):
    from stable_baselines3 import PPO
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-n", "256", "-f", str(logs)]) == 0
    cfg = (_run(logs) / "config.yml").read_text()
    assert main(["--algo", "ppo", "--env", ENV, "-n", "512", "-f", str(logs), "--resume", "-params", "n_steps:128",
                 "--no-progress"]) == 2
    assert "n_steps" in capsys.readouterr().err
    assert (_run(logs) / "config.yml").read_text() == cfg          # refused before anything is written
    assert main(["--algo", "ppo", "--env", ENV, "-n", "512", "-f", str(logs), "--resume", "--eval-freq", "0",
                 "-params", "learning_rate:0.5", "--no-progress"]) == 0
    m = PPO.load(str(_run(logs) / "millenv-RoboticMilling-Traditional-v0.zip"))
    assert m.learning_rate == 0.5 and m.lr_schedule(1.0) == 0.5 and m.policy.optimizer.param_groups[0]["lr"] == 0.5
    meta = json.loads((_run(logs) / "run.json").read_text())
    assert meta["segments"][-1]["applied_overrides"] == {"learning_rate": 0.5}


def test_best_model_carries_its_own_statistics(tmp_path):
    logs = tmp_path / "logs"
    args = ["--algo", "ppo", "--env", ENV, "--env-kwargs", "task.length_mm:1.0", "-params", "n_steps:64", "n_envs:2",
            "batch_size:64", "--eval-freq", "128", "--eval-episodes", "1", "-n", "256", "-f", str(logs),
            "--no-progress"]
    assert main(args) == 0
    run = _run(logs)
    assert (run / "best_model.zip").is_file() and (run / "best_model_vecnormalize.pkl").is_file()
    from agents.sb3 import find_vecnormalize
    assert find_vecnormalize(run / "best_model.zip") == run / "best_model_vecnormalize.pkl"


def test_sigterm_saves_a_checkpoint_and_records_the_interruption(tmp_path):
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "train", "--algo", "ppo", *SHORT, "-n", "10000000", "--save-freq", "1000000",
           "-f", str(logs), "-tb", str(tmp_path / "tb")]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    # SB3 opens the TensorBoard event file when learn() starts: signal only then (a fixed sleep
    # raced the set-up on a loaded machine)
    t0 = time.time()
    while not list((tmp_path / "tb").rglob("events.out.tfevents*")) and time.time() - t0 < 180:
        time.sleep(0.2)
    run = _run(logs)
    time.sleep(1.0)                                   # a few rollouts into learn()
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err.decode()[-2000:]
    meta = json.loads((run / "run.json").read_text())
    seg = meta["segments"][-1]
    assert meta["status"] == "interrupted" and seg["end_timesteps"] > 0
    assert (run / "checkpoints" / f"rl_model_{seg['end_timesteps']}_steps.zip").is_file()
