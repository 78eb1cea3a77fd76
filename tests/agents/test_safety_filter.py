"""The predictive safety filter and GreedyTwin: bad input, the violations the filter removes, its
material adaptation and fallback, its state sources (plant, model, measured), ensembles and the
feed-rise cap, the wrapper, ``applied`` (when another action is applied), its twin under a feed
ramp, and the shipped request policies behind it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents import ConstantAction, FilterConfig, GreedyTwin, PredictiveSafetyFilter, run_episode
from millenv.envs.config import override
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.simulate import SimulationDivergedError
from tests.envs.test_env_feed_ramp_and_settle_hold import _v1
from tests.helpers import assert_recorded_recipe

ID = "millenv/RoboticMilling-Traditional-v0"
STEP = {"x_mm": [0.0, 12.0, 12.001, 30.0], "depth_mm": [0.5, 0.5, 1.2, 1.2]}
KF = {"k_f_scale": (1.15, 1.15), "backlash_scale": (1.0, 1.0), "gear_stiffness_scale": (1.0, 1.0),
      "reach_offset_m": (0.0, 0.0)}


@pytest.fixture()
def step_env():
    e = gym.make(ID, task={"length_mm": 30.0, "workpiece": STEP})
    yield e
    e.close()


def test_filter_bad_input(step_env):
    pol = ConstantAction(1.0)
    for kw, name in (({"horizon_s": 0.0}, "horizon_s"), ({"horizon_s": -1}, "horizon_s"),
                     ({"margin": 0.0}, "margin"), ({"margin": 1.2}, "margin"), ({"margin": "x"}, "margin"),
                     ({"bisection_steps": 0}, "bisection_steps"), ({"adapt_rate": 0.0}, "adapt_rate"),
                     ({"fallback_decel": 2.0}, "fallback_decel"), ({"state_source": "link"}, "state_source"),
                     ({"state_source": "model", "twin_noise": "plant"}, "twin_noise"),
                     ({"state_source": "measured", "twin_noise": "plant"}, "twin_noise"),
                     ({"max_feed_rise": 0.0}, "max_feed_rise"), ({"max_feed_rise": 11.0}, "max_feed_rise"),
                     ({"ensemble": 0}, "ensemble"), ({"ensemble": 17}, "ensemble"), ({"ensemble": 2.0}, "ensemble"),
                     ({"ensemble": True}, "ensemble"), ({"ensemble": 2, "twin_noise": "plant"}, "ensemble")):
        with pytest.raises(ValueError, match=name):
            PredictiveSafetyFilter(pol, step_env, **kw)
    with pytest.raises(ValueError, match="millenv"):
        PredictiveSafetyFilter(pol, gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="predict"):
        PredictiveSafetyFilter(object(), step_env)


def test_filter_removes_the_violation_of_an_aggressive_policy(step_env):
    raw = run_episode(step_env, ConstantAction(1.0), seed=0)          # S_max through the step
    assert raw.violation_time_s > 0.1
    f = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98)
    r = run_episode(step_env, f, seed=0)
    assert r.finished and r.violation_time_s == 0.0 and r.peak_deviation_um <= 180.0
    assert 0 < f.interventions <= f.steps == r.steps and f.twin_failures == 0
    slow = run_episode(step_env, ConstantAction(-1.0), seed=0)         # S_min throughout
    assert r.mrr_mm3_s > 1.3 * slow.mrr_mm3_s        # measured 1.42: the deep part allows ~1.2 S_min
    assert f.last["feed_mm_s"] <= f.last["requested_feed_mm_s"]


def test_filter_adapts_to_a_mismatched_material():
    env = gym.make(ID, task={"length_mm": 30.0, "workpiece": STEP}, domain_randomization=KF)
    raw = run_episode(env, ConstantAction(1.0), seed=0)
    assert raw.violation_time_s > 0
    f = PredictiveSafetyFilter(ConstantAction(1.0), env)
    r = run_episode(env, f, seed=0)
    assert f.last["force_scale"] == pytest.approx(1.15, rel=0.02)   # k_f estimated from the force
    assert r.violation_time_s == 0.0
    # without adaptation the nominal twin under-predicts the force by 15 %
    f0 = PredictiveSafetyFilter(ConstantAction(1.0), env, adapt=False)
    run_episode(env, f0, seed=0)
    assert f0.last["force_scale"] == 1.0


def test_filter_twin_divergence_takes_the_fallback(step_env, monkeypatch):
    f = PredictiveSafetyFilter(ConstantAction(1.0), step_env)
    obs, _ = step_env.reset(seed=0)
    twin = f.estimator.twin()

    def boom(*a, **k):
        raise SimulationDivergedError("test")
    monkeypatch.setattr(twin, "advance", boom)
    a, _ = f.predict(obs)                                  # never raises out of predict / step
    assert a[0] == -1.0 and f.last["twin_failed"] and f.twin_failures == 1
    step_env.step(a)


def test_model_state_filter_equals_the_plant_state_filter_on_a_noiseless_nominal_plant(step_env):
    """On the paper preset (ideal sensors) with the nominal parameters, the model-propagated
    state is the plant's (to rounding: the plant runs its intervals through the recording
    path), and both filters take the same decisions."""
    from millenv.sim import kernel as K
    f_model = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98, state_source="model")
    obs, _ = step_env.reset(seed=0)
    plant = step_env.unwrapped.simulator
    for _ in range(20):
        a, _ = f_model.predict(obs)
        m = f_model.estimator.model_states[0].state
        assert m[K.S_T] == plant.time_s and np.allclose(m, plant.state, rtol=1e-5, atol=1e-9)   # measured <= 3e-7
        obs, *_ = step_env.step(a)
    f_model.reset_counters()
    f_plant = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98)
    r_plant = run_episode(step_env, f_plant, seed=0)
    r_model = run_episode(step_env, f_model, seed=0)
    assert f_model.interventions == f_plant.interventions > 0
    assert r_model.mrr_mm3_s == pytest.approx(r_plant.mrr_mm3_s, rel=1e-3)       # measured 2e-4
    assert r_model.violation_time_s == r_plant.violation_time_s == 0.0


def test_model_state_follows_the_cnc_clock_and_path():
    """With noisy sensors the model's state is its own (it cannot know the plant's noise), but it
    stays on the plant's clock and path position, interval by interval."""
    from millenv.sim import kernel as K
    env = gym.make("millenv/RoboticMilling-DualMotor-Realistic-v1", task={"length_mm": 20.0, "workpiece": "flat"})
    f = GreedyTwin(env, state_source="model")
    obs, _ = env.reset(seed=0)
    plant = env.unwrapped.simulator
    differs = False
    for _ in range(12):
        a, _ = f.predict(obs)
        m = f.estimator.model_states[0].state
        assert m[K.S_T] == pytest.approx(plant.time_s, abs=1e-9)
        assert m[K.S_S] * 1e3 == pytest.approx(plant.s_mm, abs=1e-6)
        differs |= not np.array_equal(m, plant.state)
        obs, *_ = env.step(a)
    assert differs                 # it is not the plant's state in disguise
    env.close()


