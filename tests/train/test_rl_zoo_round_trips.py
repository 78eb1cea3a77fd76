"""RL Baselines3 Zoo interoperability: the hyperparameter files run in ``rl_zoo3.train`` as they
are, ``python -m train`` runs replay in ``rl_zoo3.enjoy``, shipped policies carry their
interface, the Safety-Gymnasium wrappers work on vector envs, and shipped metadata has no absolute
paths."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import millenv  # noqa: F401  (registers the ids in this process)
from millenv.envs.config import INTERFACE_CONFIGS
from train.cli import env_slug, load_hyperparams, main

pytest.importorskip("rl_zoo3")

REPO = Path(__file__).resolve().parents[2]
ENV = "millenv/RoboticMilling-Traditional-v0"
MRR = "millenv/RoboticMilling-Traditional-MRR-v2"
SHIPPED = REPO / "agents" / "policies" / "Traditional-MRR-v2.zip"
SUBPROCESS_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run(cmd: list[str], cwd: Path = REPO) -> str:
    """Run a command as a user types it (from the repository root); its output, or a failure
    showing the output's tail."""
    r = subprocess.run(cmd, cwd=cwd, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=300)
    out = r.stdout + r.stderr
    assert r.returncode == 0, f"{' '.join(cmd)} failed ({r.returncode}):\n{out[-3000:]}"
    return out


# ------------------------------------------------------------------ 1. the YAML files in RL Zoo
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_hyperparameter_entries_hold_only_rl_zoo_keys(algo):
    from stable_baselines3 import PPO, SAC

    from train.zoo import PROJECT_SECTION, zoo_unknown_keys
    table = yaml.safe_load((REPO / "train" / "hyperparams" / f"{algo}.yml").read_text())
    cls = {"ppo": PPO, "sac": SAC}[algo]
    for env_id, entry in table.items():
        if env_id != PROJECT_SECTION:
            assert zoo_unknown_keys(entry, cls) == [], (algo, env_id)
            assert env_id in gym.registry, env_id
    # the plain ids' interface lives in the project section, as interface kwargs only
    section = table[PROJECT_SECTION]
    for env_id in (ENV, "millenv/RoboticMilling-DualMotor-v0"):
        assert set(section[env_id]["env_kwargs"]) <= set(INTERFACE_CONFIGS), env_id


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_rl_zoo_builds_the_plain_id_with_matching_eval_env(algo, tmp_path):
    """``python -m rl_zoo3.train --algo ALGO --env millenv/RoboticMilling-Traditional-v0
    --gym-packages millenv -conf train/hyperparams/ALGO.yml`` up to the first step: the model is
    built (no unknown keyword) and the evaluation env has the training env's spaces."""
    import argparse

    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.callbacks import EvalCallback
    em = ExperimentManager(argparse.Namespace(), algo, ENV, str(tmp_path), eval_freq=1000, n_eval_episodes=1,
                           hyperparams={"buffer_size": 1000} if algo == "sac" else {}, device="cpu",
                           config=str(REPO / "train" / "hyperparams" / f"{algo}.yml"), verbose=0)
    model, _ = em.setup_experiment()
    ev = [c for c in em.callbacks if isinstance(c, EvalCallback)]
    assert len(ev) == 1 and ev[0].eval_env.observation_space == model.observation_space
    assert ev[0].eval_env.action_space == model.action_space
    model.env.close()
    ev[0].eval_env.close()


def test_shipped_recipe_is_the_interface_id_entry_plus_the_project_section():
    """``python -m train --env millenv/RoboticMilling-Traditional-MRR-v2 -conf
    train/hyperparams/ppo.yml`` reads the shipped policy's recipe: the entry RL Zoo
    sees plus the project section's evaluation settings, with the env kwargs the policy was
    trained with now the id's own registered kwargs (RL Zoo builds the same env from the id)."""
    meta = json.loads(SHIPPED.with_suffix(".json").read_text())
    conf = REPO / "train" / "hyperparams" / "ppo.yml"
    hp = load_hyperparams("ppo", MRR, conf)
    recorded = json.loads(json.dumps(meta["hyperparams"]))
    trained_kwargs = recorded.pop("env_kwargs")
    assert {k: v for k, v in json.loads(json.dumps(hp)).items() if k != "env_kwargs"} == recorded
    assert all(gym.spec(MRR).kwargs[c][k] == v for c, d in trained_kwargs.items() for k, v in d.items())
    zoo_view = yaml.safe_load(conf.read_text())[MRR]
    for k in ("eval_env_wrapper", "eval_episodes"):
        assert k not in zoo_view and k in hp
    assert meta["interface_env_id"] == MRR and meta["env"] == MRR


