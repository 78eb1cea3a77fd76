"""The workpiece generators: the random stock is one recipe for the env and the training mixture,
and the held-out profiles stay in their depth range and are never drawn in training."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from millenv.sim.workpiece import HELDOUT_KINDS, HELDOUT_DEPTH_RANGE_MM, heldout_profile, random_profile

ID = "millenv/RoboticMilling-Traditional-v0"


def test_random_profile_is_the_one_recipe():
    from train.wrappers import make_profile
    a = random_profile(np.random.default_rng(3), 200.0, (0.25, 1.6))
    b = make_profile("random", np.random.default_rng(3), 200.0, (0.25, 1.6))
    np.testing.assert_array_equal(a.depth_mm, b["depth_mm"])
    c = random_profile(np.random.default_rng(3), 200.0, (2.0, 3.0), clip_mm=(2.0, 3.0))
    assert c.depth_mm.min() >= 2.0 and c.depth_mm.max() <= 3.0 and np.ptp(c.depth_mm) > 0.2


def test_heldout_profiles_are_never_drawn_in_training():
    from train.wrappers import PROFILE_KINDS, WorkpieceMixture
    assert not set(HELDOUT_KINDS) & set(PROFILE_KINDS)
    with pytest.raises(ValueError, match="kinds"):
        WorkpieceMixture(gym.make(ID, task={"length_mm": 10.0}), kinds=["sine"])
    lo, hi = HELDOUT_DEPTH_RANGE_MM
    for k in HELDOUT_KINDS:
        w = heldout_profile(k, np.random.default_rng(3), 200.0)
        assert lo - 1e-12 <= w.depth_mm.min() and w.depth_mm.max() <= hi + 1e-12
        assert w.depth_mm.max() - w.depth_mm.min() > 0.2          # the depth varies
    with pytest.raises(ValueError, match="kind"):
        heldout_profile("spiral", np.random.default_rng(0))
