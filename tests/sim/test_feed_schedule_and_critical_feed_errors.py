"""The simulator's feed schedules, workpieces and high feeds: inputs that would be mangled silently
(a callable returning arrays, a schedule or workpiece that does not cover the pass) are refused,
feeds in the documented range never raise OverflowError, and past the critical feed the start is
a clear ValueError and a rising schedule a loud divergence."""

from __future__ import annotations

import math

import numpy as np
import pytest

import millenv  # noqa: F401  (registers the env ids)
from millenv import SimulationDivergedError, params, simulate_pass
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.cutting import empirical_mean_force
from millenv.sim.simulate import FEED_RANGE_MM_S, PassSimulator, feed_table
from millenv.sim.workpiece import Workpiece


# ---------------------------------------------------------------------------- 1. simulator inputs
def test_feed_callable_returning_an_array_is_refused():
    # it used to run on a table twice the length (the pairs flattened into it)
    with pytest.raises(ValueError, match=r"feed_mm_s callable must return one number per x_mm, got shape \(2,\)"):
        simulate_pass("traditional", lambda x: np.array([2.0, 3.0]), 0.5, length_mm=2.0)
    with pytest.raises(ValueError, match="surface_mm callable must return one number"):
        simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, surface_mm=lambda x: np.zeros(2))
    with pytest.raises(ValueError, match="feed_mm_s callable must return numbers"):
        feed_table(lambda x: "fast", 2.0)


def test_schedule_x_mm_must_be_finite():
    with pytest.raises(ValueError, match=r"schedule_x_mm must be finite, got \[0.0, inf\]"):
        simulate_pass("traditional", np.array([2.0, 3.0]), 0.5, length_mm=2.0, schedule_x_mm=[0.0, math.inf])


def test_schedule_must_cover_the_pass_longer_is_fine():
    with pytest.raises(ValueError, match=r"schedule_x_mm covers \[0, 1\] mm but the pass runs over \[0, 2\] mm"):
        simulate_pass("traditional", np.array([2.0, 3.0]), 0.5, length_mm=2.0, schedule_x_mm=[0.0, 1.0])
    with pytest.raises(ValueError, match=r"schedule_x_mm covers \[0.5, 2\] mm"):
        feed_table(np.array([2.0, 3.0]), 2.0, [0.5, 2.0])
    # a schedule beyond the pass is sampled on [0, L]: x = -1..5 mm, 2 -> 3 mm/s
    tab = feed_table(np.array([2.0, 3.0]), 2.0, [-1.0, 5.0])
    assert tab[0] * 1e3 == pytest.approx(2.0 + 1.0 / 6.0)
    # schedule_x_mm with a scalar or callable feed would be ignored: refused
    with pytest.raises(ValueError, match="schedule_x_mm applies to an array feed_mm_s only"):
        feed_table(2.0, 2.0, [0.0, 2.0])
    with pytest.raises(ValueError, match="schedule_x_mm applies to an array feed_mm_s only"):
        feed_table(lambda x: 2.0, 2.0, [0.0, 2.0])


def test_workpiece_must_cover_the_pass_longer_is_fine():
    short = Workpiece.flat(0.5, 1.0)
    with pytest.raises(ValueError, match=r"workpiece \(depth_mm\) covers x_mm in \[0, 1\] mm but the pass is 2 mm"):
        simulate_pass("traditional", 2.0, short, length_mm=2.0)
    with pytest.raises(ValueError, match=r"workpiece covers x_mm in \[0, 1\] mm but the pass is 2 mm"):
        PassSimulator("traditional", short, length_mm=2.0)
    with pytest.raises(ValueError, match=r"workpiece covers x_mm in \[0, 5\] mm but the pass is 10 mm"):
        MillingFeedEnv(task={"length_mm": 10.0, "workpiece": {"x_mm": [0.0, 5.0], "depth_mm": [0.5, 0.5]}})
    env = MillingFeedEnv(task={"length_mm": 10.0})
    with pytest.raises(ValueError, match=r"options\['workpiece'\] covers x_mm in \[0, 5\] mm"):
        env.reset(options={"workpiece": Workpiece.flat(0.5, 5.0)})
    # covering more than the pass is fine (Workpiece.flat's default and the 300 mm maximum)
    r = simulate_pass("traditional", 2.0, Workpiece.flat(0.5, 300.0), length_mm=2.0, record=False)
    assert r.d_um == simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, record=False).d_um
    PassSimulator("traditional", Workpiece.flat(0.5), length_mm=5.0)


