"""The CNC interpolator's feed ramp (``feed_ramp_s``) and ZV shaper (``feed_zv_period_s``,
``feed_zv_damping``) in the simulator: the structure's dominant mode, a ramp of one mode period
that does not ring it, the ramp's shape, the shaper's, and bad settings refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.params import preset
from millenv.sim.linear import LinearModel
from millenv.sim.simulate import PassSimulator
from millenv.sim.workpiece import Workpiece


@pytest.fixture(scope="module")
def mode_hz() -> float:
    return LinearModel("traditional").dominant_mode_hz()


def test_dominant_mode_is_the_compliance_peak(mode_hz):
    lm = LinearModel("traditional")
    fs = np.linspace(5.0, 40.0, 3501)                 # 0.01 Hz grid
    mags = [abs(lm.compliance_y(2 * np.pi * f)) for f in fs]
    assert mode_hz == pytest.approx(fs[int(np.argmax(mags))], abs=0.02)
    # a resonance, not a plateau: the peak stands well above the static compliance
    assert max(mags) > 3.0 * abs(lm.compliance_y(0.0))
    assert 12.0 < mode_hz < 15.0
    with pytest.raises(ValueError, match="f_lo_hz"):
        lm.dominant_mode_hz(10.0, 5.0)


def _peaks(feeds, ramp_s, depth_mm=0.9, zv=(0.0, 0.0)):
    p = preset("paper")
    sim = PassSimulator("traditional", Workpiece.flat(depth_mm), p, length_mm=200.0, feed_ramp_s=ramp_s,
                        feed_zv_period_s=zv[0], feed_zv_damping=zv[1])
    sim.reset(feeds[0], s0_mm=60.0)
    n = int(round(0.05 / sim.dt))
    return np.array([sim.run_interval(n, f).peak_abs_deviation_m * 1e6 for f in feeds])


def test_a_ramp_of_one_mode_period_does_not_ring_the_structure(mode_hz):
    feeds = [1.0] * 4 + [1.45] * 36                  # a 45 % feed step at 0.9 mm, after 0.2 s
    step, ramp = _peaks(feeds, 0.0), _peaks(feeds, 1.0 / mode_hz)
    steady = ramp[-1]
    assert step[-1] == pytest.approx(steady, rel=0.003)   # the same cut once settled
    # the step rings the 13 Hz mode: the next intervals' peaks stand > 5 % above the steady value
    assert step[4:10].max() > 1.05 * steady
    # the ramp over one period of it: within 1.5 % (the rest is the slow creep of the backlash)
    assert ramp[4:10].max() < 1.015 * steady
    # a ramp half a period long still rings (the null is at the period, not "any slower ramp")
    half = _peaks(feeds, 0.5 / mode_hz)
    assert half[4:10].max() > ramp[4:10].max() + 0.01 * steady


def test_ramp_is_linear_in_time_and_zero_means_the_acceleration_limit_alone():
    p = preset("paper")
    sim = PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=200.0, feed_ramp_s=0.08)
    sim.reset(2.0, s0_mm=50.0)
    n = int(round(0.02 / sim.dt))
    speeds = []
    for _ in range(5):                               # 0.1 s at a commanded 4 mm/s
        sim.run_interval(n, 4.0)
        speeds.append(sim.path_speed_mm_s)
    # 2 -> 4 mm/s over 0.08 s: 2.5, 3.0, 3.5, 4.0, then held
    assert speeds == pytest.approx([2.5, 3.0, 3.5, 4.0, 4.0], abs=2e-3)
    assert sim.feed_ramp_s == 0.08
    # a new command mid-ramp starts a new ramp from the speed reached
    sim.run_interval(n, 2.0)
    assert sim.path_speed_mm_s == pytest.approx(4.0 - 2.0 * 0.02 / 0.08, abs=2e-3)
    # the twin's copy: a snapshot carries the ramp under way
    snap = sim.snapshot()
    a = [sim.run_interval(n, 2.0).mean_speed_mm_s for _ in range(3)]
    sim.restore(snap)
    assert [sim.run_interval(n, 2.0).mean_speed_mm_s for _ in range(3)] == a
    # ramp 0: the path-acceleration limit alone (0.5 m/s^2: 2 -> 4 mm/s within 4 ms)
    fast = PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=200.0)
    fast.reset(2.0, s0_mm=50.0)
    fast.run_interval(int(round(0.004 / fast.dt)) + 1, 4.0)
    assert fast.path_speed_mm_s == pytest.approx(4.0) and fast.feed_ramp_s == 0.0


@pytest.mark.parametrize("bad", [-0.01, 1.5, math.nan, math.inf, "0.1x"])
def test_bad_ramp_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="feed_ramp_s"):
        PassSimulator("traditional", Workpiece.flat(0.5), preset("paper"), length_mm=20.0, feed_ramp_s=bad)
    with pytest.raises(ValueError, match="feed_ramp_s"):
        MillingFeedEnv(action={"feed_ramp_s": bad})


def test_zv_shaper_cancels_the_mode_and_lands_in_half_the_ramps_time():
    period, zeta = LinearModel("traditional").dominant_mode()
    assert period == pytest.approx(1.0 / LinearModel("traditional").dominant_mode_hz(), rel=0.01)
    assert 0.02 < zeta < 0.1                          # lightly damped: it rings for ~1 s
    feeds = [1.0] * 4 + [1.45] * 36
    zv = _peaks(feeds, 0.0, zv=(period, zeta))
    steady = zv[-1]
    assert zv[4:10].max() < 1.015 * steady
    down = _peaks([1.45] * 4 + [1.0] * 36, 0.0, zv=(period, zeta))
    ramp_down = _peaks([1.45] * 4 + [1.0] * 36, 1.0 / LinearModel("traditional").dominant_mode_hz())
    # the second interval after a drop (the first one's peak is its start, at the old feed): the
    # ZV shaper (done after 37 ms) is nearer the new steady value than the ramp (done after 75 ms)
    assert down[5] - down[-1] < 0.6 * (ramp_down[5] - ramp_down[-1])
    # the shaped command: 1/(1+K) of the change at once, the rest half a damped period later
    p = preset("paper")
    sim = PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=200.0, feed_zv_period_s=0.08,
                        feed_zv_damping=0.0)
    sim.reset(2.0, s0_mm=50.0)
    assert sim.feed_zv_half_s == pytest.approx(0.04)
    sim.run_interval(int(round(0.03 / sim.dt)), 4.0)
    assert sim.path_speed_mm_s == pytest.approx(3.0, abs=1e-6)      # K = 1 for zeta = 0: half
    sim.run_interval(int(round(0.02 / sim.dt)), 4.0)
    assert sim.path_speed_mm_s == pytest.approx(4.0, abs=1e-6)
    with pytest.raises(ValueError, match="feed_ramp_s .* feed_zv_period_s"):
        PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=20.0, feed_ramp_s=0.05, feed_zv_period_s=0.07)
    with pytest.raises(ValueError, match="feed_ramp_s .* feed_zv_period_s"):
        MillingFeedEnv(action={"feed_ramp_s": 0.05, "feed_zv_period_s": 0.07})
    for bad in (1.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="feed_zv_damping"):
            MillingFeedEnv(action={"feed_zv_period_s": 0.07, "feed_zv_damping": bad})
    with pytest.raises(ValueError, match="feed_zv_period_s"):
        PassSimulator("traditional", Workpiece.flat(0.5), p, length_mm=20.0, feed_zv_period_s=-1.0)
