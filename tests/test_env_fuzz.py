"""Property tests: fuzzed action sequences never give NaN observations, rewards or costs."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from millenv.envs.milling_feed import MillingFeedEnv

_ENVS: dict = {}


def _env(drive: str, obs_mode: str, action_mode: str, wp: str) -> MillingFeedEnv:
    key = (drive, obs_mode, action_mode, wp)
    if key not in _ENVS:
        _ENVS[key] = MillingFeedEnv(drive, observation_mode=obs_mode, action_mode=action_mode,
                                    workpiece=wp, length_mm=2.0)
    return _ENVS[key]


@settings(max_examples=40, deadline=None)
@given(drive=st.sampled_from(["traditional", "dual"]),
       obs_mode=st.sampled_from(["privileged", "sensors"]),
       action_mode=st.sampled_from(["absolute", "relative"]),
       wp=st.sampled_from(["flat", "step", "ramp", "random"]),
       seed=st.integers(0, 2**31 - 1),
       actions=st.lists(st.floats(-3.0, 3.0, allow_nan=False, width=32), min_size=1, max_size=40))
def test_fuzzed_actions_keep_everything_finite(drive, obs_mode, action_mode, wp, seed, actions):
    env = _env(drive, obs_mode, action_mode, wp)
    obs, _ = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    for a in actions:
        obs, r, term, trunc, info = env.step(np.array([a], np.float32))
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
        assert np.isfinite(r) and np.isfinite(info["cost"]) and 0.0 <= info["cost_deviation"] <= 1.0
        if term or trunc:
            obs, _ = env.reset()
