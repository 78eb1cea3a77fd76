"""Junk and unphysical input to the simulator, the validators and ``params`` (each input below
once hung, ran out of memory, crashed with an exception that named nothing: OverflowError,
TypeError, AttributeError, NumPy's "truth value is ambiguous", a numba TypingError, LinAlgError,
or silently did the wrong thing) gets the correct behaviour or a ValueError naming the parameter,
its value and the allowed range, before any work starts.  The env's side:
``tests/envs/test_bad_input_errors.py``."""

from __future__ import annotations

import math
import re
import time
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest

from millenv import params as P
from millenv import simulate_pass
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.simulate import (MAX_PASS_STEPS, PassSimulator, check_pass_cost, check_table_cost,
                                  feed_table)
from millenv.sim.workpiece import Workpiece, random_profile
from millenv.validation import as_float_array, check_choice, check_int, check_number, check_pair, shown

SHORT = dict(task={"length_mm": 2.0, "check_feasibility": False})
#: "before any work starts": a refusal takes far less than building any table
FAST_S = 2.0


def _refused(fn, *patterns: str) -> str:
    """``fn()`` raises a ValueError quickly whose message contains every pattern (verbatim)."""
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as info:
        fn()
    assert time.perf_counter() - t0 < FAST_S
    msg = str(info.value)
    for pat in patterns:
        assert pat in msg, (pat, msg)
    return msg


# ------------------------------------------------------------------ 1. the workpiece is copied


def test_workpiece_holds_read_only_copies():
    x, h = np.array([0.0, 5.0]), np.array([0.5, 0.7])
    wp = Workpiece(x, h)
    h[:] = 1.2
    x[1] = 9.0
    assert wp.depth_mm.tolist() == [0.5, 0.7] and wp.x_mm.tolist() == [0.0, 5.0]
    with pytest.raises(ValueError, match="read-only"):
        wp.depth_mm[0] = 3.0
    # a simulator built on it sees what it was built with
    assert simulate_pass("dual", 3.0, wp, length_mm=2.0).depth_mm.size > 0


# ------------------------------------------------------------------ 2. any object, a ValueError
JUNK = [None, "", "abc", 1 + 1j, np.complex128(1 + 1j), np.array([1.0, 2.0]), np.array([2.0]), np.array([]),
        10**400, -10**400, 10**5000, object(), [1.0], {}, {"a": 1}, True, np.bool_(True), float("nan"),
        Decimal("1.5")]


@pytest.mark.parametrize("value", JUNK, ids=[type(v).__name__ for v in JUNK])
def test_check_number_refuses_any_non_number_naming_it(value):
    with pytest.raises(ValueError, match=r"^x must (be a number in|lie in) \[0, 1\], got "):
        check_number("x", value, 0, 1)


@pytest.mark.parametrize("value", [None, "3", 3.0, 10**5000, np.array([1, 2]), True, 1 + 0j, object()],
                         ids=["None", "str", "float", "int5001", "array", "bool", "complex", "object"])
def test_check_int_refuses_any_non_integer_naming_it(value):
    with pytest.raises(ValueError, match=r"^n must be an integer in \[0, 10\], got "):
        check_int("n", value, 0, 10)


def test_validators_accept_real_numbers_and_numeric_text():
    assert check_number("x", np.float32(0.5), 0, 1) == 0.5 and check_number("x", Fraction(1, 4), 0, 1) == 0.25
    assert check_number("x", "1e-4", 0, 1) == 1e-4 and check_number("x", np.array(0.5), 0, 1) == 0.5
    assert check_number("adm", math.inf, 0, math.inf, lo_open=True) == math.inf   # a closed infinite end
    with pytest.raises(ValueError, match=re.escape("adm must lie in (0, inf), got inf")):
        check_number("adm", math.inf, 0, math.inf, lo_open=True, hi_open=True)
    assert check_int("n", np.int64(3), 0, 10) == 3


def test_check_choice_is_robust_and_canonical():
    assert check_choice("flag", np.True_, (True, False)) is True
    for bad in (np.array([True, False]), {}, [1], object(), np.array(["a"])):
        with pytest.raises(ValueError, match=r"^flag must be one of \[True, False\], got "):
            check_choice("flag", bad, (True, False))


