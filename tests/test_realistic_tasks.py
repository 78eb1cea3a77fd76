"""Feasibility, the realistic task ids, the minimum-chip-thickness feed range, the spindle-power AFC."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from millenv import params as P
from millenv.envs import REALISTIC_TASKS, RETIRED_KWARGS

#: the retired v0 task (2-3 mm, where F_Y reverses inside the feed range) and the current one
TRAD_V0, TRAD_V2 = "millenv/RoboticMilling-Traditional-Realistic-v0", "millenv/RoboticMilling-Traditional-Realistic-v2"
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.sim.cutting import chip_load_m, feed_range_mm_s, min_chip_thickness_m
from millenv.sim.feasibility import probe_feasibility
from millenv.sim.simulate import simulate_pass
from millenv.sim.workpiece import Workpiece, random_profile
from millenv.envs.config import flatten, override


# ------------------------------------------------------------------ feasibility
@pytest.mark.parametrize("depth_mm, feasible", [(0.5, True), (6.0, False)])
def test_feasible_flag_matches_a_full_pass_at_s_min(depth_mm, feasible):
    """A case built feasible (0.5 mm) and one built infeasible (6 mm, paper traditional drive):
    the probe's verdict, the env's info and a full 60 mm pass at S_min agree."""
    L = 60.0
    env = MillingFeedEnv("traditional", task={"depth_mm": depth_mm, "length_mm": L})
    _, info = env.reset(seed=0)
    assert info["feasible"] is feasible
    full = simulate_pass("traditional", env.feed_min, depth_mm, length_mm=L,
                         params=env.simulator.params, record=False,
                         admissible_deviation_um=env.admissible_um)
    assert (full.violation_time_s == 0.0) is feasible
    # the probe's peak is the steady cut's: within 10 % of the full pass's at a flat depth
    assert info["feasibility_peak_um"] == pytest.approx(full.peak_deviation_um, rel=0.10)


def test_require_feasible_names_depth_and_deviation():
    env = MillingFeedEnv("traditional", task={"depth_mm": 6.0, "length_mm": 30.0, "require_feasible": True})
    with pytest.raises(ValueError, match=r"depth 6 mm.*peak deviation there is \d+(\.\d+)? um against "
                                         r"delta_ADM = 180 um"):
        env.reset(seed=0)
    with pytest.raises(ValueError, match="require_feasible=True needs check_feasibility=True"):
        MillingFeedEnv("traditional", task={"require_feasible": True, "check_feasibility": False})


def test_random_generator_draws_only_feasible_work():
    # every draw of 0.3-1.5 mm stock is feasible at 0.5 mm/s; the env reports it
    env = MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": (0.3, 1.5), "length_mm": 40.0})
    for s in range(3):
        _, info = env.reset(seed=s)
        assert info["feasible"] is True and info["feasibility_peak_um"] <= env.admissible_um
        assert env.workpiece.depth_mm.min() >= 0.3 and env.workpiece.depth_mm.max() <= 1.5
    # a range where nothing is feasible: a clear error (require_feasible) or warning, never a hang
    # or a silent pass
    env = MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": (5.5, 6.0), "length_mm": 40.0, "require_feasible": True})
    with pytest.raises(ValueError, match="20 random workpieces in a row were infeasible"):
        env.reset(seed=0)
    env = MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": (5.5, 6.0), "length_mm": 40.0})
    with pytest.warns(UserWarning, match="20 random workpieces in a row were infeasible"):
        _, info = env.reset(seed=0)
    assert info["feasible"] is False and info["feasibility_peak_um"] > env.admissible_um


def test_unchecked_env_reports_none():
    _, info = MillingFeedEnv("traditional", task={"length_mm": 5.0, "check_feasibility": False}).reset(seed=0)
    assert info["feasible"] is None and np.isnan(info["feasibility_peak_um"])


def test_probe_finds_the_deep_spot():
    """A narrow deep band in shallow stock: the probe reports the band's depth as the worst."""
    x = np.array([0.0, 100.0, 100.2, 110.0, 110.2, 200.0])
    h = np.array([0.5, 0.5, 3.0, 3.0, 0.5, 0.5])
    rep = probe_feasibility("traditional", Workpiece(x, h), P.preset("paper"), feed_mm_s=0.5,
                            admissible_um=180.0)
    assert not rep.feasible
    # the worst probe is in the band: a steady cut at its depth, or the probe through its rising
    # edge, which starts up to 1 mm before it
    assert rep.depth_mm == pytest.approx(3.0) and 99.0 <= rep.x_mm <= 110.2
    assert "cannot be cut admissibly" in rep.message()


