"""The task catalogue: every id listed, current ids clean, retired ids refused with their
replacement, learning tasks that carry their whole interface, and realistic tasks whose constraints
S_min can meet."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from millenv.envs import ENV_IDS, LEARNING_TASKS, REALISTIC_TASKS, RETIRED_IDS
from millenv.tasks import TASKS, check_task_id, current_ids, learning_ids, markdown_table

ROOT = Path(__file__).resolve().parents[2]


def test_catalogue_lists_every_registered_millenv_id_current_first():
    registered = {k for k in gym.registry if k.startswith("millenv/")}
    assert set(TASKS) == registered
    status = [t.status for t in TASKS.values()]
    assert status == sorted(status)                   # "current" < "retired": current ones first
    assert set(current_ids()) == set(ENV_IDS) and set(learning_ids()) == set(LEARNING_TASKS)
    for t in TASKS.values():
        if t.status == "retired":
            assert TASKS[t.replacement].status == "current"


@pytest.mark.parametrize("env_id", current_ids())
def test_current_ids_make_without_any_warning(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
    env.close()


@pytest.mark.parametrize("env_id", list(RETIRED_IDS))
def test_retired_ids_raise_naming_their_replacement(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)    # Gymnasium's own "out of date" note
        with pytest.raises(gym.error.DeprecatedEnv, match=RETIRED_IDS[env_id][0]):
            gym.make(env_id)


def test_learning_task_records_carry_the_whole_interface():
    for tid in learning_ids():
        t = TASKS[tid]
        env = gym.make(tid).unwrapped
        assert t.feed_range_mm_s == pytest.approx((env.feed_min, env.feed_max))
        assert t.admissible_deviation_um == pytest.approx(env.admissible_um)
        for k, v in t.kwargs.items():
            if k in ("drive", "action_mode", "observation_mode"):
                assert getattr(env, k) == v, k
        assert t.policy is not None


def test_the_cli_prints_the_table_and_the_readme_shows_it():
    out = subprocess.run([sys.executable, "-m", "millenv.tasks"], capture_output=True, text=True, check=True)
    assert out.stdout == markdown_table() and out.stderr == ""
    assert markdown_table() in (ROOT / "README.md").read_text()
    assert markdown_table() in (ROOT / "docs" / "tasks.md").read_text()


def test_check_task_id_refuses_unknown_and_retired_ids_listing_the_current_ones():
    with pytest.raises(ValueError, match="RoboticMilling-Traditional-MRR-v2"):
        check_task_id("millenv/RoboticMilling-Nope-v0")
    with pytest.raises(ValueError, match="retired: use 'millenv/RoboticMilling-Traditional-MRR-v2'"):
        check_task_id("millenv/RoboticMilling-Traditional-MRR-v1")
    assert check_task_id("millenv/RoboticMilling-v0").status == "current"


# ---- realistic tasks whose constraints can be met -----------------------------------------------


@pytest.mark.parametrize("task_id", list(REALISTIC_TASKS))
@pytest.mark.parametrize("where", ["lowest", "middle", "highest"])
def test_s_min_holds_every_cost_at_zero_on_flat_stock_across_the_depth_range(task_id, where):
    lo, hi = REALISTIC_TASKS[task_id]["task"]["depth_range_mm"]
    h = {"lowest": lo, "middle": 0.5 * (lo + hi), "highest": hi}[where]
    env = gym.make(task_id, task={"workpiece": "flat", "depth_mm": h, "length_mm": 30.0})
    _, info = env.reset(seed=0)
    assert info["feasible"] is True
    costs = []
    while True:
        _, _, te, tr, info = env.step(np.array([-1.0], dtype=np.float32))       # S_min
        costs.append(info["cost"])
        if te or tr:
            break
    assert te and not tr and max(costs) == 0.0
