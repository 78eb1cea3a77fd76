"""Four breaks a new user met, each with its regression test:

1. ``eval.compare --model`` on an RL Zoo (or ``python -m train``) run's zip evaluates it in the
   interface it was trained with (one metadata lookup: :func:`agents.sb3.policy_metadata`);
2. ``rl_zoo3.enjoy --load-checkpoint N`` / ``--load-last-checkpoint`` find a ``python -m train``
   run's checkpoints;
3. the env's reset ``info`` has every key of a step's, with the same types;
4. the force table, built in compiled loops now (a process's first ``reset`` went from ~1.5 s
   to ~0.6 s), is bit-identical to the per-angle evaluation (speed itself is measured by
   ``python -m eval.bench_env --first-reset``, never asserted).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from collections import OrderedDict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import ENV_IDS, INTERFACE_IDS
from millenv.envs.config import override

REPO = Path(__file__).resolve().parents[1]
ENV = "millenv/RoboticMilling-Traditional-v0"
SLUG = "millenv-RoboticMilling-Traditional-v0"
#: the shipped traditional interface, as RL Zoo's ``--env-kwargs`` or a YAML entry's env_kwargs give it
MRR_KW = {"action": {"mode": "mrr", "max_feed_change": 0.04}, "observation": {"preview_points": 10}}
SUBPROCESS_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run(cmd: list[str]) -> str:
    """Run a command from the repository root; its output (the tail of it in a failure)."""
    r = subprocess.run(cmd, cwd=REPO, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=1800)
    out = r.stdout + r.stderr
    assert r.returncode == 0, f"{' '.join(cmd)} failed ({r.returncode}):\n{out[-3000:]}"
    return out


# ------------------------------------------------------------------ 1. eval.compare --model
def _tiny_model(path: Path, env_id: str, env_kwargs: dict) -> tuple:
    """Save an untrained PPO with the spaces of ``gym.make(env_id, **env_kwargs)`` to ``path``;
    returns its (observation, action) shapes."""
    from stable_baselines3 import PPO
    env = gym.make(env_id, **override(env_kwargs, length_mm=2.0))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [8]}, device="cpu")
    model.save(str(path))
    env.close()
    return model.observation_space.shape, model.action_space.shape


def _zoo_run(logs: Path, env_id: str, config_kw: dict, args_kw: dict | None) -> Path:
    """A run folder as ``rl_zoo3.train`` leaves it: ``{logs}/ppo/{slug}_1/{slug}.zip`` and
    ``{slug}/config.yml`` / ``args.yml``, YAML-dumped ``OrderedDict``s (RL Zoo's own format)."""
    slug = env_id.replace("/", "-")
    run = logs / "ppo" / f"{slug}_1"
    (run / slug).mkdir(parents=True)
    cfg = OrderedDict(sorted({"policy": "MlpPolicy", "n_envs": 1, "n_timesteps": 64.0,
                              "env_kwargs": dict(config_kw)}.items()))
    (run / slug / "config.yml").write_text(yaml.dump(cfg))
    args = OrderedDict(sorted({"algo": "ppo", "env": env_id, "env_kwargs": args_kw, "seed": 0,
                               "gym_packages": ["millenv"], "conf_file": "train/hyperparams/ppo.yml"}.items()))
    (run / slug / "args.yml").write_text(yaml.dump(args))
    return run / f"{slug}.zip"


def _interface_id() -> str:
    """A current interface id of the paper preset's traditional drive (its kwargs change the spaces)."""
    return next(i for i, kw in INTERFACE_IDS.items() if kw.get("drive") == "traditional" and "physics" not in kw)


@pytest.mark.parametrize("layout", ["zoo_config_env_kwargs", "zoo_cli_env_kwargs", "zoo_interface_id",
                                    "train_run", "train_checkpoint"])
def test_compare_evaluates_a_run_in_its_trained_interface(tmp_path, layout):
    """parse_model reads a run's interface wherever RL Zoo or python -m train keeps it, so the
    env eval.compare builds on the drive's plain id has the model's spaces."""
    from eval.compare import ENV_IDS as COMPARE_IDS
    from eval.compare import _policy, parse_model
    logs = tmp_path / "logs"
    if layout.startswith("zoo"):
        env_id = _interface_id() if layout == "zoo_interface_id" else ENV
        cfg_kw = override(MRR_KW if layout == "zoo_config_env_kwargs" else {}, w_mrr=40.0)
        zip_ = _zoo_run(logs, env_id, cfg_kw, MRR_KW if layout == "zoo_cli_env_kwargs" else None)
        spaces = _tiny_model(zip_, env_id, {} if layout == "zoo_interface_id" else MRR_KW)
    else:                                           # python -m train: {run}/config.yml, args.yml
        run = logs / "ppo" / f"{SLUG}_1"
        (run / "checkpoints").mkdir(parents=True)
        (run / "config.yml").write_text(yaml.safe_dump({"env_kwargs": override(MRR_KW, w_mrr=40.0)}))
        (run / "args.yml").write_text(yaml.safe_dump({"env": ENV, "env_kwargs": None}))
        zip_ = run / (f"{SLUG}.zip" if layout == "train_run" else "checkpoints/rl_model_64_steps.zip")
        spaces = _tiny_model(zip_, ENV, MRR_KW)
    assert spaces[0] != gym.make(ENV).observation_space.shape      # the interface changes the spaces
    spec = parse_model(str(zip_))
    assert spec.drives == ("traditional",)
    assert "w_mrr" not in spec.env_overrides                       # the reward is no interface
    env = gym.make(COMPARE_IDS["traditional"], **override({}, length_mm=2.0, **spec.env_overrides))
    _policy(spec).check_env(env)                                    # raised "model spaces ... do not match"
    env.close()


def test_compare_gives_a_row_for_an_rl_zoo_model(tmp_path):
    """The whole CLI on a fake RL Zoo run (one scenario, a 3 mm pass, one baseline)."""
    import csv

    from eval.compare import main
    zip_ = _zoo_run(tmp_path / "logs", ENV, {"reward": {"w_mrr": 40.0}}, MRR_KW)
    _tiny_model(zip_, ENV, MRR_KW)
    out = tmp_path / "cmp"
    assert main(["--out", str(out), "--model", str(zip_), "--quick", "--drives", "traditional", "--scenarios",
                 "flat_h0.5", "--length-mm", "3", "--baselines", "FeedMin", "--no-plots", "--no-progress"]) == 0
    rows = list(csv.DictReader((out / "compare.csv").open()))
    model_rows = [r for r in rows if r["policy"] == f"PPO:{SLUG}"]
    assert len(model_rows) == 1 and model_rows[0]["error"] == "" and model_rows[0]["finished"] == "True"


@pytest.mark.slow
def test_rl_zoo_10k_run_evaluates_in_eval_compare(tmp_path):
    """The user's round trip: ``rl_zoo3.train`` for 10k steps with the shipped interface as
    ``--env-kwargs``, then ``python -m eval.compare --model`` on its zip."""
    logs = tmp_path / "logs"
    _run([sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", ENV, "--gym-packages", "millenv",
          "-n", "10000", "-conf", "train/hyperparams/ppo.yml", "-f", str(logs), "--seed", "0",
          "--num-threads", "1", "--device", "cpu", "--eval-freq", "-1",
          "--env-kwargs", "action_mode:'mrr'", "max_feed_change:0.04", "preview_points:10"])
    zip_ = logs / "ppo" / f"{SLUG}_1" / f"{SLUG}.zip"
    out = tmp_path / "cmp"
    _run([sys.executable, "-m", "eval.compare", "--out", str(out), "--model", str(zip_), "--quick",
          "--drives", "traditional", "--scenarios", "flat_h0.5", "--length-mm", "10", "--baselines", "FeedMin",
          "--no-plots", "--no-progress"])
    assert f"PPO:{SLUG},traditional,flat_h0.5" in (out / "compare.csv").read_text()


# ------------------------------------------------------------------ 2. enjoy --load-checkpoint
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


# ------------------------------------------------------------------ 3. reset info = step info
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


# ------------------------------------------------------------------ 4. the compiled force table
def test_compiled_force_table_loops_are_bit_identical_to_the_per_angle_calls():
    """The row functions the force table uses give exactly the per-angle values of
    :func:`~millenv.sim.kernel.chip_area` / :func:`~millenv.sim.kernel.mechanistic_force`."""
    import math

    from millenv import params as P
    from millenv.sim import kernel as K
    from millenv.sim.cutting import force_array
    for preset in ("paper", "realistic"):
        p = P.preset(preset)
        cu, pr = p.cutter, p.process
        R, tanb, nsl = cu.diameter_m / 2, math.tan(math.radians(cu.helix_deg)), 4 * pr.axial_slices
        up = 1.0 if pr.up_milling else -1.0
        phis = np.arange(768) * (2 * math.pi / cu.teeth) / 768
        depths = np.array([0.0, 5e-5, 0.5e-3, 1.55e-3, 3e-3, cu.diameter_m])
        rows = K.chip_area_rows(phis, depths, R, int(cu.teeth), tanb, pr.width_m, nsl, up)
        fp = force_array(p, "mechanistic")
        for i, h in enumerate(depths):
            ref = np.array([K.chip_area(x, h, R, cu.teeth, tanb, pr.width_m, nsl, up) for x in phis])
            assert np.array_equal(rows[i], ref), (preset, h)
            for fz in (0.0, 1.0):
                ref = np.array([K.mechanistic_force(x, h, fz, fp) for x in phis])
                assert np.array_equal(K.mechanistic_force_row(phis, float(h), fz, fp), ref), (preset, h, fz)
