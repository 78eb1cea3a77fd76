"""Tests of eval.compare on a tiny suite."""

from __future__ import annotations

import csv

import pytest

from eval.compare import CSV_COLUMNS, main, parse_model, run_compare, scenario_workpiece


def test_compare_tiny_suite_writes_csv_md_and_plots(tmp_path):
    out = tmp_path / "cmp"
    rows = run_compare(out, drives=["traditional"], scenarios=["flat_h0.5", "step"], seeds=[0],
                       length_mm=10.0, progress=False)
    with open(out / "compare.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == CSV_COLUMNS
        data = list(reader)
    assert len(data) == len(rows) == 2 * 4
    assert {r["policy"] for r in data} == {"Oracle", "FixedFeed", "AdaptiveFeedPI", "GreedyTwin"}
    for r in data:
        assert r["error"] == "" and float(r["mrr_mm3_s"]) > 0 and float(r["cycle_time_s"]) > 0
        assert r["is_success"] in ("True", "False")
    orc = [r for r in data if r["policy"] == "Oracle"]
    assert all(float(r["mrr_ratio_oracle"]) == pytest.approx(1.0) for r in orc)
    assert all(float(r["violation_time_s"]) == 0.0 for r in orc)
    # the Oracle is the upper reference: no policy that starts like it (at S_min; FixedFeed starts
    # in equilibrium at its own feed) beats it by more than 1 %
    assert all(float(r["mrr_ratio_oracle"]) <= 1.01 for r in data if r["policy"] != "FixedFeed")
    gt = [r for r in data if r["policy"] == "GreedyTwin"]
    assert all(float(r["violation_time_s"]) == 0.0 and float(r["intervention_fraction"]) > 0 for r in gt)
    md = (out / "compare.md").read_text()
    assert "traditional drive" in md and "MRR / Oracle" in md and "| Oracle |" in md
    assert (out / "plots" / "traditional_step_seed0.png").stat().st_size > 1000
    assert not list(out.glob(".compare*"))            # no temporary files left


def test_compare_cli_errors(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "x"), "--model", str(tmp_path / "missing.zip"), "--no-progress"]) == 2
    assert "file not found" in capsys.readouterr().err
    with pytest.raises(ValueError, match="scenarios"):
        run_compare(tmp_path / "y", scenarios=["spiral"], progress=False)
    with pytest.raises(ValueError, match="length_mm"):
        run_compare(tmp_path / "y", length_mm=-3.0, progress=False)
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(ValueError, match="not a directory"):
        run_compare(f, progress=False)
    z = tmp_path / "ppo_x.zip"
    z.write_text("")
    with pytest.raises(ValueError, match="unknown drive"):
        parse_model(f"{z}@moon")
    assert parse_model(f"mine={z}@dual").drives == ("dual",)
    assert parse_model(str(z)).name == "ppo_x"


def test_random_scenario_is_the_envs_draw_and_seeded():
    kw, wp1 = scenario_workpiece("random", "traditional", 1, 50.0)
    _, wp2 = scenario_workpiece("random", "traditional", 1, 50.0)
    _, wp3 = scenario_workpiece("random", "traditional", 2, 50.0)
    assert kw["length_mm"] == 50.0
    assert (wp1["depth_mm"] == wp2["depth_mm"]).all() and not (wp1["depth_mm"] == wp3["depth_mm"]).all()
