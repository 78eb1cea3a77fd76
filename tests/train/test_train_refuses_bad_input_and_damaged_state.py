"""Bad input to ``python -m train`` / ``python -m train.sweep`` is refused before any work starts
(a ValueError naming the parameter, its value and the allowed range; no run folder, no Ray), and
damaged resume state (statistics, pickles, half-made run folders, SIGTERM during start-up) is
handled like a damaged checkpoint."""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from train.checkpoints import intact_checkpoints, replay_buffer_problem
from train.cli import check_hyperparams, env_kwarg_names, main

ENV = "millenv/RoboticMilling-Traditional-v0"
SLUG = "millenv-RoboticMilling-Traditional-v0"
ROOT = Path(__file__).resolve().parents[2]
PARAMS = ["n_steps:64", "n_envs:2", "batch_size:64", "n_epochs:1"]
SHORT = ["--env", ENV, "--env-kwargs", "task.length_mm:2.0", "--eval-freq", "0", "--no-progress"]


def _run(logs: Path, n: int = 1) -> Path:
    return logs / "ppo" / f"{SLUG}_{n}"


def _resume(logs: Path, n_timesteps: int, *extra: str) -> int:
    return main(["--algo", "ppo", "--env", ENV, "-n", str(n_timesteps), "-f", str(logs), "--resume",
                 "--eval-freq", "0", "--no-progress", *extra])


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A tiny run with checkpoints at 128 and 256 steps (copied by each test that changes it)."""
    logs = tmp_path_factory.mktemp("trained") / "logs"
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "-n", "256", "--save-freq", "128",
                 "-f", str(logs)]) == 0
    return logs


@pytest.fixture()
def logs(trained, tmp_path) -> Path:
    out = tmp_path / "logs"
    shutil.copytree(trained, out)
    return out


def _edit_stats(path: Path, edit) -> None:
    """Rewrite the VecNormalize pickle at ``path`` after ``edit(vecnormalize)``."""
    v = pickle.loads(path.read_bytes())
    edit(v)
    v.class_attributes, v.returns = {}, np.zeros(1)   # dropped by its __getstate__, needed to pickle again
    path.write_bytes(pickle.dumps(v))


def _set(attr: str, key: str, value):
    def edit(v):
        a = np.array(getattr(getattr(v, attr), key), dtype=np.float64)
        a[...] = value
        setattr(getattr(v, attr), key, a)
    return edit


# ---------------------------------------------------------------------------------- 1, 3: resume state
@pytest.mark.parametrize("edit, why", [
    (_set("obs_rms", "mean", 1.78e307), r"obs_rms: \|mean\| reaches 1.78e\+307"),
    (_set("obs_rms", "mean", np.inf), "obs_rms: mean is not finite"),
    (_set("obs_rms", "mean", np.nan), "obs_rms: mean is not finite"),
    (_set("obs_rms", "var", 0.0), "obs_rms: var must be > 0"),
    (_set("obs_rms", "var", -1.0), "obs_rms: var must be > 0"),
    (_set("obs_rms", "var", np.inf), "obs_rms: var is not finite"),
    (_set("ret_rms", "var", np.nan), "ret_rms: var is not finite"),
    (lambda v: setattr(v.obs_rms, "mean", np.zeros(3)), r"obs_rms: mean has the shape \(3,\)"),
])
def test_statistics_that_cannot_normalise_disqualify_their_checkpoint(logs, edit, why):
    ck = _run(logs) / "checkpoints"
    _edit_stats(ck / "rl_model_vecnormalize_256_steps.pkl", edit)
    ok, bad = intact_checkpoints(_run(logs), need_vecnormalize=True)
    assert ok == [128] and bad.keys() == {256}
    assert re.search(why, bad[256]), bad[256]


def test_statistics_of_another_observation_shape_disqualify_their_checkpoint(logs):
    space = pickle.loads((_run(logs) / "checkpoints" / "rl_model_vecnormalize_256_steps.pkl").read_bytes()) \
        .observation_space
    assert intact_checkpoints(_run(logs), need_vecnormalize=True, obs_space=space) == ([256, 128], {})
    other = gym.spaces.Box(-1.0, 1.0, (space.shape[0] + 1,), np.float32)
    ok, bad = intact_checkpoints(_run(logs), need_vecnormalize=True, obs_space=other)
    assert ok == [] and "is not the env's" in bad[256]


def test_resume_falls_back_from_overflowing_statistics(logs, capsys):
    _edit_stats(_run(logs) / "checkpoints" / "rl_model_vecnormalize_256_steps.pkl",
                _set("obs_rms", "mean", 1.78e307))
    capsys.readouterr()
    assert _resume(logs, 384) == 0
    err = capsys.readouterr().err
    assert "skipping the damaged checkpoint at 256 steps" in err and "from the checkpoint at 128 steps" in err
    meta = json.loads((_run(logs) / "run.json").read_text())
    assert meta["status"] == "finished" and meta["segments"][-1]["start_timesteps"] == 128
    final = pickle.loads((_run(logs) / "vecnormalize.pkl").read_bytes())
    assert np.isfinite(final.obs_rms.var).all() and np.abs(final.obs_rms.mean).max() < 1e6


def test_resume_with_only_damaged_statistics_is_a_clear_error(logs):
    ck = _run(logs) / "checkpoints"
    for n in (128, 256):
        _edit_stats(ck / f"rl_model_vecnormalize_{n}_steps.pkl", _set("obs_rms", "var", np.inf))
    with pytest.raises(SystemExit, match=r"no intact checkpoint .*var is not finite"):
        _resume(logs, 384)


def test_pickles_holding_something_else_count_as_damaged(logs, capsys):
    ck = _run(logs) / "checkpoints"
    (ck / "rl_model_vecnormalize_256_steps.pkl").write_bytes(pickle.dumps({}))
    capsys.readouterr()
    assert _resume(logs, 384) == 0
    err = capsys.readouterr().err
    assert "skipping the damaged checkpoint at 256 steps" in err and "holds a dict, not a VecNormalize" in err
    # an off-policy run's replay buffer the same way
    (ck / "rl_model_replay_buffer_128_steps.pkl").write_bytes(pickle.dumps({}))
    _, bad = intact_checkpoints(_run(logs), need_vecnormalize=True, need_replay_buffer=True)
    assert "holds a dict, not a ReplayBuffer" in bad[128]


def test_a_replay_buffer_must_fit_the_env():
    from stable_baselines3.common.buffers import ReplayBuffer
    space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
    rb = ReplayBuffer(8, space, gym.spaces.Box(-1.0, 1.0, (1,), np.float32))
    assert replay_buffer_problem(rb, space) is None and replay_buffer_problem(rb) is None
    assert "is not the env's" in replay_buffer_problem(rb, gym.spaces.Box(-1.0, 1.0, (6,), np.float32))


# ---------------------------------------------------------------------------------- 2: stopped starts
class _TermAtStart(gym.Wrapper):
    """Sends this process SIGTERM while the envs are built (start-up, after config.yml is
    written); refuses to if no Python handler would catch it (the default kills pytest)."""

    def __init__(self, env):
        super().__init__(env)
        if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, signal.SIG_IGN, None):
            raise RuntimeError("no SIGTERM handler during start-up: the signal would kill the process")
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)                    # the handler raises within this


def test_sigterm_during_start_up_removes_the_new_run_folder(tmp_path, capsys):
    logs = tmp_path / "logs"
    before = signal.getsignal(signal.SIGTERM)
    rc = main(["--algo", "ppo", *SHORT, "-n", "256", "-f", str(logs),
               "-params", *PARAMS, "env_wrapper:tests.train.test_train_refuses_bad_input_and_damaged_state._TermAtStart"])
    assert rc == 128 + signal.SIGTERM and "terminated" in capsys.readouterr().err
    assert not _run(logs).exists()
    assert signal.getsignal(signal.SIGTERM) is before                     # put back


class _HoldStart(gym.Wrapper):
    """Writes ``marker`` while the envs are built, then holds the start-up for ``hold_s``."""

    def __init__(self, env, marker: str, hold_s: float = 60.0):
        super().__init__(env)
        Path(marker).write_text("building envs\n")
        time.sleep(hold_s)


@pytest.mark.slow
def test_sigterm_to_a_starting_process_exits_143_without_a_run_folder(tmp_path):
    logs, marker = tmp_path / "logs", tmp_path / "marker"
    wrapper = f"env_wrapper:{{tests.train.test_train_refuses_bad_input_and_damaged_state._HoldStart: {{marker: '{marker}'}}}}"
    p = subprocess.Popen([sys.executable, "-m", "train", "--algo", "ppo", *SHORT, "-n", "256", "-f", str(logs),
                          "-params", *PARAMS, wrapper], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    t0 = time.time()
    while not marker.exists() and p.poll() is None and time.time() - t0 < 180:
        time.sleep(0.1)
    assert (_run(logs) / "config.yml").is_file()          # the folder exists while the envs are built
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err.decode()[-2000:]
    assert not _run(logs).exists()


def test_resume_skips_a_newer_run_folder_without_a_checkpoint(logs, capsys):
    half = _run(logs, 2)                          # what a start killed before its first checkpoint left
    half.mkdir()
    shutil.copy(_run(logs) / "config.yml", half / "config.yml")
    capsys.readouterr()
    assert _resume(logs, 384) == 0
    err = capsys.readouterr().err
    assert f"skipping {half} (no checkpoint" in err and f"resuming {_run(logs)} from the checkpoint at 256" in err
    assert json.loads((_run(logs) / "run.json").read_text())["num_timesteps"] == 384
    with pytest.raises(SystemExit, match="no intact checkpoint"):     # asked for by id: says what it lacks
        _resume(logs, 512, "--exp-id", "2")


# ---------------------------------------------------------------------------------- 4, 5: CLI numbers
def test_eval_episodes_must_be_at_least_one(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "-n", "256", "-f", str(logs), "--eval-freq", "128",
                 "--eval-episodes", "0"]) == 2
    assert "--eval-episodes must be an integer in [1, " in capsys.readouterr().err and not logs.exists()
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "eval_episodes:0", "-n", "256", "-f", str(logs)]) == 2
    assert "eval_episodes must be an integer in [1, " in capsys.readouterr().err and not logs.exists()


def test_negative_exp_id_is_refused_and_zero_is_the_default(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "-n", "128", "-f", str(logs), "--exp-id", "-1"]) == 2
    assert "--exp-id must be an integer in [0, " in capsys.readouterr().err and not logs.exists()
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "-n", "128", "-f", str(logs), "--exp-id", "0"]) == 0
    assert _run(logs).is_dir() and not (logs / "ppo" / f"{SLUG}_0").exists()     # the next free id
    capsys.readouterr()
    assert _resume(logs, 256, "--exp-id", "0") == 0                            # the latest run
    assert f"resuming {_run(logs)}" in capsys.readouterr().err


# ---------------------------------------------------------------------------------- 6: env kwargs
def test_unknown_env_kwargs_are_refused_with_the_allowed_ones(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "-n", "256", "-f", str(logs),
                 "--env-kwargs", "task.length_mm:2.0", "foo:1"]) == 2
    err = capsys.readouterr().err
    assert "env_kwargs: MillingFeedEnv: 'foo' is no setting" in err and "task" in err and not logs.exists()
    assert main(["--algo", "ppo", *SHORT, "-params", *PARAMS, "-n", "256", "-f", str(logs),
                 "--eval-env-kwargs", "bar:2"]) == 2
    assert "eval_env_kwargs: MillingFeedEnv: 'bar' is no setting" in capsys.readouterr().err and not logs.exists()
    assert env_kwarg_names(ENV) is None      # millenv's ids: checked through their configs (check_kwargs)
    assert env_kwarg_names("NoSuchEnv-v0") is None           # left to gymnasium's own error


# ---------------------------------------------------------------------------------- 7: hyperparameters
@pytest.mark.parametrize("params, match", [
    (["n_steps:0"], r"n_steps must be an integer in \[1, \d+\], got 0"),
    (["batch_size:0"], r"batch_size must be an integer in \[2, 128\], got 0 .*n_steps \* n_envs = 64 \* 2"),
    (["batch_size:256"], r"batch_size must be an integer in \[2, 128\], got 256"),
    (["batch_size:3.5"], r"batch_size must be an integer in \[2, 128\], got 3.5"),
    (["n_envs:0"], r"n_envs must be an integer in \[1, \d+\], got 0"),
    (["n_epochs:0"], r"n_epochs must be an integer in \[1, \d+\], got 0"),
    (["gamma:2"], r"gamma must lie in \(0.0, 1.0\], got 2"),
    (["gamma:0"], r"gamma must lie in \(0.0, 1.0\], got 0"),
    (["gae_lambda:1.5"], r"gae_lambda must lie in \[0.0, 1.0\], got 1.5"),
    (["learning_rate:abc"], r"learning_rate must be a number in \(0, inf\) or 'lin_X'.*got 'abc'"),
    (["learning_rate:-1"], r"learning_rate must be .*got -1"),
    (["learning_rate:.nan"], r"learning_rate must be .*got nan"),
    (["learning_rate:lin_0"], r"learning_rate must be .*got 'lin_0'"),
    (["clip_range:0"], r"clip_range must be .*got 0"),
    (["max_grad_norm:0"], r"max_grad_norm must lie in \(0.0, inf\), got 0"),
    (["n_steps:1", "n_envs:1"], r"n_steps \* n_envs must be >= 2 with normalize_advantage"),
])
def test_bad_hyperparameters_are_refused_before_any_work(tmp_path, capsys, params, match):
    logs = tmp_path / "logs"
    assert main(["--algo", "ppo", *SHORT, "-n", "256", "-f", str(logs), "-params", *PARAMS, *params]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err), err
    assert not logs.exists()


def test_hyperparameter_validator_rules():
    # every shipped recipe passes
    import yaml

    from train.cli import HYPERPARAMS_DIR, load_hyperparams
    for f in sorted(HYPERPARAMS_DIR.glob("*.yml")):
        algo = "sac" if f.stem.startswith("sac") else "ppo_lag" if f.stem.startswith("ppo_lag") else "ppo"
        for env_id in yaml.safe_load(f.read_text()):
            if env_id != "train":
                check_hyperparams(algo, load_hyperparams(algo, env_id, f))
    # YAML reads 1e-3 as a string: a float comes back (SB3 would multiply the string into a loss)
    out = check_hyperparams("ppo", {"ent_coef": "1e-3", "learning_rate": "lin_3e-4", "gamma": 1})
    assert out["ent_coef"] == 1e-3 and out["learning_rate"] == "lin_3e-4" and out["gamma"] == 1.0
    assert check_hyperparams("ppo", {"normalize_advantage": False, "n_steps": 1, "batch_size": 1})
    for algo, hp, match in [
        ("sac", {"train_freq": 0}, "train_freq must be"), ("sac", {"train_freq": [4, "week"]}, "train_freq must be"),
        ("sac", {"tau": 0}, r"tau must lie in \(0.0, 1.0\]"), ("sac", {"gradient_steps": 0}, "gradient_steps must be -1"),
        ("sac", {"ent_coef": "autox"}, "ent_coef must be"), ("sac", {"buffer_size": 0}, "buffer_size must be"),
        ("ppo_lag", {"lambda_max": 0}, r"lambda_max must lie in \(0.0, inf\)"),
        ("ppo", {"target_kl": -0.1}, "target_kl must lie"),
    ]:
        with pytest.raises(ValueError, match=match):
            check_hyperparams(algo, hp)
    assert check_hyperparams("sac", {"train_freq": [1, "episode"], "ent_coef": "auto_0.1", "gradient_steps": -1,
                                     "target_kl": None})


def test_hyperparameters_changed_on_resume_are_checked(logs, capsys):
    cfg = (_run(logs) / "config.yml").read_text()
    assert _resume(logs, 384, "-params", "batch_size:1000") == 2
    assert "batch_size must be an integer in [2, 128], got 1000" in capsys.readouterr().err
    assert (_run(logs) / "config.yml").read_text() == cfg


# ---------------------------------------------------------------------------------- 8: the sweep's grid
@pytest.mark.parametrize("grid, match", [
    (["learning_rate:3e-4,abc"], r"learning_rate must be .*got 'abc'"),
    (["learning_rate:-1"], r"learning_rate must be .*got -1"),
    (["learning_rate:nan"], r"learning_rate must be .*got 'nan'"),
    (["n_steps:0"], r"n_steps must be an integer in \[1, \d+\], got 0"),
    (["batch_size:3.5"], r"batch_size must be an integer in \[2, \d+\], got 3.5"),
    (["n_epochs:1,0"], r"n_epochs must be an integer in \[1, \d+\], got 0"),
    (["n_steps:64,32", "batch_size:64", "n_envs:1"], r"batch_size .*got 64 .*grid point n_steps:32 batch_size:64"),
    (["env_kwargs:{foo: 1}"], r"env_kwargs: MillingFeedEnv: 'foo' is no setting"),
])
def test_sweep_grid_values_are_checked_before_ray_starts(tmp_path, monkeypatch, grid, match):
    ray = pytest.importorskip("ray", reason="python -m train.sweep needs the [scale] extra (ray[tune])")
    from train import sweep

    def no_ray(address):
        raise AssertionError("Ray started for a sweep with a bad grid value")
    monkeypatch.setattr(sweep, "init_ray", no_ray)
    root = tmp_path / "sweep"
    args = sweep.build_parser().parse_args(["--algo", "ppo", "--env", ENV, "--seeds", "0", "-n", "64", "-f", str(root),
                                            "-params", *grid])
    with pytest.raises(ValueError, match=r"^-params: " + match):
        sweep.run_sweep(args)
    assert not root.exists() and not ray.is_initialized()
    with pytest.raises(ValueError, match=r"--eval-episodes must be an integer in \[1, "):
        sweep.run_sweep(sweep.build_parser().parse_args(["--algo", "ppo", "--seeds", "0", "-f", str(root),
                                                         "--eval-episodes", "0"]))
