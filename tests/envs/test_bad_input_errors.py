"""Bad input to the env gets a ValueError naming the kwarg, its value and the allowed range, before
any work starts (or the correct behaviour: the caller's workpiece arrays are copied, a step given by
hand is honoured): kwargs and actions of any type, reset options, unknown presets, domain
randomisation ranges and a hand-built parameter tree."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from millenv import params as P
from millenv.envs import resolve_params
from millenv.envs.milling_feed import DR_LIMITS, MillingFeedEnv
from millenv.envs.config import override
from tests.sim.test_junk_and_unphysical_inputs_are_refused import SHORT, _refused


def test_env_copies_the_callers_workpiece_arrays():
    x, h = np.array([0.0, 5.0]), np.array([0.5, 0.5])
    env = MillingFeedEnv(**override(SHORT, workpiece={"x_mm": x, "depth_mm": h}))
    env.reset(seed=0)
    obs0, _, _, _, info0 = env.step(np.array([0.0], np.float32))
    h[:] = 1.2                              # the caller reuses its array
    env.reset(seed=0)
    obs1, _, _, _, info1 = env.step(np.array([0.0], np.float32))
    depth = env.obs_names.index("depth_at_tool_mm")
    assert obs1[depth] == obs0[depth] == np.float32(0.5)
    assert info1["force_y_n"] == info0["force_y_n"]      # the same cut, bit for bit
    assert env.workpiece.depth_mm[0] == 0.5


@pytest.mark.parametrize("kw,name", [
    (dict(task={"length_mm": 10**400}), "length_mm"),
    (dict(action={"feed_min_mm_s": 1 + 1j}), "feed_min_mm_s"),
    (dict(task={"depth_mm": None}), "depth_mm"),
    (dict(observation={"force_sensor": np.array([True, False])}), "force_sensor"),
    (dict(task={"check_feasibility": np.array([True])}), "check_feasibility"),
    (dict(task={"depth_range_mm": (10**400, 1.0)}), "depth_range_mm"),
    (dict(task={"depth_range_mm": "ab"}), "depth_range_mm"),
    (dict(domain_randomization={"k_f_scale": (10**400, 1)}), "k_f_scale"),
    (dict(domain_randomization=np.array([1])), "domain_randomization"),
    (dict(observation={"preview_points": 10**5000}), "preview_points"),
    (dict(drive=["traditional"]), "drive"),
    (dict(task={"workpiece": {"x_mm": [0, 10**400], "depth_mm": [0.5, 0.5]}}), "workpiece"),
    (dict(task={"workpiece": {"x_mm": [0.0, 2.0], "depth_mm": [0.5 + 1j, 0.5]}}), "workpiece"),
])
def test_env_kwargs_of_any_type_raise_naming_the_kwarg(kw, name):
    _refused(lambda: MillingFeedEnv(**kw), name)


@pytest.mark.parametrize("action", [{"a": 1}, 1 + 1j, object(), np.array([0.5 + 1j]), "0.5", None,
                                    np.array([True]), [10**400]])
def test_step_refuses_any_non_number_action_naming_it(action):
    env = MillingFeedEnv(**SHORT)
    env.reset(seed=0)
    _refused(lambda: env.step(action), "action")
    # the env is still usable
    env.step(np.array([0.0], np.float32))


def test_reset_options_must_be_a_dict():
    env = MillingFeedEnv(**SHORT)
    _refused(lambda: env.reset(options=5), "reset options")


def test_gym_make_with_an_unknown_preset_says_so():
    msg = _refused(lambda: gym.make("millenv/RoboticMilling-v0", params="x", physics="paper"),
                   "params 'x' is not a preset", "['paper', 'realistic']")
    assert "physics must be" not in msg
    _refused(lambda: gym.make("millenv/RoboticMilling-v0", params={"preset": "x"}),
             "params['preset'] 'x' is not a preset")
    _refused(lambda: resolve_params("x"), "params 'x' is not a preset")
    _refused(lambda: resolve_params({"": 0}), "params: unknown parameter path ''")
    # a preset that differs from physics is still the error it was
    _refused(lambda: gym.make("millenv/RoboticMilling-v0", params="realistic", physics="paper"),
             "physics must be 'realistic'")


@pytest.mark.parametrize("key,value", [("gear_stiffness_scale", (0.1, 0.1)), ("k_f_scale", (10.0, 10.0)),
                                       ("backlash_scale", (0.0, 10.0)), ("reach_offset_m", (-0.3, 0.0))])
def test_domain_randomisation_ranges_are_bounded_physically(key, value):
    lo, hi = DR_LIMITS[key]
    _refused(lambda: MillingFeedEnv(domain_randomization={key: value}, **SHORT),
             f"domain_randomization['{key}']", f"[{lo}, {hi}]")
    env = MillingFeedEnv(domain_randomization={key: (lo, hi)}, **SHORT)
    env.reset(seed=0)


def test_randomised_reach_must_keep_the_pass_in_the_workspace():
    p = P.replace(P.preset(), {"cell.elbow_angle_mid_deg": 35.0})
    MillingFeedEnv(params=p, **SHORT)
    _refused(lambda: MillingFeedEnv(params=p, domain_randomization={"reach_offset_m": (0.0, 0.2)}, **SHORT),
             "cell.elbow_angle_mid_deg", "domain_randomization at its ranges' high ends", "reach_offset_m = 0.2")
    # a randomised parameter beyond its physical range, too
    q = P.replace(P.preset(), {"joints.*.gear.backlash_rad": 0.05})
    _refused(lambda: MillingFeedEnv(params=q, domain_randomization={"backlash_scale": (1.0, 3.0)}, **SHORT),
             "backlash_rad must lie in [0, 0.1] (physical range)", "backlash_scale = 3")


def test_the_users_own_step_is_honoured():
    p = P.replace(P.preset(), {"sim.dt_s": 1e-4})
    env = MillingFeedEnv(params=p, **SHORT)
    assert env.base_params.sim.dt_s == 1e-4 and env.fidelity == "reference"
    assert MillingFeedEnv(params={"sim.dt_s": 1e-4}, **SHORT).base_params.sim.dt_s == 1e-4
    _refused(lambda: MillingFeedEnv(params=p, fidelity="fast", **SHORT), "fidelity='fast'", "sim.dt_s = 0.0001")
    # the fast step given by hand is the fast fidelity; the presets' step is still replaced
    assert MillingFeedEnv(params=P.replace(P.preset(), {"sim.dt_s": 2e-4}), **SHORT).fidelity == "fast"
    assert MillingFeedEnv(params=P.preset(), **SHORT).base_params.sim.dt_s == 2e-4
    assert MillingFeedEnv(params=P.preset(), fidelity="reference", **SHORT).base_params.sim.dt_s == 5e-5


def test_a_hand_built_params_tree_is_checked_at_construction():
    import dataclasses
    p = P.preset()
    bad = dataclasses.replace(p, cutter=dataclasses.replace(p.cutter, teeth=10**6))
    _refused(lambda: MillingFeedEnv(params=bad, **SHORT), "cutter.teeth must be an integer in [1, 20]")
