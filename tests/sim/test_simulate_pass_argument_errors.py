"""Bad input raises a clear ValueError naming the parameter; blow-ups raise, never NaN."""

import math

import numpy as np
import pytest

from millenv import SimulationDivergedError, params, simulate_pass
from millenv.sim.workpiece import Workpiece


@pytest.mark.parametrize("depth", [0.0, -1.0, math.nan, math.inf, 7.0, "a"])
def test_bad_depth(depth):
    with pytest.raises(ValueError, match="depth_mm"):
        simulate_pass("traditional", 2.0, depth, length_mm=1.0)


@pytest.mark.parametrize("feed", [0.0, -2.0, math.nan, math.inf, 1e6])
def test_bad_feed(feed):
    with pytest.raises(ValueError, match="feed_mm_s"):
        simulate_pass("traditional", feed, 0.5, length_mm=1.0)


def test_unknown_drive():
    with pytest.raises(ValueError, match="drive"):
        simulate_pass("hydraulic", 2.0, 0.5, length_mm=1.0)


def test_schedule_errors():
    with pytest.raises(ValueError, match="feed_mm_s"):
        simulate_pass("dual", np.array([2.0]), 0.5, length_mm=1.0)
    with pytest.raises(ValueError, match="schedule_x_mm"):
        simulate_pass("dual", np.array([2.0, 3.0, 4.0]), 0.5, length_mm=1.0, schedule_x_mm=[0.0, 1.0])
    with pytest.raises(ValueError, match="feed_mm_s"):
        simulate_pass("dual", np.array([2.0, math.nan]), 0.5, length_mm=1.0)
    with pytest.raises(ValueError, match="feed_mm_s"):
        simulate_pass("dual", lambda x: -1.0, 0.5, length_mm=1.0)


def test_bad_length_and_options():
    with pytest.raises(ValueError, match="length_mm"):
        simulate_pass("dual", 2.0, 0.5, length_mm=0.0)
    with pytest.raises(ValueError, match="unknown option"):
        simulate_pass("dual", 2.0, 0.5, length_mm=1.0, bogus=1)
    with pytest.raises(ValueError, match="force_model"):
        simulate_pass("dual", 2.0, 0.5, length_mm=1.0, force_model="magic")


def test_bad_workpiece():
    with pytest.raises(ValueError, match="depth_mm"):
        Workpiece(np.array([0.0, 1.0]), np.array([0.5, -0.1]))
    with pytest.raises(ValueError, match="x_mm"):
        Workpiece(np.array([1.0, 2.0]), np.array([0.5, 0.5]))


def test_bad_param_path_and_preset():
    with pytest.raises(ValueError, match="unknown parameter path"):
        params.replace(params.preset(), {"robot.no_such_field": 1.0})
    with pytest.raises(ValueError, match="preset"):
        params.preset("fantasy")


def test_divergence_raises_not_nan():
    # a velocity loop far beyond what the step can integrate must blow up loudly
    p = params.replace(params.preset(), {"joints.*.ctrl.velocity_bandwidth_rad_s": 2e5})
    with pytest.raises(SimulationDivergedError, match="diverged"):
        simulate_pass("traditional", 2.0, 0.5, length_mm=5.0, params=p)
