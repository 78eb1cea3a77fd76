"""The safety filter's settings (FilterConfig: dict, CLI and file round trips, one check of each
setting) and its state estimation apart from it (StateEstimator), and that a filter built from
a config decides bit for bit as one built from keywords."""

from __future__ import annotations

import argparse
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the ids)
from agents import POLICIES_DIR, FilterConfig, GreedyTwin, PredictiveSafetyFilter, StateEstimator
from agents.estimation import check_state_settings
from agents.safety_filter import DEFAULT_HORIZON_S, ConstantAction

PAPER = "millenv/RoboticMilling-Traditional-v0"
REAL_TRAD = "millenv/RoboticMilling-Traditional-Realistic-v2"
STEP = {"x_mm": [0.0, 6.0, 6.001, 15.0], "depth_mm": [0.5, 0.5, 1.2, 1.2]}
SHIPPED = ("Traditional-Realistic-v2.json", "DualMotor-Realistic-v1.json")


def _shipped(file: str) -> dict:
    return json.loads((POLICIES_DIR / file).read_text())["filter"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    FilterConfig.add_arguments(p)
    return p


# ---------------------------------------------------------------------- FilterConfig
def test_config_defaults_are_the_filters():
    c = FilterConfig()
    assert (c.margin, c.horizon_s, c.state_source, c.max_feed_rise, c.ensemble, c.link_gain) == \
        (0.98, PredictiveSafetyFilter.DEFAULT_HORIZON_S, "plant", None, 1, 0.0)
    assert DEFAULT_HORIZON_S == 0.5 and FilterConfig(horizon_s=None) == c       # None: the default horizon
    env = gym.make(PAPER, task={"length_mm": 5.0})
    f = PredictiveSafetyFilter(ConstantAction(1.0), env)
    assert f.config == c and (f.horizon_s, f.margin, f.state_source, f.ensemble) == (0.5, 0.98, "plant", 1)
    assert (f.adapt, f.adapt_rate, f.twin_noise) == (True, 0.3, "own")
    env.close()


@pytest.mark.parametrize("file", SHIPPED)
def test_from_dict_reads_a_shipped_block_and_to_dict_round_trips(file):
    spec = _shipped(file)
    c = FilterConfig.from_dict(spec)
    d = c.to_dict()
    assert {k: d[k] for k in spec} == spec                 # the block as written, gear_scales a list
    # the link source and fit, the gear settings and the floor only when set: a block without them
    # is what it was before they existed
    later = {"link_source", "link_window_ms", "link_speed_gain", "gear_scales", "gear_plausibility",
             "request_floor"} - set(spec)
    assert d["class"] == "agents.PredictiveSafetyFilter" and set(d) == {"class", *FilterConfig.keys()} - later
    assert FilterConfig.from_dict(d) == c and FilterConfig.from_dict(json.loads(json.dumps(d))) == c
    custom = FilterConfig(margin=0.9, horizon_s=0.7, state_source="measured", max_feed_rise=0.05, ensemble=3,
                          link_gain=0.25)
    assert FilterConfig.from_dict(custom.to_dict()) == custom


def test_from_dict_names_the_config_the_key_and_the_allowed_keys():
    keys = (r"\['margin', 'horizon_s', 'state_source', 'max_feed_rise', 'ensemble', 'link_gain', 'link_source', "
            r"'link_window_ms', 'link_speed_gain', 'gear_scales', 'gear_plausibility', 'request_floor'\]")
    with pytest.raises(ValueError, match=rf"FilterConfig: unknown key 'adapt_rate'; the keys are {keys}"):
        FilterConfig.from_dict({"class": "agents.PredictiveSafetyFilter", "margin": 0.98, "adapt_rate": 0.3})
    with pytest.raises(ValueError, match=rf"FilterConfig: ensemble must be an integer in \[1, 16\], got 'two'.*{keys}"):
        FilterConfig.from_dict({"ensemble": "two"})
    with pytest.raises(ValueError, match=r"FilterConfig: margin must be a number.*got \[0.9\]"):
        FilterConfig.from_dict({"margin": [0.9]})
    with pytest.raises(ValueError, match=r"FilterConfig: 'class' must be 'agents.PredictiveSafetyFilter', got 'x'"):
        FilterConfig.from_dict({"class": "x"})
    with pytest.raises(ValueError, match=rf"FilterConfig: a filter block is a dict of the keys {keys}"):
        FilterConfig.from_dict(0.98)
    assert FilterConfig.from_dict({}) == FilterConfig()


@pytest.mark.parametrize("kw, name", [
    ({"margin": 0.0}, "margin"), ({"margin": 1.5}, "margin"), ({"horizon_s": 0.0}, "horizon_s"),
    ({"horizon_s": 11.0}, "horizon_s"), ({"state_source": "link"}, "state_source"),
    ({"max_feed_rise": 0.0}, "max_feed_rise"), ({"ensemble": 17}, "ensemble"), ({"ensemble": True}, "ensemble"),
    ({"link_gain": -0.1, "state_source": "measured"}, "link_gain"), ({"request_floor": 0.99}, "request_floor")])
def test_config_checks_every_setting(kw, name):
    with pytest.raises(ValueError, match=name):
        FilterConfig(**kw)


def test_link_gain_needs_the_measured_state_one_check_for_config_and_estimator():
    with pytest.raises(ValueError) as config_err:
        FilterConfig(state_source="model", link_gain=0.4)
    with pytest.raises(ValueError) as shared:
        check_state_settings("model", 1, 0.4)
    env = gym.make(REAL_TRAD, task={"length_mm": 5.0})
    with pytest.raises(ValueError) as est_err:
        StateEstimator(env, "model", link_gain=0.4)
    assert str(config_err.value) == str(shared.value) == str(est_err.value) == \
        "link_gain = 0.4 corrects the measured state's links; state_source is 'model' (use 'measured')"
    assert FilterConfig(state_source="measured", link_gain=0.4).link_gain == 0.4
    env.close()


@pytest.mark.parametrize("config", [FilterConfig(), FilterConfig(margin=0.9, horizon_s=1.0, state_source="model"),
                                    FilterConfig.from_dict(_shipped(SHIPPED[0])),
                                    FilterConfig(max_feed_rise=0.05, ensemble=4, state_source="measured",
                                                 link_gain=0.125)])
def test_cli_args_round_trip_through_argparse(config):
    args = _parser().parse_args(config.cli_args())
    assert FilterConfig.from_args(args) == config
    assert config.cli_args()[:2] == ["--filter", str(config.margin)]


def test_cli_flags_keep_their_names_and_default_to_not_given():
    p = _parser()
    args = p.parse_args([])
    assert FilterConfig.from_args(args) is None               # no --filter, no --filter-config: no filter
    assert all(getattr(args, d) is None for d in ("safety_filter", "filter_horizon_s", "filter_state",
                                                   "filter_max_rise", "filter_ensemble", "filter_link_gain",
                                                   "filter_config"))
    assert tuple(p._option_string_actions["--filter-state"].choices) == PredictiveSafetyFilter.STATE_SOURCES
    args = p.parse_args(["--filter", "0.9", "--filter-ensemble", "2", "--filter-state", "model"])
    assert FilterConfig.from_args(args) == FilterConfig(margin=0.9, ensemble=2, state_source="model")
    with pytest.raises(ValueError, match="ensemble"):         # checked even without --filter
        FilterConfig.from_args(p.parse_args(["--filter-ensemble", "0"]))
    with pytest.raises(SystemExit):
        p.parse_args(["--filter-state", "snapshot"])


@pytest.mark.parametrize("suffix", [".json", ".yml"])
def test_filter_config_file_turns_the_filter_on_and_flags_override_it(tmp_path, suffix):
    import yaml
    spec = _shipped(SHIPPED[0])
    path = tmp_path / f"filter{suffix}"
    path.write_text(json.dumps(spec) if suffix == ".json" else yaml.safe_dump(spec))
    p = _parser()
    assert FilterConfig.from_args(p.parse_args(["--filter-config", str(path)])) == FilterConfig.from_dict(spec)
    over = FilterConfig.from_args(p.parse_args(["--filter-config", str(path), "--filter", "0.9",
                                                "--filter-ensemble", "3"]))
    assert over == FilterConfig.from_dict({**spec, "margin": 0.9, "ensemble": 3})
    # a whole policy JSON: its "filter" block
    assert FilterConfig.read(POLICIES_DIR / SHIPPED[0]) == FilterConfig.from_dict(spec)
    with pytest.raises(ValueError, match=r"--filter-config .*filter.*unknown key 'adapt'"):
        path.write_text(json.dumps({**spec, "adapt": True}) if suffix == ".json" else yaml.safe_dump({"adapt": 1}))
        FilterConfig.read(path)
    with pytest.raises(ValueError, match="--filter-config .*missing"):
        FilterConfig.from_args(p.parse_args(["--filter-config", str(tmp_path / "missing.yml")]))
    path.write_text("{margin: [")
    with pytest.raises(ValueError, match="--filter-config"):
        FilterConfig.read(path)


# ---------------------------------------------------------------------- StateEstimator
def test_estimator_bad_input():
    env = gym.make(PAPER, task={"length_mm": 5.0})
    for kw, name in (({"state_source": "link"}, "state_source"), ({"ensemble": 0}, "ensemble"),
                     ({"twin_noise": "future"}, "twin_noise"), ({"adapt_rate": 0.0}, "adapt_rate"),
                     ({"state_source": "model", "twin_noise": "plant"}, "twin_noise"),
                     ({"ensemble": 2, "twin_noise": "plant"}, "ensemble"),
                     ({"state_source": "measured", "link_gain": 0.4}, "load_observer_hz")):
        with pytest.raises(ValueError, match=name):
            StateEstimator(env, **kw)
    with pytest.raises(ValueError, match="millenv"):
        StateEstimator(gym.make("Pendulum-v1"))
    with pytest.raises(RuntimeError, match="reset the env"):
        StateEstimator(env).states()
    env.close()


def test_the_twin_models_the_env_nominal_parameters_or_the_ones_it_is_given():
    from millenv import params as P
    from millenv.envs.milling_feed import plant_params
    env = gym.make(PAPER, task={"length_mm": 5.0})
    env.reset(seed=0)
    assert StateEstimator(env).twin().params is env.unwrapped.base_params
    soft = plant_params(P.preset("paper"), {"gear_stiffness_scale": 0.85})
    twin = StateEstimator(env, model_params=soft).twin()
    assert twin.params.joints[0].gear.stiffness_nm_per_rad == \
        pytest.approx(0.85 * env.unwrapped.base_params.joints[0].gear.stiffness_nm_per_rad)
    flt = PredictiveSafetyFilter(ConstantAction(1.0), env, model_params=soft)
    assert flt.estimator.model_params is soft
    with pytest.raises(ValueError, match="model_params must be a millenv.params.MillingParams"):
        StateEstimator(env, model_params={"gear_stiffness_scale": 0.85})
    env.close()


def test_plant_states_are_snapshots_and_a_new_episode_builds_a_new_twin():
    env = gym.make(PAPER, task={"length_mm": 5.0, "workpiece": "random"})
    est = StateEstimator(env, ensemble=2)
    env.reset(seed=0)
    states = est.states()
    plant = env.unwrapped.simulator
    assert len(states) == 2 and np.array_equal(states[0].state, plant.state) and est.model_states is None
    twin, episode = est.twin(), est.episode
    assert est.twin() is twin and est.episode == episode      # the same episode: the same twin
    est.reset()
    assert est.twin() is not twin and est.episode == episode + 1
    env.reset(seed=1)                                         # a new stock, a new plant: a new twin
    assert est.twin() is not twin and est.episode == episode + 2
    assert (est.force_scale, est.deviation_bias_um, est.n_measured) == (1.0, 0.0, 0)
    env.close()


def test_model_states_follow_the_plant_clock_and_learn_the_material():
    """The model state runs on the plant's clock; ``update`` learns the force scale from the
    measured force against what ``expect`` was told (15 % harder material: the scale rises),
    from the second interval on."""
    from millenv.sim import kernel as K
    dr = {"k_f_scale": (1.15, 1.15), "backlash_scale": (1.0, 1.0), "gear_stiffness_scale": (1.0, 1.0),
          "reach_offset_m": (0.0, 0.0)}
    env = gym.make(PAPER, task={"length_mm": 15.0, "workpiece": STEP}, domain_randomization=dr)
    est = StateEstimator(env, "model", ensemble=2)
    f = PredictiveSafetyFilter(ConstantAction(0.3), env, estimator=est)
    assert f.config == FilterConfig(state_source="model", ensemble=2)     # the estimator's state settings
    obs, _ = env.reset(seed=0)
    for _ in range(15):
        a, _ = f.predict(obs)
        m = est.model_states[0].state
        assert m[K.S_T] == pytest.approx(env.unwrapped.simulator.time_s, abs=1e-12)
        obs, *_ = env.step(a)
    assert est.n_measured == 14 and 1.05 < est.force_scale < 1.2 and f.last["force_scale"] == est.force_scale
    env.close()


def test_filter_refuses_an_estimator_that_does_not_fit():
    env = gym.make(PAPER, task={"length_mm": 5.0})
    other = gym.make(PAPER, task={"length_mm": 5.0})
    est = StateEstimator(env, "model")
    with pytest.raises(ValueError, match="disagrees"):
        PredictiveSafetyFilter(ConstantAction(1.0), env, FilterConfig(state_source="plant"), estimator=est)
    with pytest.raises(ValueError, match="disagrees"):
        PredictiveSafetyFilter(ConstantAction(1.0), env, estimator=est, adapt=False)
    with pytest.raises(ValueError, match="StateEstimator of this env"):
        PredictiveSafetyFilter(ConstantAction(1.0), other, estimator=est)
    with pytest.raises(ValueError, match="config must be a FilterConfig"):
        PredictiveSafetyFilter(ConstantAction(1.0), env, 0.98)
    with pytest.raises(TypeError, match="adapt_rat"):
        PredictiveSafetyFilter(ConstantAction(1.0), env, adapt_rat=0.3)
    g = GreedyTwin(env, FilterConfig(state_source="model"))
    assert isinstance(g.estimator, StateEstimator) and g.estimator.state_source == "model"
    env.close()
    other.close()


# ---------------------------------------------------------------------- bit for bit
class _Wobble:
    """A policy whose requests rise and fall (interventions, bracket searches, warm starts)."""

    def __init__(self):
        self.t = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.t += 1
        return np.array([math.sin(0.4 * self.t)], np.float32), state


def _pass(env, make, steps: int = 40, manual: bool = False) -> list:
    f = make()
    obs, _ = env.reset(seed=3)
    out = []
    for _ in range(steps):
        if manual:       # predict = estimate, then certify
            req, _ = f.policy.predict(obs)
            f.estimator.update(obs)
            a = np.array([f.certify_action(f.estimator.states(), float(req[0]))], np.float32)
        else:
            a, _ = f.predict(obs)
        obs, r, term, trunc, info = env.step(a)
        out.append((float(a[0]).hex(), float(r).hex(), float(info["deviation_um"]).hex(),
                    *(repr(v) for v in f.last.values())))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("env_id, kw", [
    (PAPER, {"margin": 0.9, "horizon_s": 0.3}),
    (PAPER, {"state_source": "model", "ensemble": 2, "max_feed_rise": 0.1}),
    (REAL_TRAD, {"horizon_s": 1.0, "state_source": "measured", "ensemble": 2, "link_gain": 0.4,
                 "max_feed_rise": 0.1}),
])
def test_a_config_built_filter_decides_bit_for_bit_as_a_keyword_built_one(env_id, kw):
    env = gym.make(env_id, task={"length_mm": 15.0, "workpiece": STEP})
    keyword = _pass(env, lambda: PredictiveSafetyFilter(_Wobble(), env, **kw))
    assert any("True" in row[6] for row in keyword)          # it intervened somewhere
    config = FilterConfig(**kw)
    assert _pass(env, lambda: PredictiveSafetyFilter(_Wobble(), env, config)) == keyword
    assert _pass(env, lambda: PredictiveSafetyFilter(_Wobble(), env, config.to_dict())) == keyword
    assert _pass(env, lambda: PredictiveSafetyFilter(
        _Wobble(), env, estimator=StateEstimator.from_config(env, config), **kw)) == keyword
    assert _pass(env, lambda: PredictiveSafetyFilter(_Wobble(), env, config), manual=True) == keyword
    env.close()


def test_shipped_policy_filter_spec_is_its_config():
    from agents import load_policy
    pol = load_policy("millenv/RoboticMilling-DualMotor-Realistic-v1")
    assert pol.filter_spec == FilterConfig.from_dict(_shipped("DualMotor-Realistic-v1.json"))
    env = pol.make_env(task={"length_mm": 3.0})
    ctrl = pol.controller(env)
    assert isinstance(ctrl, PredictiveSafetyFilter) and ctrl.config == pol.filter_spec
    assert ctrl.estimator.state_source == "model" and ctrl.estimator.gear_scales == (0.85, 1.0, 1.15)
    env.close()