@pytest.mark.parametrize("drive", ["traditional", "dual"])
def test_measured_state_is_what_the_cnc_holds(drive):
    """state_source="measured": the model state with the CNC's controller states and the
    resolver observers' estimates of the motors written in; the links stay the model's own."""
    from millenv.sim import kernel as K
    from millenv.sim.simulate import CONTROLLER_FIELDS
    from millenv.envs import REALISTIC_TASK_IDS
    env = gym.make(REALISTIC_TASK_IDS[drive], task={"length_mm": 20.0, "workpiece": "flat"})
    f = GreedyTwin(env, state_source="measured")
    obs, _ = env.reset(seed=0)
    plant = env.unwrapped.simulator
    obs, *_ = env.step(f.predict(obs)[0])            # from the second interval on (the first: the start)
    for _ in range(8):
        a, _ = f.predict(obs)
        m, p = f.estimator.model_states[0].state, plant.state
        for j in range(K.N_JOINTS):
            b = K.S_JOINT0 + j * K.S_JSTRIDE
            assert all(m[b + c] == p[b + c] for c in CONTROLLER_FIELDS)
            assert m[b + K.J_THP] == p[b + K.J_THE] != p[b + K.J_THP]      # the resolver's estimate
            assert m[b + K.J_Q] != p[b + K.J_Q]
        obs, *_ = env.step(a)
    with pytest.raises(ValueError, match="write_measured"):
        plant.write_measured(np.zeros(3))
    env.close()


def test_measured_state_is_the_plant_state_with_ideal_sensors(step_env):
    """On the paper preset (ideal sensors, no observers) the CNC's view of the motors is the
    true state, and the measured-state filter decides as the plant-state one."""
    obs, _ = step_env.reset(seed=0)
    f_meas = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98, state_source="measured")
    f_plant = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98)
    r_meas = run_episode(step_env, f_meas, seed=0)
    r_plant = run_episode(step_env, f_plant, seed=0)
    assert f_meas.interventions == f_plant.interventions > 0
    assert r_meas.mrr_mm3_s == pytest.approx(r_plant.mrr_mm3_s, rel=1e-3)
    assert r_meas.violation_time_s == 0.0


