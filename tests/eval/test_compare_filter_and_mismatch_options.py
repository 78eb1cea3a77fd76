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
