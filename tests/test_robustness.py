"""Reliability regressions: inputs that used to be mangled silently are refused, feeds in the
documented range never raise OverflowError, and a divergence ends an env episode instead of
raising out of ``step``."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401  (registers the env ids)
from agents.base import run_episode
from agents.fixed import FixedFeed
from millenv import SimulationDivergedError, params, simulate_pass
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.cutting import empirical_mean_force
from millenv.sim.simulate import FEED_RANGE_MM_S, PassSimulator, feed_table
from millenv.sim.workpiece import Workpiece

TRAD = "millenv/RoboticMilling-Traditional-v0"


# ---------------------------------------------------------------------------- 1. simulator inputs
def test_feed_callable_returning_an_array_is_refused():
    # it used to run on a table twice the length (the pairs flattened into it)
    with pytest.raises(ValueError, match=r"feed_mm_s callable must return one number per x_mm, got shape \(2,\)"):
        simulate_pass("traditional", lambda x: np.array([2.0, 3.0]), 0.5, length_mm=2.0)
    with pytest.raises(ValueError, match="surface_mm callable must return one number"):
        simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, surface_mm=lambda x: np.zeros(2))
    with pytest.raises(ValueError, match="feed_mm_s callable must return numbers"):
        feed_table(lambda x: "fast", 2.0)


def test_schedule_x_mm_must_be_finite():
    with pytest.raises(ValueError, match=r"schedule_x_mm must be finite, got \[0.0, inf\]"):
        simulate_pass("traditional", np.array([2.0, 3.0]), 0.5, length_mm=2.0, schedule_x_mm=[0.0, math.inf])


def test_schedule_must_cover_the_pass_longer_is_fine():
    with pytest.raises(ValueError, match=r"schedule_x_mm covers \[0, 1\] mm but the pass runs over \[0, 2\] mm"):
        simulate_pass("traditional", np.array([2.0, 3.0]), 0.5, length_mm=2.0, schedule_x_mm=[0.0, 1.0])
    with pytest.raises(ValueError, match=r"schedule_x_mm covers \[0.5, 2\] mm"):
        feed_table(np.array([2.0, 3.0]), 2.0, [0.5, 2.0])
    # a schedule beyond the pass is sampled on [0, L]: x = -1..5 mm, 2 -> 3 mm/s
    tab = feed_table(np.array([2.0, 3.0]), 2.0, [-1.0, 5.0])
    assert tab[0] * 1e3 == pytest.approx(2.0 + 1.0 / 6.0)
    # schedule_x_mm with a scalar or callable feed would be ignored: refused
    with pytest.raises(ValueError, match="schedule_x_mm applies to an array feed_mm_s only"):
        feed_table(2.0, 2.0, [0.0, 2.0])
    with pytest.raises(ValueError, match="schedule_x_mm applies to an array feed_mm_s only"):
        feed_table(lambda x: 2.0, 2.0, [0.0, 2.0])


def test_workpiece_must_cover_the_pass_longer_is_fine():
    short = Workpiece.flat(0.5, 1.0)
    with pytest.raises(ValueError, match=r"workpiece \(depth_mm\) covers x_mm in \[0, 1\] mm but the pass is 2 mm"):
        simulate_pass("traditional", 2.0, short, length_mm=2.0)
    with pytest.raises(ValueError, match=r"workpiece covers x_mm in \[0, 1\] mm but the pass is 2 mm"):
        PassSimulator("traditional", short, length_mm=2.0)
    with pytest.raises(ValueError, match=r"workpiece covers x_mm in \[0, 5\] mm but the pass is 10 mm"):
        MillingFeedEnv(task={"length_mm": 10.0, "workpiece": {"x_mm": [0.0, 5.0], "depth_mm": [0.5, 0.5]}})
    env = MillingFeedEnv(task={"length_mm": 10.0})
    with pytest.raises(ValueError, match=r"options\['workpiece'\] covers x_mm in \[0, 5\] mm"):
        env.reset(options={"workpiece": Workpiece.flat(0.5, 5.0)})
    # covering more than the pass is fine (Workpiece.flat's default and the 300 mm maximum)
    r = simulate_pass("traditional", 2.0, Workpiece.flat(0.5, 300.0), length_mm=2.0, record=False)
    assert r.d_um == simulate_pass("traditional", 2.0, 0.5, length_mm=2.0, record=False).d_um
    PassSimulator("traditional", Workpiece.flat(0.5), length_mm=5.0)


def test_scalar_and_scheduled_feeds_share_one_range():
    lo, hi = FEED_RANGE_MM_S
    for feed in (lo, np.array([lo, 2.0]), lambda x: lo):        # 0.1 mm/s: refused in every form
        with pytest.raises(ValueError, match=r"feed_mm_s.*\(0.1, 100.0\]"):
            feed_table(feed, 2.0)
    above = np.nextafter(lo, 1.0)
    for feed in (above, np.array([above, hi]), lambda x: hi):   # (0.1, 100]: accepted in every form
        assert feed_table(feed, 2.0)[0] > 0
    with pytest.raises(ValueError, match=r"feed_mm_s.*\(0.1, 100.0\]"):
        feed_table(np.array([2.0, np.nextafter(hi, 200.0)]), 2.0)


def test_zero_depth_stiffness_is_nan_not_inf():
    r = simulate_pass("traditional", 2.0, Workpiece.flat(0.0, 300.0), length_mm=2.0, record=False)
    assert r.d_um == 0.0 and r.force_y_mean_n == 0.0
    assert math.isnan(r.stiffness_n_per_m)        # undefined (0 N / 0 m), not "infinitely stiff"


# ---------------------------------------------------------------------------- 2. high feeds
def test_feed_past_the_critical_feed_is_a_clear_value_error():
    # used to raise OverflowError (34, 'Numerical result out of range') from the start's fixed point
    with pytest.raises(ValueError, match=r"feed_mm_s = 50 mm/s has no stable static equilibrium") as e:
        simulate_pass("traditional", 50.0, 0.5, length_mm=10.0)
    crit = float(str(e.value).split("above about ")[1].split(" mm/s")[0])
    assert 38.0 < crit < 41.0                              # the message's critical feed ...
    r = simulate_pass("traditional", crit - 1.0, 0.5, length_mm=10.0, record=False)   # ... is real
    assert math.isfinite(r.d_um) and r.d_um > 1000.0      # runs, with a mm-size pull-in
    for feed in (40.0, 70.0, 100.0):
        with pytest.raises(ValueError, match="no stable static equilibrium"):
            simulate_pass("traditional", feed, 0.5, length_mm=10.0)


@pytest.mark.parametrize("depth,feed", [(1.5, 40.0), (1.5, 33.3), (1.0, 35.0)])
def test_start_without_equilibrium_is_refused_not_a_nan_state(depth, feed):
    # past the critical feed (1.5 mm: 31.8 mm/s, 1 mm: 34.7 mm/s) the start used to be the 60th
    # fixed-point iterate, silently: a non-finite state at 1.5 mm / 40 mm/s, a state that is no
    # equilibrium at all in the other two
    sim = PassSimulator("traditional", Workpiece.flat(depth, 300.0), length_mm=10.0)
    state = sim.state.copy()
    with pytest.raises(ValueError, match=rf"feed_mm_s = {feed:g} mm/s has no stable static equilibrium.*"
                                         rf"depth {depth:g} mm"):
        sim.reset(feed)
    assert np.array_equal(sim.state, state)          # nothing half-reset
    sim.reset(30.0)                                  # below the critical feed: a finite start
    assert np.all(np.isfinite(sim.state))


def test_dual_drive_runs_the_whole_feed_range():
    for depth in (0.5, 6.0):
        r = simulate_pass("dual", FEED_RANGE_MM_S[1], depth, length_mm=5.0, record=False)
        assert math.isfinite(r.d_um)


def test_schedule_rising_past_the_critical_feed_diverges_loudly():
    with pytest.raises(SimulationDivergedError, match="diverged"):
        simulate_pass("traditional", np.array([2.0, 100.0]), 0.5, length_mm=10.0, record=False)


def test_empirical_force_overflow_gives_inf_not_overflow_error():
    p = params.preset()
    assert empirical_mean_force(1e300, 50.0, p) == math.inf


# ---------------------------------------------------------------------------- 3. env
def test_env_reset_at_an_impossible_start_is_a_value_error():
    env = gym.make(TRAD, action={"feed_max_mm_s": 100, "initial_feed_mm_s": 50})
    with pytest.raises(ValueError, match=r"initial_feed_mm_s = 50 mm/s.*no stable static equilibrium"):
        env.reset(seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.array([0.0], np.float32))      # not ready: no stale episode


def _diverge(env) -> tuple[list, dict, float]:
    env.reset(seed=0)
    rewards = []
    for _ in range(50):
        _, r, term, trunc, info = env.step(np.array([1.0], np.float32))   # S_max = 100 mm/s
        rewards.append(r)
        if term:
            return rewards, info, r
    raise AssertionError("did not terminate")


def test_env_step_ends_the_episode_on_divergence():
    # used to raise SimulationDivergedError out of step() after a few steps at 100 mm/s
    env = gym.make(TRAD, action={"feed_max_mm_s": 100}, task={"length_mm": 10})
    rewards, info, r = _diverge(env)
    w = env.unwrapped.w["w_overload"]
    assert info["diverged"] and info["terminated_by"] == "diverged" and not info["is_success"]
    assert info["reward_diverged"] == -w and info["reward_overload"] == 0.0
    assert r == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
    assert r <= -w and math.isfinite(r)
    assert info["cost_diverged"] == 1.0 and info["cost"] >= 1.0 + info["cost_deviation"]
    assert math.isfinite(info["cost"]) and math.isfinite(info["d_um"])
    assert all(math.isfinite(x) for x in rewards)
    with pytest.raises(RuntimeError, match="episode is over"):
        env.unwrapped.step(np.array([0.0], np.float32))
    obs, _ = env.reset(seed=1)                                # a new episode starts normally
    _, _, _, _, info = env.step(np.array([-1.0], np.float32))
    assert not info["diverged"] and info["cost_diverged"] == 0.0 and info["reward_diverged"] == 0.0


def test_run_episode_marks_an_env_divergence():
    env = gym.make(TRAD, action={"feed_max_mm_s": 100}, task={"length_mm": 10})
    res = run_episode(env, FixedFeed(env, 100.0))             # on_diverge="raise": nothing raised
    assert res.diverged and not res.finished and not res.is_success
    assert res.steps >= 1 and res.episode_return <= -env.unwrapped.w["w_overload"]


def test_env_lower_bounds_that_overflowed():
    # a denormal pass length gave an OverflowError in step; a denormal delta_ADM a NaN reward
    with pytest.raises(ValueError, match=r"length_mm must lie in \[0.001, 300.0\]"):
        MillingFeedEnv(task={"length_mm": 5e-324})
    with pytest.raises(ValueError, match=r"admissible_deviation_um must lie in \[0.001, 10000.0\]"):
        MillingFeedEnv(task={"admissible_deviation_um": 2.2e-309})
    env = MillingFeedEnv(reward={"w_excess": 1e6}, task={"length_mm": 1e-3, "admissible_deviation_um": 1e-3})
    env.reset(seed=0)
    _, r, term, _, info = env.step(np.array([1.0], np.float32))
    assert term and math.isfinite(r) and math.isfinite(info["cost"])


def test_out_dir_inside_a_file_fails_before_any_work(tmp_path, capsys, monkeypatch):
    import pytest

    from eval import reproduce
    from eval.compare import RunConfig, run_compare
    f = tmp_path / "a_file"
    f.write_text("x")

    def no_grid(*a, **k):
        raise AssertionError("the grid ran before --out was checked")
    monkeypatch.setattr(reproduce, "run_grid", no_grid)
    with pytest.raises(SystemExit):
        reproduce.main(["--out", str(f / "sub"), "--no-progress"])
    assert "a_file exists and is not a directory" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a directory"):
        run_compare(f / "sub", run=RunConfig(progress=False))
