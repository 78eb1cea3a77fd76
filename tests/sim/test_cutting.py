"""Force models against analytic results."""

import math

import numpy as np
import pytest

from millenv import params
from millenv.sim import kernel as K
from millenv.sim.cutting import empirical_mean_force, mechanistic_forces, ripple_table

P = params.preset("paper")


def test_mechanistic_mean_force_matches_altintas_closed_form():
    """Zero helix: the mean force over a revolution has Altintas' closed form."""
    p = params.replace(P, {"cutter.helix_deg": 0.0})
    me = p.process.mechanistic
    R = p.cutter.diameter_m / 2
    depth_mm, feed = 1.0, 5.0
    z = p.cutter.teeth
    c = feed * 1e-3 / (z * p.cutter.spindle_rpm / 60) * 1e3        # feed per tooth, mm
    a = p.process.width_m * 1e3                                   # axial depth, mm
    st, ex = 0.0, math.acos(1 - depth_mm / (R * 1e3))
    phis = np.linspace(0, 2 * math.pi, 20000, endpoint=False)
    f = mechanistic_forces(phis, depth_mm, feed, p).mean(axis=0)
    # Altintas, Manufacturing Automation, eq. (2.33): mean Fx, Fy per revolution
    k = z * a / (2 * math.pi)
    def fx(p_):
        return (c / 4 * (me.ktc_n_mm2 * math.cos(2 * p_) - me.krc_n_mm2 * (2 * p_ - math.sin(2 * p_)))
                + (-me.kte_n_mm * math.sin(p_) + me.kre_n_mm * math.cos(p_)))
    def fy(p_):
        return (c / 4 * (me.ktc_n_mm2 * (2 * p_ - math.sin(2 * p_)) + me.krc_n_mm2 * math.cos(2 * p_))
                - (me.kte_n_mm * math.cos(p_) + me.kre_n_mm * math.sin(p_)))
    assert f[0] == pytest.approx(k * (fx(ex) - fx(st)), rel=2e-3)
    assert f[1] == pytest.approx(k * (fy(ex) - fy(st)), rel=2e-3)


def test_mechanistic_edge_forces_push_tool_out_in_up_milling():
    # at the paper's tiny feed per tooth, edge forces dominate: the tool is pushed away
    f = mechanistic_forces(np.linspace(0, 2 * math.pi, 400), 0.5, 2.0, P).mean(axis=0)
    assert f[1] < 0


def test_chip_area_mean_is_analytic():
    R, z, w = 3e-3, 5, 12e-3
    for ae in (0.5e-3, 1.5e-3):
        phis = np.linspace(0, 2 * math.pi, 4000, endpoint=False)
        a = np.mean([K.chip_area(p, ae, R, z, math.tan(math.radians(20)), w, 200, 1.0) for p in phis])
        assert a == pytest.approx(z * w * (ae / R) / (2 * math.pi), rel=2e-3)


def test_ripple_table_rows_have_unit_mean_and_real_ripple():
    tab = ripple_table(P)
    np.testing.assert_allclose(tab.mean(axis=1), 1.0, atol=1e-9)
    row = tab[int(round(0.5e-3 / 5e-5))]
    assert row.max() - row.min() > 0.1        # 5 flutes, 20 deg helix, 12 mm: ripple remains


def test_empirical_law_is_eq2():
    em = P.process.empirical
    f = empirical_mean_force(1.2, 4.0, P)
    assert f == pytest.approx(em.k_f * 12.0 ** em.n1 * 1.2 ** em.n2 * 4.0 ** em.n3)
    assert empirical_mean_force(1.5, 7.0, P) > empirical_mean_force(0.5, 2.0, P) > 0


def test_compiled_force_table_loops_are_bit_identical_to_the_per_angle_calls():
    """The row functions the force table uses give exactly the per-angle values of
    :func:`~millenv.sim.kernel.chip_area` / :func:`~millenv.sim.kernel.mechanistic_force`."""
    import math

    from millenv import params as P
    from millenv.sim import kernel as K
    from millenv.sim.cutting import force_array
    for preset in ("paper", "realistic"):
        p = P.preset(preset)
        cu, pr = p.cutter, p.process
        R, tanb, nsl = cu.diameter_m / 2, math.tan(math.radians(cu.helix_deg)), 4 * pr.axial_slices
        up = 1.0 if pr.up_milling else -1.0
        phis = np.arange(768) * (2 * math.pi / cu.teeth) / 768
        depths = np.array([0.0, 5e-5, 0.5e-3, 1.55e-3, 3e-3, cu.diameter_m])
        rows = K.chip_area_rows(phis, depths, R, int(cu.teeth), tanb, pr.width_m, nsl, up)
        fp = force_array(p, "mechanistic")
        for i, h in enumerate(depths):
            ref = np.array([K.chip_area(x, h, R, cu.teeth, tanb, pr.width_m, nsl, up) for x in phis])
            assert np.array_equal(rows[i], ref), (preset, h)
            for fz in (0.0, 1.0):
                ref = np.array([K.mechanistic_force(x, h, fz, fp) for x in phis])
                assert np.array_equal(K.mechanistic_force_row(phis, float(h), fz, fp), ref), (preset, h, fz)
