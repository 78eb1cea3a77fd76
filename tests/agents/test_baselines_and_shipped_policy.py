"""Tests of the feed-control baselines and the shipped policy (agents/)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents import (AdaptiveFeedPI, FeedEnvSpec, FixedFeed, Oracle, ScheduleFeed,
                    best_fixed_feed, force_reference, load_policy, oracle_schedule, run_episode)
from agents import model_env
from agents.oracle import GREEDY_INTERFACES
from millenv.envs.config import override

SHORT = {"drive": "traditional", "task": {"length_mm": 15.0}}


@pytest.fixture(scope="module")
def env():
    e = gym.make("millenv/RoboticMilling-Traditional-v0", task={"length_mm": 15.0})
    yield e
    e.close()


def test_feed_to_action_absolute_roundtrip(env):
    spec = FeedEnvSpec.from_env(env)
    u = env.unwrapped
    for s in (u.feed_min, 1.7, 4.0, u.feed_max):
        a = spec.feed_to_action(s)
        assert a.shape == (1,) and a.dtype == np.float32
        assert u._map_action(a) == pytest.approx(s, rel=1e-6)
    assert spec.feed_to_action(100.0)[0] == 1.0 and spec.feed_to_action(0.0)[0] == -1.0


def test_feed_to_action_relative():
    e = model_env(override(SHORT, action_mode="relative", max_feed_change=0.1))
    obs, _ = e.reset(seed=0)
    spec = FeedEnvSpec.from_env(e)
    a = spec.feed_to_action(e.feed_min + 0.3, obs)           # within one step's change
    e.step(a)
    assert e._feed == pytest.approx(e.feed_min + 0.3, rel=1e-5)
    with pytest.raises(ValueError, match="obs is needed"):
        spec.feed_to_action(1.0)
    # a FixedFeed reaches its feed through rate-limited steps
    r = run_episode(e, FixedFeed(e, 3.0))
    assert r.feed_mm_s[0] < 3.0 and r.feed_mm_s[-1] == pytest.approx(3.0, rel=1e-5)


def test_fixed_feed_runs_and_commands_its_feed(env):
    pol = FixedFeed(env, 2.5)
    r = run_episode(env, pol, seed=0)
    assert r.finished and r.steps > 10
    np.testing.assert_allclose(r.feed_mm_s, 2.5, rtol=1e-5)
    assert r.cycle_time_s == pytest.approx(15.0 / 2.5, rel=0.05)
    assert r.mrr_mm3_s == pytest.approx(12.0 * 0.5 * 2.5, rel=0.05)   # B h S (B = 12 mm)
    obs, _ = env.reset(seed=0)
    a, state = pol.predict(obs)
    assert a.shape == (1,) and state is None
    ab, _ = pol.predict(np.stack([obs, obs]))
    assert ab.shape == (2, 1)
    with pytest.raises(ValueError, match="observation must have shape"):
        pol.predict(obs[:3])
    with pytest.raises(ValueError):
        FixedFeed(env, -1.0)


def test_best_fixed_feed_is_the_admissible_boundary():
    res = best_fixed_feed(SHORT, "flat", full_output=True, tol_mm_s=0.02)
    assert res.admissible and 0.5 <= res.feed_mm_s < 8.0
    adm = 180.0
    assert res.peak_deviation_um <= adm and res.violation_time_s == 0.0
    # just above the boundary the pass is not admissible
    e = model_env(SHORT, "flat")
    above = run_episode(e, FixedFeed(e, res.feed_mm_s + 0.05))
    assert above.peak_deviation_um > adm or above.violation_time_s > 0
    # a steady start (no feed step at t = 0) admits a faster feed; a deeper cut a slower one
    steady = best_fixed_feed(SHORT, "flat", steady_start=True, tol_mm_s=0.02)
    deep = best_fixed_feed(override(SHORT, depth_mm=1.0), "flat", steady_start=True, tol_mm_s=0.02)
    assert steady > res.feed_mm_s and deep < steady
    with pytest.raises(ValueError, match="margin"):
        best_fixed_feed(SHORT, margin=1.5)


def test_force_reference_meets_the_target():
    info = force_reference(SHORT, full_output=True)
    assert 0 < info["force_ref_n"] < 1e3 and info["target_um"] < 180.0
    f_ok, d_ok = info["cuts"][info["feed_mm_s"]]
    assert d_ok <= info["target_um"] and f_ok == pytest.approx(info["force_ref_n"])


def test_adaptive_pi_regulates_force_and_stays_admissible(env):
    pol = AdaptiveFeedPI(env, env_kwargs=SHORT)
    fref = pol.force_ref_n
    forces = []
    r = run_episode(env, pol, seed=0, stop=lambda info: forces.append(info["force_y_n"]) and False)
    assert r.finished
    late = np.abs(forces[len(forces) // 2:])
    assert np.mean(late) == pytest.approx(fref, rel=0.05)          # the load is regulated
    assert r.peak_deviation_um <= 180.0 and r.violation_time_s == 0.0
    assert r.feed_mm_s[0] <= env.unwrapped.feed_min + 1e-6        # starts from the env's feed
    assert np.all(np.diff(r.feed_mm_s) <= r.feed_mm_s[:-1] * 0.0501 + 1e-9)   # rate-limited rise
    # a deeper cut makes the controller slow down
    deep = gym.make("millenv/RoboticMilling-Traditional-v0", task={"length_mm": 15.0, "depth_mm": 1.0})
    r2 = run_episode(deep, AdaptiveFeedPI(deep, fref), seed=0)
    assert np.mean(r2.feed_mm_s[-20:]) < 0.8 * np.mean(r.feed_mm_s[-20:])


def test_adaptive_pi_overload_reaction_and_teach_in(env):
    pol = AdaptiveFeedPI(env, 10.0, overload_ratio=1.2, hold_s=0.1)
    obs, _ = env.reset(seed=0)
    i_f = pol.spec.index("force_y")
    pol.predict(obs, episode_start=[True])
    o = obs.copy()
    o[i_f] = 0.05                          # 5 N: below the reference -> the feed rises
    for _ in range(30):
        pol.predict(o)
    s_before = pol._st[0]["u"]
    assert math.exp(s_before) > 2 * pol.s_lo
    o[i_f] = 0.30                          # 30 N: overload -> FMIN
    a, _ = pol.predict(o)
    assert pol.spec.feed_to_action(pol.s_lo)[0] == pytest.approx(a[0])
    assert pol._st[0]["u"] < s_before
    # teach-in: the reference is the mean force of the first cut at the programmed feed
    t = AdaptiveFeedPI(env, teach_in=True, programmed_feed_mm_s=1.0, teach_in_mm=3.0)
    assert t.force_ref_n is None
    r = run_episode(env, t, seed=0)
    assert r.finished and t.force_ref_n is not None and t.force_ref_n > 0
    with pytest.raises(ValueError, match="overload_action"):
        AdaptiveFeedPI(env, 10.0, overload_action="explode")
    sens = gym.make("millenv/RoboticMilling-Traditional-v0", observation={"mode": "sensors", "force_sensor": False}, task={"length_mm": 15.0})
    with pytest.raises(ValueError, match="force measurement"):
        AdaptiveFeedPI(sens, 10.0)


def test_schedule_feed_follows_schedule_with_lookahead(env):
    pol = ScheduleFeed(env, [0.0, 7.0, 7.5, 15.0], [3.0, 3.0, 1.0, 1.0], lookahead_mm=0.5)
    r = run_episode(env, pol, seed=0)
    x, s = r.x_mm, r.feed_mm_s
    assert np.all(s[x < 5.0][5:] == pytest.approx(3.0, rel=1e-5))
    assert np.all(s[x > 7.6] <= 1.0 + 1e-5)            # dropped before reaching the slow part


def test_oracle_beats_fixed_feed_and_is_admissible():
    kw = override(SHORT, length_mm=20.0)
    wp = {"x_mm": [0.0, 10.0, 10.001, 20.0], "depth_mm": [0.5, 0.5, 1.0, 1.0]}
    sched = oracle_schedule(kw, wp, knot_spacing_mm=2.5, iterations=8, verify_rounds=4, polish_rounds=4)
    assert sched["simulations"] <= 1 + 8 + 4 + 4 + 1
    orc = Oracle(kw, wp, knot_spacing_mm=2.5, iterations=8, verify_rounds=4, polish_rounds=4)
    assert orc.schedule is sched                                   # cached per workpiece
    e = model_env(override(kw, **orc.env_overrides), wp)      # the GreedyTwin plan acts in its own interface
    orc.bind(e)
    r = run_episode(e, orc)
    assert r.finished and r.violation_time_s == 0.0 and r.peak_deviation_um <= 180.0
    # the Oracle acts as the better of its two admissible plans, and reproduces its planned MRR
    assert sched["mrr_mm3_s"] == max(sched["schedule_mrr_mm3_s"], sched["greedy_mrr_mm3_s"])
    if orc.method == "greedy_twin":                    # the winning GreedyTwin's interface is the Oracle's
        assert orc.env_overrides in [dict(i) for i in GREEDY_INTERFACES]
    assert r.mrr_mm3_s == pytest.approx(sched["mrr_mm3_s"], rel=1e-9)
    e = model_env(kw, wp)
    s_fix = best_fixed_feed(kw, wp, tol_mm_s=0.02)
    rf = run_episode(e, FixedFeed(e, s_fix))
    assert r.mrr_mm3_s > 1.1 * rf.mrr_mm3_s
    # the schedule is slower on the deeper half
    xk, fk = orc.x_knots, orc.feed_knots
    assert np.median(fk[xk > 11]) < np.median(fk[(xk > 4) & (xk < 9)])


def test_oracle_polish_only_keeps_admissible_improvements():
    kw = override(SHORT, length_mm=20.0)
    raw = oracle_schedule(kw, "flat", knot_spacing_mm=2.5, iterations=6, verify_rounds=2, polish_rounds=0)
    pol = oracle_schedule(kw, "flat", knot_spacing_mm=2.5, iterations=6, verify_rounds=2, polish_rounds=6)
    assert raw["simulations"] <= 1 + 6 + 2 + 1 < pol["simulations"]
    target = 180.0 * (1 - 0.005)
    for s in (raw, pol):
        assert s["violation_time_s"] == 0.0 and s["peak_deviation_um"] <= target
    # a coarse bisection leaves the knots below their limit: the polish raises the schedule's MRR
    assert pol["schedule_mrr_mm3_s"] > raw["schedule_mrr_mm3_s"]
    with pytest.raises(ValueError, match="polish_rounds"):
        oracle_schedule(kw, "flat", polish_rounds=-1)


def test_oracle_rejects_domain_randomisation():
    with pytest.raises(ValueError, match="domain_randomization"):
        Oracle({**SHORT, "domain_randomization": True}, "flat")


def test_shipped_mrr_policy_records_its_recipe_and_interface():
    """Traditional-MRR-v2's policy records its recipe (ppo.yml's entry for the id), and the bare
    id carries the interface it was trained with: the iso-deviation feed-forward, the hold and
    its settle interval, and the ZV feed shaper."""
    import json

    from agents.sb3 import shipped_policy_path
    from tests.helpers import assert_recorded_recipe
    path = shipped_policy_path("millenv/RoboticMilling-Traditional-MRR-v2")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert_recorded_recipe(meta)
    pol = load_policy(path)
    env = pol.make_env(task={"workpiece": "step", "length_mm": 10.0})
    assert env.unwrapped.mrr_feedforward == "iso_deviation" and env.unwrapped.mrr_max_feed_rise == 1.25
    assert env.unwrapped.mrr_hold_on_change == 0.05 and env.unwrapped.mrr_hold_settle_intervals == 1
    obs, _ = env.reset(seed=0)
    assert env.unwrapped.simulator.feed_zv_half_s == pytest.approx(0.5 * 0.0743 / (1 - 0.057**2) ** 0.5)
    a, _ = pol.predict(obs)
    assert env.action_space.contains(a)


MRR_V2 = "millenv/RoboticMilling-Traditional-MRR-v2"


def test_shipped_policy_loads_and_acts():
    import json

    from agents.sb3 import shipped_policy_path
    path = shipped_policy_path(MRR_V2)
    assert path.stat().st_size < 1_000_000
    meta = json.loads(path.with_suffix(".json").read_text())
    assert "command" in meta and meta["drive"] == "traditional"
    pol = load_policy(MRR_V2)
    assert pol.obs_rms is not None                      # trained with VecNormalize
    env = gym.make(MRR_V2, task={"length_mm": 15.0})
    pol.check_env(env)
    with pytest.raises(ValueError):                     # another interface: refused, not misread
        pol.check_env(gym.make(MRR_V2, observation={"preview_points": 11}, task={"length_mm": 15.0}))
    r = run_episode(env, pol, seed=0)
    assert r.finished and r.steps > 10
    assert np.all(np.isfinite(r.feed_mm_s)) and np.ptp(r.feed_mm_s) > 0.1   # it adapts the feed
    assert 0.5 <= r.feed_mm_s.mean() <= 8.0
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs, deterministic=True)
    a2, _ = pol.predict(obs, deterministic=True)
    assert a.shape == (1,) and a.dtype == np.float32 and np.all(np.isfinite(a))
    assert np.all(np.abs(a) <= 1) and np.array_equal(a, a2)
    # it reacts to what it sees: the same mid-pass state with the last interval's deviation well
    # inside the limit (0.3 delta_ADM) or well over it (1.5 delta_ADM, all the interval over):
    # it raises the removal rate in the first and cuts it in the second (measured: +1 and -1)
    spec = FeedEnvSpec.from_env(env)
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0], np.float32))
    safe, over = obs.copy(), obs.copy()
    for name in ("dev_peak", "dev_mean", "dev_signed_mean"):
        safe[spec.index(name)], over[spec.index(name)] = 0.3, 1.5
    safe[spec.index("violation_fraction")], over[spec.index("violation_fraction")] = 0.0, 1.0
    a_safe, _ = pol.predict(safe, deterministic=True)
    a_over, _ = pol.predict(over, deterministic=True)
    assert a_safe[0] > 0.5 and a_over[0] < -0.5
    # a batch is acted on row by row, deterministically
    ab, _ = pol.predict(np.stack([safe, over]), deterministic=True)
    assert ab.shape == (2, 1) and np.array_equal(ab[:, 0], [a_safe[0], a_over[0]])
    with pytest.raises(ValueError, match="observation shape"):
        pol.predict(obs[:-1])


def test_deviation_shield_caps_feed_only_near_the_limit(env):
    from agents import DeviationShield
    inner = FixedFeed(env, 6.0)
    sh = DeviationShield(inner, env, threshold=0.95, gain=5.0)
    obs, _ = env.reset(seed=0)
    i_dev, i_feed = sh.spec.index("dev_peak"), sh.spec.index("feed_cmd")
    o = obs.copy()
    o[i_feed] = 2.0 / env.unwrapped.feed_max
    o[i_dev] = 0.5                                    # far from the limit: passes through
    assert sh.predict(o)[0] == pytest.approx(inner.predict(o)[0])
    o[i_dev] = 1.05                                   # 10 % over the threshold: cut by 50 %
    a, _ = sh.predict(o)
    assert env.unwrapped._map_action(a) == pytest.approx(1.0, rel=1e-4)
    assert sh.interventions == 1
    with pytest.raises(ValueError, match="threshold"):
        DeviationShield(inner, env, threshold=0.0)


class _ConstAction:
    def __init__(self, a):
        self.a = np.array([a], np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.a.copy(), state


def test_deviation_shield_in_the_mrr_action_mode():
    from agents import DeviationShield
    from millenv.envs.milling_feed import MillingFeedEnv
    env = MillingFeedEnv(**override(SHORT, action_mode="mrr", max_feed_change=0.05, initial_feed_mm_s=2.0))
    sh = DeviationShield(_ConstAction(1.0), env, threshold=0.95, gain=5.0)
    obs, _ = env.reset(seed=0)
    o = obs.copy()
    o[sh.spec.index("dev_peak")] = 0.5
    assert sh.predict(o)[0][0] == pytest.approx(1.0)
    o[sh.spec.index("dev_peak")] = 0.96                # 1 % over the threshold: S <= 0.95 S_now
    a, _ = sh.predict(o)
    assert env._map_action(a) == pytest.approx(2.0 * 0.95, rel=1e-4)
    # baselines think in feeds: the mrr mode's action is not a function of the observation
    with pytest.raises(ValueError, match="mrr"):
        FixedFeed(env, 2.0).predict(obs)


def test_oracle_cache_is_keyed_by_the_parameters_and_survives_corruption(tmp_path, monkeypatch):
    import json

    import millenv.params as P
    from agents import oracle as O
    kw = override(SHORT, length_mm=6.0)
    args = dict(knot_spacing_mm=3.0, iterations=3, verify_rounds=1, polish_rounds=0, cache_dir=tmp_path)
    a = oracle_schedule(kw, "flat", **args)
    files = sorted(tmp_path.glob("oracle_*.json"))
    assert len(files) == 1
    # a changed calibration (k_f x 1.3 in the preset) must not reuse the old plan
    base = P.preset

    def harder(name="paper"):
        p = base(name)
        return P.replace(p, {"process.empirical.k_f": p.process.empirical.k_f * 1.3})
    monkeypatch.setattr(P, "preset", harder)
    O._CACHE.clear()
    b = oracle_schedule(kw, "flat", **args)
    assert len(list(tmp_path.glob("oracle_*.json"))) == 2
    assert b["mrr_mm3_s"] < a["mrr_mm3_s"] and b["violation_time_s"] == 0.0
    monkeypatch.setattr(P, "preset", base)
    # a corrupt cache file is named in a warning and recomputed
    O._CACHE.clear()
    files[0].write_text("{not json")
    with pytest.warns(UserWarning, match=files[0].name):
        c = oracle_schedule(kw, "flat", **args)
    assert c["mrr_mm3_s"] == pytest.approx(a["mrr_mm3_s"]) and json.loads(files[0].read_text())["mrr_mm3_s"]