@pytest.mark.parametrize("bad", [(-1.0, 2.0), (2.0, 1.0), (1.0, 7.0), "x"])
def test_depth_range_validated(bad):
    with pytest.raises(ValueError, match="depth_range_mm"):
        MillingFeedEnv("traditional", task={"workpiece": "random", "depth_range_mm": bad})


def test_random_profile_is_the_one_recipe():
    from train.wrappers import make_profile
    a = random_profile(np.random.default_rng(3), 200.0, (0.25, 1.6))
    b = make_profile("random", np.random.default_rng(3), 200.0, (0.25, 1.6))
    np.testing.assert_array_equal(a.depth_mm, b["depth_mm"])
    c = random_profile(np.random.default_rng(3), 200.0, (2.0, 3.0), clip_mm=(2.0, 3.0))
    assert c.depth_mm.min() >= 2.0 and c.depth_mm.max() <= 3.0 and np.ptp(c.depth_mm) > 0.2


# ------------------------------------------------------------------ feed range from the cutter
def test_feed_range_from_min_chip_thickness_and_chip_load():
    p = P.preset("realistic")
    lo, hi = feed_range_mm_s(p)
    assert min_chip_thickness_m(p) == pytest.approx(0.35 * 8e-6)
    assert chip_load_m(lo, p) == pytest.approx(min_chip_thickness_m(p))
    assert chip_load_m(hi, p) == pytest.approx(p.cutter.max_chip_load_m)
    assert lo == pytest.approx(2.3333, abs=1e-3) and hi == pytest.approx(33.333, abs=1e-3)
    with pytest.raises(ValueError, match="min_chip_ratio"):
        P.replace(p, {"cutter.min_chip_ratio": 1.5})


# ------------------------------------------------------------------ the realistic ids
@pytest.mark.parametrize("env_id", list(REALISTIC_TASKS))
def test_realistic_ids_see_only_sensors(env_id):
    env = gym.make(env_id, task={"length_mm": 20.0})
    u = env.unwrapped
    names = u.obs_names
    assert u.physics == "realistic" and u.observation_mode == "sensors" and not u.force_sensor
    assert not any(n.startswith(("dev_", "violation", "force_y")) for n in names)
    assert "spindle_power" in names and "motor_torque_0" in names
    _, info = env.reset(seed=0)
    assert info["feasible"] is True
    lo, hi = REALISTIC_TASKS[env_id]["task"]["depth_range_mm"]
    assert lo <= u.workpiece.depth_mm.min() and u.workpiece.depth_mm.max() <= hi
    obs, *_ , info = env.step(np.array([0.5], np.float32))
    i = names.index("spindle_power")
    assert obs[i] == pytest.approx(info["spindle_power_w"] / u.base_params.process.spindle_power_w, rel=1e-5)
    assert 0.2 < obs[i] < 2.0          # a real cut's load, not a zero placeholder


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


def test_oracle_reports_an_infeasible_case():
    from agents import Oracle
    o = Oracle({"drive": "traditional", "task": {"length_mm": 10.0, "depth_mm": 6.0}})
    assert o.feasible is False and o.method == "infeasible" and not o.schedule["admissible"]
    assert "depth 6 mm" in o.schedule["infeasible_reason"]
    assert o.schedule["simulations"] == 1          # no planning on a case nothing can cut
    ok = Oracle({"drive": "traditional", "task": {"length_mm": 10.0, "depth_mm": 0.5}})
    assert ok.feasible is True and ok.schedule["feasible"] is True and ok.schedule["admissible"]


