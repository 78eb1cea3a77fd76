"""``eval.compare --model`` on a trained run's zip evaluates it in the interface it was trained
with, wherever RL Zoo or ``python -m train`` keeps that interface (one metadata lookup:
:func:`agents.sb3.policy_metadata`), a task id's included."""

from __future__ import annotations

import os
import subprocess
import sys
from collections import OrderedDict
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

import millenv  # noqa: F401  (registers the ids)
from tests.helpers import SUBPROCESS_ENV, run_command  # noqa: F401
from millenv.envs import INTERFACE_IDS
from millenv.envs.config import override

REPO = Path(__file__).resolve().parents[2]
ENV = "millenv/RoboticMilling-Traditional-v0"
SLUG = "millenv-RoboticMilling-Traditional-v0"
#: the shipped traditional interface, as RL Zoo's ``--env-kwargs`` or a YAML entry's env_kwargs give it
MRR_KW = {"action": {"mode": "mrr", "max_feed_change": 0.04}, "observation": {"preview_points": 10}}


_run = run_command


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


def test_compare_reads_a_task_ids_interface_for_its_models(tmp_path):
    """A run trained on a realistic id keeps its interface (sensors, mrr...) in eval.compare."""
    import yaml

    from eval.compare import parse_model
    run = tmp_path / "run"
    run.mkdir()
    (run / "args.yml").write_text(yaml.safe_dump({"env": "millenv/RoboticMilling-DualMotor-Realistic-v1"}))
    (run / "config.yml").write_text(yaml.safe_dump({"env_kwargs": {"reward": {"w_mrr": 40.0}}}))
    (run / "best_model.zip").write_bytes(b"")            # parse_model reads only the metadata
    spec = parse_model(str(run / "best_model.zip"))
    assert spec.drives == ("dual",)
    kw = spec.env_overrides
    assert kw["observation_mode"] == "sensors" and kw["force_sensor"] is False
    assert kw["action_mode"] == "mrr" and kw["preview_points"] == 10
    assert "w_mrr" not in kw and "physics" not in kw          # reward and plant are not interface
