"""simulate_pass: outputs, metrics (eqs. 1, 10, 11), schedules, both drives' internals."""

import numpy as np
import pytest

from millenv import params, simulate_pass
from millenv.sim.metrics import d_indicator


@pytest.fixture(scope="module")
def trad():
    return simulate_pass("traditional", 3.0, 1.0, length_mm=30.0)


@pytest.fixture(scope="module")
def dual():
    return simulate_pass("dual", 3.0, 1.0, length_mm=30.0)


def test_result_arrays_and_metrics_consistent(trad):
    n = len(trad.time_s)
    assert n > 100
    for a in (trad.x_mm, trad.deviation_um, trad.force_y_n, trad.depth_mm, trad.feed_mm_s):
        assert a.shape == (n,) and np.all(np.isfinite(a))
    assert np.all(np.diff(trad.x_mm) > 0) and trad.x_mm[-1] == pytest.approx(30.0, abs=0.01)
    d, dd = d_indicator(trad.deviation_um, trad.time_s)       # from the decimated record
    assert d == pytest.approx(trad.d_um, rel=0.01)
    assert trad.peak_deviation_um == pytest.approx(trad.d_um + trad.dd_max_um)
    assert trad.mrr_mm3_s == pytest.approx(12.0 * 1.0 * 3.0, rel=1e-3)          # Q = B h S
    assert trad.stiffness_n_per_m == pytest.approx(abs(trad.force_y_mean_n) / (trad.d_um * 1e-6))
    assert trad.duration_s == pytest.approx(30.0 / 3.0, rel=1e-3)


def test_technological_spring_increases_depth_and_force(trad, dual):
    # traditional: the tool is pulled into the wall, so the actual depth exceeds h0
    assert np.mean(trad.depth_mm) == pytest.approx(1.0 + trad.mean_deviation_signed_um * 1e-3, rel=1e-3)
    assert trad.force_y_mean_n > 1.2 * dual.force_y_mean_n
    assert np.mean(dual.depth_mm) == pytest.approx(1.0 + dual.mean_deviation_signed_um * 1e-3, abs=1e-7)
    assert abs(dual.mean_deviation_signed_um) < 1.0


def test_dual_drive_exposes_both_motors_gears_and_preload(dual, trad):
    assert np.all(dual.preload_nm != 0) and np.all(trad.preload_nm == 0)
    # loader gear holds -preload; the primary carries load + preload (never crossing zero)
    np.testing.assert_allclose(dual.loader_gear_torque_nm.mean(axis=0), -dual.preload_nm, rtol=0.02)
    assert np.all(np.sign(dual.gear_torque_nm) == np.sign(dual.preload_nm))
    assert np.all(dual.loader_torque_nm != 0)
    assert np.all(trad.loader_gear_torque_nm == 0)
    # column torque: load = F_Y * reach (+ feed and axial force terms vanish for the column)
    reach = params.preset().cell.reach_mid_m + 0.1 - dual.x_mm * 1e-3
    load = dual.gear_torque_nm[:, 0] + dual.loader_gear_torque_nm[:, 0]
    # window means of F_Y still carry tooth-passing ripple; the link filters it: compare means
    assert np.mean(-load) == pytest.approx(np.mean(dual.force_y_n * reach), rel=2e-3)


def test_deviation_follows_reach_traditional(trad):
    # Y stiffness c/r^2 and play*r: the deviation shrinks as the tool approaches the base
    first = trad.deviation_um[trad.x_mm < 3].mean()
    last = trad.deviation_um[trad.x_mm > 27].mean()
    assert first > last > 0


def test_feed_schedule_array_and_callable_agree():
    a = simulate_pass("traditional", np.array([2.0, 4.0]), 0.5, length_mm=10.0, record=False)
    b = simulate_pass("traditional", lambda x: 2.0 + 0.2 * x, 0.5, length_mm=10.0, record=False)
    assert a.d_um == pytest.approx(b.d_um, rel=1e-3)
    c = simulate_pass("traditional", 2.0, 0.5, length_mm=10.0, record=False)
    assert a.duration_s < c.duration_s and a.d_um > c.d_um


def test_surface_deviation_changes_depth():
    r = simulate_pass("dual", 3.0, 0.5, length_mm=10.0, surface_mm=lambda x: 0.05 * x)
    assert r.depth_mm[-1] == pytest.approx(0.5 + 0.05 * 10.0, rel=0.01)