def test_compare_reads_a_task_ids_interface_for_its_models(tmp_path):
    """A run trained on a realistic id keeps its interface (sensors, mrr...) in eval.compare."""
    import yaml

    from eval.compare import parse_model
    run = tmp_path / "run"
    run.mkdir()
    (run / "args.yml").write_text(yaml.safe_dump({"env": "millenv/RoboticMilling-DualMotor-Realistic-v1"}))
    (run / "config.yml").write_text(yaml.safe_dump({"env_kwargs": {"reward": {"w_mrr": 40.0}}}))
    (run / "best_model.zip").write_bytes(b"")            # parse_model reads only the metadata
    spec = parse_model(str(run / "best_model.zip"))
    assert spec.drives == ("dual",)
    kw = spec.env_overrides
    assert kw["observation_mode"] == "sensors" and kw["force_sensor"] is False
    assert kw["action_mode"] == "mrr" and kw["preview_points"] == 10
    assert "w_mrr" not in kw and "physics" not in kw          # reward and plant are not interface


def test_probe_sees_a_depth_step_transient():
    """Dual drive, realistic task: a sudden 3 -> 4 mm step (over 0.2 mm) is infeasible at S_min
    through its transient although each depth alone is feasible; the probe through the step sees
    it, and a full pass at S_min agrees."""
    task = REALISTIC_TASKS["millenv/RoboticMilling-DualMotor-Realistic-v1"]
    L = 40.0
    step = Workpiece(np.array([0.0, 20.0, 20.2, L]), np.array([3.0, 3.0, 4.0, 4.0]))
    p = P.preset("realistic")
    kw = dict(feed_mm_s=task["action"]["feed_min_mm_s"], admissible_um=task["task"]["admissible_deviation_um"], length_mm=L)
    for h in (3.0, 4.0):
        assert probe_feasibility("dual", Workpiece.flat(h, L), p, **kw).feasible
    rep = probe_feasibility("dual", step, p, **kw)
    full = simulate_pass("dual", task["action"]["feed_min_mm_s"], step, length_mm=L, params=p, record=False,
                         admissible_deviation_um=task["task"]["admissible_deviation_um"])
    assert (full.violation_time_s == 0.0) is rep.feasible
    assert not rep.feasible and 19.0 <= rep.x_mm <= 20.2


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


@pytest.mark.parametrize("env_id", list(REALISTIC_TASKS))
def test_shipped_sensor_policies_act_on_their_task(env_id):
    """The shipped sensor-only policies load by their task id, fit its spaces, and change the
    removal rate along a pass with a depth step (a constant output fails)."""
    from agents import load_policy
    pol = load_policy(env_id)
    assert pol.env_id == env_id and pol.env_kwargs["observation"]["mode"] == "sensors"
    lo, hi = REALISTIC_TASKS[env_id]["task"]["depth_range_mm"]
    env = gym.make(env_id, task={"length_mm": 30.0, "workpiece": {"x_mm": [0.0, 15.0, 15.2, 30.0], "depth_mm": [lo, lo, hi, hi]}})
    obs, _ = env.reset(seed=0)
    actions, done = [], False
    while not done:
        a, _ = pol.predict(obs, deterministic=True)
        assert a.shape == (1,) and np.isfinite(a).all() and -1.0 <= a[0] <= 1.0
        actions.append(float(a[0]))
        obs, _, term, trunc, _ = env.step(a)
        done = term or trunc
    assert term and np.ptp(actions) > 0.1


