"""PPO-Lagrangian (``train.lagrangian``): the PID multiplier update, the cost penalty that rewrites
the rewards, a run that trains, logs and resumes, and its bad input."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401

ID = "millenv/RoboticMilling-Traditional-v0"
STEP = {"x_mm": [0.0, 12.0, 12.001, 30.0], "depth_mm": [0.5, 0.5, 1.2, 1.2]}


def test_pid_lagrangian_update():
    from train.lagrangian import pid_lagrangian_update
    st = {"lambda": 0.0, "integral": 0.0, "prev_cost": math.nan}
    st = pid_lagrangian_update(st, 10.0, 1.0, kp=0.1, ki=0.01, kd=0.0, lambda_max=5.0)
    assert st["integral"] == pytest.approx(0.09) and st["lambda"] == pytest.approx(0.9 + 0.09)
    st = pid_lagrangian_update(st, 0.0, 1.0, kp=0.1, ki=0.01, kd=0.0, lambda_max=5.0)   # within budget
    assert st["integral"] == pytest.approx(0.08) and st["lambda"] == pytest.approx(0.08 - 0.1 if 0.08 > 0.1 else 0.0)
    st = pid_lagrangian_update(st, 1e6, 1.0, kp=0.1, ki=0.01, kd=0.0, lambda_max=5.0, error_clip=20.0)
    assert st["integral"] == pytest.approx(0.08 + 0.2) and st["lambda"] == pytest.approx(2.0 + 0.28)
    st = pid_lagrangian_update(st, 1e6, 1.0, kp=10.0, ki=0.0, kd=0.0, lambda_max=5.0)
    assert st["lambda"] == 5.0


def test_lagrangian_penalty_rewrites_rewards():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.lagrangian import LagrangianCostPenalty
    venv = LagrangianCostPenalty(DummyVecEnv([lambda: gym.make(ID, task={"length_mm": 3.0, "workpiece": STEP})]))
    inner = venv.venv
    venv.reset()
    venv.multiplier = 3.0
    costs = []
    for _ in range(200):
        obs, rew, done, infos = venv.step(np.array([[1.0]]))
        raw = inner.buf_rews[0]
        c = infos[0]["lagrangian_cost"]
        costs.append(c)
        assert rew[0] == pytest.approx((raw - 3.0 * c) / 4.0, rel=1e-5, abs=1e-7)
        if done[0]:
            assert infos[0]["episode_cost"] == pytest.approx(sum(costs))
            break
    assert done[0] and list(venv.episode_costs) == [pytest.approx(sum(costs))]


def test_ppo_lag_trains_logs_and_resumes(tmp_path):
    import zipfile
    import json

    from train.cli import main
    from tests.train.test_train import _tb_scalars
    logs, tb = tmp_path / "logs", tmp_path / "tb"
    args = ["--algo", "ppo_lag", "--env", ID, "-n", "512", "--env-kwargs", "task.length_mm:2.0", "-params", "n_steps:64",
            "n_envs:2", "batch_size:64", "--eval-freq", "0", "--save-freq", "256", "-f", str(logs), "-tb", str(tb),
            "--no-progress"]
    assert main(args) == 0
    run = logs / "ppo_lag" / "millenv-RoboticMilling-Traditional-v0_1"
    with zipfile.ZipFile(run / "millenv-RoboticMilling-Traditional-v0.zip") as z:
        data = json.loads(z.read("data"))
    assert "lagrangian_state" in data and data["cost_limit"] == 0.2
    tags = _tb_scalars(tb)
    for t in ("lagrangian/lambda", "lagrangian/cost_limit", "lagrangian/ep_cost", "milling/ep_cost"):
        assert t in tags, t
    assert main(["--algo", "ppo_lag", "--env", ID, "-n", "768", "-f", str(logs), "-tb", str(tb), "--resume",
                 "--eval-freq", "0", "--no-progress"]) == 0
    from agents import load_policy
    pol = load_policy(run / "millenv-RoboticMilling-Traditional-v0.zip")
    assert pol.model.num_timesteps >= 768


def test_ppo_lag_bad_input():
    from train.lagrangian import PPOLag
    for kw, name in (({"cost_limit": -1.0}, "cost_limit"), ({"lagrangian_ki": float("nan")}, "lagrangian_ki"),
                     ({"lambda_max": 0.0}, "lambda_max"), ({"lagrangian_error_clip": "x"}, "lagrangian_error_clip")):
        with pytest.raises(ValueError, match=name):
            PPOLag("MlpPolicy", "Pendulum-v1", **kw)
