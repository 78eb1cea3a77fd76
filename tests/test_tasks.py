"""The task catalogue: every id listed, current ids clean, retired ids refused with their
replacement, one shipped policy per learning task that runs as shipped, and realistic tasks
whose constraints S_min can meet."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from millenv import params as P
from millenv.envs import ENV_IDS, LEARNING_TASKS, REALISTIC_TASKS, RETIRED_IDS
from millenv.sim.cutting import cutter_overload_force_n
from millenv.sim.feasibility import probe_feasibility
from millenv.sim.workpiece import Workpiece
from millenv.tasks import TASKS, check_task_id, current_ids, learning_ids, markdown_table

ROOT = Path(__file__).resolve().parents[1]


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


# ---- shipped policies ---------------------------------------------------------------------------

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


# ---- realistic tasks whose constraints can be met -----------------------------------------------

def test_overload_limit_is_the_fatigue_stress_at_the_root_section():
    p = P.preset("realistic")
    cu = p.cutter
    d, lever = cu.core_diameter_ratio * cu.diameter_m, cu.stickout_m - p.process.width_m / 2
    expected = 0.7 * 3.5e9 / 2 * math.pi * d**3 / 32 / lever           # sigma W / L
    assert cutter_overload_force_n(p) == pytest.approx(expected, rel=1e-12)
    assert cutter_overload_force_n(p) == pytest.approx(700.0, abs=0.5)


def test_feasibility_probe_flags_a_process_limit_the_deviation_misses():
    """With the old static limit (1 GPa, 571 N) a 3.4 mm cut exceeds the tool force at S_min while
    its deviation is admissible: the probe must call it infeasible and say why."""
    task = REALISTIC_TASKS["millenv/RoboticMilling-Traditional-Realistic-v2"]
    wp = Workpiece.flat(3.4, 20.0)
    kw = dict(feed_mm_s=task["action"]["feed_min_mm_s"], admissible_um=task["task"]["admissible_deviation_um"], length_mm=20.0,
              n_segments=1)
    ok = probe_feasibility("traditional", wp, P.preset("realistic"), **kw)
    weak = probe_feasibility("traditional", wp, P.replace(P.preset("realistic"), {"cutter.allowed_stress_pa": 1.0e9}),
                             **kw)
    assert ok.feasible and ok.exceeded == ()
    assert weak.peak_deviation_um == pytest.approx(ok.peak_deviation_um) and weak.peak_deviation_um < 500
    assert not weak.feasible and weak.exceeded == ("tool_force",) and "tool_force" in weak.message()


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