def test_check_pair_and_arrays():
    assert check_pair("r", (0.1, 0.2), 0, 1) == (0.1, 0.2)
    for bad in (5, "ab", (1,), (0.3, 0.2), (10**400, 1), (1 + 1j, 2), None):
        with pytest.raises(ValueError, match=r"^r( low| high)? must "):
            check_pair("r", bad, 0, 1)
    assert as_float_array("a", [1, 2]).tolist() == [1.0, 2.0]
    for bad in ([1 + 1j], np.array([1 + 1j]), [True], ["1"], [[1, 2], [3]], [10**400], {"a": 1}, object()):
        with pytest.raises(ValueError, match=r"^a must "):
            as_float_array("a", bad)


def test_shown_keeps_messages_short():
    assert "401 digits" in shown(10**400) and "5001 digits" in shown(-10**5000)
    assert len(shown(list(range(1000)))) <= 80 and "shape (1000,)" in shown(np.zeros(1000))


@pytest.mark.parametrize("call,name", [
    (lambda: simulate_pass("traditional", 10**400, 0.5, length_mm=2.0), "feed_mm_s"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=10**400), "length_mm"),
    (lambda: simulate_pass("traditional", [2.0, 10**400], 0.5, length_mm=2.0), "feed_mm_s"),
    (lambda: simulate_pass("traditional", np.array([2.0 + 1j, 3.0]), 0.5, length_mm=2.0), "feed_mm_s"),
    (lambda: simulate_pass("traditional", [2.0, 3.0], 0.5, length_mm=2.0, schedule_x_mm=[0, 10**400]),
     "schedule_x_mm"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, surface_mm=[0.0, 1j]), "surface_mm"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, admissible_deviation_um=None),
     "admissible_deviation_um"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, admissible_deviation_um=""),
     "admissible_deviation_um"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, external_force=5), "external_force"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, external_force={"force": 1}), "external_force"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, external_force={"force_n": [1j, 0, 0]}),
     "external_force['force_n']"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, external_force={"amplitude_n": None}),
     "external_force['amplitude_n']"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, force_model=["empirical"]), "force_model"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, start=np.array(["steady"])), "start"),
    (lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, record=np.array([True, False])), "record"),
    (lambda: simulate_pass(["dual"], 2.0, 0.5, length_mm=2.0), "drive"),
    (lambda: Workpiece.flat(0.5, 10**400), "length_mm"),
    (lambda: random_profile(np.random.default_rng(0), 10.0, (0.2, None)), "depth_range_mm"),
])
def test_simulator_inputs_of_any_type_raise_naming_them(call, name):
    _refused(call, name)


def test_replace_refuses_values_no_float_can_hold():
    _refused(lambda: P.replace(P.preset(), {"joints.0.motor.viscous_nms_per_rad": 10**400}),
             "joints.0.motor.viscous_nms_per_rad must lie in [0, ", "401 digits")
    _refused(lambda: P.replace(P.preset(), {"process.mechanistic.kac_n_mm2": -10**400}), "kac_n_mm2 must lie in")
    _refused(lambda: P.replace(P.preset(), [("cutter.teeth", 4)]), "changes must be a mapping")
    _refused(lambda: P.preset(np.array(["paper"])), "preset name must be one of")


# ------------------------------------------------------------------ 3. parameters that hung or crashed
@pytest.mark.parametrize("path,value,message", [
    ("cutter.diameter_m", 6.0, "cutter.diameter_m must lie in [0.001, 0.05] (physical range), got 6.0"),
    ("cutter.diameter_m", 640.0, "cutter.diameter_m must lie in [0.001, 0.05] (physical range), got 640.0"),
    ("cutter.teeth", 10**6, "cutter.teeth must be an integer in [1, 20] (physical range), got 1000000"),
    ("process.axial_slices", 10**5, "process.axial_slices must be an integer in [1, 200] (physical range)"),
    ("sim.dt_s", 1e-300, "sim.dt_s must lie in [1e-06, 0.001] (physical range), got 1e-300"),
    ("sim.record_dt_s", 1e30, "sim.record_dt_s must lie in [1e-06, 10] (physical range), got 1e+30"),
    ("robot.wrist_com_m", 2e8, "robot.wrist_com_m must lie in [0, 0.5] (physical range), got 200000000.0"),
    ("joints.*.gear.ratio", 1e-300, "joints.0.gear.ratio must lie in [1, 1000] (physical range)"),
    ("robot.elbow_length_m", 5.6e15, "robot.elbow_length_m must lie in [0.05, 5] (physical range)"),
])
def test_parameters_beyond_their_physical_range_are_refused(path, value, message):
    msg = _refused(lambda: P.replace(P.preset(), {path: value}), message)
    assert msg.split(": ", 1)[1]          # the range's reason, from the field's note


