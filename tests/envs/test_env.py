"""Tests of the Gymnasium environment (millenv.envs.milling_feed)."""

from __future__ import annotations

import inspect
import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import millenv
from millenv.envs import ENV_IDS, milling_feed, register_envs
from millenv.envs.milling_feed import FORCE_SCALE_N, SLOG_X0_RAD, MillingFeedEnv
from millenv.envs.wrappers import SafetyGymnasiumWrapper
from millenv.envs.config import override

SHORT = dict(task={"length_mm": 10.0})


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
    env = gym.make(env_id, **override(SHORT, observation_mode=obs_mode))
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
    env = MillingFeedEnv("traditional",
                         domain_randomization=True, **override(SHORT, action_mode="relative", workpiece="random", observation_mode="sensors"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # a randomised plant (k_f x 1.2, backlash x 1.5) makes some random stock infeasible even at
        # S_min; the env says so (tested in test_realistic_tasks) and that is not a checker failure
        warnings.filterwarnings("ignore", message=".*random workpieces in a row were infeasible")
        check_env(env, skip_render_check=True)


# ---------------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("kw", [dict(), dict(observation={"mode": "sensors"}, task={"workpiece": "random"}, domain_randomization=True, drive="dual")])
def test_seeded_rollouts_identical(kw):
    a = rollout(MillingFeedEnv(**{**SHORT, **kw}), 7, 40)
    b = rollout(MillingFeedEnv(**{**SHORT, **kw}), 7, 40)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_different_seeds_differ_for_random_workpiece():
    env = MillingFeedEnv(**override(SHORT, workpiece="random"))
    env.reset(seed=1)
    h1 = env._wp.depth_mm.copy()
    env.reset(seed=2)
    assert not np.array_equal(h1, env._wp.depth_mm)


@pytest.mark.parametrize("mode", ["absolute", "mrr"])
def test_pickle_round_trip_continues_identically(mode):
    env = MillingFeedEnv(domain_randomization=True, **override(SHORT, workpiece="random", action_mode=mode))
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
                        env_kwargs=dict(task={"length_mm": 2.0}))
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
                        vectorization_mode="async", task={"length_mm": 2.0})
    try:
        obs, _ = venv.reset(seed=0)
        for _ in range(3):
            obs, r, term, trunc, info = venv.step(np.zeros((2, 1), np.float32))
        assert obs.shape[0] == 2 and np.all(np.isfinite(r))
    finally:
        venv.close()


def test_dummy_vec_env():
    """SB3's DummyVecEnv over the registered id is n independent copies of the env: each row is
    step for step what a single env with the same seed returns for the same actions, and a
    finished copy hands its last observation over as ``terminal_observation`` and restarts."""
    from stable_baselines3.common.env_util import make_vec_env
    env_id, kw = "millenv/RoboticMilling-DualMotor-v0", dict(task={"length_mm": 3.0})
    # different feeds per copy (dual S = 1..30 mm/s): 3.9 mm/s finishes in ~16 steps, 19.9 in ~4
    actions = np.array([[-0.8], [0.3]], np.float32)
    # the reference: one plain env per copy, seeded as make_vec_env seeds them (seed + rank)
    ref = []
    for i in range(2):
        e = gym.make(env_id, **kw)
        o0, _ = e.reset(seed=i)
        rows, term = [], False
        while not term:
            o, r, term, trunc, info = e.step(actions[i])
            assert not trunc and len(rows) < 200
            rows.append((o, r, term, info["cost"]))
        ref.append((o0, rows))
        e.close()
    n0, n1 = len(ref[0][1]), len(ref[1][1])
    assert n0 > n1 + 5 and n1 >= 2                # the copies really run different episodes

    venv = make_vec_env(env_id, n_envs=2, seed=0, env_kwargs=kw)
    space = venv.observation_space
    obs = venv.reset()
    assert obs.shape == (2, *space.shape) and obs.dtype == space.dtype == np.float32
    for i in range(2):
        np.testing.assert_array_equal(obs[i], ref[i][0])
    assert not np.array_equal(ref[0][0], np.zeros_like(ref[0][0]))
    ended = [None, None]                          # step index at which each copy first finished
    for k in range(n0):
        obs, rew, done, infos = venv.step(actions)
        assert obs.shape == (2, *space.shape) and obs.dtype == np.float32
        assert rew.shape == (2,) and done.shape == (2,) and np.all(np.isfinite(rew))
        assert all("cost" in i and np.isfinite(i["cost"]) for i in infos)
        for i in range(2):
            if ended[i] is not None:
                continue
            o_ref, r_ref, term_ref, cost_ref = ref[i][1][k]
            assert rew[i] == pytest.approx(r_ref, rel=1e-6, abs=1e-12)
            assert infos[i]["cost"] == pytest.approx(cost_ref, rel=1e-6, abs=1e-12)
            assert bool(done[i]) == term_ref
            if done[i]:                           # auto-reset: the pass's last obs is kept aside
                ended[i] = k
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o_ref)
                np.testing.assert_array_equal(obs[i], ref[i][0])        # back at the start
                assert obs[i][2] == 0.0 and o_ref[2] == pytest.approx(1.0)   # progress s / L
            else:
                np.testing.assert_array_equal(obs[i], o_ref)
                assert "terminal_observation" not in infos[i]
    assert ended == [n0 - 1, n1 - 1]              # each copy ended exactly when its reference did
    venv.close()