def test_feed_authority_grows_with_the_radial_depth():
    """Realistic preset, traditional drive: at a finishing depth the feed barely moves the peak
    deviation (edge forces dominate); past a third of the diameter it multiplies it."""
    from eval.authority import grid
    rows = {(r["depth_mm"], r["feed_mm_s"]): r for r in grid("traditional", [1.0, 3.0], [2.333, 33.333],
                                                               length_mm=20.0)}
    shallow = rows[(1.0, 33.333)]["peak_um"] / rows[(1.0, 2.333)]["peak_um"]
    deep = rows[(3.0, 33.333)]["peak_um"] / rows[(3.0, 2.333)]["peak_um"]
    assert 0.8 < shallow < 1.1 and deep > 3.0
    assert rows[(3.0, 33.333)]["power_kw"] > rows[(3.0, 2.333)]["power_kw"]


@pytest.mark.parametrize("tir", [-1e-6, 3.5e-3])
def test_runout_outside_zero_to_radius_is_refused(tir):
    with pytest.raises(ValueError, match=r"cutter\.radial_runout_m must lie in \[0, "):
        P.replace(P.preset("paper"), {"cutter.radial_runout_m": tir})


def test_runout_modulates_once_per_revolution_and_keeps_the_mean():
    """5 um TIR (realistic preset): zero-mean per-revolution table, teeth's increments sum to 0,
    the mean force unchanged within 1 %, the dual drive's ripple raised."""
    from millenv.sim.cutting import runout_offsets_m, runout_table
    p = P.preset("realistic")
    dr = runout_offsets_m(p)
    assert dr.shape == (5,) and abs(dr.sum()) < 1e-18 and np.abs(dr).max() > 2e-6
    tab = runout_table(p)
    assert tab.shape[1] == 5 * 96 and np.abs(tab[:, :, 1:].mean(axis=1)).max() < 1e-6 * np.abs(tab).max() + 1e-9
    off = P.replace(p, {"cutter.radial_runout_m": 0.0})
    a = simulate_pass("dual", 5.0, 2.5, length_mm=10.0, params=p, record=False)
    b = simulate_pass("dual", 5.0, 2.5, length_mm=10.0, params=off, record=False)
    assert a.force_y_mean_n == pytest.approx(b.force_y_mean_n, rel=0.01)
    assert a.dd_max_um > b.dd_max_um


def test_unknown_afc_signal_is_refused():
    from agents import AdaptiveFeedPI, force_reference
    env = MillingFeedEnv("traditional", task={"length_mm": 5.0})
    for call in (lambda: AdaptiveFeedPI(env, signal="torque", force_ref_n=50.0),
                 lambda: force_reference({"drive": "traditional"}, signal="torque")):
        with pytest.raises(ValueError, match=r"signal must be one of \['force', 'spindle_power'\], got 'torque'"):
            call()


def test_k_f_scale_scales_the_mechanistic_material():
    """domain_randomization's k_f_scale must change the realistic (mechanistic) plant: every
    force coefficient scales, and a harder material draws more spindle power and deflects more."""
    p = P.preset("realistic")
    ch = P.force_scale_changes(p, 1.15)
    m = p.process.mechanistic
    assert ch["process.mechanistic.ktc_n_mm2"] == pytest.approx(1.15 * m.ktc_n_mm2)
    assert ch["process.mechanistic.kte_n_mm"] == pytest.approx(1.15 * m.kte_n_mm)
    assert ch["process.empirical.k_f"] == pytest.approx(1.15 * p.process.empirical.k_f)
    res = {}
    for s in (0.85, 1.15):
        dr = {"k_f_scale": (s, s), "backlash_scale": (1, 1), "gear_stiffness_scale": (1, 1),
              "reach_offset_m": (0, 0)}
        env = gym.make("millenv/RoboticMilling-v0", **override(RETIRED_KWARGS[TRAD_V0], workpiece="flat"),
                       domain_randomization=dr)
        env.reset(seed=0)
        peak, power = 0.0, []
        for _ in range(60):
            _, _, _, _, info = env.step(np.zeros(1, np.float32))
            peak = max(peak, info["deviation_um"])
            power.append(info["spindle_power_w"])
        res[s] = (peak, float(np.mean(power[20:])))
        env.close()
    assert res[1.15][1] > 1.25 * res[0.85][1]
    assert res[1.15][0] > 1.05 * res[0.85][0]


