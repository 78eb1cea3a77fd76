"""Tests of eval.compare on a tiny suite."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

from agents.safety_filter import FilterConfig
from eval.compare import (CSV_COLUMNS, CaseConfig, RunConfig, main, parse_model, read_csv, run_compare,
                          scenario_workpiece)

ROOT = Path(__file__).resolve().parents[2]
#: the CSV "filter" column of FilterConfig(margin=...) (every setting but the unset max_feed_rise)
FILTER_TEXT = "margin={margin:g} horizon_s=0.5 state_source=plant ensemble=1 link_gain=0"


def test_compare_tiny_suite_writes_csv_md_and_plots(tmp_path):
    out = tmp_path / "cmp"
    rows = run_compare(out, cases=CaseConfig(drives=["traditional"], scenarios=["flat_h0.5", "step"], seeds=[0],
                                             length_mm=10.0), run=RunConfig(progress=False))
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
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(ValueError, match="not a directory"):
        run_compare(f, run=RunConfig(progress=False))
    with pytest.raises(ValueError, match="safety_filter must be a FilterConfig or None, got 0.98"):
        run_compare(tmp_path / "h", cases=CaseConfig(drives=["traditional"], scenarios=["step"]), safety_filter=0.98)
    with pytest.raises(ValueError, match="cases must be a CaseConfig"):
        run_compare(tmp_path / "h", cases={"drives": ["traditional"]})
    assert main(["--out", str(tmp_path / "x"), "--filter", "0.9", "--filter-horizon", "0", "--no-progress"]) == 2
    assert "horizon_s" in capsys.readouterr().err
    assert not (tmp_path / "h").exists() and not (tmp_path / "x").exists()
    z = tmp_path / "ppo_x.zip"
    z.write_text("")
    with pytest.raises(ValueError, match="unknown drive"):
        parse_model(f"{z}@moon")
    assert parse_model(f"mine={z}@dual").drives == ("dual",)
    assert parse_model(str(z)).name == "ppo_x"


def test_case_and_run_configs_name_the_bad_field_its_value_and_what_is_allowed():
    import numpy as np

    from eval.suites import SUITES
    for kw, msg in [({"drives": ["moon"]}, r"drives must be a non-empty subset of \['traditional', 'dual'\], got \['moon'\]"),
                    ({"drives": []}, r"drives must be a non-empty subset of .*, got \[\]"),
                    ({"suite": "odd"}, r"suite must be one of \['standard', 'heldout', 'realistic'\], got 'odd'"),
                    ({"scenarios": ["spiral"]}, r"scenarios must be a non-empty subset of \[.*'heldout_pocket'.*\], got \['spiral'\]"),
                    ({"seeds": [0, -1]}, r"seeds\[1\] must be an integer in \[0, \d+\], got -1"),
                    ({"seeds": [0.5]}, r"seeds\[0\] must be an integer in \[0, \d+\], got 0.5"),
                    ({"seeds": []}, r"seeds must be a non-empty sequence of non-negative integers, got \[\]"),
                    ({"length_mm": -3.0}, r"length_mm must lie in \(0.0, 300.0\], got -3.0"),
                    ({"length_mm": "long"}, r"length_mm must be a number in \(0.0, 300.0\], got 'long'"),
                    ({"baselines": ["Oracle", "Guess"]}, r"baselines must be a subset of \[.*'MeasuredMPC', 'FilterMPC'\], got \['Oracle', 'Guess'\]"),
                    ({"fixed_start": "late"}, r"fixed_start must be one of \['steady', 'env'\], got 'late'"),
                    ({"shield": 2.0}, r"shield must lie in \(0.0, 1.5\], got 2.0"),
                    ({"mismatch": ["k_f_scale=11"]}, r"--mismatch: .*k_f_scale")]:
        with pytest.raises(ValueError, match=msg):
            CaseConfig(**kw)
    c = CaseConfig(drives="dual", suite="heldout", seeds=[1, np.int64(2)], length_mm=50, mismatch=["k_f_scale=1.15"])
    assert c.drives == ("dual",) and c.scenarios == SUITES["heldout"] and c.seeds == (1, 2) and c.length_mm == 50.0
    assert c.mismatch == {"k_f_scale": 1.15} and c.mismatch_text == "k_f_scale=1.15"
    assert c.cases()[:2] == [("dual", SUITES["heldout"][0], 1), ("dual", SUITES["heldout"][0], 2)]
    # the deterministic scenarios run on seed 0 only; the skipped case is left out
    assert CaseConfig(drives=["traditional"], scenarios=["step"], seeds=[3, 4]).cases() == [("traditional", "step", 0)]
    assert ("dual", "realistic_pocket", 0) not in CaseConfig(suite="realistic", seeds=[0]).cases()
    for kw, msg in [({"workers": 0}, r"workers must be an integer in \[1, 256\], got 0"),
                    ({"workers": 2.0}, r"workers must be an integer in \[1, 256\], got 2.0"),
                    ({"resume": "yes"}, r"resume must be one of \[True, False\], got 'yes'"),
                    ({"address": ""}, r"address must be None or a Ray address .*, got ''"),
                    ({"oracle_cache": 3}, r"oracle_cache must be None or a folder path, got 3"),
                    ({"command": ["python"]}, r"command must be None or a string, got \['python'\]")]:
        with pytest.raises(ValueError, match=msg):
            RunConfig(**kw)


def test_the_cli_flags_become_the_configs():
    from eval.compare import build_parser, configs
    args = build_parser().parse_args(["--out", "x", "--drives", "dual", "--suite", "heldout", "--seeds", "3", "4",
                                      "--quick", "--length-mm", "50", "--baselines", "Oracle", "FeedMin",
                                      "--fixed-start", "env", "--shield", "0.97", "--mismatch", "k_f_scale=0.85",
                                      "--filter", "0.9", "--filter-state", "model", "--filter-ensemble", "2",
                                      "--workers", "2", "--resume", "--oracle-cache", "cache", "--no-plots"])
    cases, filt, run = configs(args, "python -m eval.compare ...")
    assert cases == CaseConfig(drives=["dual"], suite="heldout", seeds=[3], length_mm=50.0,
                               baselines=["Oracle", "FeedMin"], fixed_start="env", shield=0.97,
                               mismatch={"k_f_scale": 0.85})
    assert filt == FilterConfig(margin=0.9, state_source="model", ensemble=2)
    assert run == RunConfig(workers=2, resume=True, oracle_cache="cache", plots=False,
                            command="python -m eval.compare ...")
    cases, filt, run = configs(build_parser().parse_args(["--out", "x", "--filter-state", "model"]))
    assert cases == CaseConfig() and filt is None and run == RunConfig()       # no --filter: no filter
    # the shipped filters round-trip through the options that rebuild them
    from agents import POLICIES_DIR
    for file in ("Traditional-Realistic-v2.json", "DualMotor-Realistic-v1.json"):
        f = FilterConfig.from_dict(__import__("json").loads((POLICIES_DIR / file).read_text())["filter"])
        assert configs(build_parser().parse_args(["--out", "x", *f.cli_args()]))[1] == f


def test_eval_compare_is_the_cli_over_the_split_modules():
    """eval.compare keeps its public names (the room modules' own objects), and no module of
    eval/ grows beyond 500 lines."""
    import eval.compare as C
    from eval import config, models, report, runner, suites
    assert C.run_compare is runner.run_compare and C.SETTINGS_FILE is runner.SETTINGS_FILE
    assert C.scenario_workpiece is suites.scenario_workpiece and C.SUITES is suites.SUITES
    assert C.parse_model is models.parse_model and C.BASELINES is models.BASELINES
    assert C.read_csv is report.read_csv and C.markdown_report is report.markdown_report
    assert C.CaseConfig is config.CaseConfig and C.RunConfig is config.RunConfig
    lines = {p.name: len(p.read_text().splitlines()) for p in (ROOT / "eval").glob("*.py")}
    assert max(lines.values()) <= 500, {k: v for k, v in lines.items() if v > 500}


def test_random_scenario_is_the_envs_draw_and_seeded():
    kw, wp1 = scenario_workpiece("random", "traditional", 1, 50.0)
    _, wp2 = scenario_workpiece("random", "traditional", 1, 50.0)
    _, wp3 = scenario_workpiece("random", "traditional", 2, 50.0)
    assert kw == {"drive": "traditional", "task": {"length_mm": 50.0, "depth_mm": 0.5}}     # nested env kwargs
    assert (wp1["depth_mm"] == wp2["depth_mm"]).all() and not (wp1["depth_mm"] == wp3["depth_mm"]).all()


@pytest.mark.slow                        # 60-90 s; the default suite keeps the parallel bad-model test
@pytest.mark.xdist_group("ray")          # a private Ray instance on both cores (see tests/train/test_sweep.py)
def test_compare_parallel_equals_serial_and_resumes(tmp_path, monkeypatch):
    cases = CaseConfig(drives=["traditional"], scenarios=["flat_h0.5", "step"], seeds=[0], length_mm=6.0,
                       baselines=["Oracle", "FixedFeed", "GreedyTwin"])
    kw = dict(models=[f"PPO={ROOT / 'agents/policies/Traditional-MRR-v2.zip'}@traditional"], cases=cases,
              safety_filter=FilterConfig(margin=0.98))
    serial = RunConfig(plots=False, progress=False)
    run_compare(tmp_path / "s", run=serial, **kw)
    run_compare(tmp_path / "p", run=RunConfig(workers=2, progress=False), **kw)      # Ray workers, a task per pass
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "ray", None)                      # Ray absent: a process pool
        run_compare(tmp_path / "q", run=RunConfig(workers=2, plots=False, progress=False), **kw)
    a = (tmp_path / "s" / "compare.csv").read_text().splitlines()
    b = (tmp_path / "p" / "compare.csv").read_text().splitlines()
    q = (tmp_path / "q" / "compare.csv").read_text().splitlines()
    col = a[0].split(",").index("wall_time_s")
    drop = lambda line: [c for i, c in enumerate(line.split(",")) if i != col]  # noqa: E731
    assert len(a) == 1 + 2 * 5 and [drop(x) for x in a] == [drop(x) for x in b]      # row by row
    assert [drop(x) for x in q] == [drop(x) for x in a]
    assert [x.split(",")[0] for x in a[1:6]] == ["Oracle", "FixedFeed", "GreedyTwin", "PPO", "PPO+filter"]
    assert all(x.split(",")[a[0].split(",").index("mrr_ratio_oracle")] for x in a[1:])   # the case's Oracle
    assert sorted(f.name for f in (tmp_path / "p" / "plots").iterdir()) == \
        ["traditional_flat_h0.5_seed0.png", "traditional_step_seed0.png"]
    # resume: a finished case is kept (its wall time too), the missing one is run again
    kept = a[:1] + [x for x in a[1:] if ",step," not in x]
    (tmp_path / "s" / "compare.csv").write_text("\n".join(kept) + "\n")
    resume = RunConfig(plots=False, progress=False, resume=True)
    run_compare(tmp_path / "s", run=resume, **kw)
    c = (tmp_path / "s" / "compare.csv").read_text().splitlines()
    assert [drop(x) for x in c] == [drop(x) for x in a]
    assert [x for x in c if ",flat_h0.5," in x] == [x for x in a if ",flat_h0.5," in x]
    rows = read_csv(tmp_path / "s" / "compare.csv")
    assert {r["filter"] for r in rows if r["policy"] == "PPO+filter"} == {FILTER_TEXT.format(margin=0.98)}
    assert all(r["filter"] == "" for r in rows if r["policy"] != "PPO+filter")
    # a resume with other filter settings keeps no case: the table never mixes two filters
    run_compare(tmp_path / "s", run=resume, **{**kw, "safety_filter": FilterConfig(margin=0.9)})
    rows = read_csv(tmp_path / "s" / "compare.csv")
    assert {r["filter"] for r in rows if r["policy"] == "PPO+filter"} == {FILTER_TEXT.format(margin=0.9)}
    assert len(rows) == 2 * 5
    # a bad setting is refused when its config is made, before any run touches the folder
    with pytest.raises(ValueError, match="workers must be an integer in"):
        RunConfig(workers=0)
    assert (tmp_path / "s" / "compare.csv").is_file()


def test_compare_unreachable_ray_address_fails_fast(tmp_path):
    cases = CaseConfig(drives=["traditional"], scenarios=["flat_h0.5", "step"], seeds=[0], length_mm=6.0,
                       baselines=["FixedFeed"])
    with pytest.raises(ConnectionError, match="127.0.0.1:1"):      # nothing listens on port 1
        run_compare(tmp_path / "a", cases=cases, run=RunConfig(workers=2, address="127.0.0.1:1", plots=False,
                                                               progress=False))


@pytest.mark.xdist_group("ray")
def test_compare_parallel_bad_model_fails_before_writing(tmp_path):
    """The workers start while the driver checks the models; a model that does not load still
    fails the run before its folder exists, and the private Ray instance is shut down."""
    ray = pytest.importorskip("ray")
    bad = tmp_path / "ppo_broken.zip"
    bad.write_bytes(b"not a zip")
    cases = CaseConfig(drives=["traditional"], scenarios=["flat_h0.5", "step"], seeds=[0], length_mm=6.0,
                       baselines=["FixedFeed"])
    with pytest.raises(Exception, match="zip|ppo_broken"):
        run_compare(tmp_path / "out", models=[f"{bad}@traditional"], cases=cases,
                    run=RunConfig(workers=2, plots=False, progress=False))
    assert not (tmp_path / "out").exists()
    assert not ray.is_initialized()


def test_seed_statistics_iqm_and_ci():
    import numpy as np

    from eval.compare import markdown_report, seed_groups
    from eval.stats import aggregate, iqm, stratified_bootstrap_ci
    assert iqm([1, 2, 3, 4, 100, 5, 6, 7]) == pytest.approx(4.5)          # the middle half
    s = np.array([[1.0, 0.9, 0.95], [0.97, 0.92, 0.93], [0.99, 0.91, 0.96]])
    lo, hi = stratified_bootstrap_ci(s, seed=1)
    assert lo <= iqm(s) <= hi and lo < hi
    assert stratified_bootstrap_ci(s, seed=1) == (lo, hi)                  # deterministic per seed
    a = aggregate(s)
    assert a["run_min"] == pytest.approx(s.mean(axis=1).min()) and a["runs"] == 3 and a["tasks"] == 3
    with pytest.raises(ValueError, match="reps"):
        stratified_bootstrap_ci(s, reps=10)
    assert seed_groups(["Oracle", "P-s0", "P-s1", "P-s0+filter", "P-s1+filter"]) == {
        "P": {0: "P-s0", 1: "P-s1"}, "P+filter": {0: "P-s0+filter", 1: "P-s1+filter"}}
    rows = [{"policy": f"P-s{k}", "drive": "traditional", "scenario": sc, "seed": 0, "mrr_mm3_s": 1.0,
             "mrr_ratio_oracle": r, "violation_fraction": 0.0, "peak_deviation_um": 170.0, "cycle_time_s": 1.0,
             "violation_time_s": 0.0, "is_success": True}
            for k, col in enumerate(s[:2]) for sc, r in zip(("a", "b", "c"), col)]
    md = markdown_report(rows)
    assert "Over training seeds" in md and "| traditional | P | 2 | 3 |" in md


def test_report_splits_the_violation_where_the_plant_allows_no_admissible_feed():
    from eval.compare import markdown_report

    def row(policy, seed, viol):
        return {"policy": policy, "drive": "traditional", "scenario": "heldout_sine", "seed": seed, "mrr_mm3_s": 1.0,
                "mrr_ratio_oracle": 1.0, "violation_fraction": viol / 100.0, "peak_deviation_um": 170.0,
                "cycle_time_s": 100.0, "violation_time_s": viol, "is_success": viol == 0}
    # seed 1: even S_min violates (24 s); P violates 0.2 s on the allowed pass, 24.5 s on the other
    rows = [row("FeedMin", 0, 0.0), row("FeedMin", 1, 24.0), row("P", 0, 0.2), row("P", 1, 24.5)]
    md = markdown_report(rows)
    assert "FeedMin admissible: 1 of 2" in md
    assert "| P | 0.200 | 0.200 | 24.50 |" in md and "| FeedMin | 0.000 | 0.000 | 24.00 |" in md
    assert "plant allows" not in markdown_report([row("FeedMin", 0, 0.0), row("P", 0, 0.2)])


def test_curves_mean_and_band_over_runs(tmp_path):
    import numpy as np
    from torch.utils.tensorboard import SummaryWriter

    from eval.curves import binned_curves, load_scalars
    from eval.curves import main as curves_main
    runs = []
    for k, offset in enumerate((0.0, 1.0, 2.0)):
        run = tmp_path / "logs" / "ppo" / f"env_{k + 1}"
        run.mkdir(parents=True)
        w = SummaryWriter(str(tmp_path / "tb" / "ppo" / f"env_{k + 1}_1"))
        for step in range(0, 1000, 10):
            w.add_scalar("milling/episode_mrr_mm3_s", step / 100.0 + offset, step)
        w.close()
        runs.append(run)
    sc = [load_scalars(r, tmp_path / "tb") for r in runs]
    c = binned_curves(sc, "milling/episode_mrr_mm3_s", bins=10)
    assert np.all(c["runs"] == 3)
    assert c["mean"][0] == pytest.approx(np.mean([np.arange(0, 100, 10).mean() / 100 + o for o in (0, 1, 2)]))
    assert np.all(c["low"] <= c["mean"]) and np.all(c["mean"] <= c["high"]) and np.all(c["high"] > c["low"])
    assert binned_curves(sc, "no/such_tag") is None
    assert curves_main([str(r) for r in runs] + ["--tb", str(tmp_path / "tb"), "--out", str(tmp_path / "c"),
                                                  "--tags", "milling/episode_mrr_mm3_s"]) == 0
    assert (tmp_path / "c" / "curves_milling_episode_mrr_mm3_s.png").stat().st_size > 1000
    assert curves_main([str(tmp_path / "missing"), "--out", str(tmp_path / "c")]) == 2


def test_merge_results_recomputes_ratios(tmp_path):
    from eval.compare import merge_results, read_csv, write_csv
    base = {"drive": "traditional", "scenario": "step", "seed": 0, "error": "", "mismatch": "",
            "cycle_time_s": 10.0, "violation_time_s": 0.0, "peak_deviation_um": 170.0, "is_success": True,
            "violation_fraction": 0.0}
    write_csv(tmp_path / "a.csv", [{**base, "policy": "Oracle", "mrr_mm3_s": 20.0},
                                    {**base, "policy": "P-s0", "mrr_mm3_s": 19.0}])
    write_csv(tmp_path / "b.csv", [{**base, "policy": "Oracle", "mrr_mm3_s": 99.0},     # duplicate: dropped
                                    {**base, "policy": "P-s1", "mrr_mm3_s": 18.0}])
    rows = merge_results([tmp_path / "a.csv", tmp_path / "b.csv"], tmp_path / "m")
    got = {r["policy"]: r["mrr_ratio_oracle"] for r in read_csv(tmp_path / "m" / "compare.csv")}
    assert got == {"Oracle": 1.0, "P-s0": pytest.approx(0.95), "P-s1": pytest.approx(0.9)} and len(rows) == 3
    assert "Over training seeds" in (tmp_path / "m" / "compare.md").read_text()
    with pytest.raises(ValueError, match="not found"):
        merge_results([tmp_path / "nope.csv"], tmp_path / "m")


def test_twin_mpc_is_the_oracles_greedy_twin_without_noise_foresight(tmp_path):
    """On the noiseless paper preset TwinMPC mills exactly the pass of the Oracle's GreedyTwin at its
    margin (nothing to foresee); under the realistic preset's sensor noise it does not (its twin
    draws its own noise)."""
    from agents.oracle import GREEDY_INTERFACES, _greedy_rollout
    from eval.compare import TWIN_MPC_MARGIN
    quiet = RunConfig(plots=False, progress=False)
    rows = run_compare(tmp_path / "p", cases=CaseConfig(drives=["traditional"], scenarios=["step"], seeds=[0],
                                                        length_mm=6.0, baselines=["TwinMPC"]), run=quiet)
    kw, wp = scenario_workpiece("step", "traditional", 0, 6.0)
    ref = _greedy_rollout(kw, wp, 1.0 - TWIN_MPC_MARGIN, 0, GREEDY_INTERFACES[0])
    assert rows[0]["policy"] == "TwinMPC" and rows[0]["error"] == ""
    assert rows[0]["mrr_mm3_s"] == pytest.approx(ref.metrics()["mrr_mm3_s"], rel=1e-12)
    rows = run_compare(tmp_path / "r", cases=CaseConfig(drives=["traditional"], scenarios=["realistic_random"],
                                                        seeds=[0], length_mm=20.0, baselines=["TwinMPC"]), run=quiet)
    kw, wp = scenario_workpiece("realistic_random", "traditional", 0, 20.0)
    ref = _greedy_rollout(kw, wp, 1.0 - TWIN_MPC_MARGIN, 0, GREEDY_INTERFACES[0])     # replays the noise
    assert rows[0]["error"] == "" and rows[0]["mrr_mm3_s"] != pytest.approx(ref.metrics()["mrr_mm3_s"], rel=1e-6)
    with pytest.raises(ValueError, match="differ from the baselines"):
        run_compare(tmp_path / "q", models=["TwinMPC=agents/policies/Traditional-MRR-v2.zip@traditional"],
                    cases=CaseConfig(drives=["traditional"], scenarios=["step"], baselines=["TwinMPC"]), run=quiet)
