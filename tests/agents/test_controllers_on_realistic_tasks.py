"""The controllers on the realistic (sensor-only) plant: the spindle-power AFC and its reference,
the Oracle on an infeasible case, the twin's sensor noise, and the safety filter learning the
material from the spindle power."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from millenv.envs import RETIRED_KWARGS
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.envs.config import flatten, override

#: the retired v0 task (2-3 mm, where F_Y reverses inside the feed range)
TRAD_V0 = "millenv/RoboticMilling-Traditional-Realistic-v0"


def test_spindle_power_afc_needs_the_sensor_and_regulates_power():
    from agents import AdaptiveFeedPI
    kw = override(RETIRED_KWARGS["millenv/RoboticMilling-Traditional-Realistic-v0"], length_mm=30.0,
                  workpiece="flat", depth_mm=2.5, action_mode="absolute")
    priv = MillingFeedEnv(**override(kw, observation_mode="privileged"))
    with pytest.raises(ValueError, match="signal='spindle_power'"):
        AdaptiveFeedPI(priv, signal="spindle_power", force_ref_n=1000.0)
    env = MillingFeedEnv(**kw)
    afc = AdaptiveFeedPI(env, signal="spindle_power", force_ref_n=1500.0)
    obs, _ = env.reset(seed=0)
    powers = []
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(afc.predict(obs, deterministic=True)[0])
        powers.append(info["spindle_power_w"])
        done = term or trunc
    # settled on the reference within 3 % over the last third of the pass
    assert np.mean(powers[2 * len(powers) // 3:]) == pytest.approx(1500.0, rel=0.03)


def test_unknown_afc_signal_is_refused():
    from agents import AdaptiveFeedPI, force_reference
    env = MillingFeedEnv("traditional", task={"length_mm": 5.0})
    for call in (lambda: AdaptiveFeedPI(env, signal="torque", force_ref_n=50.0),
                 lambda: force_reference({"drive": "traditional"}, signal="torque")):
        with pytest.raises(ValueError, match=r"signal must be one of \['force', 'spindle_power'\], got 'torque'"):
            call()


def test_force_reference_is_reproducible_under_noisy_sensors():
    """The calibration cuts draw the realistic preset's sensor noise from a fixed seed: the same
    reference in every process (unseeded, it moved by about 0.1 % from run to run, and
    AdaptiveFeedPI's comparison rows with it)."""
    from agents import adaptive
    task = RETIRED_KWARGS["millenv/RoboticMilling-Traditional-Realistic-v0"]
    flat = flatten(task)
    kw = override({k: task[k] for k in ("physics", "drive")}, length_mm=20.0,
                  **{k: flat[k] for k in ("admissible_deviation_um", "feed_min_mm_s", "feed_max_mm_s",
                                          "observation_mode", "force_sensor")})
    refs = []
    for _ in range(2):
        adaptive._FREF_CACHE.clear()
        refs.append(adaptive.force_reference(kw, signal="spindle_power", depth_mm=3.0, calib_mm=2.0))
    assert refs[0] == refs[1] > 0


def test_oracle_reports_an_infeasible_case():
    from agents import Oracle
    o = Oracle({"drive": "traditional", "task": {"length_mm": 10.0, "depth_mm": 6.0}})
    assert o.feasible is False and o.method == "infeasible" and not o.schedule["admissible"]
    assert "depth 6 mm" in o.schedule["infeasible_reason"]
    assert o.schedule["simulations"] == 1          # no planning on a case nothing can cut
    ok = Oracle({"drive": "traditional", "task": {"length_mm": 10.0, "depth_mm": 0.5}})
    assert ok.feasible is True and ok.schedule["feasible"] is True and ok.schedule["admissible"]


def test_twin_noise_choice():
    """The filter's twin draws its own sensor noise unless told to replay the plant's (the
    Oracle's hindsight); the two differ on the realistic preset's noisy sensors."""
    from agents import GreedyTwin, run_episode
    kw = override(RETIRED_KWARGS["millenv/RoboticMilling-Traditional-Realistic-v0"], length_mm=8.0,
                  workpiece="flat", depth_mm=2.5)
    with pytest.raises(ValueError, match="twin_noise"):
        GreedyTwin(MillingFeedEnv(**kw), twin_noise="future")
    peaks = {}
    for mode in ("own", "plant"):
        env = MillingFeedEnv(**kw)
        g = GreedyTwin(env, twin_noise=mode)
        r = run_episode(env, g, seed=0)
        peaks[mode] = [round(float(x), 9) for x in g.last.values() if isinstance(x, float)], r.peak_deviation_um
    assert peaks["own"] != peaks["plant"]


def test_filter_learns_the_material_from_spindle_power_without_a_force_sensor():
    """In the sensors observation (no force_y) the filter's twin adapts its force scale from the
    measured spindle power: on a plant whose material is 15 % harder it converges to 1.15."""
    from agents import PredictiveSafetyFilter
    from agents.safety_filter import ConstantAction
    dr = {"k_f_scale": (1.15, 1.15), "backlash_scale": (1, 1), "gear_stiffness_scale": (1, 1),
          "reach_offset_m": (0, 0)}
    env = gym.make("millenv/RoboticMilling-v0", **override(override(RETIRED_KWARGS[TRAD_V0], workpiece="flat", depth_mm=2.8), length_mm=60.0),
                   domain_randomization=dr)
    assert "force_y" not in env.unwrapped.obs_names
    obs, _ = env.reset(seed=0)
    filt = PredictiveSafetyFilter(ConstantAction(1.0), env)
    for _ in range(60):
        action, _ = filt.predict(obs)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    assert filt.last["force_scale"] == pytest.approx(1.15, rel=0.03)
    env.close()