def test_a_material_scale_shares_the_cached_cutting_tables():
    """A randomised material (all mechanistic coefficients times one factor) reuses the nominal
    table, scaled: equal to the table built from the scaled coefficients."""
    from millenv.sim.cutting import force_table, runout_table
    from millenv.sim.simulate import PassSimulator
    p = P.preset("realistic")
    q = P.replace(p, P.force_scale_changes(p, 1.15))
    wp = Workpiece.flat(2.0, 20.0)
    nominal = PassSimulator("traditional", wp, p, length_mm=20.0)
    scaled = PassSimulator("traditional", wp, q, length_mm=20.0)
    np.testing.assert_allclose(scaled.ftab, force_table(q), rtol=1e-12, atol=1e-9 * np.abs(scaled.ftab).max())
    np.testing.assert_allclose(scaled.rtab, runout_table(q), rtol=1e-12, atol=1e-9 * np.abs(scaled.rtab).max())
    assert not np.allclose(scaled.ftab, nominal.ftab)


def test_randomised_recipe_is_the_shipped_one_plus_domain_randomisation():
    """train/hyperparams/ppo_realistic_dr.yml differs from ppo_realistic_sensors.yml (the first
    sensor-only recipe) by the domain-randomisation ranges only, and each range is valid."""
    from train.cli import HYPERPARAMS_DIR, load_hyperparams
    for env_id in REALISTIC_TASKS:
        v2 = load_hyperparams("ppo", env_id, HYPERPARAMS_DIR / "ppo_realistic_sensors.yml")
        v3 = load_hyperparams("ppo", env_id, HYPERPARAMS_DIR / "ppo_realistic_dr.yml")
        dr = v3["env_kwargs"].pop("domain_randomization")
        assert "domain_randomization" not in v2["env_kwargs"] and v3 == v2
        env = gym.make(env_id, domain_randomization=dr)
        assert set(env.reset(seed=0)[1]["domain"]) == {"k_f_scale", "backlash_scale", "gear_stiffness_scale",
                                                        "reach_offset_m"}
        env.close()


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


def test_request_recipe_differs_from_the_realistic_recipe_only_in_its_reward():
    """``ppo.yml``'s realistic entries (the shipped request recipe, behind the safety filter) are
    ``ppo_realistic_sensors.yml``'s (the first sensor-only recipe) with the light violation
    weights (the task id's own) and the gap shaping at delta_ADM, nothing else."""
    import yaml

    from millenv.envs import SHIPPED_REWARD
    from train.cli import HYPERPARAMS_DIR
    base, req = (yaml.safe_load((HYPERPARAMS_DIR / n).read_text()) for n in ("ppo_realistic_sensors.yml", "ppo.yml"))
    assert set(base) - {"train"} == set(REALISTIC_TASKS) <= set(req)
    for task in REALISTIC_TASKS:
        a, b = dict(base[task]), dict(req[task])
        assert "env_kwargs" not in b and gym.spec(task).kwargs["reward"] == SHIPPED_REWARD
        assert a.pop("env_kwargs") == {"reward": {"w_mrr": 40.0, "w_violation": 10.0, "w_excess": 20.0}}
        wa, wb = a.pop("env_wrapper"), b.pop("env_wrapper")
        assert a == b and wa[0] == wb[0]                           # the same PPO and workpiece mixture
        assert wb[1] == {"train.wrappers.DeviationGapShaping": {"w_gap": 1.0, "target": 1.0, "w_above": 1.0}}
        assert req["train"][task] == base["train"][task]




