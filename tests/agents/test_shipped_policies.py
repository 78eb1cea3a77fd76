"""The shipped policies: one per learning task, each naming its task and nothing else shipped;
each loads by its task id and runs a pass as shipped; the sensor-only ones act on their task;
and their first steps equal the recorded rollouts (``tests/data/golden_rollouts.json``) bit for bit."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from millenv.envs import REALISTIC_TASKS
from millenv.tasks import TASKS, learning_ids
from tests.golden import CASES, GOLDEN, rollout


def test_every_shipped_policy_names_its_task_and_nothing_else_is_shipped():
    from agents import POLICIES_DIR
    stems = {t.policy for t in TASKS.values() if t.policy}
    assert {p.stem for p in POLICIES_DIR.glob("*.zip")} == stems
    for tid in learning_ids():
        meta = json.loads((POLICIES_DIR / f"{TASKS[tid].policy}.json").read_text())
        assert meta["env"] == tid
        assert "/work" not in json.dumps(meta) and "/tmp" not in json.dumps(meta)
        assert meta["command"].startswith("python -m train ") and f"--env {tid} " in meta["command"]


@pytest.mark.parametrize("task_id", learning_ids())
def test_load_policy_by_task_runs_a_short_pass_as_shipped(task_id):
    from agents import PredictiveSafetyFilter, load_policy, run_episode
    pol = load_policy(task_id)
    env = pol.make_env(task={"length_mm": 4.0, "workpiece": "flat"})
    assert env.observation_space == gym.make(task_id).observation_space      # the bare id is the interface
    ctrl = pol.controller(env)
    assert isinstance(ctrl, PredictiveSafetyFilter) == (TASKS[task_id].physics == "realistic")
    r = run_episode(env, ctrl, seed=0)
    assert r.finished and r.mrr_mm3_s > 0


def test_load_policy_bad_task_ids():
    from agents import load_policy
    with pytest.raises(ValueError, match="current task id, one of .*RoboticMilling-v0"):
        load_policy("millenv/RoboticMilling-Bogus-v3")
    with pytest.raises(ValueError, match="retired"):
        load_policy("millenv/RoboticMilling-DualMotor-Realistic-v0")
    with pytest.raises(ValueError, match="has no shipped policy"):
        load_policy("millenv/RoboticMilling-Traditional-v0")


@pytest.mark.parametrize("env_id", list(REALISTIC_TASKS))
def test_shipped_sensor_policies_act_on_their_task(env_id):
    """The shipped sensor-only policies load by their task id, fit its spaces, and change the
    removal rate along a pass with a depth step (a constant output fails)."""
    from agents import load_policy
    pol = load_policy(env_id)
    assert pol.env_id == env_id and pol.env_kwargs["observation"]["mode"] == "sensors"
    lo, hi = REALISTIC_TASKS[env_id]["task"]["depth_range_mm"]
    env = gym.make(env_id, task={"length_mm": 30.0, "workpiece": {"x_mm": [0.0, 15.0, 15.2, 30.0], "depth_mm": [lo, lo, hi, hi]}})
    obs, _ = env.reset(seed=0)
    actions, done = [], False
    while not done:
        a, _ = pol.predict(obs, deterministic=True)
        assert a.shape == (1,) and np.isfinite(a).all() and -1.0 <= a[0] <= 1.0
        actions.append(float(a[0]))
        obs, _, term, trunc, _ = env.step(a)
        done = term or trunc
    assert term and np.ptp(actions) > 0.1


@pytest.mark.parametrize("task_id", list(CASES))
def test_shipped_policy_first_steps_are_bit_identical(task_id):
    ref = json.loads(GOLDEN.read_text())["rollouts"][task_id]
    got = rollout(task_id)
    assert len(ref["action"]) == 200
    for key in ("action", "feed_mm_s", "reward", "cost"):
        assert got[key] == ref[key], (task_id, key, next(i for i, (a, b) in enumerate(zip(got[key], ref[key]))
                                                         if a != b))
