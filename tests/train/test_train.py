"""Tests of the training CLI (train/): a short run writes a model, TensorBoard events and
checkpoints; ``--resume`` continues from the last checkpoint."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import yaml

import millenv  # noqa: F401  (registers the env ids)

from train.cli import parse_kv, env_slug, last_checkpoint, load_hyperparams, main, parse_args
from train.wrappers import WorkpieceMixture, make_profile

ENV = "millenv/RoboticMilling-Traditional-v0"
COMMON = ["--env", ENV, "--env-kwargs", "task.length_mm:4", "-params", "n_envs:2", "n_steps:64",
          "batch_size:64", "n_epochs:1", "--eval-freq", "256", "--eval-episodes", "1",
          "--save-freq", "256", "--no-progress"]


def _tb_scalars(tb_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    out = {}
    for d in sorted({p.parent for p in tb_dir.rglob("events.out.tfevents.*")}):
        ea = EventAccumulator(str(d))
        ea.Reload()
        for tag in ea.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in ea.Scalars(tag))
    return out


def test_hyperparams_files_have_the_zoo_keys():
    for algo in ("ppo", "sac"):
        for env_id in (ENV, "millenv/RoboticMilling-DualMotor-v0", "millenv/RoboticMilling-v0"):
            hp = load_hyperparams(algo, env_id)
            for k in ("n_envs", "n_timesteps", "policy", "normalize", "policy_kwargs", "env_kwargs"):
                assert k in hp, (algo, env_id, k)
            assert isinstance(hp["policy_kwargs"], dict) and isinstance(hp["normalize"], dict)
    with pytest.raises(ValueError, match="no hyperparameters"):
        load_hyperparams("ppo", "CartPole-v1")


def test_cli_parsing():
    assert parse_kv("task.depth_mm:1.0") == ("task.depth_mm", 1.0)
    assert parse_kv("drive:dual") == ("drive", "dual")
    assert parse_kv("kinds:[flat, step]") == ("kinds", ["flat", "step"])
    assert env_slug(ENV) == "millenv-RoboticMilling-Traditional-v0"
    with pytest.raises(SystemExit):
        parse_args(["--algo", "dqn"])
    with pytest.raises(SystemExit):
        parse_args(["--algo", "ppo", "-n", "-5"])


def test_workpiece_mixture_draws_profiles():
    import gymnasium as gym
    env = WorkpieceMixture(gym.make(ENV, task={"length_mm": 20.0}), kinds=["step", "ramp"], cycle=True,
                           depth_range_mm=(0.3, 1.2))
    _, info = env.reset(seed=3)
    depths = [info["depth_mm"]]
    wps = [env.unwrapped._wp]
    env.reset()
    wps.append(env.unwrapped._wp)
    assert len(wps[0].x_mm) == 4 and len(wps[1].x_mm) == 2          # step, then ramp
    assert all(0.3 <= h <= 1.2 for w in wps for h in w.depth_mm) and depths[0] > 0
    rng = np.random.default_rng(0)
    for kind in ("flat", "step", "ramp", "random"):
        p = make_profile(kind, rng, 50.0)
        assert p["x_mm"][0] == 0 and p["x_mm"][-1] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="kinds"):
        WorkpieceMixture(gym.make(ENV, task={"length_mm": 20.0}), kinds=["spiral"])


def test_short_training_then_resume(tmp_path):
    logs, tb = tmp_path / "logs", tmp_path / "tb"
    args = ["--algo", "ppo", *COMMON, "-f", str(logs), "-tb", str(tb), "--seed", "3"]
    assert main(args + ["-n", "512"]) == 0
    run = logs / "ppo" / f"{env_slug(ENV)}_1"
    model = run / f"{env_slug(ENV)}.zip"
    assert model.is_file() and (run / "vecnormalize.pkl").is_file() and (run / "best_model.zip").is_file()
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["env_kwargs"]["task"]["length_mm"] == 4 and cfg["n_envs"] == 2 and cfg["n_timesteps"] == 512
    assert yaml.safe_load((run / "args.yml").read_text())["seed"] == 3
    ck = last_checkpoint(run)
    assert ck is not None and ck[1] == 512
    assert (run / "checkpoints" / "rl_model_vecnormalize_512_steps.pkl").is_file()
    tags = _tb_scalars(tb)
    for t in ("milling/episode_mrr_mm3_s", "milling/peak_deviation_um", "milling/violation_time_s",
              "milling/cycle_time_s", "eval/episode_mrr_mm3_s", "eval/peak_deviation_um", "eval/mean_reward"):
        assert t in tags, t
    assert all(v > 0 for _, v in tags["milling/episode_mrr_mm3_s"])
    with open(run / "checkpoints" / "rl_model_vecnormalize_512_steps.pkl", "rb") as f:
        count_before = pickle.load(f).obs_rms.count

    # resume: continues the same run from 512 steps to 1024, keeps the VecNormalize statistics
    # (with a hyperparameter override for the continued part: a different workpiece mixture)
    wrapper = "env_wrapper:[{train.wrappers.WorkpieceMixture: {kinds: [flat], depth_range_mm: [0.3, 0.4]}}]"
    assert main(["--algo", "ppo", "--env", ENV, "-f", str(logs), "-tb", str(tb), "--resume", "-n", "1024",
                 "--eval-freq", "0", "--save-freq", "256", "--no-progress", "-params", wrapper]) == 0
    cfg2 = yaml.safe_load((run / "config.yml").read_text())
    assert cfg2["env_wrapper"][0]["train.wrappers.WorkpieceMixture"]["depth_range_mm"] == [0.3, 0.4]
    assert cfg2["n_envs"] == 2                       # the rest of the run's config is kept
    assert not (logs / "ppo" / f"{env_slug(ENV)}_2").exists()
    ck2 = last_checkpoint(run)
    assert ck2[1] == 1024
    from stable_baselines3 import PPO
    assert PPO.load(str(model), device="cpu").num_timesteps == 1024
    with open(run / "vecnormalize.pkl", "rb") as f:
        assert pickle.load(f).obs_rms.count > count_before + 500
    meta = json.loads((run / "run.json").read_text())
    assert [s["start_timesteps"] for s in meta["segments"]] == [0, 512]
    assert meta["num_timesteps"] == 1024 and meta["torch_threads"] == 1
    steps = [s for s, _ in _tb_scalars(tb)["time/fps"]]
    assert max(steps) > 512                          # the resumed segment logs on from 512
    # a new run of the same algo/env gets the next id; resuming a missing run fails clearly
    with pytest.raises(SystemExit, match="no run"):
        main(["--algo", "sac", "--env", ENV, "-f", str(logs), "--resume", "--no-progress"])


def test_sac_short_run(tmp_path):
    logs = tmp_path / "logs"
    args = ["--algo", "sac", "--env", ENV, "--env-kwargs", "task.length_mm:3", "-params", "learning_starts:64",
            "batch_size:32", "buffer_size:2000", "-n", "256", "--eval-freq", "0", "--save-freq", "128",
            "--no-progress", "-f", str(logs)]
    assert main(args) == 0
    run = logs / "sac" / f"{env_slug(ENV)}_1"
    assert (run / f"{env_slug(ENV)}.zip").is_file()
    assert (run / "checkpoints" / "rl_model_replay_buffer_256_steps.pkl").is_file()


def test_deviation_gap_shaping_adds_the_unused_budget_term():
    import gymnasium as gym
    from train.wrappers import DeviationGapShaping

    kw = dict(action={"mode": "absolute"}, task={"length_mm": 4.0})
    plain = gym.make(ENV, **kw)
    shaped = DeviationGapShaping(gym.make(ENV, **kw), w_gap=2.0)
    adm = shaped.unwrapped.admissible_um
    ratios = []
    for a in (-1.0, 0.0, 1.0):          # S_min: far inside the band; S_max: beyond it
        plain.reset(seed=3)
        shaped.reset(seed=3)
        _, r0, *_ , info0 = plain.step(np.array([a], np.float32))
        obs, r1, term, trunc, info1 = shaped.step(np.array([a], np.float32))
        ratio = info0["deviation_um"] / adm
        ratios.append(ratio)
        expect = -2.0 * max(0.0, 1.0 - ratio)
        assert info1["deviation_um"] == info0["deviation_um"]
        assert info1["reward_gap"] == pytest.approx(expect, abs=1e-12)
        assert r1 == pytest.approx(r0 + expect, abs=1e-12)
        if ratio > 1.0:
            assert info1["reward_gap"] == 0.0
    assert min(ratios) < 1.0 < max(ratios)      # both branches were exercised
    # the term rewards a larger admissible feed: S_min leaves more of the budget unused
    shaped.reset(seed=3)
    g_slow = shaped.step(np.array([-1.0], np.float32))[-1]["reward_gap"]
    shaped.reset(seed=3)
    g_mid = shaped.step(np.array([-0.8], np.float32))[-1]["reward_gap"]
    assert g_slow < g_mid <= 0.0
    with pytest.raises(ValueError, match="w_gap"):
        DeviationGapShaping(gym.make(ENV, **kw), w_gap=-1.0)


def test_deviation_gap_shaping_with_a_margin_tracks_the_target():
    import gymnasium as gym
    from train.wrappers import DeviationGapShaping

    kw = dict(action={"mode": "absolute"}, task={"length_mm": 4.0})
    env = DeviationGapShaping(gym.make(ENV, **kw), w_gap=1.0, target=0.9, w_above=3.0)
    adm = env.unwrapped.admissible_um
    seen = []
    for a in (-1.0, 1.0):
        env.reset(seed=3)
        info = env.step(np.array([a], np.float32))[-1]
        ratio = info["deviation_um"] / adm
        seen.append(ratio)
        expect = -max(0.0, 0.9 - ratio) - 3.0 * max(0.0, ratio - 0.9)
        assert info["reward_gap"] == pytest.approx(expect, abs=1e-12)
    assert seen[0] < 0.9 < seen[1]
    for bad in ({"target": 0.0}, {"target": 1.2}, {"w_above": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            DeviationGapShaping(gym.make(ENV, **kw), **bad)
