"""millenv.params validates every leaf on preset() and replace(): one spec per field.

Each reproducer below once failed late and obscurely (a massless link from a NaN in the URDF,
a RuntimeWarning, a bare ZeroDivisionError from the kernel, an IndexError, a misleading
"diverged ... reduce sim.dt_s"); now each is a ValueError naming the path, value and range.
"""

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest

from millenv import params

P = params.preset("paper")


def _raises(changes, message):
    """``replace(P, changes)`` raises a ValueError whose text contains ``message`` verbatim."""
    with pytest.raises(ValueError, match=re.escape(message)):
        params.replace(P, changes)


# ------------------------------------------------------------------ the reproducers
@pytest.mark.parametrize("changes,message", [
    ({"robot.shoulder_mass_kg": float("nan")}, "robot.shoulder_mass_kg must lie in (0, inf), got nan"),
    ({"joints.*.motor.rotor_inertia_kgm2": -1}, "joints.0.motor.rotor_inertia_kgm2 must lie in (0, inf), got -1"),
    ({"joints.0.gear.ratio": -5.0}, "joints.0.gear.ratio must lie in (0, inf), got -5.0"),
    ({"cutter.teeth": 2.5}, "cutter.teeth must be an integer in [1, inf), got 2.5"),
    ({"effects.resolver_counts": -5}, "effects.resolver_counts must be an integer in [0, inf), got -5"),
    ({"cell.max_path_accel_m_s2": float("nan")}, "cell.max_path_accel_m_s2 must lie in (0, inf), got nan"),
])
def test_reproducers_name_path_value_and_range(changes, message):
    _raises(changes, message)


@pytest.mark.parametrize("path", [
    "joints.0.gear.ratio", "joints.3.motor.rotor_inertia_kgm2", "joints.1.ctrl.velocity_bandwidth_rad_s",
    "cutter.teeth", "cutter.diameter_m", "cutter.spindle_rpm", "sim.node_spacing_m",
    "joints.0.dual.integral_time_s", "joints.2.motor.peak_torque_nm",
])
def test_zeros_that_would_divide_by_zero_are_rejected(path):
    zero = 0 if path == "cutter.teeth" else 0.0
    _raises({path: zero}, f"{path} must ")
    _raises({path: zero}, "got 0")


def test_zero_counts_mean_an_ideal_sensor_and_stay_allowed():
    # simulate.py: ``2 pi / counts if counts > 0 else 0`` -> 0 counts = ideal, negative is nonsense
    q = params.replace(P, {"effects.resolver_counts": 0, "effects.encoder_counts": 0})
    assert (q.effects.resolver_counts, q.effects.encoder_counts) == (0, 0)
    _raises({"effects.encoder_counts": 2.5}, "effects.encoder_counts must be an integer in [0, inf), got 2.5")


def test_infinities_are_not_values():
    _raises({"cell.reach_mid_m": math.inf}, "cell.reach_mid_m must lie in (0, inf), got inf")
    _raises({"process.mechanistic.kac_n_mm2": -math.inf}, "must lie in (-inf, inf), got -inf")


def test_ranges_beyond_positivity():
    _raises({"joints.0.dual.preload_fraction": 1.5}, "joints.0.dual.preload_fraction must lie in [0, 1], got 1.5")
    _raises({"cutter.helix_deg": 90.0}, "cutter.helix_deg must lie in [0, 90), got 90.0")
    _raises({"sim.dt_s": 1e-2}, "sim.dt_s must lie in (0, 0.001], got 0.01")
    _raises({"process.empirical.sign": 0.5}, "process.empirical.sign must be one of [1.0, -1.0], got 0.5")
    _raises({"process.force_model": "fem"}, "process.force_model must be one of ['empirical', 'mechanistic']")
    assert params.replace(P, {"process.empirical.sign": -1.0}).process.empirical.sign == -1.0


