"""Property tests: fuzzed action sequences never give NaN observations, rewards or costs, and
fuzzed constructor kwargs in their documented ranges never make ``reset``/``step`` raise
anything but the documented ``ValueError`` (a start without a stable equilibrium)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings, strategies as st

from millenv.envs.config import nest
from millenv.envs.milling_feed import (ACTION_MODES, DR_DEFAULT_RANGES, MIN_ADMISSIBLE_UM, MIN_LENGTH_MM,
                                       OBSERVATION_MODES, WORKPIECE_KINDS, MillingFeedEnv)

_ENVS: dict = {}


def _env(drive: str, obs_mode: str, action_mode: str, wp: str) -> MillingFeedEnv:
    key = (drive, obs_mode, action_mode, wp)
    if key not in _ENVS:
        _ENVS[key] = MillingFeedEnv(drive, action={"mode": action_mode}, observation={"mode": obs_mode}, task={"workpiece": wp, "length_mm": 2.0})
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


# ---------------------------------------------------------------------------- kwargs fuzzing
#: the domain-randomisation limits the env enforces (``_check_dr``)
from millenv.envs.milling_feed import DR_LIMITS as _DR_LIMITS  # noqa: E402


def _pos(hi: float) -> st.SearchStrategy:
    """A float in (0, hi]."""
    return st.floats(0.0, hi, exclude_min=True, allow_nan=False)


@st.composite
def _dr(draw) -> bool | dict:
    kind = draw(st.sampled_from(["off", "default", "dict"]))
    if kind != "dict":
        return kind == "default"
    out = {}
    for k in draw(st.sets(st.sampled_from(sorted(DR_DEFAULT_RANGES)), min_size=1)):
        lo, hi = _DR_LIMITS[k]
        a, b = sorted(draw(st.lists(st.floats(lo, hi), min_size=2, max_size=2)))
        out[k] = (a, b)
    return out


@st.composite
def env_kwargs(draw) -> dict:
    """Constructor kwargs, each drawn from its documented range (or left at its default)."""
    kw: dict = {"drive": draw(st.sampled_from(["traditional", "dual"]))}
    if draw(st.booleans()):                             # explicit feed range within [0.1, 100]
        lo, hi = sorted(draw(st.lists(st.floats(0.1, 100.0), min_size=2, max_size=2, unique=True)))
        kw["feed_min_mm_s"], kw["feed_max_mm_s"] = lo, hi
        if draw(st.booleans()):
            kw["initial_feed_mm_s"] = lo + draw(st.floats(0.0, 1.0)) * (hi - lo)
    kw["action_mode"] = draw(st.sampled_from(ACTION_MODES))
    kw["max_feed_change"] = draw(_pos(1.0))
    kw["mrr_depth_exponent"] = draw(st.floats(0.0, 3.0))
    kw["observation_mode"] = draw(st.sampled_from(OBSERVATION_MODES))
    kw["force_sensor"] = draw(st.booleans())
    kw["preview_points"] = draw(st.integers(0, 20))
    kw["preview_spacing_mm"] = draw(_pos(50.0))
    # short intervals and passes keep an example cheap; the full ranges are drawn too, rarely
    kw["control_interval_s"] = draw(st.one_of(st.floats(1e-3, 0.1), st.floats(1e-3, 1.0)))
    kw["length_mm"] = draw(st.one_of(st.floats(MIN_LENGTH_MM, 5.0), st.floats(MIN_LENGTH_MM, 300.0)))
    kw["depth_mm"] = draw(_pos(6.0))
    kw["workpiece"] = draw(st.sampled_from(WORKPIECE_KINDS))
    if draw(st.booleans()):
        kw["admissible_deviation_um"] = draw(st.floats(MIN_ADMISSIBLE_UM, 1e4))
    for w in ("w_mrr", "w_time", "w_violation", "w_excess", "w_overload"):
        kw[w] = draw(st.floats(0.0, 1e6))
    kw["terminate_on_overload"] = draw(st.booleans())
    kw["overload_factor"] = draw(st.floats(1.0, 1000.0))
    kw["domain_randomization"] = draw(_dr())
    kw["physics"] = draw(st.sampled_from(["paper", "realistic"]))
    # "reference" is the slow one (and the realistic preset's default): drawn less often
    kw["fidelity"] = draw(st.sampled_from(["fast", "fast", None, "reference"]))
    return kw


def _check_env_kwargs(kw: dict, seed: int, actions: list[float]) -> None:
    env = MillingFeedEnv(**nest(kw))       # every setting is in range: construction must succeed
    try:
        obs, info = env.reset(seed=seed)
    except ValueError as e:                # documented: a start without a stable equilibrium
        assert "no stable static equilibrium" in str(e), str(e)
        event("reset: no equilibrium (ValueError)")
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.array([0.0], np.float32))       # not ready after a failed reset
        return
    assert env.observation_space.contains(obs)
    for a in actions:
        obs, r, term, trunc, info = env.step(np.array([a], np.float32))
        assert env.observation_space.contains(obs) and np.all(np.isfinite(obs))
        assert math.isfinite(r)
        assert math.isfinite(info["cost"]) and info["cost"] >= 0.0
        assert 0.0 <= info["cost_deviation"] <= 1.0
        assert r == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
        if info["diverged"]:
            assert term and info["terminated_by"] == "diverged" and not info["is_success"]
            assert info["reward_diverged"] == -env.w["w_overload"] and info["cost_diverged"] == 1.0
        if term:
            assert info["terminated_by"] in ("pass_end", "overload", "diverged")
            event(f"terminated: {info['terminated_by']}")
            return
    event("ran, not terminated")


_KWARGS = dict(kw=env_kwargs(), seed=st.integers(0, 2**31 - 1),
               actions=st.lists(st.floats(-1.5, 1.5, allow_nan=False), min_size=1, max_size=4))
_HEALTH = [HealthCheck.too_slow, HealthCheck.data_too_large]


@settings(max_examples=40, derandomize=True, deadline=None, suppress_health_check=_HEALTH)
@given(**_KWARGS)
@example(kw={"drive": "traditional", "action": {"feed_max_mm_s": 100.0, "initial_feed_mm_s": 50.0}, "task": {"length_mm": 2.0}},
         seed=0, actions=[0.0])                                         # a start without an equilibrium
@example(kw={"drive": "traditional", "task": {"depth_mm": 1.5, "terminate_on_overload": True, "overload_factor": 1.0, "length_mm": 2.0}}, seed=0, actions=[1.0, 1.0, 1.0, 1.0])  # an overload ends the pass
def test_fuzzed_kwargs_never_crash_reset_or_step_fixed_examples(kw, seed, actions):
    """The default suite's case: the same 40 drawn examples every run (derandomized: a few
    seconds, and no new draw turns it red) and the two branches a short draw may miss; the random
    searches below (300 and 2000 examples) run with ``-m slow``."""
    _check_env_kwargs(kw, seed, actions)


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=_HEALTH)
@given(**_KWARGS)
def test_fuzzed_kwargs_never_crash_reset_or_step(kw, seed, actions):
    _check_env_kwargs(kw, seed, actions)


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, suppress_health_check=_HEALTH)
@given(**_KWARGS)
def test_fuzzed_kwargs_never_crash_reset_or_step_long(kw, seed, actions):
    _check_env_kwargs(kw, seed, actions)
