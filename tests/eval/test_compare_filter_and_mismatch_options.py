"""eval.compare's mismatch and safety-filter options: rows on a mismatched plant and behind the
filter, the model- and measured-state MPC rows, the filter flags (checked even without
``--filter``), and a shipped filter carried in by its CLI options."""

from __future__ import annotations

import pytest

import millenv  # noqa: F401
from agents import FilterConfig, PredictiveSafetyFilter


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


def test_filter_mpc_is_the_runs_filter_around_the_largest_request_in_the_tasks_interface(tmp_path):
    """FilterMPC: the --filter settings (here the traditional drive's sensor-only ones with its link
    encoders and the identified gear set) around a constant request of +1, in the realistic task's
    interface; its row is the pass GreedyTwin mills with that config, and it carries the settings."""
    import gymnasium as gym

    from agents import GreedyTwin, run_episode
    from eval.compare import CaseConfig, RunConfig, run_compare
    from eval.models import learning_interface
    from eval.suites import ENV_IDS, LINK_ENCODER_PARAMS, scenario_workpiece
    from eval.workers import _without_drive
    from millenv.envs.config import override
    iface = learning_interface("traditional", "realistic")
    assert iface["action_mode"] == "mrr" and iface["max_feed_change"] == 0.1 and iface["observation_mode"] == "sensors"
    assert learning_interface("dual", "paper") == {}          # no learning task: the env's default interface
    cfg = FilterConfig(margin=0.98, horizon_s=1.0, state_source="measured", max_feed_rise=0.1, ensemble=2,
                       link_gain=0.4, link_source="encoder", gear_scales=(0.85, 1.0, 1.15), gear_plausibility=0.01)
    cases = CaseConfig(drives=["traditional"], suite="realistic", scenarios=["realistic_random"], seeds=[3],
                       length_mm=15.0, baselines=["FilterMPC"], link_encoders=True)
    (row,) = run_compare(tmp_path / "c", cases=cases, safety_filter=cfg, run=RunConfig(plots=False, progress=False))
    assert row["policy"] == "FilterMPC" and row["error"] == "" and row["finished"]
    assert "gear_scales=0.85,1,1.15" in row["filter"] and "link_source=encoder" in row["filter"]
    kw, wp = scenario_workpiece("realistic_random", "traditional", 3, 15.0)
    env = gym.make(ENV_IDS["traditional"], **override(_without_drive({**kw, "params": dict(LINK_ENCODER_PARAMS)}),
                                                      workpiece=wp, **iface))
    r = run_episode(env, GreedyTwin(env, cfg), seed=3).metrics()
    env.close()
    assert row["mrr_mm3_s"] == pytest.approx(r["mrr_mm3_s"], rel=1e-12)
    assert row["violation_time_s"] == pytest.approx(r["violation_time_s"], abs=1e-12)


def test_filter_mpc_without_filter_settings_is_refused_before_any_work(tmp_path):
    from eval.compare import CaseConfig, run_compare
    with pytest.raises(ValueError, match=r"\['FilterMPC'\] need the filter's settings \(--filter MARGIN"):
        run_compare(tmp_path / "c", cases=CaseConfig(drives=["traditional"], scenarios=["step"], baselines=["FilterMPC"]))
    assert not (tmp_path / "c").exists()