# ------------------------------------------------------------------ types
@pytest.mark.parametrize("changes,message", [
    ({"robot.shoulder_mass_kg": "38"}, "robot.shoulder_mass_kg must be a number in (0, inf), got '38' (str)"),
    ({"robot.shoulder_mass_kg": None}, "robot.shoulder_mass_kg must be a number in (0, inf), got None"),
    ({"effects.current_loop_hz": True}, "effects.current_loop_hz must be a number in [0, inf), got True (bool)"),
    ({"cutter.teeth": True}, "cutter.teeth must be an integer in [1, inf), got True (bool)"),
    ({"cutter.teeth": 5.0}, "cutter.teeth must be an integer in [1, inf), got 5.0 (float)"),
    ({"effects.backlash": 1}, "effects.backlash must be a bool, got 1 (int)"),
    ({"process.force_model": 1}, "process.force_model must be a str, got 1 (int)"),
    ({"joints.0.motor.name": None}, "joints.0.motor.name must be a str"),
])
def test_replace_checks_types(changes, message):
    _raises(changes, message)


def test_numbers_of_other_real_types_are_accepted():
    q = params.replace(P, {"robot.shoulder_mass_kg": 38, "cell.reach_mid_m": np.float64(0.9),
                           "cutter.teeth": np.int64(4), "cell.path_length_m": np.float32(0.2)})
    assert q.robot.shoulder_mass_kg == 38 and q.cutter.teeth == 4


# ------------------------------------------------------------------ paths and structure
@pytest.mark.parametrize("path,message", [
    ("joints.9.gear.ratio", "unknown parameter path 'joints.9.gear.ratio': index '9' is not one of 0..3 or '*'"),
    ("joints.-1.gear.ratio", "unknown parameter path 'joints.-1.gear.ratio'"),
    ("joints.x.gear.ratio", "unknown parameter path 'joints.x.gear.ratio'"),
    ("joints.0.gear.no_such", "unknown parameter path 'joints.0.gear.no_such': GearParams has no field 'no_such'"),
    ("robot.no_such_field", "unknown parameter path 'robot.no_such_field'"),
    ("cell.reach_mid_m.x", "unknown parameter path 'cell.reach_mid_m.x'"),
    ("", "unknown parameter path ''"),
])
def test_unknown_paths_and_indices(path, message):
    _raises({path: 1.0}, message)


def test_non_string_path():
    _raises({1: 1.0}, "parameter paths must be dotted strings, got 1")


def test_joints_must_be_four():
    _raises({"joints": P.joints[:3]}, "joints must be a tuple of 4 JointParams, got a tuple of 3 items")
    _raises({"joints": list(P.joints)}, "joints must be a tuple of 4 JointParams, got a list of 4 items")
    _raises({"joints.2": P.cutter}, "joints.2 must be a JointParams, got a CutterParams")


def test_whole_parts_are_replaced_and_checked():
    q = params.replace(P, {"cutter": params.CutterParams(teeth=3), "joints.3": P.joints[2]})
    assert q.cutter.teeth == 3 and q.joints[3] == P.joints[2]
    _raises({"robot": P.cutter}, "robot must be a RobotParams, got a CutterParams")
    # a part built by hand (not through replace) is checked when it enters the tree
    _raises({"cutter": params.CutterParams(teeth=0)}, "cutter.teeth must be an integer in [1, inf), got 0")


def test_replace_on_a_part():
    c = params.replace(P.cutter, {"teeth": 4})
    assert c.teeth == 4
    with pytest.raises(ValueError, match=re.escape("teeth must be an integer in [1, inf), got 0")):
        params.replace(P.cutter, {"teeth": 0})


# ------------------------------------------------------------------ presets, validate, describe
@pytest.mark.parametrize("name", params.PRESETS)
def test_presets_and_effects_off_are_valid(name):
    p = params.preset(name)
    assert params.validate(p) is p
    params.validate(params.effects_off(p))