def test_rl_zoo_trains_and_enjoy_replays_the_interface_id(tmp_path):
    logs = tmp_path / "logs"
    _run([sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", MRR, "--gym-packages", "millenv",
          "-conf", "train/hyperparams/ppo.yml", "--env-kwargs", "task:dict(length_mm=2.0)", "-n", "2000",
          "--eval-freq", "1000", "--eval-episodes", "1", "-params", "n_envs:2", "n_steps:64", "batch_size:64",
          "n_epochs:1", "-f", str(logs), "--seed", "0", "--num-threads", "1", "--device", "cpu"])
    run = logs / "ppo" / f"{env_slug(MRR)}_1"
    assert (run / f"{env_slug(MRR)}.zip").is_file() and (run / "evaluations.npz").is_file()
    out = _run([sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", MRR, "-f", str(logs),
                "--gym-packages", "millenv", "--no-render", "-n", "200", "--deterministic", "--device", "cpu"])
    assert "Loading running average" in out and "Episodes" in out
    # the project's loader reads the RL Zoo run too: interface from the id, its statistics
    from agents import load_policy
    pol = load_policy(run / f"{env_slug(MRR)}.zip")
    assert pol.env_id == MRR and pol.obs_rms is not None
    assert pol.make_env(task={"length_mm": 2.0}).observation_space == pol.observation_space


# ------------------------------------------------- 2.-4., 7., 8. a python -m train run, end to end
def test_train_run_replays_in_rl_zoo_enjoy_and_exports_portably(tmp_path, monkeypatch, capsys):
    from tests.train.test_train import _tb_scalars
    logs, tb = tmp_path / "logs", tmp_path / "tb"
    args = ["--algo", "ppo", "--env", ENV, "-conf", str(REPO / "train" / "hyperparams" / "ppo.yml"),
            "--gym-packages", "millenv", "--env-kwargs", "task.length_mm:2.0", "--eval-env-kwargs", "task.length_mm:1.0",
            "--vec-env", "subproc", "-params", "n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:1",
            "-n", "256", "--eval-freq", "128", "--eval-episodes", "1", "--save-freq", "256",
            "-f", str(logs), "-tb", str(tb), "--no-progress"]
    assert main(args) == 0
    run = logs / "ppo" / f"{env_slug(ENV)}_1"
    zoo = run / env_slug(ENV)
    # the project's files stay where its readers look; RL Zoo's are in {run}/{env_slug}/
    for f in ("config.yml", "args.yml", "vecnormalize.pkl"):
        assert (run / f).is_file() and (zoo / f).is_file(), f
    cfg = yaml.safe_load((zoo / "config.yml").read_text())
    assert cfg == yaml.safe_load((run / "config.yml").read_text())
    assert cfg["vec_env"] == "subproc" and cfg["eval_env_kwargs"]["task"]["length_mm"] == 1.0
    assert cfg["eval_env_kwargs"]["observation"]["preview_points"] == 10           # the interface, for evaluation too
    zoo_args = yaml.safe_load((zoo / "args.yml").read_text())
    assert zoo_args["env"] == ENV and zoo_args["env_kwargs"] == cfg["env_kwargs"]
    assert yaml.safe_load((run / "args.yml").read_text())["env_kwargs"] == {"task": {"length_mm": 2.0}}
    with open(zoo / "vecnormalize.pkl", "rb") as f:
        assert pickle.load(f).obs_rms.mean.shape == (20,)
    tags = _tb_scalars(tb)
    assert "milling/ep_cost" in tags and "eval/ep_cost" in tags
    assert all(v >= 0 for _, v in tags["milling/ep_cost"])

    # rl_zoo3.enjoy replays it with its interface and statistics, as it is
    monkeypatch.setattr(sys, "argv", ["enjoy", "--algo", "ppo", "--env", ENV, "-f", str(logs), "--gym-packages",
                                      "millenv", "--no-render", "-n", "100", "--deterministic", "--device", "cpu"])
    from rl_zoo3.enjoy import enjoy
    enjoy()
    assert "Loading running average" in capsys.readouterr().out

    # export: no absolute path in the metadata; the exported policy builds its env
    from train.export import export
    out = tmp_path / "shipped" / "pol"
    export(run, out, note=f"trained in {logs} for a test")
    meta = json.loads(out.with_suffix(".json").read_text())
    strings = [meta["source"], meta["note"], *meta["commands"]]
    assert not any(str(tmp_path) in s or any(t.startswith("/") for t in s.split()) for s in strings), strings
    assert meta["source"] == f"logs/ppo/{env_slug(ENV)}_1/{env_slug(ENV)}.zip"
    assert "-conf train/hyperparams/ppo.yml" in meta["command"] and "-f logs" in meta["command"]
    assert meta["note"] == "trained in logs for a test"
    assert meta["interface_env_id"] is None      # the plain id's recipe: the retired MRR-v0 interface
    from agents import load_policy
    pol = load_policy(out.with_suffix(".zip"))
    assert pol.make_env(task={"length_mm": 2.0}).observation_space.shape == (20,)


