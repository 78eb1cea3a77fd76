"""Tests of the Gymnasium environment (millenv.envs.milling_feed)."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import millenv
from millenv.envs import ENV_IDS, register_envs
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.envs.wrappers import SafetyGymnasiumWrapper

SHORT = dict(length_mm=10.0)


def rollout(env, seed: int, n: int, actions=None):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    rewards, infos = [], []
    for k in range(n):
        a = env.action_space.sample() if actions is None else actions[k]
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            break
    return np.array(out), np.array(rewards), infos


# ---------------------------------------------------------------------------------- registration
def test_registration_idempotent_and_ids():
    register_envs()
    register_envs()
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert isinstance(spec.entry_point, str)
        assert spec.max_episode_steps > 0
    assert gym.make("millenv/RoboticMilling-DualMotor-v0", **SHORT).unwrapped.drive == "dual"
    assert gym.make("millenv/RoboticMilling-Traditional-v0", **SHORT).unwrapped.drive == "traditional"
    assert gym.make("millenv/RoboticMilling-v0", drive="dual", **SHORT).unwrapped.drive == "dual"


@pytest.mark.parametrize("env_id", list(ENV_IDS))
@pytest.mark.parametrize("obs_mode", ["privileged", "sensors"])
def test_gymnasium_check_env(env_id, obs_mode):
    from gymnasium.utils.env_checker import check_env
    env = gym.make(env_id, observation_mode=obs_mode, **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env
    env = gym.make(env_id, **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


def test_gymnasium_check_env_with_render():
    from gymnasium.utils.env_checker import check_env
    env = gym.make("millenv/RoboticMilling-v0", render_mode="rgb_array", **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_check_env_relative_random_dr():
    from gymnasium.utils.env_checker import check_env
    env = MillingFeedEnv("traditional", action_mode="relative", workpiece="random",
                         domain_randomization=True, observation_mode="sensors", **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


# ---------------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("kw", [dict(), dict(workpiece="random", domain_randomization=True,
                                             observation_mode="sensors", drive="dual")])
def test_seeded_rollouts_identical(kw):
    a = rollout(MillingFeedEnv(**{**SHORT, **kw}), 7, 40)
    b = rollout(MillingFeedEnv(**{**SHORT, **kw}), 7, 40)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_different_seeds_differ_for_random_workpiece():
    env = MillingFeedEnv(workpiece="random", **SHORT)
    env.reset(seed=1)
    h1 = env._wp.depth_mm.copy()
    env.reset(seed=2)
    assert not np.array_equal(h1, env._wp.depth_mm)


@pytest.mark.parametrize("mode", ["absolute", "mrr"])
def test_pickle_round_trip_continues_identically(mode):
    env = MillingFeedEnv(workpiece="random", domain_randomization=True, action_mode=mode, **SHORT)
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([0.2], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(5):
        o1, r1, *_ = env.step(np.array([-0.3], np.float32))
        o2, r2, *_ = clone.step(np.array([-0.3], np.float32))
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
    # the generator is part of the state: the next random episode matches too
    np.testing.assert_array_equal(env.reset()[0], clone.reset()[0])


# ---------------------------------------------------------------------------------- vector envs
def test_subproc_vec_env_smoke():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv
    # "module:id" makes the worker (forkserver start) import millenv, which registers the ids
    venv = make_vec_env("millenv:millenv/RoboticMilling-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv,
                        env_kwargs=dict(length_mm=2.0))
    try:
        obs = venv.reset()
        for _ in range(5):
            obs, rew, done, info = venv.step(np.zeros((2, 1), np.float32))
        assert obs.shape == (2, venv.observation_space.shape[0])
        assert np.all(np.isfinite(rew))
    finally:
        venv.close()


def test_make_vec_sync():
    venv = gym.make_vec("millenv/RoboticMilling-Traditional-v0", num_envs=2, vectorization_mode="sync",
                        **SHORT)
    obs, _ = venv.reset(seed=0)
    for _ in range(3):
        obs, r, term, trunc, info = venv.step(np.zeros((2, 1), np.float32))
    assert obs.shape[0] == 2 and np.all(np.isfinite(r))
    venv.close()


def test_make_vec_async():
    venv = gym.make_vec("millenv:millenv/RoboticMilling-DualMotor-v0", num_envs=2,
                        vectorization_mode="async", length_mm=2.0)
    try:
        obs, _ = venv.reset(seed=0)
        for _ in range(3):
            obs, r, term, trunc, info = venv.step(np.zeros((2, 1), np.float32))
        assert obs.shape[0] == 2 and np.all(np.isfinite(r))
    finally:
        venv.close()


def test_dummy_vec_env():
    from stable_baselines3.common.env_util import make_vec_env
    venv = make_vec_env("millenv/RoboticMilling-DualMotor-v0", n_envs=2, seed=0,
                        env_kwargs=dict(length_mm=2.0))
    obs = venv.reset()
    assert obs.shape == (2, venv.observation_space.shape[0]) and np.all(np.isfinite(obs))
    finished = np.zeros(2, bool)
    for _ in range(400):                          # 2 mm at S_min..S_max ends in < 400 steps
        obs, rew, done, infos = venv.step(np.zeros((2, 1), np.float32))
        assert rew.shape == (2,) and np.all(np.isfinite(rew)) and all("cost" in i for i in infos)
        finished |= done
        if finished.all():
            break
    assert finished.all()                         # both copies reached the pass end and auto-reset
    assert all("terminal_observation" in i for i, d in zip(infos, done) if d)
    venv.close()


# ---------------------------------------------------------------------------------- physics plumbing
@pytest.mark.parametrize("drive,feed", [("traditional", 4.0), ("dual", 6.0)])
@pytest.mark.parametrize("fidelity", ["fast", "reference"])
def test_fixed_feed_reproduces_simulate_pass(drive, feed, fidelity):
    L, h0 = 20.0, 1.0
    env = MillingFeedEnv(drive, length_mm=L, depth_mm=h0, initial_feed_mm_s=feed,
                         feed_min_mm_s=feed - 1.0, feed_max_mm_s=feed + 1.0, fidelity=fidelity)
    env.reset(seed=0)
    a = np.array([0.0], np.float32)       # the middle of [feed-1, feed+1]
    infos, terminated, n = [], False, 0
    while not terminated:
        _, _, terminated, truncated, info = env.step(a)
        infos.append(info)
        n += 1
        assert not truncated and n < 10_000
    final = infos[-1]
    params = env.base_params
    ref = millenv.simulate_pass(drive, feed, h0, length_mm=L, params=params, record=False)
    assert final["d_um"] == pytest.approx(ref.d_um, rel=0.01)
    # time-weighted mean of the per-step means is the same d
    t = np.array([i["interval_s"] for i in infos])
    dm = np.array([i["deviation_mean_um"] for i in infos])
    assert np.sum(t * dm) / np.sum(t) == pytest.approx(ref.d_um, rel=0.01)
    assert final["cycle_time_s"] == pytest.approx(ref.duration_s, rel=0.01)
    assert {"is_success", "violation_time_s"} <= set(final)


def test_faster_admissible_pass_has_higher_return():
    # dual drive: deviations << 180 um, so both passes are admissible
    rets = []
    # (start at the commanded feed: a feed step excites an acceleration transient)
    for a, feed in ((-0.5, 6.0), (0.5, 10.0)):
        env = MillingFeedEnv("dual", length_mm=5.0, feed_min_mm_s=4.0, feed_max_mm_s=12.0,
                             initial_feed_mm_s=feed)
        env.reset(seed=0)
        ret, term, info = 0.0, False, {}
        while not term:
            _, r, term, _, info = env.step(np.array([a], np.float32))
            ret += r
        assert info["is_success"] and info["violation_time_s"] == 0.0
        rets.append(ret)
    assert rets[1] > rets[0]


def test_reward_terms_and_cost_in_info():
    env = MillingFeedEnv("traditional", length_mm=3.0, admissible_deviation_um=1.0)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([1.0], np.float32))
    terms = {k: v for k, v in info.items() if k.startswith("reward_")}
    assert {"reward_mrr", "reward_time", "reward_violation", "reward_excess", "reward_overload"} <= set(terms)
    assert r == pytest.approx(sum(terms.values()))
    assert info["cost"] == pytest.approx(info["cost_deviation"] + info["cost_overload"])
    assert info["cost_deviation"] == pytest.approx(1.0)      # 1 um is always exceeded
    for k in ("deviation_um", "deviation_mean_um", "feed_mm_s", "mrr_mm3_s", "x_mm", "depth_mm", "time_s"):
        assert np.isfinite(info[k])
    assert info["feed_mm_s"] == pytest.approx(8.0)


def test_safety_wrapper_six_tuple():
    env = SafetyGymnasiumWrapper(gym.make("millenv/RoboticMilling-v0", **SHORT))
    env.reset(seed=0)
    out = env.step(env.action_space.sample())
    assert len(out) == 6
    assert out[2] == out[5]["cost"]


def test_relative_mode_rate_limit():
    env = MillingFeedEnv(action_mode="relative", max_feed_change=0.1, **SHORT)
    env.reset(seed=0)
    f0 = env._feed
    _, _, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["feed_mm_s"] == pytest.approx(f0 + 0.1 * (env.feed_max - env.feed_min))
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([-1.0], np.float32))
    assert info["feed_mm_s"] == pytest.approx(env.feed_min)


def test_check_env_mrr_mode():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    env = MillingFeedEnv("traditional", action_mode="mrr", workpiece="random", **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    sb3_check_env(MillingFeedEnv("dual", action_mode="mrr", workpiece="step", **SHORT))


def test_mrr_mode_feed_follows_the_depth_ahead():
    """At a = 0 the removal rate is held: the feed halves where the depth doubles, and it does
    so before the tool reaches the step (lookahead: one interval at S_max + 0.5 mm)."""
    env = MillingFeedEnv(action_mode="mrr", workpiece="step", depth_mm=0.5, length_mm=20.0,
                         initial_feed_mm_s=3.0, max_feed_change=0.05)
    env.reset(seed=0)
    rows, done = [], False
    while not done:
        x_before = env.unwrapped._sim.s_mm
        _, _, term, trunc, info = env.step(np.array([0.0], np.float32))
        rows.append((x_before, info["feed_mm_s"]))
        done = term or trunc
    x, f = np.array(rows).T
    ahead = env.feed_max * env.control_interval_s + 0.5
    assert np.all(f[x < 10.0 - ahead - 1e-9] == pytest.approx(3.0))
    assert np.all(f[x >= 10.0 - ahead + 0.05] == pytest.approx(1.5))
    # a relative change of Q: +1 raises S by max_feed_change at an unchanged depth
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["feed_mm_s"] == pytest.approx(3.0 * 1.05)


@pytest.mark.parametrize("gamma,ratio", [(0.0, 1.0), (2.0, 0.25)])
def test_mrr_depth_exponent_sets_the_feed_change_at_a_depth_step(gamma, ratio):
    env = MillingFeedEnv(action_mode="mrr", mrr_depth_exponent=gamma, workpiece="step", depth_mm=0.5,
                         length_mm=20.0, initial_feed_mm_s=3.0)
    env.reset(seed=0)
    feeds, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.array([0.0], np.float32))
        feeds.append(info["feed_mm_s"])
        done = term or trunc
    assert feeds[0] == pytest.approx(3.0) and feeds[-1] == pytest.approx(3.0 * ratio)
    with pytest.raises(ValueError, match="mrr_depth_exponent"):
        MillingFeedEnv(action_mode="mrr", mrr_depth_exponent=3.5)


def test_mrr_mode_does_not_wind_up_at_the_feed_limits():
    env = MillingFeedEnv(action_mode="mrr", max_feed_change=0.5, **SHORT)
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["feed_mm_s"] == pytest.approx(env.feed_max)
    _, _, _, _, info = env.step(np.array([-1.0], np.float32))   # one step down leaves S_max at once
    assert info["feed_mm_s"] == pytest.approx(0.5 * env.feed_max)


@pytest.mark.parametrize("wp", ["flat", "step", "ramp", "random",
                                {"x_mm": [0.0, 5.0, 10.0], "depth_mm": [0.5, 1.2, 0.8]}])
def test_workpieces_and_reset_option(wp):
    env = MillingFeedEnv(**SHORT)
    obs, _ = env.reset(seed=0, options={"workpiece": wp})
    assert env.observation_space.contains(obs)
    if isinstance(wp, dict):
        assert env._wp.depth_mm[1] == 1.2
        assert obs[3] == pytest.approx(0.5)
    if wp == "step":
        assert env._wp.depth_mm.max() == pytest.approx(2 * env.depth_mm)
    # the choice persists to later resets: the same profile (a random one is drawn anew)
    before = env.workpiece
    env.reset()
    if wp == "random":
        assert not np.array_equal(env.workpiece.depth_mm, before.depth_mm)
    else:
        assert np.array_equal(env.workpiece.depth_mm, before.depth_mm)
        assert np.array_equal(env.workpiece.x_mm, before.x_mm)


def test_domain_randomization_changes_params():
    env = MillingFeedEnv(domain_randomization={"k_f_scale": (1.5, 1.6)}, **SHORT)
    _, info = env.reset(seed=0)
    assert 1.5 <= info["domain"]["k_f_scale"] <= 1.6
    base = env.base_params.process.empirical.k_f
    assert env._sim.params.process.empirical.k_f == pytest.approx(base * info["domain"]["k_f_scale"])


def test_terminated_at_pass_end_and_overload():
    env = MillingFeedEnv(length_mm=1.0)
    env.reset(seed=0)
    term, n = False, 0
    while not term:
        _, _, term, trunc, info = env.step(np.array([1.0], np.float32))
        assert not trunc
        n += 1
    assert info["terminated_by"] == "pass_end" and info["x_mm"] >= 1.0
    with pytest.raises(RuntimeError):
        env.step(np.array([0.0], np.float32))
    env = MillingFeedEnv(terminate_on_overload=True, admissible_deviation_um=10.0, overload_factor=2.0,
                         **SHORT)
    env.reset(seed=0)
    _, r, term, _, info = env.step(np.array([1.0], np.float32))
    assert term and info["terminated_by"] == "overload" and not info["is_success"]
    assert info["reward_overload"] == -env.w["w_overload"]


def test_time_limit_truncates():
    env = gym.make("millenv/RoboticMilling-v0", max_episode_steps=3, **SHORT)
    env.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, _ = env.step(np.array([-1.0], np.float32))
    assert trunc and not term


# ---------------------------------------------------------------------------------- rendering
def test_render_rgb_array():
    env = MillingFeedEnv(render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.0], np.float32))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 0
    pickle.loads(pickle.dumps(env))       # a figure does not break pickling
    env.close()


def test_render_human_headless():
    import matplotlib
    matplotlib.use("Agg")
    env = MillingFeedEnv(render_mode="human", **SHORT)
    env.reset(seed=0)
    env.step(np.array([0.0], np.float32))
    fig = env._fig                                # drawn on reset and step, headless
    assert fig is not None and len(fig.axes) == 3
    assert len(fig.axes[0].lines) == 1 and len(fig.axes[0].lines[0].get_xdata()) == 2   # reset + 1 step
    env.close()
    assert env._fig is None


# ---------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad):
    env = MillingFeedEnv(**SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([bad], np.float32))


def test_out_of_range_action_is_clipped():
    env = MillingFeedEnv(**SHORT)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0], np.float32))
    assert info["feed_mm_s"] == pytest.approx(env.feed_max)


@pytest.mark.parametrize("kw,name", [
    (dict(drive="hydraulic"), "drive"),
    (dict(feed_min_mm_s=0.0), "feed_min_mm_s"),
    (dict(feed_min_mm_s=5.0, feed_max_mm_s=4.0), "feed_max_mm_s"),
    (dict(feed_max_mm_s=1e3), "feed_max_mm_s"),
    (dict(action_mode="delta"), "action_mode"),
    (dict(max_feed_change=0.0), "max_feed_change"),
    (dict(initial_feed_mm_s=100.0), "initial_feed_mm_s"),
    (dict(observation_mode="oracle"), "observation_mode"),
    (dict(preview_points=-1), "preview_points"),
    (dict(preview_spacing_mm=0.0), "preview_spacing_mm"),
    (dict(control_interval_s=0.0), "control_interval_s"),
    (dict(length_mm=1e4), "length_mm"),
    (dict(depth_mm=7.0), "depth_mm"),
    (dict(workpiece="wavy"), "workpiece"),
    (dict(workpiece={"x_mm": [0, 1], "depth_mm": [1, 9]}), "workpiece"),
    (dict(admissible_deviation_um=-1.0), "admissible_deviation_um"),
    (dict(w_time=-1.0), "w_time"),
    (dict(w_violation=float("nan")), "w_violation"),
    (dict(overload_factor=0.5), "overload_factor"),
    (dict(domain_randomization={"k_f_scale": (1.2, 0.8)}), "k_f_scale"),
    (dict(domain_randomization={"mass": (1, 2)}), "domain_randomization"),
    (dict(fidelity="ultra"), "fidelity"),
    (dict(render_mode="ansi"), "render_mode"),
])
def test_invalid_kwargs_raise_naming_kwarg(kw, name):
    with pytest.raises(ValueError, match=name):
        MillingFeedEnv(**kw)


def test_bad_reset_option():
    env = MillingFeedEnv(**SHORT)
    with pytest.raises(ValueError, match="workpiece"):
        env.reset(options={"workpiece": "wavy"})
    with pytest.raises(ValueError, match="unknown"):
        env.reset(options={"speed": 1})


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError):
        MillingFeedEnv(**SHORT).step(np.array([0.0], np.float32))