def test_scalar_and_scheduled_feeds_share_one_range():
    lo, hi = FEED_RANGE_MM_S
    for feed in (lo, np.array([lo, 2.0]), lambda x: lo):        # 0.1 mm/s: refused in every form
        with pytest.raises(ValueError, match=r"feed_mm_s.*\(0.1, 100.0\]"):
            feed_table(feed, 2.0)
    above = np.nextafter(lo, 1.0)
    for feed in (above, np.array([above, hi]), lambda x: hi):   # (0.1, 100]: accepted in every form
        assert feed_table(feed, 2.0)[0] > 0
    with pytest.raises(ValueError, match=r"feed_mm_s.*\(0.1, 100.0\]"):
        feed_table(np.array([2.0, np.nextafter(hi, 200.0)]), 2.0)


def test_zero_depth_stiffness_is_nan_not_inf():
    r = simulate_pass("traditional", 2.0, Workpiece.flat(0.0, 300.0), length_mm=2.0, record=False)
    assert r.d_um == 0.0 and r.force_y_mean_n == 0.0
    assert math.isnan(r.stiffness_n_per_m)        # undefined (0 N / 0 m), not "infinitely stiff"


# ---------------------------------------------------------------------------- 2. high feeds
def test_feed_past_the_critical_feed_is_a_clear_value_error():
    # used to raise OverflowError (34, 'Numerical result out of range') from the start's fixed point
    with pytest.raises(ValueError, match=r"feed_mm_s = 50 mm/s has no stable static equilibrium") as e:
        simulate_pass("traditional", 50.0, 0.5, length_mm=10.0)
    crit = float(str(e.value).split("above about ")[1].split(" mm/s")[0])
    assert 38.0 < crit < 41.0                              # the message's critical feed ...
    r = simulate_pass("traditional", crit - 1.0, 0.5, length_mm=10.0, record=False)   # ... is real
    assert math.isfinite(r.d_um) and r.d_um > 1000.0      # runs, with a mm-size pull-in
    for feed in (40.0, 70.0, 100.0):
        with pytest.raises(ValueError, match="no stable static equilibrium"):
            simulate_pass("traditional", feed, 0.5, length_mm=10.0)


@pytest.mark.parametrize("depth,feed", [(1.5, 40.0), (1.5, 33.3), (1.0, 35.0)])
def test_start_without_equilibrium_is_refused_not_a_nan_state(depth, feed):
    # past the critical feed (1.5 mm: 31.8 mm/s, 1 mm: 34.7 mm/s) the start used to be the 60th
    # fixed-point iterate, silently: a non-finite state at 1.5 mm / 40 mm/s, a state that is no
    # equilibrium at all in the other two
    sim = PassSimulator("traditional", Workpiece.flat(depth, 300.0), length_mm=10.0)
    state = sim.state.copy()
    with pytest.raises(ValueError, match=rf"feed_mm_s = {feed:g} mm/s has no stable static equilibrium.*"
                                         rf"depth {depth:g} mm"):
        sim.reset(feed)
    assert np.array_equal(sim.state, state)          # nothing half-reset
    sim.reset(30.0)                                  # below the critical feed: a finite start
    assert np.all(np.isfinite(sim.state))


def test_dual_drive_runs_the_whole_feed_range():
    for depth in (0.5, 6.0):
        r = simulate_pass("dual", FEED_RANGE_MM_S[1], depth, length_mm=5.0, record=False)
        assert math.isfinite(r.d_um)


def test_schedule_rising_past_the_critical_feed_diverges_loudly():
    with pytest.raises(SimulationDivergedError, match="diverged"):
        simulate_pass("traditional", np.array([2.0, 100.0]), 0.5, length_mm=10.0, record=False)


def test_empirical_force_overflow_gives_inf_not_overflow_error():
    p = params.preset()
    assert empirical_mean_force(1e300, 50.0, p) == math.inf

