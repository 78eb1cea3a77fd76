"""Every parameter carries a unit and a recognised source tag; models are never mutated."""

import dataclasses
import json
from importlib import resources

import pytest

from millenv import params, simulate_pass

TAGS = ("paper", "datasheet:", "assumed", "calibrated:eval.calibrate")


def test_every_leaf_has_unit_and_source():
    rows = list(params.describe(params.preset("paper")))
    assert len(rows) > 60
    for path, value, unit, source, note in rows:
        assert unit, path
        assert source.startswith(TAGS), (path, source)
        if source.startswith("datasheet:"):
            assert len(source) > len("datasheet:") + 3, path      # the datasheet is named


def test_calibrated_values_come_from_the_calibration_file():
    cal = json.loads(resources.files("millenv").joinpath("data/calibration_paper.json").read_text())
    assert cal["script"] == "eval.calibrate"
    p = params.preset("paper")
    assert p.cell.reach_mid_m == cal["values"]["reach_mid_m"]
    assert p.joints[0].dual.integral_time_s == cal["values"]["integral_time_s"]
    assert p.joints[0].gear.backlash_rad == pytest.approx(cal["values"]["backlash_arcmin"] * params.ARCMIN)
    tagged = {path for path, *_, src, _ in params.describe(p) if src == "calibrated:eval.calibrate"}
    assert "cell.reach_mid_m" in tagged and "process.empirical.k_f" in tagged
    for name, (lo, hi) in cal["bounds"].items():
        assert lo <= cal["values"][name] <= hi


def test_paper_values_are_the_papers():
    p = params.preset("paper")
    col, sh, el, _ = p.joints
    assert (col.gear.ratio, col.gear.stiffness_nm_per_rad, el.gear.stiffness_nm_per_rad) == (120, 4e5, 1.3e5)
    assert (col.motor.rated_torque_nm, el.motor.rated_torque_nm, sh.motor.rated_power_w) == (8.5, 4.6, 2670.0)
    assert (p.robot.shoulder_mass_kg, p.robot.elbow_mass_kg, p.robot.shoulder_length_m) == (38, 35, 0.68)
    c = p.cutter
    assert (c.teeth, c.diameter_m, c.helix_deg, c.flute_length_m, c.spindle_rpm) == (5, 6e-3, 20, 12e-3, 10000)
    assert p.process.width_m == 12e-3 and p.process.up_milling


def test_params_are_frozen_and_replace_copies():
    p = params.preset("paper")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.cell.reach_mid_m = 1.0
    q = params.replace(p, {"joints.*.gear.stiffness_nm_per_rad": 1e5, "joints.2.gear.ratio": 100.0})
    assert all(j.gear.stiffness_nm_per_rad == 1e5 for j in q.joints)
    assert q.joints[2].gear.ratio == 100.0 and p.joints[2].gear.ratio == 120.0


def test_a_run_does_not_mutate_params():
    p = params.preset("paper")
    before = repr(p)
    simulate_pass("dual", 3.0, 1.0, length_mm=2.0, params=p)
    assert repr(p) == before
