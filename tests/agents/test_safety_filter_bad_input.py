"""The predictive safety filter under bad input: non-finite requests, failing policies, cuts the
report must own, refused configurations and the wrapper's action check (each test < 10 s)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from agents.safety_filter import (
    ConstantAction,
    PredictiveSafetyFilter,
    SafetyFilterWrapper,
)
from millenv.sim.simulate import PassSimulator

PAPER = "millenv/RoboticMilling-Traditional-v0"           # absolute action, no load-torque observers
MRR = "millenv/RoboticMilling-Traditional-MRR-v2"
REAL_TRAD = "millenv/RoboticMilling-Traditional-Realistic-v2"
REAL_DUAL = "millenv/RoboticMilling-DualMotor-Realistic-v1"


class Scripted:
    """A policy returning ``actions[i]`` at its i-th call (the last one after that); an
    exception instance is raised instead of returned."""

    def __init__(self, *actions):
        self.actions, self.calls = list(actions), 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        a = self.actions[min(self.calls, len(self.actions) - 1)]
        self.calls += 1
        if isinstance(a, BaseException):
            raise a
        return a, state


def _fallback(env, f: PredictiveSafetyFilter) -> float:
    """The filter's fallback from the env's current state: braking by fallback_decel."""
    u = env.unwrapped
    return u.action_for_feed(max(u.feed_for_action(-1.0)[0], u.feed_mm_s * (1.0 - f.fallback_decel)))


def _run_up(env, f, n: int):
    """Reset and take ``n`` filtered steps of the policy's good actions (to leave S_min)."""
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        obs, *_ = env.step(f.predict(obs)[0])
    return obs


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_request_is_an_intervention_with_the_fallback(bad):
    env = gym.make(PAPER, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(Scripted(*[np.array([1.0], np.float32)] * 6, np.array([bad], np.float32)), env)
    obs = _run_up(env, f, 6)
    assert env.unwrapped.feed_mm_s > 0.6            # off S_min: the fallback is not action -1
    n_int, n_steps = f.interventions, f.steps
    expected = _fallback(env, f)
    a, _ = f.predict(obs)
    last = f.last
    assert last["intervened"] and last["reason"] == "non-finite request"
    assert f.interventions == n_int + 1 and f.steps == n_steps + 1 and f.bad_requests == 1
    assert math.isnan(last["requested_feed_mm_s"]) and not last["clipped"]
    assert last["action"] == expected or (last["infeasible"] and last["action"] == -1.0)
    assert a[0] == np.float32(last["action"]) and expected > -1.0
    env.step(a)
    # filter_action reports it the same way
    f.filter_action(bad)
    assert f.last["intervened"] and f.last["reason"] == "non-finite request" and f.bad_requests == 2
    with pytest.raises(ValueError, match="action must be a real number"):
        f.filter_action("fast")
    env.close()


def test_nan_policy_is_never_a_silent_minus_one():
    env = gym.make(MRR, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(ConstantAction(math.nan), env)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        a, _ = f.predict(obs)
        assert f.last["intervened"] and f.last["reason"] == "non-finite request"
        assert f.last["action"] == f.last["action"] and a[0] == np.float32(f.last["action"])
        obs, *_ = env.step(a)
    assert f.interventions == f.steps == f.bad_requests == 5
    env.close()


def test_first_interval_cut_is_reported():
    """Action 0.5 on the absolute paper task is 6.125 mm/s; with nothing measured yet the filter
    holds the start feed (0.5 mm/s): its own cut (the absolute mode has no rate limit)."""
    env = gym.make(PAPER, task={"length_mm": 5.0})
    u = env.unwrapped
    f = PredictiveSafetyFilter(ConstantAction(0.5), env)
    obs, _ = env.reset(seed=0)
    assert u.feed_for_action(0.5)[0] == pytest.approx(6.125) and u.feed_mm_s == pytest.approx(0.5)
    f.predict(obs)
    assert f.last["requested_feed_mm_s"] == pytest.approx(6.125) and f.last["feed_mm_s"] == pytest.approx(0.5)
    assert f.last["intervened"] and "nothing measured" in f.last["reason"] and f.interventions == 1
    env.close()


@pytest.mark.parametrize("env_id, request_", [(MRR, 1.5), (REAL_TRAD, 1.0), (REAL_DUAL, -3.0)])
def test_every_changed_action_is_an_intervention_or_the_envs_clip(env_id, request_):
    env = gym.make(env_id, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(ConstantAction(request_), env)
    obs, _ = env.reset(seed=0)
    done, n = False, 0
    while not done and n < 40:
        a, _ = f.predict(obs)
        last = f.last
        assert last["requested_action"] == np.float32(request_) and a[0] == np.float32(last["action"])
        assert last["clipped"] == (abs(request_) > 1.0)
        if abs(last["action"] - min(1.0, max(-1.0, request_))) > PredictiveSafetyFilter.ACTION_ATOL:
            assert last["intervened"] and last["reason"], (n, last)
        assert last["intervened"] == (last["reason"] is not None)
        obs, _, te, tr, _ = env.step(a)
        done, n = te or tr, n + 1
    env.close()


def test_link_gain_without_load_observers_is_refused_up_front():
    paper = gym.make(PAPER, task={"length_mm": 5.0})
    assert paper.unwrapped.base_params.effects.load_observer_hz == 0
    for make in (lambda: SafetyFilterWrapper(paper, state_source="measured", link_gain=0.4),
                 lambda: PredictiveSafetyFilter(ConstantAction(1.0), paper, state_source="measured", link_gain=0.4)):
        with pytest.raises(ValueError, match=r"link_gain = 0\.4.*state_source='measured'.*load_observer_hz > 0"
                                             r".*realistic.*load_observer_hz = 0"):
            make()
    with pytest.raises(ValueError, match=r"link_gain.*drive = 'dual'"):        # a dual drive has none either
        PredictiveSafetyFilter(ConstantAction(1.0), gym.make(REAL_DUAL, task={"length_mm": 5.0}),
                               state_source="measured", link_gain=0.4)
    w = SafetyFilterWrapper(paper)                       # link_gain=0 stays accepted
    w.reset(seed=0)
    w.step(np.array([0.0], np.float32))
    PredictiveSafetyFilter(ConstantAction(1.0), gym.make(REAL_TRAD, task={"length_mm": 5.0}),
                           state_source="measured", link_gain=0.4)
    paper.close()


def test_a_failed_twin_build_leaves_no_broken_filter(monkeypatch):
    env = gym.make(MRR, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(ConstantAction(1.0), env, state_source="model")
    obs, _ = env.reset(seed=0)
    real_reset = PassSimulator.reset

    def fail_once(self, *a, **k):
        monkeypatch.setattr(PassSimulator, "reset", real_reset)
        raise ValueError("no stable equilibrium (test)")
    monkeypatch.setattr(PassSimulator, "reset", fail_once)
    with pytest.raises(ValueError, match="test"):
        f.predict(obs)
    a, _ = f.predict(obs)                                # builds it again: no AttributeError
    assert f.steps == 1 and math.isfinite(f.last["predicted_peak_um"])
    env.step(a)
    env.close()


@pytest.mark.parametrize("out, reason", [
    (ValueError("boom"), "policy raised ValueError: boom"),
    (RuntimeError("x" * 500), "policy raised RuntimeError: xxx"),
    (np.array([], np.float32), "policy returned an action of shape (0,), expected (1,)"),
    (np.array([0.1, 0.2], np.float32), "policy returned an action of shape (2,), expected (1,)"),
    ("fast", "policy returned a non-numeric action 'fast'"),
    (np.array([np.nan], np.float32), "non-finite request"),
])
def test_failing_policy_gets_the_fallback_and_a_report(out, reason):
    env = gym.make(PAPER, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(Scripted(*[np.array([1.0], np.float32)] * 6, out), env)
    obs = _run_up(env, f, 6)
    expected = _fallback(env, f)
    a, state = f.predict(obs, state="s0")               # never raises
    assert state == "s0" and f.last["intervened"] and f.last["reason"].startswith(reason)
    assert len(f.last["reason"]) <= PredictiveSafetyFilter.REASON_CHARS
    assert f.last["action"] == expected or (f.last["infeasible"] and f.last["action"] == -1.0)
    assert a.shape == (1,) and a[0] == np.float32(f.last["action"]) and f.bad_requests == 1
    env.step(a)
    env.close()


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_interrupts_pass_through_the_filter(exc):
    env = gym.make(MRR, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(Scripted(exc()), env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(exc):
        f.predict(obs)
    env.close()


@pytest.mark.parametrize("action", [np.array([], np.float32), np.array([0.1, 0.2], np.float32)])
def test_wrapper_checks_the_action_like_the_bare_env(action):
    bare = gym.make(MRR, task={"length_mm": 5.0})
    bare.reset(seed=0)
    with pytest.raises(ValueError) as want:
        bare.step(action)
    w = SafetyFilterWrapper(gym.make(MRR, task={"length_mm": 5.0}))
    w.reset(seed=0)
    with pytest.raises(ValueError) as got:
        w.step(action)
    assert str(got.value) == str(want.value)


def test_the_filter_link_gain_needs_the_measured_state_and_the_observer():
    env = gym.make("millenv/RoboticMilling-Traditional-Realistic-v2", task={"length_mm": 20.0, "workpiece": "flat"})
    with pytest.raises(ValueError, match="link_gain"):
        PredictiveSafetyFilter(ConstantAction(1.0), env, state_source="model", link_gain=0.4)
    with pytest.raises(ValueError, match="link_gain"):
        PredictiveSafetyFilter(ConstantAction(1.0), env, state_source="measured", link_gain=2.0)
    f = PredictiveSafetyFilter(ConstantAction(1.0), env, state_source="measured", link_gain=0.4)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(f.predict(obs)[0])
    assert f.steps == 3 and "link_gain=0.4" in repr(f)
    env.close()
    paper = gym.make("millenv/RoboticMilling-Traditional-v0", task={"length_mm": 20.0, "workpiece": "flat"})
    with pytest.raises(ValueError, match="load_observer_hz"):     # refused up front, not at the first step
        PredictiveSafetyFilter(ConstantAction(1.0), paper, state_source="measured", link_gain=0.4)
    paper.close()
