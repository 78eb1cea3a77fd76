"""Tests of ``python -m train.sweep``: seeds x hyperparameter grids of ``python -m train`` as
Ray Tune trials, locally and on a running Ray head; bad input fails before anything starts."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray", reason="python -m train.sweep needs the [scale] extra (ray[tune])")

# under pytest-xdist these run in one worker, one after another, with the other Ray tests: each
# starts a Ray instance (or a head) whose trials take both cores
pytestmark = pytest.mark.xdist_group("ray")

from train.cli import env_slug  # noqa: E402
from train.sweep import (build_parser, check_address, main, parse_grid, plan_trials,  # noqa: E402
                         run_sweep, trial_argv)

ENV = "millenv/RoboticMilling-Traditional-v0"
SHORT = ["--algo", "ppo", "--env", ENV, "-n", "1024", "--eval-freq", "0", "--save-freq", "512",
         "--cpus-per-trial", "1"]
SMALL = ["n_envs:1", "n_steps:64", "batch_size:64"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_dir(root: Path, trial: str) -> Path:
    return root / trial / "ppo" / f"{env_slug(ENV)}_1"


def test_grid_parsing_and_trial_plan():
    grid = parse_grid(["learning_rate:1e-4,3e-4", "n_envs:1",
                       "policy_kwargs:dict(net_arch=[64, 64]),dict(net_arch=[32])",
                       "env_kwargs:{task: {length_mm: 2.0, depth_mm: 0.5}},{task: {length_mm: 4.0}}"])
    assert grid["learning_rate"] == ["1e-4", "3e-4"] and grid["n_envs"] == ["1"]
    assert grid["policy_kwargs"] == ["dict(net_arch=[64, 64])", "dict(net_arch=[32])"]
    assert grid["env_kwargs"] == ["{task: {length_mm: 2.0, depth_mm: 0.5}}", "{task: {length_mm: 4.0}}"]
    plan = plan_trials([0, 1], {"learning_rate": ["1e-4", "3e-4"], "n_envs": ["1"]})
    assert [t["name"] for t in plan] == ["t000_seed0_learning_rate=1e-4", "t001_seed1_learning_rate=1e-4",
                                         "t002_seed0_learning_rate=3e-4", "t003_seed1_learning_rate=3e-4"]
    assert plan[3]["params"] == {"learning_rate": "3e-4", "n_envs": "1"} and plan[3]["seed"] == 1
    # a trial passes its values on as typed; a resumed trial takes them from its config.yml
    cfg = {**plan[0], "algo": "ppo", "env": ENV, "log_root": "/x", "n_timesteps": 64, "cpus_per_trial": 2,
           "env_kwargs": ["task:{length_mm: 2.0}"], "eval_freq": 0}
    argv = trial_argv(cfg, resume=False)
    assert argv[argv.index("-params") + 1:] == ["learning_rate:1e-4", "n_envs:1"]
    assert argv[argv.index("-f") + 1] == "/x/t000_seed0_learning_rate=1e-4"
    assert argv[argv.index("--n-threads") + 1] == "2"
    assert argv[argv.index("-tb") + 1] == "/x/t000_seed0_learning_rate=1e-4/tb"
    resumed = trial_argv(cfg, resume=True)
    assert "--resume" in resumed and "-params" not in resumed and "--env-kwargs" not in resumed
    for bad in (["lr"], ["lr:"], ["lr:1,,2"], ["lr:1", "lr:2"], ["lr:[1,"]):
        with pytest.raises(ValueError, match="-params"):
            parse_grid(bad)


@pytest.mark.parametrize("argv, match", [
    (["--seeds"], r"--seeds: expected at least one seed, got \[\]"),
    (["--seeds", "0", "-1"], r"--seeds: seeds must be integers >= 0, got \[-1\]"),
    (["--seeds", "0", "0"], r"--seeds: repeated"),
    (["--seeds", "0", "-params", "learning_rat:1e-4,3e-4"],
     r"unknown hyperparameter\(s\) \['learning_rat'\].*allowed: .*'learning_rate'"),
    (["--seeds", "0", "-params", "frame_stack:2"], r"unknown hyperparameter\(s\) \['frame_stack'\]"),
    (["--seeds", "0", "-params", "seed:1,2"], r"unknown hyperparameter\(s\) \['seed'\]"),
    (["--seeds", "0", "--cpus-per-trial", "0"], r"--cpus-per-trial must be an integer >= 1, got 0"),
])
def test_bad_input_is_refused_before_anything_starts(tmp_path, argv, match):
    root = tmp_path / "sweep"
    args = build_parser().parse_args(["--algo", "ppo", "--env", ENV, "-n", "64", "-f", str(root), *argv])
    with pytest.raises(ValueError, match=match):
        run_sweep(args)
    assert not root.exists() and not ray.is_initialized()


def test_bad_input_exit_code_and_sac_keys(tmp_path, capsys):
    root = tmp_path / "sweep"
    assert main(["--algo", "sac", "--env", ENV, "--seeds", "-f", str(root)]) == 2
    assert "--seeds" in capsys.readouterr().err
    # SAC's own constructor arguments are known; PPO's are not
    args = build_parser().parse_args(["--algo", "sac", "--env", ENV, "--seeds", "0", "-f", str(root),
                                      "-params", "n_epochs:5"])
    with pytest.raises(ValueError, match="n_epochs"):
        run_sweep(args)
    with pytest.raises(ValueError, match="--resume: .*no sweep spec"):
        run_sweep(build_parser().parse_args(["-f", str(root), "--resume"]))
    assert not root.exists()


def test_unreachable_address_fails_fast(tmp_path, monkeypatch, capsys):
    root = tmp_path / "sweep"
    base = ["--algo", "ppo", "--env", ENV, "--seeds", "0", "-n", "64", "-f", str(root)]
    dead = _free_port()                                     # nothing listens: refused
    t0 = time.monotonic()
    assert main([*base, "--address", f"127.0.0.1:{dead}"]) == 2
    assert time.monotonic() - t0 < 30
    assert f"cannot reach a Ray head at 127.0.0.1:{dead}" in capsys.readouterr().err
    # the RAY_ADDRESS environment variable is the same as --address
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{dead}")
    with pytest.raises(ConnectionError, match="cannot reach"):
        run_sweep(build_parser().parse_args(base))
    monkeypatch.delenv("RAY_ADDRESS")
    # a port that accepts connections and never answers (ray.init alone retries for minutes)
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        t0 = time.monotonic()
        with pytest.raises(ConnectionError, match="does not answer as a Ray head"):
            check_address(f"127.0.0.1:{srv.getsockname()[1]}")
        assert time.monotonic() - t0 < 30
    assert not root.exists() and not ray.is_initialized()


@pytest.mark.slow      # 45 s of Ray trials; the default suite keeps a local sweep in the crashing-trial test
def test_local_sweep_two_trials_then_resume_keeps_them_done(tmp_path, capsys):
    root = tmp_path / "sweep"
    argv = [*SHORT, "--seeds", "0", "1", "--env-kwargs", "task:{length_mm: 2.0}", "-params", *SMALL, "-f", str(root)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "t000_seed0" in out and "t001_seed1" in out and "finished" in out
    summary = json.loads((root / "sweep.json").read_text())
    assert summary["address"] == "local"
    rows = {r["name"]: r for r in summary["trials"]}
    assert set(rows) == {"t000_seed0", "t001_seed1"}
    for name, seed in (("t000_seed0", 0), ("t001_seed1", 1)):
        r, run = rows[name], _run_dir(root, name)
        assert r["status"] == "finished" and r["seed"] == seed and r["timesteps"] == 1024 and r["error"] is None
        assert r["params"] == {"n_envs": 1, "n_steps": 64, "batch_size": 64} and r["wall_time_s"] > 0
        assert r["run_dir"] == str(run)
        # an ordinary python -m train run folder
        cfg = yaml.safe_load((run / "config.yml").read_text())
        assert cfg["n_steps"] == 64 and cfg["env_kwargs"]["task"]["length_mm"] == 2.0 and cfg["n_timesteps"] == 1024
        assert yaml.safe_load((run / "args.yml").read_text())["seed"] == seed
        assert (run / "checkpoints" / "rl_model_1024_steps.zip").is_file()
        assert (run / f"{env_slug(ENV)}.zip").is_file()
        meta = json.loads((run / "run.json").read_text())
        assert meta["status"] == "finished" and meta["num_timesteps"] == 1024 and meta["torch_threads"] == 1
        assert list((root / name / "tb").rglob("events.out.tfevents.*"))
    # --resume of a finished sweep: the trials stay done (no second segment)
    assert main(["-f", str(root), "--resume"]) == 0
    for name in rows:
        assert len(json.loads((_run_dir(root, name) / "run.json").read_text())["segments"]) == 1
    # a new sweep into the same folder, or a resume with other settings, is refused
    assert main(argv) == 2
    assert main(["-f", str(root), "--resume", "--seeds", "0", "1", "2"]) == 2
    assert "seeds" in capsys.readouterr().err


def test_crashing_trial_is_marked_failed_and_the_other_finishes(tmp_path):
    root = tmp_path / "sweep"
    # the second env cannot be built: its randomisation range leaves the physical limits, which
    # only the env itself checks
    grid = "env_kwargs:{task: {length_mm: 2.0}},{task: {length_mm: 2.0}, domain_randomization: {k_f_scale: [3, 4]}}"
    assert main([*SHORT, "--seeds", "0", "-params", grid, *SMALL, "-f", str(root)]) == 1
    rows = json.loads((root / "sweep.json").read_text())["trials"]
    ok, bad = rows
    assert ok["status"] == "finished" and ok["timesteps"] == 1024 and ok["params"]["env_kwargs"] == {"task": {"length_mm": 2.0}}
    assert (Path(ok["run_dir"]) / f"{env_slug(ENV)}.zip").is_file()
    assert bad["status"] == "failed" and bad["timesteps"] == 0
    assert "ValueError" in bad["error"] and "k_f_scale" in bad["error"]


@pytest.mark.slow      # 50 s: a Ray head in a subprocess and two trials on it
def test_sweep_on_a_running_ray_head(tmp_path):
    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="rsw", dir="/tmp")    # Ray's socket paths must stay short
    env = {**os.environ, "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    ray_bin = str(Path(sys.executable).with_name("ray"))
    # --block: the head lives as long as this process, and SIGTERM to it stops that head only
    # (`ray stop` would stop every Ray instance on the machine)
    head = subprocess.Popen([ray_bin, "start", "--head", "--port", str(port), "--num-cpus", "2",
                             "--include-dashboard", "false", "--temp-dir", temp_dir, "--block"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                check_address(f"127.0.0.1:{port}", timeout_s=1.0)
                break
            except ConnectionError:
                if time.monotonic() > deadline or head.poll() is not None:
                    raise
                time.sleep(0.5)
        # in a fresh process, as a user runs it: a process that has run a local (token-auth)
        # Ray instance cannot join a head without auth afterwards (Ray 2.60 keeps the mode)
        root = tmp_path / "sweep"
        done = subprocess.run([sys.executable, "-m", "train.sweep", *SHORT, "--seeds", "0", "1", "--env-kwargs",
                               "task:{length_mm: 2.0}", "-params", *SMALL, "-f", str(root), "--address", f"127.0.0.1:{port}"],
                              env=env, capture_output=True, text=True, timeout=240)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        summary = json.loads((root / "sweep.json").read_text())
        assert summary["address"] == f"127.0.0.1:{port}"
        assert [r["status"] for r in summary["trials"]] == ["finished", "finished"]
        assert all((_run_dir(root, n) / f"{env_slug(ENV)}.zip").is_file() for n in ("t000_seed0", "t001_seed1"))
    finally:
        head.terminate()
        try:
            head.wait(timeout=45)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)             # the head's own process group
            head.wait()
        shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.mark.slow
def test_interrupted_sweep_resumes_from_the_checkpoints(tmp_path):
    """Ctrl-C in the middle, then --resume: the started trials continue from their newest checkpoint."""
    root = tmp_path / "sweep"
    argv = [sys.executable, "-m", "train.sweep", "--algo", "ppo", "--env", ENV, "--seeds", "0", "1",
            "--env-kwargs", "task:{length_mm: 2.0}", "-params", *SMALL, "-n", "16384", "--eval-freq", "0",
            "--save-freq", "1024", "-f", str(root)]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while not all(list(_run_dir(root, n).glob("checkpoints/rl_model_*_steps.zip"))
                      for n in ("t000_seed0", "t001_seed1")):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(1)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert main(["-f", str(root), "--resume"]) == 0
    for name in ("t000_seed0", "t001_seed1"):
        meta = json.loads((_run_dir(root, name) / "run.json").read_text())
        assert meta["num_timesteps"] == 16384
        assert meta["segments"][-1]["start_timesteps"] > 0        # continued, not restarted
    assert all(r["status"] == "finished" for r in json.loads((root / "sweep.json").read_text())["trials"])

