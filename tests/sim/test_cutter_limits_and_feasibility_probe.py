"""The cutter's limits (the overload force from the fatigue stress, the feed range from the minimum
chip thickness and the chip load, the runout), a material scale that reuses the cached cutting
tables, and the feasibility probe (a deep spot, a depth step's transient, a process limit the
deviation misses)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from millenv import params as P
from millenv.envs import REALISTIC_TASKS
from millenv.sim.cutting import chip_load_m, cutter_overload_force_n, feed_range_mm_s, min_chip_thickness_m
from millenv.sim.feasibility import probe_feasibility
from millenv.sim.simulate import simulate_pass
from millenv.sim.workpiece import Workpiece


def test_overload_limit_is_the_fatigue_stress_at_the_root_section():
    p = P.preset("realistic")
    cu = p.cutter
    d, lever = cu.core_diameter_ratio * cu.diameter_m, cu.stickout_m - p.process.width_m / 2
    expected = 0.7 * 3.5e9 / 2 * math.pi * d**3 / 32 / lever           # sigma W / L
    assert cutter_overload_force_n(p) == pytest.approx(expected, rel=1e-12)
    assert cutter_overload_force_n(p) == pytest.approx(700.0, abs=0.5)


def test_feed_range_from_min_chip_thickness_and_chip_load():
    p = P.preset("realistic")
    lo, hi = feed_range_mm_s(p)
    assert min_chip_thickness_m(p) == pytest.approx(0.35 * 8e-6)
    assert chip_load_m(lo, p) == pytest.approx(min_chip_thickness_m(p))
    assert chip_load_m(hi, p) == pytest.approx(p.cutter.max_chip_load_m)
    assert lo == pytest.approx(2.3333, abs=1e-3) and hi == pytest.approx(33.333, abs=1e-3)
    with pytest.raises(ValueError, match="min_chip_ratio"):
        P.replace(p, {"cutter.min_chip_ratio": 1.5})


@pytest.mark.parametrize("tir", [-1e-6, 3.5e-3])
def test_runout_outside_zero_to_radius_is_refused(tir):
    with pytest.raises(ValueError, match=r"cutter\.radial_runout_m must lie in \[0, "):
        P.replace(P.preset("paper"), {"cutter.radial_runout_m": tir})


def test_runout_modulates_once_per_revolution_and_keeps_the_mean():
    """5 um TIR (realistic preset): zero-mean per-revolution table, teeth's increments sum to 0,
    the mean force unchanged within 1 %, the dual drive's ripple raised."""
    from millenv.sim.cutting import runout_offsets_m, runout_table
    p = P.preset("realistic")
    dr = runout_offsets_m(p)
    assert dr.shape == (5,) and abs(dr.sum()) < 1e-18 and np.abs(dr).max() > 2e-6
    tab = runout_table(p)
    assert tab.shape[1] == 5 * 96 and np.abs(tab[:, :, 1:].mean(axis=1)).max() < 1e-6 * np.abs(tab).max() + 1e-9
    off = P.replace(p, {"cutter.radial_runout_m": 0.0})
    a = simulate_pass("dual", 5.0, 2.5, length_mm=10.0, params=p, record=False)
    b = simulate_pass("dual", 5.0, 2.5, length_mm=10.0, params=off, record=False)
    assert a.force_y_mean_n == pytest.approx(b.force_y_mean_n, rel=0.01)
    assert a.dd_max_um > b.dd_max_um


def test_a_material_scale_shares_the_cached_cutting_tables():
    """A randomised material (all mechanistic coefficients times one factor) reuses the nominal
    table, scaled: equal to the table built from the scaled coefficients."""
    from millenv.sim.cutting import force_table, runout_table
    from millenv.sim.simulate import PassSimulator
    p = P.preset("realistic")
    q = P.replace(p, P.force_scale_changes(p, 1.15))
    wp = Workpiece.flat(2.0, 20.0)
    nominal = PassSimulator("traditional", wp, p, length_mm=20.0)
    scaled = PassSimulator("traditional", wp, q, length_mm=20.0)
    np.testing.assert_allclose(scaled.ftab, force_table(q), rtol=1e-12, atol=1e-9 * np.abs(scaled.ftab).max())
    np.testing.assert_allclose(scaled.rtab, runout_table(q), rtol=1e-12, atol=1e-9 * np.abs(scaled.rtab).max())
    assert not np.allclose(scaled.ftab, nominal.ftab)


def test_probe_finds_the_deep_spot():
    """A narrow deep band in shallow stock: the probe reports the band's depth as the worst."""
    x = np.array([0.0, 100.0, 100.2, 110.0, 110.2, 200.0])
    h = np.array([0.5, 0.5, 3.0, 3.0, 0.5, 0.5])
    rep = probe_feasibility("traditional", Workpiece(x, h), P.preset("paper"), feed_mm_s=0.5,
                            admissible_um=180.0)
    assert not rep.feasible
    # the worst probe is in the band: a steady cut at its depth, or the probe through its rising
    # edge, which starts up to 1 mm before it
    assert rep.depth_mm == pytest.approx(3.0) and 99.0 <= rep.x_mm <= 110.2
    assert "cannot be cut admissibly" in rep.message()


def test_probe_sees_a_depth_step_transient():
    """Dual drive, realistic task: a sudden 3 -> 4 mm step (over 0.2 mm) is infeasible at S_min
    through its transient although each depth alone is feasible; the probe through the step sees
    it, and a full pass at S_min agrees."""
    task = REALISTIC_TASKS["millenv/RoboticMilling-DualMotor-Realistic-v1"]
    L = 40.0
    step = Workpiece(np.array([0.0, 20.0, 20.2, L]), np.array([3.0, 3.0, 4.0, 4.0]))
    p = P.preset("realistic")
    kw = dict(feed_mm_s=task["action"]["feed_min_mm_s"], admissible_um=task["task"]["admissible_deviation_um"], length_mm=L)
    for h in (3.0, 4.0):
        assert probe_feasibility("dual", Workpiece.flat(h, L), p, **kw).feasible
    rep = probe_feasibility("dual", step, p, **kw)
    full = simulate_pass("dual", task["action"]["feed_min_mm_s"], step, length_mm=L, params=p, record=False,
                         admissible_deviation_um=task["task"]["admissible_deviation_um"])
    assert (full.violation_time_s == 0.0) is rep.feasible
    assert not rep.feasible and 19.0 <= rep.x_mm <= 20.2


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