def test_mechanistic_model_runs_and_pushes_out():
    r = simulate_pass("traditional", 3.0, 0.5, length_mm=3.0, force_model="mechanistic")
    assert r.force_y_mean_n < 0 and r.mean_deviation_signed_um < 0
    assert np.all(np.isfinite(r.deviation_um))


def test_down_milling_selectable():
    p = params.replace(params.preset(), {"process.up_milling": False})
    down = simulate_pass("traditional", 3.0, 0.5, length_mm=3.0, force_model="mechanistic", params=p)
    up = simulate_pass("traditional", 3.0, 0.5, length_mm=3.0, force_model="mechanistic")
    assert np.isfinite(down.d_um) and np.isfinite(up.d_um)
    # compare the settled second half of the pass (the down-milling start transient has died out)
    su, sd = up.x_mm >= 1.5, down.x_mm >= 1.5
    fx_u, fx_d = up.force_x_n[su].mean(), down.force_x_n[sd].mean()
    fy_u, fy_d = up.force_y_n[su].mean(), down.force_y_n[sd].mean()
    dev_u, dev_d = up.deviation_um[su].mean(), down.deviation_um[sd].mean()
    # the engagement moves to the exit side: the feed-direction force changes sign (Altintas:
    # up-milling pulls against the feed, down-milling pushes with it), each clearly nonzero
    # (measured over x >= 1.5 mm: up +110 N, down -69 N)
    assert fx_u > 30.0 and fx_d < -30.0
    # at this small radial immersion (0.5 mm of a 6 mm cutter) the normal force pushes the tool
    # out of the wall in both, but more in down milling: its tangential force adds to the radial
    # one, in up milling it partly cancels it (measured: -72 N and -90 N, 1.26x; the deviation
    # -312 um and -358 um, 1.14x; d over the whole pass 313 and 353 um, 1.13x)
    assert fy_u < -20.0 and fy_d < -20.0 and abs(fy_d) > 1.12 * abs(fy_u)
    assert dev_u < 0 and dev_d < 0 and abs(dev_d) > 1.06 * abs(dev_u)
    assert down.mean_deviation_signed_um < 0 and down.d_um > 1.06 * up.d_um


@pytest.mark.parametrize("drive,feed,depth", [("traditional", 2.0, 0.5), ("traditional", 7.0, 1.5),
                                              ("dual", 2.0, 0.5), ("dual", 7.0, 1.5)])
def test_halving_the_step_changes_d_and_dd_max_below_1_percent(drive, feed, depth):
    p = params.preset()
    half = params.replace(p, {"sim.dt_s": p.sim.dt_s / 2})
    a = simulate_pass(drive, feed, depth, length_mm=40.0, params=p, record=False)
    b = simulate_pass(drive, feed, depth, length_mm=40.0, params=half, record=False)
    assert b.d_um == pytest.approx(a.d_um, rel=0.01)
    assert b.dd_max_um == pytest.approx(a.dd_max_um, rel=0.01)


def test_merged_interval_stats_equal_one_run():
    from millenv.sim import kernel as K
    from millenv.sim.simulate import PassSimulator, merge_stats
    from millenv.sim.workpiece import Workpiece
    groups = K.STATS_SUMMED + K.STATS_MAXIMA + K.STATS_MINIMA
    assert sorted(groups) == list(range(K.STATS_SIZE))
    sim = PassSimulator("traditional", Workpiece.flat(0.5), length_mm=5.0)
    feed = np.array([3e-3])
    chunk = 63 * K.MAT_REFRESH        # same M^-1 refresh phase in both runs: step-for-step equal
    sim.reset(3.0)
    whole = sim.new_stats()
    sim.advance(4 * chunk, feed, stats=whole)
    sim.reset(3.0)
    merged = sim.new_stats()
    for _ in range(4):
        part = sim.new_stats()
        sim.advance(chunk, feed, stats=part)
        merge_stats(merged, part)
    np.testing.assert_allclose(merged[list(K.STATS_MAXIMA + K.STATS_MINIMA)],
                               whole[list(K.STATS_MAXIMA + K.STATS_MINIMA)], rtol=0, atol=0)
    np.testing.assert_allclose(merged, whole, rtol=1e-12)      # sums: only the addition order differs