def test_shipped_metadata_has_no_absolute_paths():
    meta = json.loads(SHIPPED.with_suffix(".json").read_text())

    def strings(o):
        if isinstance(o, dict):
            for v in o.values():
                yield from strings(v)
        elif isinstance(o, list):
            for v in o:
                yield from strings(v)
        elif isinstance(o, str):
            yield o
    bad = [s for s in strings(meta) if "/work/" in s or any(t.startswith("/") for t in s.split())]
    assert bad == []
    assert meta["source"].startswith("logs/")


def test_cli_flags_of_rl_zoo_parse(tmp_path):
    from train.cli import dotted_kwargs, parse_args
    a = parse_args(["--algo", "ppo", "-conf", "x.yml", "--gym-packages", "millenv", "json",
                    "--eval-env-kwargs", "task.length_mm:1.0", "drive:dual", "--vec-env", "subproc"])
    assert a.yaml_file == "x.yml" and a.gym_packages == ["millenv", "json"]
    assert dotted_kwargs(a.eval_env_kwargs) == {"drive": "dual", "task": {"length_mm": 1.0}} and a.vec_env == "subproc"
    with pytest.raises(ModuleNotFoundError):
        main(["--algo", "ppo", "--gym-packages", "no_such_module_xyz", "-n", "64", "-f", str(tmp_path)])
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------ 4. shipped policy interface
@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped policy")
def test_shipped_policy_makes_its_env_and_refuses_missing_statistics(tmp_path):
    from stable_baselines3 import PPO

    from agents import load_policy
    pol = load_policy(SHIPPED)
    env = pol.make_env(task={"length_mm": 3.0})
    assert env.unwrapped.action_mode == "mrr" and env.observation_space == pol.observation_space
    with pytest.raises(ValueError, match="preview_points.*10"):
        pol.make_env(observation={"preview_points": 5})
    # plain SB3: the registered interface id, no hand-copied kwargs
    meta = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert gym.make(meta["interface_env_id"]).observation_space == PPO.load(SHIPPED, device="cpu").observation_space
    # normalised in training, statistics missing: refused, naming the file
    for f in (SHIPPED, SHIPPED.with_suffix(".json")):
        shutil.copy(f, tmp_path / f.name)
    with pytest.raises(ValueError, match="Traditional-MRR-v2_vecnormalize.pkl"):
        load_policy(tmp_path / SHIPPED.name)
    assert load_policy(tmp_path / SHIPPED.name, vecnormalize=False).obs_rms is None   # deliberate


# ------------------------------------------------------------------ 7. vector-friendly cost
def test_safety_wrappers_on_vector_envs_and_the_episode_cost_callback():
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    from millenv.envs.wrappers import SafetyGymnasiumVectorWrapper, SafetyGymnasiumWrapper
    from train.callbacks import MillingMetricsCallback

    def make():
        return gym.make(ENV, task={"length_mm": 1.0, "admissible_deviation_um": 1.0})   # every interval violates
    for mode in (gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP):
        venv = SafetyGymnasiumVectorWrapper(gym.vector.SyncVectorEnv([make, make], autoreset_mode=mode))
        venv.reset(seed=0)
        total, done_seen = np.zeros(2), False
        for _ in range(400):
            obs, rew, cost, term, trunc, infos = venv.step(np.ones((2, 1), np.float32))
            total += cost
            if np.any(term | trunc):
                done_seen = True
                break
        assert done_seen and np.all(total > 0) and cost.shape == (2,)
        single = SafetyGymnasiumWrapper(make())
        single.reset(seed=0)
        n, c = 0, 0.0
        while True:
            *_, ci, te, tr, _ = single.step(np.ones(1, np.float32))
            n, c = n + 1, c + ci
            if te or tr:
                break
        assert total[0] == pytest.approx(c)           # the vector cost sums to the single env's
    with pytest.raises(TypeError, match="SafetyGymnasiumVectorWrapper"):
        SafetyGymnasiumWrapper(gym.vector.SyncVectorEnv([make]))

    # MillingMetricsCallback: milling/ep_cost = sum of info["cost"] per finished episode, the budget
    model = PPO("MlpPolicy", DummyVecEnv([make]), n_steps=64, device="cpu")
    model.set_logger(configure(None, []))
    cb = MillingMetricsCallback(cost_limit=0.2)
    cb.init_callback(model)
    cb.on_training_start({}, {})
    for costs, done in ((0.5, False), (1.0, False), (0.25, True)):
        cb.update_locals({"infos": [{"cost": costs}], "dones": np.array([done])})
        cb.on_step()
    values = model.logger.name_to_value
    assert values["milling/ep_cost"] == pytest.approx(1.75) and values["milling/cost_limit"] == 0.2
