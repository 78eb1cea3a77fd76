"""DAgger distillation of the filtered policy (``python -m train.distill``): the student fit, a run
that resumes and loads as a policy, its export, and bad input."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents import POLICIES_DIR, load_policy
from train import distill as D

ID = "millenv/RoboticMilling-Traditional-MRR-v2"     # the teacher's task
TEACHER = str(POLICIES_DIR / "Traditional-MRR-v2.zip")


class _Box4(gym.Env):
    """A stand-in env with the student's kind of spaces (4 observations, one action in [-1, 1])."""
    observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(4, np.float32), {}

    def step(self, action):
        return np.zeros(4, np.float32), 0.0, True, False, {}


def test_fit_student_learns_labels_and_the_overshoot_weight_biases_it_low():
    from stable_baselines3 import PPO
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2000, 4)).astype(np.float32)
    labels = (0.5 * np.tanh(obs[:, 0])).astype(np.float32)
    noisy = labels + rng.choice([-0.2, 0.2], size=len(labels)).astype(np.float32)
    bias = {}
    for w in (1.0, 4.0):
        model = PPO("MlpPolicy", _Box4(), seed=0, device="cpu")
        D.fit_student(model, obs, noisy, epochs=40, batch_size=256, learning_rate=3e-3,
                      overshoot_weight=w, seed=0)
        pred, _ = model.predict(obs, deterministic=True)
        bias[w] = float(np.mean(pred[:, 0] - labels))
    # labels c +- 0.2: the loss (e - 0.2)^2 + w (e + 0.2)^2 of an offset e from c is least at
    # e = 0.2 (1 - w) / (1 + w): 0 for the plain squared error, -0.12 for w = 4 (biased slow)
    assert abs(bias[1.0]) < 0.04
    assert -0.16 < bias[4.0] < -0.08


def _args(tmp_path, *extra):
    return D.build_parser().parse_args(["--teacher", TEACHER, "-f", str(tmp_path), "--iterations", "2",
                                        "--episodes", "1", "--epochs", "1", "--length-mm", "15",
                                        "--eval-episodes", "1", "--no-progress", *extra])


def test_distill_runs_resumes_and_loads_as_a_policy(tmp_path):
    run = D.distill(_args(tmp_path), [])
    meta = json.loads((run / "run.json").read_text())
    assert meta["iterations_done"] == 2 and len(meta["history"]) == 2
    with np.load(run / "dataset.npz") as z:
        assert set(z["iteration"]) == {0, 1} and z["obs"].shape[0] == z["label"].shape[0] > 0
        assert np.all(np.abs(z["label"]) <= 1.0)
    assert "expert_eval" in meta
    rows = (run / "progress.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("iteration,")
    # resume to a third iteration: the first two stay, one more is added
    run2 = D.distill(_args(tmp_path, "--iterations", "3", "--resume"), [])
    assert run2 == run
    meta = json.loads((run / "run.json").read_text())
    assert meta["iterations_done"] == 3 and [h["iteration"] for h in meta["history"]] == [0, 1, 2]
    assert len(meta["segments"]) == 2
    # the student is a policy like the others: load_policy, its env, the teacher's statistics
    pol = load_policy(run / "millenv-RoboticMilling-Traditional-MRR-v2.zip")
    teacher = load_policy(TEACHER)
    assert pol.env_id == ID and pol.env_kwargs == teacher.env_kwargs
    np.testing.assert_array_equal(pol.obs_rms.mean, teacher.obs_rms.mean)
    env = pol.make_env(task={"length_mm": 10.0})
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs)
    assert a.shape == (1,) and np.all(np.isfinite(a))
    # a resume that changes the expert is refused, naming what changed
    with pytest.raises(ValueError, match="margin"):
        D.distill(_args(tmp_path, "--resume", "--margin", "0.9"), [])


def test_distill_exports_as_a_shipped_policy(tmp_path):
    from train.export import export
    run = D.distill(_args(tmp_path, "--iterations", "1"), ["--teacher", "agents/policies/x.zip"])
    z = export(run, tmp_path / "student")
    info = json.loads(z.with_suffix(".json").read_text())
    assert info["algo"] == "dagger" and info["env"] == ID
    assert info["command"].startswith("python -m train.distill --teacher agents/policies/")
    assert load_policy(z).env_kwargs == load_policy(TEACHER).env_kwargs


@pytest.mark.parametrize("arg, value, name", [("--margin", "0", "margin"), ("--margin", "1.5", "margin"),
                                              ("--horizon-s", "0", "horizon_s"), ("--episodes", "0", "episodes"),
                                              ("--overshoot-weight", "-1", "overshoot_weight"),
                                              ("--seed", "-1", "seed")])
def test_distill_bad_input_names_the_argument(tmp_path, arg, value, name):
    with pytest.raises(ValueError, match=name):
        D.distill(_args(tmp_path, arg, value), [])
    assert not (tmp_path / "dagger").exists()        # nothing started


def test_distill_bad_ranges_and_teacher(tmp_path):
    with pytest.raises(ValueError, match="k-f-range"):
        D.distill(_args(tmp_path, "--k-f-range", "1.2", "0.8"), [])
    a = _args(tmp_path)
    a.teacher = str(tmp_path / "missing.zip")
    with pytest.raises(ValueError, match="teacher"):
        D.distill(a, [])
    with pytest.raises(ValueError, match="resume"):
        D.distill(_args(tmp_path / "empty", "--resume"), [])
