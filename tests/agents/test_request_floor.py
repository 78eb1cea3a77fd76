"""The filter's request floor (``FilterConfig.request_floor``): its bad input, the floor it finds
(the largest action the twin predicts within the floor, checked against the twin itself), a
request above it left alone, and the rise limits applied after it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents import ConstantAction, FilterConfig, GreedyTwin, PredictiveSafetyFilter, run_episode

ID = "millenv/RoboticMilling-Traditional-v0"
STEP = {"x_mm": [0.0, 12.0, 12.001, 30.0], "depth_mm": [0.5, 0.5, 1.2, 1.2]}


@pytest.fixture()
def step_env():
    e = gym.make(ID, task={"length_mm": 30.0, "workpiece": STEP})
    yield e
    e.close()


@pytest.mark.parametrize("kw, msg", [({"request_floor": 0.0}, r"request_floor must lie in \(0.0, 0.98\], got 0.0"),
                                     ({"request_floor": 0.99}, r"request_floor must lie in \(0.0, 0.98\], got 0.99"),
                                     ({"margin": 0.9, "request_floor": 0.95}, r"request_floor must lie in \(0.0, 0.9\]"),
                                     ({"request_floor": "low"}, r"request_floor must be a number")])
def test_request_floor_out_of_range_is_refused(kw, msg):
    with pytest.raises(ValueError, match=msg):
        FilterConfig(**kw)


def test_request_floor_round_trips_and_is_omitted_when_unset():
    assert "request_floor" not in FilterConfig().to_dict()
    c = FilterConfig(margin=0.98, request_floor=0.9)
    assert c.to_dict()["request_floor"] == 0.9 and FilterConfig.from_dict(c.to_dict()) == c
    assert c.cli_args()[-2:] == ["--filter-request-floor", "0.9"]


def _floor_filter_after_warm_up(env, config):
    """A filter with ``config`` on ``env`` after 10 intervals at S_min, run by a filter without
    a floor whose estimator it takes over, and the states of its next decision."""
    f0 = PredictiveSafetyFilter(ConstantAction(-1.0), env, FilterConfig(margin=config.margin))
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        a, _ = f0.predict(obs)
        obs, *_ = env.step(a)
    f = PredictiveSafetyFilter(ConstantAction(-1.0), env, config, estimator=f0.estimator)
    f.estimator.update(obs)
    return f, f.estimator.states()


def test_the_floor_is_the_largest_action_the_twin_predicts_within_it(step_env):
    f, states = _floor_filter_after_warm_up(step_env, FilterConfig(margin=0.98, request_floor=0.9))
    a = f.certify_action(states, -1.0)
    u = step_env.unwrapped
    limit = 0.9 * u.admissible_um
    assert -1.0 < a < 1.0 and "raised to the twin's floor" in f.last["reason"] and f.last["intervened"]
    assert f._rollout(states, a)[0] <= limit                    # within the floor ...
    above = u.action_for_feed(u.feed_for_action(a)[0] * (1.0 + 2 * PredictiveSafetyFilter.FEED_RTOL))
    assert f._rollout(states, above)[0] > limit                 # ... at its edge, to the search's tolerance
    # a request between the floor and the margin's limit is neither raised nor cut
    between = u.action_for_feed(u.feed_for_action(a)[0] * 1.02)
    assert f._rollout(states, between)[0] <= 0.98 * u.admissible_um
    assert f.certify_action(states, between) == between and f.last["reason"] is None


def test_a_floored_policy_at_s_min_mills_like_the_twin_and_keeps_the_rise_limit(step_env):
    r_min = run_episode(step_env, ConstantAction(-1.0), seed=0)
    f = PredictiveSafetyFilter(ConstantAction(-1.0), step_env, margin=0.98, request_floor=0.9, max_feed_rise=0.05)
    r = run_episode(step_env, f, seed=0)
    assert r.finished and r.violation_time_s == 0.0 and "request_floor=0.9" in repr(f)
    assert r.mrr_mm3_s > 1.2 * r_min.mrr_mm3_s
    feeds = np.asarray(r.feed_mm_s)
    assert (feeds[1:] / feeds[:-1]).max() <= 1.05 + 1e-6        # the rise limit holds after the floor
    g = run_episode(step_env, GreedyTwin(step_env, margin=0.9, max_feed_rise=0.05), seed=0)
    assert r.mrr_mm3_s == pytest.approx(g.mrr_mm3_s, rel=0.03)   # the floor is the twin's plan at 0.9


def test_the_floor_acts_only_while_every_planned_gear_is_at_least_nominal(step_env):
    """With a softer gear in the planned set the floor stays off (the pass is the unfloored one, bit
    for bit); with every planned gear at least nominal it lifts an S_min request."""
    def mrr(**kw):
        f = PredictiveSafetyFilter(ConstantAction(-1.0), step_env, margin=0.98, **kw)
        return run_episode(step_env, f, seed=0).mrr_mm3_s, f
    plain, _ = mrr(gear_scales=(0.85, 1.0))
    off, _ = mrr(gear_scales=(0.85, 1.0), request_floor=0.9)
    assert off == plain
    on, _ = mrr(gear_scales=(1.0, 1.15), request_floor=0.9)
    assert on > 1.2 * plain