# ---------------------------------------------------------------------------------- physics plumbing
@pytest.mark.parametrize("drive,feed", [("traditional", 4.0), ("dual", 6.0)])
@pytest.mark.parametrize("fidelity", ["fast", "reference"])
def test_fixed_feed_reproduces_simulate_pass(drive, feed, fidelity):
    L, h0 = 20.0, 1.0
    env = MillingFeedEnv(drive, action={"initial_feed_mm_s": feed, "feed_min_mm_s": feed - 1.0, "feed_max_mm_s": feed + 1.0}, task={"length_mm": L, "depth_mm": h0}, fidelity=fidelity)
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
        env = MillingFeedEnv("dual", action={"feed_min_mm_s": 4.0, "feed_max_mm_s": 12.0, "initial_feed_mm_s": feed}, task={"length_mm": 5.0})
        env.reset(seed=0)
        ret, term, info = 0.0, False, {}
        while not term:
            _, r, term, _, info = env.step(np.array([a], np.float32))
            ret += r
        assert info["is_success"] and info["violation_time_s"] == 0.0
        rets.append(ret)
    assert rets[1] > rets[0]


def test_reward_terms_and_cost_in_info():
    env = MillingFeedEnv("traditional", task={"length_mm": 3.0, "admissible_deviation_um": 1.0})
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
    env = MillingFeedEnv(**override(SHORT, action_mode="relative", max_feed_change=0.1))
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
    env = MillingFeedEnv("traditional", **override(SHORT, action_mode="mrr", workpiece="random"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
    sb3_check_env(MillingFeedEnv("dual", **override(SHORT, action_mode="mrr", workpiece="step")))


def test_mrr_mode_feed_follows_the_depth_ahead():
    """At a = 0 the removal rate is held: the feed halves where the depth doubles, and it does
    so before the tool reaches the step (lookahead: one interval at S_max + 0.5 mm)."""
    env = MillingFeedEnv(action={"mode": "mrr", "initial_feed_mm_s": 3.0, "max_feed_change": 0.05}, task={"workpiece": "step", "depth_mm": 0.5, "length_mm": 20.0})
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
    env = MillingFeedEnv(action={"mode": "mrr", "mrr_depth_exponent": gamma, "initial_feed_mm_s": 3.0}, task={"workpiece": "step", "depth_mm": 0.5, "length_mm": 20.0})
    env.reset(seed=0)
    feeds, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.array([0.0], np.float32))
        feeds.append(info["feed_mm_s"])
        done = term or trunc
    assert feeds[0] == pytest.approx(3.0) and feeds[-1] == pytest.approx(3.0 * ratio)
    with pytest.raises(ValueError, match="mrr_depth_exponent"):
        MillingFeedEnv(action={"mode": "mrr", "mrr_depth_exponent": 3.5})


def test_mrr_mode_does_not_wind_up_at_the_feed_limits():
    env = MillingFeedEnv(**override(SHORT, action_mode="mrr", max_feed_change=0.5))
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([1.0], np.float32))
    assert info["feed_mm_s"] == pytest.approx(env.feed_max)
    _, _, _, _, info = env.step(np.array([-1.0], np.float32))   # one step down leaves S_max at once
    assert info["feed_mm_s"] == pytest.approx(0.5 * env.feed_max)