def test_max_feed_rise_bounds_every_rise_and_never_a_fall(step_env):
    """max_feed_rise caps the feed's rise per interval (counted as an intervention); a fall is
    never limited."""
    f = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98, max_feed_rise=0.05)
    obs, _ = step_env.reset(seed=0)
    u = step_env.unwrapped
    feeds, done = [u.feed_mm_s], False
    while not done:
        a, _ = f.predict(obs)
        obs, _, term, trunc, _ = step_env.step(a)
        feeds.append(u.feed_mm_s)
        done = term or trunc
    ratio = np.array(feeds[1:]) / np.array(feeds[:-1])
    assert ratio.max() <= 1.05 + 1e-6 and ratio.max() > 1.04      # it binds, and holds
    assert ratio.min() < 0.97                                      # the deep step still brakes harder
    assert f.interventions > 0 and "max_feed_rise=0.05" in repr(f)


def test_ensemble_members_are_the_model_state_drawn_again(step_env):
    """An ensemble's members are the same model state where nothing is random (the paper
    preset: the same decisions as one member), and their own draws of it under the realistic
    preset's sensor noise, each on the plant's clock."""
    from millenv.sim import kernel as K
    one = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98, state_source="model")
    three = PredictiveSafetyFilter(ConstantAction(1.0), step_env, margin=0.98, state_source="model", ensemble=3)
    r1, r3 = run_episode(step_env, one, seed=0), run_episode(step_env, three, seed=0)
    assert r3.mrr_mm3_s == pytest.approx(r1.mrr_mm3_s, rel=1e-9) and three.interventions == one.interventions
    assert "ensemble=3" in repr(three)
    env = gym.make("millenv/RoboticMilling-Traditional-Realistic-v2", task={"length_mm": 20.0, "workpiece": "flat"})
    f = GreedyTwin(env, state_source="measured", ensemble=3)
    obs, _ = env.reset(seed=0)
    for _ in range(6):
        obs, *_ = env.step(f.predict(obs)[0])
    f.predict(obs)
    a, b, c = (m.state for m in f.estimator.model_states)
    assert a[K.S_T] == b[K.S_T] == c[K.S_T] == pytest.approx(env.unwrapped.simulator.time_s)
    assert not np.array_equal(a, b) and not np.array_equal(b, c)
    env.close()


def test_greedy_twin_is_admissible_and_faster_than_s_min(step_env):
    g = GreedyTwin(step_env)
    r = run_episode(step_env, g, seed=0)
    assert r.violation_time_s == 0.0
    slow = run_episode(step_env, ConstantAction(-1.0), seed=0)
    assert r.mrr_mm3_s > 1.3 * slow.mrr_mm3_s        # measured 1.42: the deep part allows ~1.2 S_min


def test_filter_wrapper_reports_in_info_and_pickles(step_env):
    import pickle

    from agents import SafetyFilterWrapper
    w = SafetyFilterWrapper(step_env)
    obs, _ = w.reset(seed=0)
    n_int = viol = 0.0
    done = False
    while not done:
        obs, r, te, tr, info = w.step(np.array([1.0], np.float32))
        done = te or tr
        n_int += info["filter_intervened"]
        viol += info["cost_deviation"]
        assert info["filter_feed_mm_s"] <= info["filter_requested_feed_mm_s"] + 1e-12
    assert n_int > 0 and viol == 0.0
    w2 = pickle.loads(pickle.dumps(w))
    w2.reset(seed=1)
    assert "filter_intervened" in w2.step(np.array([1.0], np.float32))[-1]


def test_shipped_realistic_request_policy_behind_the_model_state_filter():
    """The dual realistic task's policy records its recipe, violates alone, and behind the sensor-only
    filter (state_source="model", the identified gear set, the request floor) keeps almost all of
    the cycle admissible at several times S_min's removal rate (measured, 40 mm, seeds 0 / 1:
    violation 0.71 / 0.36 s alone, 0.008 / 0.002 s filtered, MRR 3.6x / 4.0x S_min)."""
    import json
    from agents import load_policy
    from agents.sb3 import shipped_policy_path
    path = shipped_policy_path("millenv/RoboticMilling-DualMotor-Realistic-v1")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert_recorded_recipe(meta)
    assert meta["filter"]["state_source"] == "model"
    pol = load_policy(path)
    env = pol.make_env(task={"workpiece": "random", "length_mm": 40.0})
    assert env.unwrapped.observation_mode == "sensors" and not env.unwrapped.force_sensor
    alone = run_episode(env, pol, seed=0)
    assert pol.filter_spec == FilterConfig(margin=0.98, horizon_s=1.0, state_source="model", gear_scales=(0.85, 1.0, 1.15),
                                           gear_plausibility=0.01, request_floor=0.9)
    f = pol.controller(env)
    filt = run_episode(env, f, seed=0)
    slow = run_episode(env, ConstantAction(-1.0), seed=0)
    assert alone.violation_time_s > 0.1
    assert filt.violation_time_s < 0.05 * alone.violation_time_s and filt.violation_time_s < 0.01 * filt.cycle_time_s
    assert filt.mrr_mm3_s > 3.0 * slow.mrr_mm3_s and f.interventions > 0


