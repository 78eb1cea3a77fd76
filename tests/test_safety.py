"""Safe feed control: simulator snapshots, the predictive safety filter, GreedyTwin, PPO-Lagrangian,
the held-out suite and the mismatch option of eval.compare."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents import ConstantAction, FilterConfig, GreedyTwin, PredictiveSafetyFilter, run_episode
from millenv.sim.simulate import PassSimulator, SimulationDivergedError
from millenv.sim.workpiece import HELDOUT_KINDS, HELDOUT_DEPTH_RANGE_MM, Workpiece, heldout_profile
from tests.helpers import assert_recorded_recipe

ID = "millenv/RoboticMilling-Traditional-v0"
STEP = {"x_mm": [0.0, 12.0, 12.001, 30.0], "depth_mm": [0.5, 0.5, 1.2, 1.2]}
KF = {"k_f_scale": (1.15, 1.15), "backlash_scale": (1.0, 1.0), "gear_stiffness_scale": (1.0, 1.0),
      "reach_offset_m": (0.0, 0.0)}


def test_snapshot_restore_replays_bit_for_bit():
    sim = PassSimulator("traditional", Workpiece.flat(0.8, 20.0), length_mm=20.0)
    sim.reset(2.0)
    tab = np.array([3e-3])
    sim.advance(2000, tab)
    snap = sim.snapshot()
    sim.advance(3000, tab)
    a, sa = sim.state.copy(), sim.stats.copy()
    sim.restore(snap)
    assert np.array_equal(sim.state, snap.state) and sim.state is not snap.state
    sim.advance(3000, tab)
    assert np.array_equal(sim.state, a) and np.array_equal(sim.stats, sa)
    with pytest.raises(ValueError, match="SimSnapshot"):
        sim.restore(a)


def test_force_scale_scales_the_cutting_force():
    def mean_force(scale):
        sim = PassSimulator("traditional", Workpiece.flat(0.8, 20.0), length_mm=20.0)
        sim.set_force_scale(scale)
        sim.reset(2.0)
        st = sim.new_stats()
        sim.advance(4000, np.array([2e-3]), stats=st)
        return st[millenv.sim.kernel.ST_INT_FY] / st[millenv.sim.kernel.ST_TIME]
    # proportional, plus the depth feedback: the larger force pushes the tool a few um deeper
    # into the 0.8 mm cut (delta_T ~ +180 um here), which adds ~1 %
    assert 1.15 < mean_force(1.15) / mean_force(1.0) < 1.15 * 1.02
    sim = PassSimulator("traditional", Workpiece.flat(0.8, 20.0), length_mm=20.0)
    for bad in (0.0, -1.0, math.nan, 1e3):
        with pytest.raises(ValueError, match="force scale"):
            sim.set_force_scale(bad)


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


@pytest.mark.parametrize("mode", ["absolute", "relative", "mrr"])
def test_action_mapping_roundtrip(mode):
    e = gym.make(ID, task={"length_mm": 20.0, "workpiece": "ramp"},
                 action={"mode": mode, "max_feed_change": 0.2}).unwrapped
    e.reset(seed=0)
    for _ in range(3):
        e.step([0.3])
    for a in (-0.7, 0.0, 0.4):
        feed, _ = e.feed_for_action(a)
        assert e.action_for_feed(feed) == pytest.approx(a, abs=1e-9)
    # pure: mapping does not move the env's held quantity or feed
    q, s = e.held_quantity, e.feed_mm_s
    e.feed_for_action(1.0)
    assert (e.held_quantity == q or (math.isnan(q) and math.isnan(e.held_quantity))) and e.feed_mm_s == s


def test_heldout_profiles_are_never_drawn_in_training():
    from train.wrappers import PROFILE_KINDS, WorkpieceMixture
    assert not set(HELDOUT_KINDS) & set(PROFILE_KINDS)
    with pytest.raises(ValueError, match="kinds"):
        WorkpieceMixture(gym.make(ID, task={"length_mm": 10.0}), kinds=["sine"])
    lo, hi = HELDOUT_DEPTH_RANGE_MM
    for k in HELDOUT_KINDS:
        w = heldout_profile(k, np.random.default_rng(3), 200.0)
        assert lo - 1e-12 <= w.depth_mm.min() and w.depth_mm.max() <= hi + 1e-12
        assert w.depth_mm.max() - w.depth_mm.min() > 0.2          # the depth varies
    with pytest.raises(ValueError, match="kind"):
        heldout_profile("spiral", np.random.default_rng(0))


def test_compare_mismatch_and_filter_rows(tmp_path):
    from eval.compare import CaseConfig, RunConfig, parse_mismatch, plant_kwargs, run_compare
    assert parse_mismatch(["k_f_scale=1.15"]) == {"k_f_scale": 1.15}
    for bad in (["k_f=1.1"], ["k_f_scale"], ["k_f_scale=abc"], ["k_f_scale=nan"]):
        with pytest.raises(ValueError, match="mismatch"):
            parse_mismatch(bad)
    dr = plant_kwargs({"k_f_scale": 0.85})["domain_randomization"]
    assert dr["k_f_scale"] == (0.85, 0.85) and dr["backlash_scale"] == (1.0, 1.0)
    cases = CaseConfig(drives=["traditional"], scenarios=["heldout_pocket"], seeds=[0], length_mm=12.0,
                       baselines=["AdaptiveFeedPI", "GreedyTwin"], mismatch=["k_f_scale=1.15"])
    rows = run_compare(tmp_path / "c", cases=cases, run=RunConfig(plots=False, progress=False))
    assert {r["mismatch"] for r in rows} == {"k_f_scale=1.15"}
    gt = next(r for r in rows if r["policy"] == "GreedyTwin")
    assert gt["violation_time_s"] == 0.0 and gt["error"] == ""


def test_compare_model_mpc_row_and_filter_state(tmp_path):
    from eval.compare import EXTRA_BASELINES, CaseConfig, RunConfig, build_parser, configs, run_compare
    assert build_parser().parse_args(["--out", "x", "--filter-state", "model"]).filter_state == "model"
    assert tuple(build_parser()._option_string_actions["--filter-state"].choices) == \
        PredictiveSafetyFilter.STATE_SOURCES
    from eval.bench_env import FILTER_STATES
    assert FILTER_STATES == PredictiveSafetyFilter.STATE_SOURCES
    assert {"ModelMPC", "MeasuredMPC"} <= set(EXTRA_BASELINES)
    cases = CaseConfig(drives=["traditional"], scenarios=["heldout_pocket"], seeds=[0], length_mm=12.0,
                       baselines=["ModelMPC", "MeasuredMPC"])
    rows = run_compare(tmp_path / "c", cases=cases, run=RunConfig(plots=False, progress=False))
    for name in ("ModelMPC", "MeasuredMPC"):
        mpc = next(r for r in rows if r["policy"] == name)
        assert mpc["error"] == "" and mpc["finished"] and mpc["violation_time_s"] == 0.0
    # the CLI's filter options are FilterConfig's: checked even without --filter
    for argv, name in ((["--filter-ensemble", "0"], "ensemble"), (["--filter-max-rise", "0"], "max_feed_rise"),
                       (["--filter-state", "measured", "--filter-link-gain", "1.5"], "link_gain"),
                       (["--filter", "0.9", "--filter-state", "model", "--filter-link-gain", "0.4"], "link_gain")):
        with pytest.raises(ValueError, match=name):
            configs(build_parser().parse_args(["--out", "x"] + argv))
    assert build_parser().parse_args(["--out", "x", "--filter-link-gain", "0.4"]).filter_link_gain == 0.4
    with pytest.raises(SystemExit):                  # argparse: not one of plant, model, measured
        build_parser().parse_args(["--out", "x", "--filter-state", "snapshot"])


def test_pid_lagrangian_update():
    from train.lagrangian import pid_lagrangian_update
    st = {"lambda": 0.0, "integral": 0.0, "prev_cost": math.nan}
    st = pid_lagrangian_update(st, 10.0, 1.0, kp=0.1, ki=0.01, kd=0.0, lambda_max=5.0)
    assert st["integral"] == pytest.approx(0.09) and st["lambda"] == pytest.approx(0.9 + 0.09)
    st = pid_lagrangian_update(st, 0.0, 1.0, kp=0.1, ki=0.01, kd=0.0, lambda_max=5.0)   # within budget
    assert st["integral"] == pytest.approx(0.08) and st["lambda"] == pytest.approx(0.08 - 0.1 if 0.08 > 0.1 else 0.0)
    st = pid_lagrangian_update(st, 1e6, 1.0, kp=0.1, ki=0.01, kd=0.0, lambda_max=5.0, error_clip=20.0)
    assert st["integral"] == pytest.approx(0.08 + 0.2) and st["lambda"] == pytest.approx(2.0 + 0.28)
    st = pid_lagrangian_update(st, 1e6, 1.0, kp=10.0, ki=0.0, kd=0.0, lambda_max=5.0)
    assert st["lambda"] == 5.0


def test_lagrangian_penalty_rewrites_rewards():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from train.lagrangian import LagrangianCostPenalty
    venv = LagrangianCostPenalty(DummyVecEnv([lambda: gym.make(ID, task={"length_mm": 3.0, "workpiece": STEP})]))
    inner = venv.venv
    venv.reset()
    venv.multiplier = 3.0
    costs = []
    for _ in range(200):
        obs, rew, done, infos = venv.step(np.array([[1.0]]))
        raw = inner.buf_rews[0]
        c = infos[0]["lagrangian_cost"]
        costs.append(c)
        assert rew[0] == pytest.approx((raw - 3.0 * c) / 4.0, rel=1e-5, abs=1e-7)
        if done[0]:
            assert infos[0]["episode_cost"] == pytest.approx(sum(costs))
            break
    assert done[0] and list(venv.episode_costs) == [pytest.approx(sum(costs))]


def test_ppo_lag_trains_logs_and_resumes(tmp_path):
    import zipfile
    import json

    from train.cli import main
    from tests.test_train import _tb_scalars
    logs, tb = tmp_path / "logs", tmp_path / "tb"
    args = ["--algo", "ppo_lag", "--env", ID, "-n", "512", "--env-kwargs", "task.length_mm:2.0", "-params", "n_steps:64",
            "n_envs:2", "batch_size:64", "--eval-freq", "0", "--save-freq", "256", "-f", str(logs), "-tb", str(tb),
            "--no-progress"]
    assert main(args) == 0
    run = logs / "ppo_lag" / "millenv-RoboticMilling-Traditional-v0_1"
    with zipfile.ZipFile(run / "millenv-RoboticMilling-Traditional-v0.zip") as z:
        data = json.loads(z.read("data"))
    assert "lagrangian_state" in data and data["cost_limit"] == 0.2
    tags = _tb_scalars(tb)
    for t in ("lagrangian/lambda", "lagrangian/cost_limit", "lagrangian/ep_cost", "milling/ep_cost"):
        assert t in tags, t
    assert main(["--algo", "ppo_lag", "--env", ID, "-n", "768", "-f", str(logs), "-tb", str(tb), "--resume",
                 "--eval-freq", "0", "--no-progress"]) == 0
    from agents import load_policy
    pol = load_policy(run / "millenv-RoboticMilling-Traditional-v0.zip")
    assert pol.model.num_timesteps >= 768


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


def test_ppo_lag_bad_input():
    from train.lagrangian import PPOLag
    for kw, name in (({"cost_limit": -1.0}, "cost_limit"), ({"lagrangian_ki": float("nan")}, "lagrangian_ki"),
                     ({"lambda_max": 0.0}, "lambda_max"), ({"lagrangian_error_clip": "x"}, "lagrangian_error_clip")):
        with pytest.raises(ValueError, match=name):
            PPOLag("MlpPolicy", "Pendulum-v1", **kw)


def test_bench_env_filter_horizon_is_validated():
    from eval import bench_env
    with pytest.raises(ValueError, match="--filter-horizon"):
        bench_env.main(["--filter", "--filter-horizon", "0", "--seconds", "0.01"])
    with pytest.raises(SystemExit):                  # argparse: not one of plant, model
        bench_env.main(["--filter", "--filter-state", "snapshot", "--seconds", "0.01"])
    with pytest.raises(ValueError, match="--filter-ensemble"):
        bench_env.main(["--filter", "--filter-ensemble", "0", "--seconds", "0.01"])
    res = bench_env.filter_cost(0.02, horizons=(0.2,), state_source="model", ensemble=2)
    assert 0.0 <= res[0.2]["constant S_max request interventions"] <= 1.0     # it ran (no timing asserted)


def test_shipped_realistic_request_policy_behind_the_model_state_filter():
    """The dual realistic task's policy records its recipe, violates alone, and behind the sensor-only
    filter (state_source="model") keeps almost all of the cycle admissible at several times
    S_min's removal rate (measured, 40 mm, seeds 0 / 1: violation 0.69 / 0.32 s alone, 0.002 /
    0.013 s filtered, MRR 3.6x / 3.9x S_min)."""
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
    assert pol.filter_spec == FilterConfig(margin=meta["filter"]["margin"], horizon_s=meta["filter"]["horizon_s"],
                                           state_source="model")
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


def test_filter_cli_args_carry_a_shipped_filter_into_eval_compare():
    """The main job runs each shipped request policy behind the filter its JSON names: the CLI
    options (FilterConfig's, in eval.compare's parser) round-trip to the same config."""
    import json
    from agents import POLICIES_DIR
    from eval.compare import build_parser
    for file in ("Traditional-Realistic-v2.json", "DualMotor-Realistic-v1.json"):
        config = FilterConfig.from_dict(json.loads((POLICIES_DIR / file).read_text())["filter"])
        args = build_parser().parse_args(["--out", "x"] + config.cli_args())
        assert FilterConfig.from_args(args) == config
        args = build_parser().parse_args(["--out", "x", "--filter-config", str(POLICIES_DIR / file)])
        assert FilterConfig.from_args(args) == config
    with pytest.raises(ValueError, match="FilterConfig: unknown key 'adapt_rate'"):
        FilterConfig.from_dict({"class": "agents.PredictiveSafetyFilter", "margin": 0.98, "adapt_rate": 0.3})