def test_validate_catches_a_tree_built_around_replace():
    bad = dataclasses.replace(P, cutter=dataclasses.replace(P.cutter, spindle_rpm=0.0))
    with pytest.raises(ValueError, match=re.escape("cutter.spindle_rpm must lie in (0, inf), got 0.0")):
        params.validate(bad)
    with pytest.raises(ValueError, match="parameter dataclass"):
        params.validate({"cutter": P.cutter})


def test_every_numeric_leaf_has_bounds_and_every_default_lies_in_them():
    rows = list(params.describe(P, with_bounds=True))
    assert len(rows) == len(list(params.describe(P)))
    for path, value, unit, source, note, allowed in rows:
        if isinstance(value, bool) or isinstance(value, str):
            assert allowed is None or value in allowed, path
        else:
            assert allowed is not None, path
            assert value in allowed, (path, value, allowed)
    teeth = dict((r[0], r[5]) for r in rows)["cutter.teeth"]
    assert teeth.integer and str(teeth) == "integers in [1, inf)" and teeth.interval == "[1, inf)"


def test_describe_keeps_its_five_tuples():
    assert all(len(r) == 5 for r in params.describe(P))


def test_a_numeric_field_without_bounds_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Unbounded:
        x: float = params._p(1.0, "m", "assumed")

    with pytest.raises(TypeError, match="needs bounds"):
        params.validate(Unbounded())


def test_bounds_notation():
    b = params.Bounds.parse("(0, 1e-3]")
    assert (b.lo, b.hi, b.lo_open, b.hi_open) == (0.0, 1e-3, True, False)
    assert 1e-3 in b and 0.0 not in b and math.nan not in b
    assert str(b) == "(0, 0.001]" and repr(b) == "Bounds('(0, 0.001]')"
    assert math.inf not in params.Bounds.parse("[0, inf]")        # an infinite end is open
    for bad in ("0, 1", "(0; 1)", "(1, 0)", "(1, 1]", "(a, 1)"):
        with pytest.raises(ValueError, match="bounds"):
            params.Bounds.parse(bad)


# ------------------------------------------------------------------ what the project uses stays valid
def test_values_used_by_calibration_randomisation_and_reproduction_stay_valid():
    from eval import calibrate, reproduce

    for name in params.PRESETS:
        base = params.preset(name)
        for i in (1, 2):                          # the calibration box's corners
            params.replace(base, calibrate.overrides({k: v[i] for k, v in calibrate.FREE.items()}))
        for cfg in reproduce.EFFECTS.values():
            params.replace(base, cfg)
        # the env's hard domain-randomisation limits (MillingFeedEnv._check_dr)
        for kf, bl, gs, dr in itertools.product((0.1, 10.0), (0.0, 10.0), (0.1, 10.0), (-0.2, 0.2)):
            ch = {"process.empirical.k_f": base.process.empirical.k_f * kf,
                  "cell.reach_mid_m": base.cell.reach_mid_m + dr}
            for j, jp in enumerate(base.joints):
                ch[f"joints.{j}.gear.backlash_rad"] = jp.gear.backlash_rad * bl
                ch[f"joints.{j}.gear.stiffness_nm_per_rad"] = jp.gear.stiffness_nm_per_rad * gs
            params.replace(base, ch)


def test_simulator_validates_a_hand_built_parameter_set():
    import dataclasses

    import pytest

    from millenv import params as P
    from millenv.sim.simulate import PassSimulator
    from millenv.sim.workpiece import Workpiece
    p = P.preset("paper")
    bad = dataclasses.replace(p, robot=dataclasses.replace(p.robot, shoulder_mass_kg=float("nan")))
    with pytest.raises(ValueError, match="robot.shoulder_mass_kg"):
        PassSimulator("traditional", Workpiece.flat(0.5, 10.0), bad, length_mm=10.0)
