"""Feasibility as the env reports and enforces it (the info flag against a full pass at S_min,
``require_feasible``, random stock drawn feasible, the depth range), and the realistic task ids:
sensors only, feasible stock, the material scale under domain randomisation, one current task per
drive."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from millenv import params as P
from millenv.envs import REALISTIC_TASKS, RETIRED_KWARGS

#: the retired v0 task (2-3 mm, where F_Y reverses inside the feed range) and the current one
TRAD_V0, TRAD_V2 = "millenv/RoboticMilling-Traditional-Realistic-v0", "millenv/RoboticMilling-Traditional-Realistic-v2"
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.simulate import simulate_pass
from millenv.envs.config import override


# ------------------------------------------------------------------ feasibility
@pytest.mark.parametrize("depth_mm, feasible", [(0.5, True), (6.0, False)])
def test_feasible_flag_matches_a_full_pass_at_s_min(depth_mm, feasible):
    """A case built feasible (0.5 mm) and one built infeasible (6 mm, paper traditional drive):
    the probe's verdict, the env's info and a full 60 mm pass at S_min agree."""
    L = 60.0
    env = MillingFeedEnv("traditional", task={"depth_mm": depth_mm, "length_mm": L})
    _, info = env.reset(seed=0)
    assert info["feasible"] is feasible
    full = simulate_pass("traditional", env.feed_min, depth_mm, length_mm=L,
                         params=env.simulator.params, record=False,
                         admissible_deviation_um=env.admissible_um)
    assert (full.violation_time_s == 0.0) is feasible
    # the probe's peak is the steady cut's: within 10 % of the full pass's at a flat depth
    assert info["feasibility_peak_um"] == pytest.approx(full.peak_deviation_um, rel=0.10)


def test_require_feasible_names_depth_and_deviation():
    env = MillingFeedEnv("traditional", task={"depth_mm": 6.0, "length_mm": 30.0, "require_feasible": True})
    with pytest.raises(ValueError, match=r"depth 6 mm.*peak deviation there is \d+(\.\d+)? um against "
                                         r"delta_ADM = 180 um"):
        env.reset(seed=0)
    with pytest.raises(ValueError, match="require_feasible=True needs check_feasibility=True"):
        MillingFeedEnv("traditional", task={"require_feasible": True, "check_feasibility": False})


def test_random_generator_draws_only_feasible_work():
    # every draw of 0.3-1.5 mm stock is feasible at 0.5 mm/s; the env reports it
    env = MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": (0.3, 1.5), "length_mm": 40.0})
    for s in range(3):
        _, info = env.reset(seed=s)
        assert info["feasible"] is True and info["feasibility_peak_um"] <= env.admissible_um
        assert env.workpiece.depth_mm.min() >= 0.3 and env.workpiece.depth_mm.max() <= 1.5
    # a range where nothing is feasible: a clear error (require_feasible) or warning, never a hang
    # or a silent pass
    env = MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": (5.5, 6.0), "length_mm": 40.0, "require_feasible": True})
    with pytest.raises(ValueError, match="20 random workpieces in a row were infeasible"):
        env.reset(seed=0)
    env = MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": (5.5, 6.0), "length_mm": 40.0})
    with pytest.warns(UserWarning, match="20 random workpieces in a row were infeasible"):
        _, info = env.reset(seed=0)
    assert info["feasible"] is False and info["feasibility_peak_um"] > env.admissible_um


def test_unchecked_env_reports_none():
    _, info = MillingFeedEnv("traditional", task={"length_mm": 5.0, "check_feasibility": False}).reset(seed=0)
    assert info["feasible"] is None and np.isnan(info["feasibility_peak_um"])


@pytest.mark.parametrize("bad", [(-1.0, 2.0), (2.0, 1.0), (1.0, 7.0), "x"])
def test_depth_range_validated(bad):
    with pytest.raises(ValueError, match="depth_range_mm"):
        MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": bad})


# ------------------------------------------------------------------ the realistic ids
@pytest.mark.parametrize("env_id", list(REALISTIC_TASKS))
def test_realistic_ids_see_only_sensors(env_id):
    env = gym.make(env_id, task={"length_mm": 20.0})
    u = env.unwrapped
    names = u.obs_names
    assert u.physics == "realistic" and u.observation_mode == "sensors" and not u.force_sensor
    assert not any(n.startswith(("dev_", "violation", "force_y")) for n in names)
    assert "spindle_power" in names and "motor_torque_0" in names
    _, info = env.reset(seed=0)
    assert info["feasible"] is True
    lo, hi = REALISTIC_TASKS[env_id]["task"]["depth_range_mm"]
    assert lo <= u.workpiece.depth_mm.min() and u.workpiece.depth_mm.max() <= hi
    obs, *_ , info = env.step(np.array([0.5], np.float32))
    i = names.index("spindle_power")
    assert obs[i] == pytest.approx(info["spindle_power_w"] / u.base_params.process.spindle_power_w, rel=1e-5)
    assert 0.2 < obs[i] < 2.0          # a real cut's load, not a zero placeholder


def test_k_f_scale_scales_the_mechanistic_material():
    """domain_randomization's k_f_scale must change the realistic (mechanistic) plant: every
    force coefficient scales, and a harder material draws more spindle power and deflects more."""
    p = P.preset("realistic")
    ch = P.force_scale_changes(p, 1.15)
    m = p.process.mechanistic
    assert ch["process.mechanistic.ktc_n_mm2"] == pytest.approx(1.15 * m.ktc_n_mm2)
    assert ch["process.mechanistic.kte_n_mm"] == pytest.approx(1.15 * m.kte_n_mm)
    assert ch["process.empirical.k_f"] == pytest.approx(1.15 * p.process.empirical.k_f)
    res = {}
    for s in (0.85, 1.15):
        dr = {"k_f_scale": (s, s), "backlash_scale": (1, 1), "gear_stiffness_scale": (1, 1),
              "reach_offset_m": (0, 0)}
        env = gym.make("millenv/RoboticMilling-v0", **override(RETIRED_KWARGS[TRAD_V0], workpiece="flat"),
                       domain_randomization=dr)
        env.reset(seed=0)
        peak, power = 0.0, []
        for _ in range(60):
            _, _, _, _, info = env.step(np.zeros(1, np.float32))
            peak = max(peak, info["deviation_um"])
            power.append(info["spindle_power_w"])
        res[s] = (peak, float(np.mean(power[20:])))
        env.close()
    assert res[1.15][1] > 1.25 * res[0.85][1]
    assert res[1.15][0] > 1.05 * res[0.85][0]


def test_realistic_task_names_each_drives_current_task_once():
    """millenv.envs.realistic_task is the one lookup behind eval.compare's realistic suite and
    eval.predictability."""
    from millenv.envs import REALISTIC_TASK_IDS, REALISTIC_TASKS, realistic_task
    for drive, tid in REALISTIC_TASK_IDS.items():
        assert realistic_task(drive) is REALISTIC_TASKS[tid] and realistic_task(drive)["drive"] == drive
    assert realistic_task("traditional", TRAD_V2)["task"]["depth_range_mm"] == (3.0, 3.4)
    with pytest.raises(ValueError, match="retired: use 'millenv/RoboticMilling-Traditional-Realistic-v2'"):
        realistic_task("traditional", TRAD_V0)
    with pytest.raises(ValueError, match="drive"):
        realistic_task("hydraulic")
    with pytest.raises(ValueError, match="task_id"):
        realistic_task("dual", TRAD_V2)
    with pytest.raises(ValueError, match="task_id"):
        realistic_task("dual", "millenv/RoboticMilling-v0")