def test_the_link_state_is_what_a_traditional_drive_twin_lacks():
    """On the traditional drive's v0 task the next interval's peak |delta_T| is predictable
    from the plant's state, and it is the link angles and speeds (which no motor-side sensor
    gives) that the model-propagated twin lacks (measured, 60 mm, seed 0: rms 6.1 % model,
    2.4 % with every drive-side state, 0.9 % with the link too, 0.9 % with the whole state).
    On v1, where F_Y keeps the column's gear loaded, the model-propagated twin alone is off by
    1.5 %."""
    from eval.predictability import prediction_errors
    rms = {}
    for tid in (TRAD_V0, TRAD_V2):
        fy: list = []
        e = prediction_errors("traditional", 0, length_mm=60.0, force_out=fy,
                              **({"task": RETIRED_KWARGS[tid]} if tid == TRAD_V0 else {"task_id": tid}))
        assert len(fy) == len(e["plant"]) > 50
        rms[tid] = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in e.items()}
    v0, v1 = rms[TRAD_V0], rms[TRAD_V2]
    assert v0["plant"] < 0.02 and v0["drive+link"] < 0.02 < 0.04 < v0["model"]
    assert v1["model"] < 0.03 < v0["model"] / 2
    with pytest.raises(ValueError, match="length_mm"):
        prediction_errors("traditional", 0, length_mm=5.0)
    with pytest.raises(ValueError, match="task_id .* not 'dual'"):
        prediction_errors("dual", 0, length_mm=60.0, task_id=TRAD_V2)
    from eval.predictability import main
    assert main(["--seeds", "-1"]) == 2 and main(["--length-mm", "5"]) == 2


def test_traditional_v1_keeps_the_column_loaded_and_v0_reverses_it():
    """The column's gear carries no gravity load, only F_Y's.  On v0's depths F_Y changes sign
    inside the feed range (2.5 mm: -37 N at S_min, +26 N at 8 mm/s); on v1's it is positive at
    every feed, and the deepest cut at S_min stays within delta_ADM (471 of 500 um)."""
    from eval.authority import grid
    v0, v1 = RETIRED_KWARGS[TRAD_V0], REALISTIC_TASKS[TRAD_V2]
    lo, hi = v1["action"]["feed_min_mm_s"], v1["action"]["feed_max_mm_s"]
    rows = grid("traditional", list(v1["task"]["depth_range_mm"]), [lo, hi], length_mm=60.0)
    assert min(r["force_y_n"] for r in rows) > 30.0
    deep_slow = next(r for r in rows if r["depth_mm"] == v1["task"]["depth_range_mm"][1] and r["feed_mm_s"] == lo)
    assert deep_slow["peak_um"] < v1["task"]["admissible_deviation_um"]
    f0 = [r["force_y_n"] for r in grid("traditional", [v0["task"]["depth_mm"]], [lo, 8.0], length_mm=60.0)]
    assert f0[0] < -20.0 and f0[1] > 20.0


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


def test_realistic_task_names_each_drives_current_task_once():
    """millenv.envs.realistic_task is the one lookup behind eval.compare's realistic suite and
    eval.predictability."""
    from millenv.envs import REALISTIC_TASK_IDS, REALISTIC_TASKS, realistic_task
    for drive, tid in REALISTIC_TASK_IDS.items():
        assert realistic_task(drive) is REALISTIC_TASKS[tid] and realistic_task(drive)["drive"] == drive
    assert realistic_task("traditional", TRAD_V2)["task"]["depth_range_mm"] == (3.0, 3.4)
    with pytest.raises(ValueError, match="retired: use 'millenv/RoboticMilling-Traditional-Realistic-v2'"):
        realistic_task("traditional", TRAD_V0)
    with pytest.raises(ValueError, match="drive"):
        realistic_task("hydraulic")
    with pytest.raises(ValueError, match="task_id"):
        realistic_task("dual", TRAD_V2)
    with pytest.raises(ValueError, match="task_id"):
        realistic_task("dual", "millenv/RoboticMilling-v0")