@pytest.mark.parametrize("wp", ["flat", "step", "ramp", "random",
                                {"x_mm": [0.0, 5.0, 10.0], "depth_mm": [0.5, 1.2, 0.8]}])
def test_workpieces_and_reset_option(wp):
    """The reset option's workpiece is the depth the env then reports along the pass: in
    ``info["depth_mm"]`` and in the observation (tool depth and preview), equal to the profile
    the docstring defines for the kind (or the user's knots) at ``info["x_mm"]``; it persists to
    later resets (a random one is drawn anew)."""
    L = SHORT["task"]["length_mm"]
    env = MillingFeedEnv(**SHORT)                 # default workpiece "flat": the option overrides it
    h0, P, dx = env.depth_mm, env.preview_points, env.preview_spacing_mm
    knots = {"flat": ([0.0, L], [h0, h0]),
             "step": ([0.0, L / 2, L / 2 + 1e-3, L], [h0, h0, 2 * h0, 2 * h0]),
             "ramp": ([0.0, L], [h0, 3 * h0])}
    if isinstance(wp, dict):
        knots[None] = (wp["x_mm"], wp["depth_mm"])
    expected = knots.get(wp if isinstance(wp, str) else None)

    def episode(**reset_kw):
        """(x, depth from info, obs) along a full pass at S_max (the depth does not depend on S)."""
        obs, info = env.reset(**reset_kw)
        assert env.observation_space.contains(obs)
        xs, hs, os_ = [info["x_mm"]], [info["depth_mm"]], [obs]
        term = False
        while not term:
            obs, _, term, trunc, info = env.step(np.array([1.0], np.float32))
            assert not trunc and len(xs) < 500
            xs.append(info["x_mm"])
            hs.append(info["depth_mm"])
            os_.append(obs)
        return np.array(xs), np.array(hs), np.array(os_)

    x, h, obs = episode(seed=0, options={"workpiece": wp})
    assert x[0] == 0.0 and x[-1] >= L and len(x) > 10
    np.testing.assert_allclose(obs[:, 3], h, rtol=1e-6)            # obs index 3 = the tool's depth
    if expected is not None:
        np.testing.assert_allclose(h, np.interp(x, *expected), rtol=1e-9, atol=1e-12)
        for k in (1, P):                                            # the preview looks ahead
            np.testing.assert_allclose(obs[:, 3 + k], np.interp(x + k * dx, *expected), rtol=1e-6)
    if wp == "flat":
        assert np.all(h == h0)
    elif wp == "step":
        assert np.all(h[x < L / 2] == h0) and np.all(h[x > L / 2 + 1e-3] == 2 * h0)
        assert (h == h0).sum() >= 3 and (h == 2 * h0).sum() >= 3
    elif wp == "ramp":
        assert np.all(np.diff(h) > 0) and h[-1] == pytest.approx(3 * h0, rel=0.02)
    elif wp == "random":                          # h0 * [0.5, 2.5] +- 0.1 mm, not flat
        assert np.all((h >= 0.5 * h0 - 0.1) & (h <= 2.5 * h0 + 0.1)) and np.ptp(h) > 0.05
    else:                                          # the user's knots: 0.5 -> 1.2 at 5 mm -> 0.8
        assert obs[0, 3] == pytest.approx(0.5) and h.max() == pytest.approx(1.2, abs=0.05)
    # the choice persists to later resets without the option: the same depth along the pass
    # (a random one is reproduced by the seed, and drawn anew by an unseeded reset)
    x2, h2, _ = episode(seed=0)
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(h2, h)
    x3, h3, _ = episode()
    if wp == "random":
        assert np.ptp(h3) > 0.05 and not np.allclose(np.interp(x, x3, h3), h, atol=1e-3)
    else:
        np.testing.assert_array_equal(h3, h)
    # and a later option switches it: back to the constructor's "flat"
    _, hf, _ = episode(seed=0, options={"workpiece": "flat"})
    assert np.all(hf == h0)


