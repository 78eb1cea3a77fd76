"""The "mrr" mode's depth feed-forward options (the interface of
``millenv/RoboticMilling-Traditional-MRR-v2``) and the steady deviation map behind them."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
import yaml

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import MRR_TASK
from millenv.envs.actions import ActionState, MrrAction, action_type
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.params import preset
from millenv.sim.feasibility import probe_peak_um
from millenv.sim.simulate import PassSimulator
from millenv.sim.steady import DEPTH_STEP_MM, SteadyDeviationMap
from millenv.sim.workpiece import Workpiece
from millenv.envs.config import override

V2 = "millenv/RoboticMilling-Traditional-MRR-v2"
#: the iso-deviation feed-forward's settings (the retired MRR-v1 interface; MRR-v2 adds the hold and the shaper)
ISO_FF = {"action": {k: MRR_TASK["action"][k] for k in ("mode", "max_feed_change", "mrr_feedforward",
                                                       "mrr_max_feed_rise", "mrr_lookahead_mm")}}
LO, HI, MFC = 0.5, 8.0, 0.04


@pytest.fixture(scope="module")
def dmap() -> SteadyDeviationMap:
    return SteadyDeviationMap("traditional", preset("paper"), (LO, HI), 200.0)


def test_map_rows_are_the_simulators_steady_probes(dmap):
    k = 10                                               # 0.5 mm
    sim = PassSimulator("traditional", Workpiece.flat(k * DEPTH_STEP_MM, 200.0), preset("paper"), length_mm=200.0)
    direct = [probe_peak_um(sim, 100.0, float(s), 1.0, 1.5) for s in dmap.feeds]
    np.testing.assert_array_equal(dmap.row(k), np.maximum.accumulate(direct))
    assert dmap.deviation_um(0.5, float(dmap.feeds[4])) == dmap.row(k)[4]


def test_map_physics_deeper_and_faster_deviate_more(dmap):
    # compliance x force: at a fixed feed a deeper cut deviates more, at a fixed depth a faster one
    for s in (0.5, 2.0, 6.0):
        d = [dmap.deviation_um(h, s) for h in (0.3, 0.6, 1.0, 1.5)]
        assert all(b > a for a, b in zip(d, d[1:])), (s, d)
    assert np.all(np.diff(dmap.row(20)) > 0)
    # the backlash offset: a shallow cut's deviation depends weakly on the feed (d ~ S^n with
    # n < 0.2 at 0.3 mm), a deep one's more (the compliance x force part grows with the depth)
    n = {h: math.log(dmap.deviation_um(h, 8.0) / dmap.deviation_um(h, 0.5)) / math.log(16.0) for h in (0.3, 1.5)}
    assert 0.0 < n[0.3] < 0.2 < n[1.5], n


def test_map_inverse_round_trip_and_saturation(dmap):
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, s = float(rng.uniform(0.2, 1.5)), float(rng.uniform(0.5, 8.0))
        assert dmap.feed_mm_s(h, dmap.deviation_um(h, s)) == pytest.approx(s, rel=1e-9)
    assert dmap.feed_mm_s(1.0, 0.0) == dmap.feeds[0]
    assert dmap.feed_mm_s(1.0, 1e9) == dmap.feeds[-1]
    assert dmap.feed_mm_s(1.0, math.nan) == dmap.feeds[0]          # no number: the slowest feed
    m2 = pickle.loads(pickle.dumps(dmap))
    assert m2.deviation_um(0.7, 3.0) == dmap.deviation_um(0.7, 3.0)


def _numpy_lookups(m: SteadyDeviationMap, h: float, s: float, d: float) -> tuple[float, float]:
    """The map's two lookups written with numpy (its first implementation): the reference the
    per-step Python lookups must equal bit for bit."""
    g = max(0.0, h) / DEPTH_STEP_MM
    k = int(math.floor(g))
    w = g - k
    lf = np.log(m.feeds)
    ls = math.log(max(s, 1e-9))
    dev = float(np.interp(ls, lf, m.row(k)))
    if w != 0.0:
        dev = (1.0 - w) * dev + w * float(np.interp(ls, lf, m.row(k + 1)))
    row = m.row(k) if w == 0.0 else (1.0 - w) * m.row(k) + w * m.row(k + 1)
    if not d > row[0]:
        feed = float(m.feeds[0])
    elif not d < row[-1] or not math.isfinite(d):
        feed = float(m.feeds[-1])
    else:
        j = int(np.searchsorted(row, d, side="right"))
        d0, d1 = row[j - 1], row[j]
        feed = (float(m.feeds[j - 1]) if not math.isfinite(d1) or d1 <= d0 else
                float(math.exp(lf[j - 1] + (d - d0) / (d1 - d0) * (lf[j] - lf[j - 1]))))
    return dev, feed


def test_map_lookups_equal_numpys_bit_for_bit(dmap):
    rng = np.random.default_rng(3)
    grid_h = [k * DEPTH_STEP_MM for k in range(2, 31)]
    cases = [(float(h), float(s), float(d)) for h, s, d in zip(
        rng.uniform(0.0, 1.6, 300), np.exp(rng.uniform(math.log(0.2), math.log(20.0), 300)),
        rng.uniform(0.0, 400.0, 300))]
    # on the grids (no blend, a feed node exactly), beyond the feed span, at the row values, NaN
    cases += [(h, float(dmap.feeds[j]), float(dmap.row(round(h / DEPTH_STEP_MM))[j]))
              for h in grid_h[::5] for j in (0, 6, 12)]
    cases += [(0.7, 1e-12, 50.0), (0.7, 1e3, math.inf), (0.0, 3.0, 0.0), (1.2, math.nan, math.nan)]
    for h, s, d in cases:
        dev, feed = _numpy_lookups(dmap, h, s, d)
        got_dev, got_feed = dmap.deviation_um(h, s), dmap.feed_mm_s(h, d)
        assert (got_dev == dev or (math.isnan(dev) and math.isnan(got_dev))) and got_feed == feed, (h, s, d)


def test_map_bad_feed_range():
    with pytest.raises(ValueError, match="feed_range_mm_s"):
        SteadyDeviationMap("traditional", preset("paper"), (2.0, 1.0))


def test_iso_deviation_holds_the_steady_deviation_across_a_depth_change(dmap):
    at = action_type("mrr", LO, HI, MFC, feedforward="iso_deviation", deviation_map=dmap)
    st = ActionState(2.0, at.held_quantity(2.0, 0.5), 0.5)
    # an unchanged depth: the same relative feed change as the removal-rate mode
    for a in (-1.0, -0.3, 0.0, 0.5, 1.0):
        assert at.to_feed(a, st)[0] == pytest.approx(2.0 * (1 + a * MFC), rel=1e-9)
        assert at.to_action(at.to_feed(a, st)[0], st) == pytest.approx(a, abs=1e-7)
    # a deeper cut ahead: the feed whose steady deviation there is the held one
    deeper = ActionState(2.0, st.q, 1.2)
    feed, new = at.to_feed(0.0, deeper)
    assert dmap.deviation_um(1.2, feed) == pytest.approx(st.q, rel=1e-9) and new.q == pytest.approx(st.q, rel=1e-9)
    rr = action_type("mrr", LO, HI, MFC)             # holding the removal rate instead
    assert feed != pytest.approx(rr.to_feed(0.0, ActionState(2.0, rr.held_quantity(2.0, 0.5), 1.2))[0], rel=0.02)
    # saturation at the feed range resets the held deviation (no wind-up)
    f_hi, n_hi = at.to_feed(1.0, ActionState(HI, at.held_quantity(HI, 0.3), 0.3))
    assert f_hi == HI and n_hi.q == pytest.approx(dmap.deviation_um(0.3, HI))


def test_rise_limit_spreads_the_feed_forward_jump_and_keeps_its_target():
    at = action_type("mrr", LO, HI, MFC, max_feed_rise=1.25)
    assert isinstance(at, MrrAction)
    # the stock halves: the removal-rate target doubles the feed; it comes at <= 25 % per interval
    st = ActionState(2.0, at.held_quantity(2.0, 1.0), 0.5)
    feeds = []
    for _ in range(6):
        feed, st = at.to_feed(0.0, st)
        feeds.append(feed)
    assert feeds[0] == pytest.approx(2.5) and feeds[1] == pytest.approx(3.125)
    assert feeds[-1] == pytest.approx(4.0) and max(b / a for a, b in zip([2.0] + feeds, feeds)) <= 1.25 + 1e-12
    # the policy's own change is not limited below 1 + max_feed_change, and braking is immediate
    st = ActionState(2.0, at.held_quantity(2.0, 0.5), 0.5)
    assert at.to_feed(1.0, st)[0] == pytest.approx(2.08) and at.to_feed(-1.0, st)[0] == pytest.approx(1.92)
    assert at.reach_feed_mm_s(2.0) == pytest.approx(2.5) and at.reach_feed_mm_s(7.0) == HI
    assert action_type("mrr", LO, HI, MFC).reach_feed_mm_s(2.0) == HI


def _step_pass(h0: float, h1: float, feed: float, **kw) -> tuple[float, float, float, float]:
    """A pass whose stock changes from h0 to h1 mm at x = 8 mm, at action 0 throughout (the
    feed-forward alone): the steady deviation before (x 5-6.5 mm), and as fractions of it the
    lowest deviation just before the change (x 6.5-8 mm), the peak after it and the last one."""
    wp = {"x_mm": [0.0, 8.0, 8.2, 16.0], "depth_mm": [h0, h0, h1, h1]}
    env = MillingFeedEnv("traditional", **override({}, action_mode="mrr", max_feed_change=MFC, length_mm=16.0,
                                                   workpiece=wp, initial_feed_mm_s=feed, check_feasibility=False, **kw))
    env.reset(seed=0)
    rows, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        done = term or trunc
        rows.append((info["x_mm"], info["deviation_um"]))
    x, d = np.array(rows).T
    steady = float(d[(x > 5.0) & (x < 6.5)].mean())
    return (steady, float(d[(x > 6.5) & (x < 8.0)].min()) / steady, float(d[x > 8.0].max()) / steady,
            float(d[-10:].mean()) / steady)


def test_v1_feed_forward_holds_the_deviation_where_v0_dips_and_overshoots():
    kw = {k: v for k, v in ISO_FF["action"].items() if k.startswith("mrr_")}
    # a rise 0.5 -> 1.0 mm at 2 mm/s.  v0 slows down 0.9 mm early: the deviation dips 10 %
    # before the rise (where a policy speeds up, and meets the rise too fast); v1 slows down
    # over the interval's own travel (measured: dip 0.903 vs 0.960)
    _, dip0, _, _ = _step_pass(0.5, 1.0, 2.0)
    _, dip1, peak1, end1 = _step_pass(0.5, 1.0, 2.0, **kw)
    assert dip0 < 0.92 < 0.94 < dip1 and peak1 < 1.03
    assert end1 == pytest.approx(1.0, abs=0.02)                 # iso-deviation: the same steady deviation
    # a drop 0.6 -> 0.3 mm at 4 mm/s: v0 doubles the feed within one interval and the acceleration
    # transient overshoots 22 %; v1's rise limit spreads it (measured: 1.223 vs 1.086)
    _, _, peak0, _ = _step_pass(0.6, 0.3, 4.0)
    _, _, peak1, end1 = _step_pass(0.6, 0.3, 4.0, **kw)
    assert peak0 > 1.15 > 1.10 > peak1
    assert end1 == pytest.approx(1.0, abs=0.02)


def test_env_kwargs_validation_and_interface():
    for kw, name in (({"action": {"mrr_feedforward": "force"}}, "mrr_feedforward"), ({"action": {"mrr_max_feed_rise": 1.0}}, "mrr_max_feed_rise"),
                     ({"action": {"mrr_max_feed_rise": math.nan}}, "mrr_max_feed_rise"), ({"action": {"mrr_lookahead_mm": -0.1}}, "mrr_lookahead_mm"),
                     ({"action": {"mrr_feedforward": "iso_deviation", "mrr_depth_exponent": 1.5}}, "mrr_depth_exponent")):
        with pytest.raises(ValueError, match=name):
            MillingFeedEnv(**override(kw, action_mode="mrr"))
    env = gym.make(V2)
    u = env.unwrapped
    assert (u.mrr_feedforward, u.mrr_max_feed_rise, u.mrr_lookahead_mm) == ("iso_deviation", 1.25, 0.1)
    assert isinstance(u.deviation_map, SteadyDeviationMap)
    assert u.deviation_map.params == u.base_params               # the nominal model, never the episode's
    env.reset(seed=0)
    e2 = pickle.loads(pickle.dumps(env.unwrapped))
    o1, *_ = env.step(np.array([0.5], np.float32))
    o2, *_ = e2.step(np.array([0.5], np.float32))
    np.testing.assert_array_equal(o1, o2)
    assert MillingFeedEnv(action={"mode": "mrr"}).deviation_map is None


def _recipe(name: str) -> dict:
    """The YAML table of ``train/hyperparams/<name>`` (of ppo.yml: its MRR-v2 entry alone, the shipped recipe)."""
    from pathlib import Path
    table = yaml.safe_load((Path(__file__).resolve().parents[1] / "train" / "hyperparams" / name).read_text())
    if name == "ppo.yml":
        table = {V2: table[V2], "train": {V2: table["train"][V2]}}
    return table


def _gap_shaping(table: dict) -> dict:
    """The kwargs of the MRR-v2 entry's DeviationGapShaping wrapper (the table's own dict)."""
    return [w for w in table[V2]["env_wrapper"] if "train.wrappers.DeviationGapShaping" in w][0][
        "train.wrappers.DeviationGapShaping"]


@pytest.mark.parametrize("recipe", ["ppo_iso.yml", "ppo_iso_hold.yml", "ppo_iso_zv.yml", "ppo.yml"])
def test_recipe_yaml_names_the_v2_interface_and_holds_only_rl_zoo_keys(recipe):
    from stable_baselines3 import PPO

    from train.zoo import PROJECT_SECTION, zoo_unknown_keys
    table = _recipe(recipe)
    assert V2 in table and V2 in gym.registry
    assert all(zoo_unknown_keys(e, PPO) == [] for k, e in table.items() if k != PROJECT_SECTION)
    assert _gap_shaping(table)["target"] == (0.9875 if recipe == "ppo.yml" else 0.985)
    # the hold recipe is ppo_iso.yml with the hold and half the steps, nothing else
    if recipe == "ppo_iso_hold.yml":
        base = _recipe("ppo_iso.yml")
        assert table[V2]["env_kwargs"]["action"].pop("mrr_hold_on_change") == 0.05 and table[V2].pop("n_timesteps") == 2e6
        assert base[V2]["env_kwargs"]["action"].pop("mrr_hold_on_change") is None   # ppo_iso.yml undoes MRR-v2's hold
        base[V2].pop("n_timesteps")
        assert table == base
    # the ZV recipe is the hold recipe with the shaper and the settle hold, nothing else; its
    # shaper is the nominal model's dominant mode
    if recipe == "ppo_iso_zv.yml":
        from millenv.sim.linear import LinearModel
        base = _recipe("ppo_iso_hold.yml")
        kw, kb = table[V2]["env_kwargs"]["action"], base[V2]["env_kwargs"]["action"]
        period, zeta = LinearModel("traditional").dominant_mode()
        assert kw.pop("feed_zv_period_s") == pytest.approx(period, abs=1e-4)
        assert kw.pop("feed_zv_damping") == pytest.approx(zeta, abs=1e-3)
        assert kw.pop("mrr_hold_settle_intervals") == 1
        assert (kb.pop("feed_zv_period_s"), kb.pop("feed_zv_damping"), kb.pop("mrr_hold_settle_intervals")) == (0, 0, 0)
        assert table == base
    # the shipped recipe is the ZV recipe with the shaping target 0.9875 (asserted above), nothing else:
    # the ZV recipe's env_kwargs are MRR-v2's registered kwargs, which the shipped recipe leaves to the id
    if recipe == "ppo.yml":
        base = _recipe("ppo_iso_zv.yml")
        _gap_shaping(table).pop("target")
        _gap_shaping(base).pop("target")
        assert all(MRR_TASK[c][k] == v for c, d in base[V2].pop("env_kwargs").items() for k, v in d.items())
        assert table == base


def test_bench_env_measures_both_interfaces():
    from eval import bench_env
    rates = [bench_env.bench_interface(i, 0.05) for i in bench_env.INTERFACE_BENCH]
    assert all(r > 0 for r in rates) and V2 in bench_env.INTERFACE_BENCH


def test_interp1_equals_numpy_interp_bit_for_bit():
    from millenv.sim.interp import interp1
    rng = np.random.default_rng(7)
    xp = np.sort(rng.uniform(0.0, 200.0, 40))
    xp[10] = xp[9]                                   # a vertical step (duplicate node)
    fp = rng.uniform(0.1, 1.6, 40)
    fp_inf = fp.copy()
    fp_inf[20:23] = np.inf
    queries = np.concatenate([rng.uniform(-5.0, 205.0, 500), xp, [xp[0] - 1, xp[-1] + 1, math.nan]])
    for f in (fp, fp_inf):
        xl, fl = xp.tolist(), f.tolist()
        for x in queries:
            ref, got = float(np.interp(x, xp, f)), interp1(float(x), xl, fl)
            assert got == ref or (math.isnan(ref) and math.isnan(got)), (x, ref, got)


def test_depth_ahead_equals_its_numpy_form():
    # the env's per-step lookup on Python lists against the numpy expression it replaced
    steps = Workpiece(np.array([0.0, 40.0, 40.1, 90.0, 90.2, 200.0]), np.array([0.4, 0.4, 1.1, 1.1, 0.6, 0.6]))
    for options in ({"workpiece": steps}, None):           # steps; then the id's random stock
        env = gym.make("millenv/RoboticMilling-Traditional-v0", **override(ISO_FF, preview_points=10)).unwrapped
        env.reset(seed=4, options=options)
        assert (env._wp_x.size == 6) == (options is not None)
        _check_depth_ahead(env)


def _check_depth_ahead(env) -> None:
    xs, hs = env._wp_x, env._wp_h
    for x0 in np.linspace(0.0, 199.0, 400):
        for feed in (0.5, 2.0, 8.0):
            reach = env.action_type.reach_feed_mm_s(feed)
            x1 = x0 + reach * env.control_interval_s + env.mrr_lookahead_mm
            h = max(float(np.interp(x0, xs, hs)), float(np.interp(x1, xs, hs)))
            i0, i1 = np.searchsorted(xs, [x0, x1], side="right")
            if i1 > i0:
                h = max(h, float(hs[i0:i1].max()))
            assert env._depth_ahead(float(x0), feed) == max(h, 0.01)


def test_hold_on_change_holds_the_action_while_the_tool_is_short_of_the_deeper_stock(dmap):
    at = action_type("mrr", LO, HI, MFC, feedforward="iso_deviation", deviation_map=dmap, max_feed_rise=1.25,
                     hold_on_change=0.05)
    q = dmap.deviation_um(0.5, 2.0)
    rising = ActionState(2.0, q, 0.9, 0.5)            # the feed is set for 0.9 mm, the tool cuts 0.5 mm
    f0, s0 = at.to_feed(0.0, rising)
    assert at.holds(rising) and at.to_feed(1.0, rising) == (f0, s0) and at.to_feed(0.3, rising)[0] == f0
    fm, sm = at.to_feed(-1.0, rising)                 # braking is not held
    assert fm == pytest.approx(f0 * (1 - MFC)) and sm.q < s0.q
    assert at.to_action(f0 * 1.02, rising) == 0.0 and at.to_action(f0 * 1.02, rising, clip=False) == 0.0
    assert at.to_action(fm, rising) == pytest.approx(-1.0)
    # within the fraction (a gentle ramp up or down), level, or no tool depth known: the action acts
    for st in (ActionState(2.0, q, 0.52, 0.5), ActionState(2.0, q, 0.5, 0.5), ActionState(2.0, q, 0.49, 0.5),
               ActionState(2.0, q, 0.9)):
        assert not at.holds(st)
        assert at.to_feed(1.0, st)[0] == pytest.approx(at.to_feed(0.0, st)[0] * (1 + MFC))
    # the stock falls ahead (the feed-forward raises the feed): held as well
    assert at.holds(ActionState(2.0, q, 0.45, 0.5))
    # anti-windup: at the tool's own depth, but the held target lies beyond the rise limit
    far = ActionState(2.0, dmap.deviation_um(0.5, 4.0), 0.5, 0.5)
    assert at.target_feed(far) > 2.5 and at.holds(far) and at.to_feed(1.0, far) == at.to_feed(0.0, far)
    assert at.to_feed(0.0, far)[0] == pytest.approx(2.5)
    # without the option nothing is held, bit for bit the v1 mapping
    v1 = action_type("mrr", LO, HI, MFC, feedforward="iso_deviation", deviation_map=dmap, max_feed_rise=1.25)
    assert not v1.holds(rising) and v1.to_feed(1.0, rising)[0] > f0
    assert v1.to_feed(0.7, ActionState(2.0, q, 0.9)) == at.to_feed(0.7, ActionState(2.0, q, 0.9))


def test_env_hold_on_change_reads_the_depth_at_the_tool():
    kw = dict(ISO_FF)
    wp = {"x_mm": [0.0, 8.0, 8.2, 16.0], "depth_mm": [0.5, 0.5, 1.0, 1.0]}
    env = MillingFeedEnv("traditional", **override(kw, mrr_hold_on_change=0.05, length_mm=16.0, workpiece=wp, initial_feed_mm_s=2.0, check_feasibility=False))
    assert millenv.envs.config.SETTINGS["mrr_hold_on_change"] in millenv.envs.config.INTERFACE_CONFIGS
    env.reset(seed=0)
    held = free = 0
    while env.simulator.s_mm < 9.0:
        s = env.simulator.s_mm
        up, _ = env.feed_for_action(1.0)
        zero, _ = env.feed_for_action(0.0)
        # the twin's form (an explicit position) agrees with the env's own state
        assert env.feed_for_action(1.0, s_mm=s, feed_mm_s=env.feed_mm_s, q=env.held_quantity)[0] == up
        # the window the feed is set for: the next interval's reach plus the lookahead
        x1 = s + env.action_type.reach_feed_mm_s(env.feed_mm_s) * env.control_interval_s + env.mrr_lookahead_mm
        if x1 > 8.03 and s < 8.0:                     # deeper than 0.5 x 1.05 mm ahead, 0.5 mm at the tool
            assert up == zero
            held += 1
        elif x1 < 8.0:
            assert up > zero
            free += 1
        env.step(np.zeros(1, np.float32))
    assert held >= 1 and free >= 10
    for bad in (0.0, -0.1, math.nan, 11.0):
        with pytest.raises(ValueError, match="mrr_hold_on_change"):
            MillingFeedEnv(action={"mode": "mrr", "mrr_hold_on_change": bad})