def test_shipped_traditional_request_policy_behind_the_measured_state_filter():
    """The traditional realistic task's policy records its recipe and its filter
    (state_source="measured", max_feed_rise 0.1, ensemble 2, link_gain 0.4); behind that filter
    it violates a small fraction of what it violates alone, at more than twice S_min's removal
    rate (measured, 40 mm, seed 0: 2.38 s alone, 0.003 s filtered, MRR 2.6x S_min)."""
    import json
    from agents import load_policy
    from agents.sb3 import shipped_policy_path
    path = shipped_policy_path("millenv/RoboticMilling-Traditional-Realistic-v2")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert_recorded_recipe(meta)
    kw = {k: v for k, v in meta["filter"].items() if k != "class"}
    assert kw == {"horizon_s": 1.0, "margin": 0.98, "state_source": "measured", "max_feed_rise": 0.1, "ensemble": 2,
                  "link_gain": 0.4}
    pol = load_policy(path)
    env = pol.make_env(task={"workpiece": "random", "length_mm": 40.0})
    assert env.unwrapped.observation_mode == "sensors" and not env.unwrapped.force_sensor
    alone = run_episode(env, pol, seed=0)
    f = PredictiveSafetyFilter(pol, env, FilterConfig(**kw))
    assert pol.filter_spec == f.config and f.estimator.ensemble == 2 and f.estimator.link_gain == 0.4
    filt = run_episode(env, f, seed=0)
    slow = run_episode(env, ConstantAction(-1.0), seed=0)
    assert alone.violation_time_s > 1.0
    assert filt.violation_time_s < 0.1 * alone.violation_time_s
    assert filt.mrr_mm3_s > 2.2 * slow.mrr_mm3_s and f.interventions > 0


def _label_while_other_acts(tell: bool) -> float:
    """The filter labels every state while a slow constant action is applied (DAgger's setting);
    returns its force-scale estimate at the end."""
    env = gym.make("millenv/RoboticMilling-Traditional-v0", task={"length_mm": 30.0, "workpiece": STEP}, domain_randomization=KF)
    f = PredictiveSafetyFilter(ConstantAction(1.0), env)
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        f.predict(obs)
        if tell:
            f.applied(-0.5)
        obs, _, term, trunc, _ = env.step(np.array([-0.5], np.float32))
        done = term or trunc
    return f.last["force_scale"]


def test_applied_keeps_the_force_estimate_right_when_another_action_is_applied():
    # told the applied action, the filter compares the force with the right prediction: k_f x1.15
    assert _label_while_other_acts(True) == pytest.approx(1.15, rel=0.02)
    # not told, it compares each interval's force with the prediction for its own choice, a
    # different feed, and the estimate drifts far from the truth
    assert abs(_label_while_other_acts(False) - 1.15) > 0.3


def test_filter_twin_predicts_the_ramped_plant():
    from agents import PredictiveSafetyFilter

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(1, np.float32), state

    env = MillingFeedEnv("traditional", **override(_v1(feed_ramp_s=0.075), length_mm=10.0, depth_mm=0.5, initial_feed_mm_s=2.0, check_feasibility=False))
    obs, _ = env.reset(seed=0)
    filt = PredictiveSafetyFilter(Zero(), env, horizon_s=0.1, margin=1.0)
    filt.predict(obs)
    for a in (1.0, -1.0, 1.0, 0.0):                  # ramps under way across intervals
        env.step(np.array([a], np.float32))
    # the twin, from the plant's snapshot and with the nominal (= true) plant, predicts the
    # interval the plant then runs, ramp and all
    twin = filt._episode_twin()
    assert twin.feed_ramp_s == env.simulator.feed_ramp_s == 0.075
    feed = env.feed_for_action(1.0)[0]
    twin.restore(env.simulator.snapshot())
    pred = twin.run_interval(int(round(env.control_interval_s / twin.dt)), feed).peak_abs_deviation_m
    got = env.step(np.ones(1, np.float32))[-1]["deviation_um"] * 1e-6
    assert pred == pytest.approx(got, rel=1e-9)