def test_domain_randomization_changes_params():
    env = MillingFeedEnv(domain_randomization={"k_f_scale": (1.5, 1.6)}, **SHORT)
    _, info = env.reset(seed=0)
    assert 1.5 <= info["domain"]["k_f_scale"] <= 1.6
    base = env.base_params.process.empirical.k_f
    assert env._sim.params.process.empirical.k_f == pytest.approx(base * info["domain"]["k_f_scale"])


def test_terminated_at_pass_end_and_overload():
    env = MillingFeedEnv(task={"length_mm": 1.0})
    env.reset(seed=0)
    term, n = False, 0
    while not term:
        _, _, term, trunc, info = env.step(np.array([1.0], np.float32))
        assert not trunc
        n += 1
    assert info["terminated_by"] == "pass_end" and info["x_mm"] >= 1.0
    with pytest.raises(RuntimeError):
        env.step(np.array([0.0], np.float32))
    env = MillingFeedEnv(                         **override(SHORT, terminate_on_overload=True, admissible_deviation_um=10.0, overload_factor=2.0))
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
    w, h = env._fig.get_size_inches() * env._fig.dpi
    assert img.shape == (round(h), round(w), 3)
    for _ in range(3):
        env.step(np.array([1.0], np.float32))
    img2 = env.render()
    assert img2.shape == img.shape and not np.array_equal(img2, img)   # the frame shows the new steps
    pickle.loads(pickle.dumps(env))       # a figure does not break pickling
    env.close()


def test_render_human_headless():
    """render_mode="human" under the non-interactive Agg backend: reset and step draw the
    episode so far (feed, peak deviation, depth over x) without a warning or an error, and
    ``render()`` returns None (gymnasium's contract for "human")."""
    import matplotlib
    matplotlib.use("Agg")
    env = MillingFeedEnv(render_mode="human", **SHORT)
    actions = (-1.0, 0.0, 1.0, 1.0)               # a rising feed: S_min .. S_max
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # e.g. "FigureCanvasAgg is non-interactive"
        _, info0 = env.reset(seed=0)
        assert env._fig is not None               # reset drew the start
        x, feed, dev, depth = [info0["x_mm"]], [info0["feed_mm_s"]], [np.nan], [info0["depth_mm"]]
        for a in actions:
            _, _, _, _, info = env.step(np.array([a], np.float32))
            x.append(info["x_mm"])
            feed.append(info["feed_mm_s"])
            dev.append(info["deviation_um"])
            depth.append(info["depth_mm"])
        assert env.render() is None
    fig = env._fig
    assert len(fig.axes) == 3
    ax_feed, ax_dev, ax_depth = fig.axes
    # each panel holds the whole history: the start plus one point per step, as info reports it
    (lf,), (ld,), (lh,) = ax_feed.lines, [ln for ln in ax_dev.lines if ln.get_color() == "C3"], ax_depth.lines
    for line, y in ((lf, feed), (ld, dev), (lh, depth)):
        np.testing.assert_allclose(line.get_xdata(), x)
        np.testing.assert_allclose(line.get_ydata(), y)
    assert x[-1] > x[1] > 0 and feed[-1] == pytest.approx(env.feed_max) and feed[1] == pytest.approx(env.feed_min)
    assert np.all(np.asarray(dev[1:]) > 0)
    assert ax_dev.lines[-1].get_ydata()[0] == pytest.approx(env.admissible_um)   # the limit line
    # the figure is really drawn (Agg canvas): a frame of the figure's size, not a blank one
    img = np.asarray(fig.canvas.buffer_rgba())
    w, h = fig.get_size_inches() * fig.dpi
    assert img.shape == (round(h), round(w), 4) and img.dtype == np.uint8
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 10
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
    (dict(action={"feed_min_mm_s": 0.0}), "feed_min_mm_s"),
    (dict(action={"feed_min_mm_s": 5.0, "feed_max_mm_s": 4.0}), "feed_max_mm_s"),
    (dict(action={"feed_max_mm_s": 1e3}), "feed_max_mm_s"),
    (dict(action={"mode": "delta"}), r"ActionConfig \(action=...\): mode"),
    (dict(action={"max_feed_change": 0.0}), "max_feed_change"),
    (dict(action={"initial_feed_mm_s": 100.0}), "initial_feed_mm_s"),
    (dict(observation={"mode": "oracle"}), r"ObservationConfig \(observation=...\): mode"),
    (dict(observation={"preview_points": -1}), "preview_points"),
    (dict(observation={"preview_spacing_mm": 0.0}), "preview_spacing_mm"),
    (dict(action={"control_interval_s": 0.0}), "control_interval_s"),
    (dict(task={"length_mm": 1e4}), "length_mm"),
    (dict(task={"depth_mm": 7.0}), "depth_mm"),
    (dict(task={"workpiece": "wavy"}), "workpiece"),
    (dict(task={"workpiece": {"x_mm": [0, 1], "depth_mm": [1, 9]}}), "workpiece"),
    (dict(task={"admissible_deviation_um": -1.0}), "admissible_deviation_um"),
    (dict(reward={"w_time": -1.0}), "w_time"),
    (dict(reward={"w_violation": float("nan")}), "w_violation"),
    (dict(task={"overload_factor": 0.5}), "overload_factor"),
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