def test_physical_ranges_hold_the_presets_and_lie_inside_the_bounds():
    n = 0
    for name in P.PRESETS:
        p = P.preset(name)
        for node in (p.robot, p.cutter, p.process, p.sim, p.effects, *(j.gear for j in p.joints),
                     *(j.motor for j in p.joints), *(j.ctrl for j in p.joints), *(j.dual for j in p.joints)):
            for s in P._slots(type(node)):
                if s.physical is not None:
                    n += 1
                    v = getattr(node, s.name)
                    assert v in s.physical and v in s.bounds, (s.name, v)
                    assert s.physical.lo >= s.bounds.lo and s.physical.hi <= s.bounds.hi
                    assert "physical range:" in s.meta["note"]
    assert n > 40
    # the bounds themselves, and so their messages, are what they were
    teeth = next(s for s in P._slots(P.CutterParams) if s.name == "teeth")
    assert teeth.bounds.interval == "[1, inf)" and teeth.physical.interval == "[1, 20]"


def test_elbow_angle_outside_the_workspace_names_the_parameter_and_its_range():
    p = P.replace(P.preset(), {"cell.elbow_angle_mid_deg": 22.5})
    msg = _refused(lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, params=p),
                   "cell.elbow_angle_mid_deg = 22.5", "cell.elbow_angle_mid_deg must lie in (")
    lo, hi = map(float, re.search(r"must lie in \(([\d.]+), ([\d.]+)\) deg", msg).groups())
    assert 22.5 < lo < 45.0 < hi
    simulate_pass("traditional", 2.0, 0.5, length_mm=0.2, params=P.replace(p, {"cell.elbow_angle_mid_deg": lo + 0.01}))
    # the mid-path out of reach names every parameter it involves
    _refused(lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0,
                                   params=P.replace(P.preset(), {"robot.shoulder_offset_m": 1.5})),
             "cell.reach_mid_m = ", "robot.shoulder_offset_m = 1.5", "must lie in (")


@pytest.mark.parametrize("changes,names", [
    ({"cutter.teeth": 20}, ["cutter.teeth = 20", "process.axial_slices = 24", "radial_runout_m"]),
    ({"process.axial_slices": 200, "cutter.diameter_m": 0.05}, ["process.axial_slices = 200", "cutter.diameter_m"]),
])
def test_table_cost_is_checked_before_any_table_is_built(changes, names):
    p = P.replace(P.preset("realistic"), changes)
    _refused(lambda: check_table_cost(p), *names)
    _refused(lambda: PassSimulator("traditional", Workpiece.flat(0.5, 2.0), p, length_mm=2.0), *names)
    _refused(lambda: MillingFeedEnv(params=p, **SHORT), *names)
    check_table_cost(P.preset("realistic"))         # the presets are cheap
    check_table_cost(P.replace(P.preset("paper"), {"cutter.teeth": 20}))      # no runout: no runout table


def test_steps_and_record_are_checked_before_the_pass():
    p = P.replace(P.preset(), {"sim.dt_s": 1e-6})
    _refused(lambda: simulate_pass("traditional", 0.11, 0.5, length_mm=300.0, params=p),
             "sim.dt_s = 1e-06 s", "length_mm", "steps")
    q = P.replace(P.preset(), {"sim.record_dt_s": 1e-6})
    _refused(lambda: simulate_pass("traditional", 1.0, 0.5, length_mm=300.0, params=q),
             "sim.record_dt_s = 1e-06 s", "record=False")
    assert check_pass_cost(q, 300.0, feed_table(1.0, 300.0), record=False) == pytest.approx(315.1)
    # the slowest pass at the reference step stays allowed
    assert check_pass_cost(P.preset(), 300.0, feed_table(0.1 + 1e-9, 300.0)) / 5e-5 < MAX_PASS_STEPS


def test_a_plant_without_any_equilibrium_says_so():
    p = P.replace(P.preset(), {"joints.*.gear.stiffness_nm_per_rad": 100.0})
    _refused(lambda: simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, params=p),
             "no stable static equilibrium", "even at rest without a cut")