@pytest.mark.parametrize("drive", ["traditional", "dual"])
def test_realistic_env_passes_the_gymnasium_checker(drive):
    from gymnasium.utils.env_checker import check_env
    env = MillingFeedEnv(drive, physics="realistic", task={"length_mm": 2.0})
    assert env.fidelity == "reference" and env.base_params.name == "realistic"
    check_env(env, skip_render_check=True)
    lo, hi = env.feed_min, env.feed_max
    assert hi == pytest.approx(33.3) and lo < hi


def test_env_uses_no_kernel_internals():
    src = inspect.getsource(milling_feed)
    assert not re.search(r"^\s*(from|import) .*\bkernel\b", src, re.M)
    assert not re.search(r"\bK\.", src) and "rec_n" not in src
    for name in (".dp", ".tables", ".state[", ".fp", ".eff"):
        assert f"sim{name}" not in src and f"_sim{name}" not in src, name
    assert len(inspect.getsource(MillingFeedEnv.step).splitlines()) <= 50


def test_env_observation_scales_are_public():
    env = MillingFeedEnv("traditional", task={"length_mm": 3.0, "check_feasibility": False})
    obs, _ = env.reset(seed=0)
    rec_n = env.simulator.rec_n
    obs, *_, info = env.step([0.0])
    assert env.simulator.rec_n == rec_n            # the env no longer sets the record window
    assert env.force_scale_n == FORCE_SCALE_N and env.slog_x0_rad == SLOG_X0_RAD
    assert obs[env.obs_names.index("force_y")] == np.float32(info["force_y_n"] / FORCE_SCALE_N)
    sens = MillingFeedEnv("dual", observation={"mode": "sensors"}, task={"length_mm": 3.0, "check_feasibility": False})
    sens.reset(seed=0)
    obs, *_, info = sens.step([0.0])
    assert obs[sens.obs_names.index("spindle_power")] == \
        np.float32(info["spindle_power_w"] / sens.spindle_power_scale_w)
    assert sens.spindle_power_scale_w == sens.base_params.process.spindle_power_w
    assert obs[sens.obs_names.index("motor_error_0")] == \
        np.float32(milling_feed.slog(sens._last["motor"][0], SLOG_X0_RAD))
    from agents.adaptive import FORCE_SCALE_N as adaptive_scale
    assert adaptive_scale == FORCE_SCALE_N
