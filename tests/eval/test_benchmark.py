"""The benchmark (``eval.score``, ``python -m eval.benchmark``): the score is 0 at the fixed feed and
1 at the Oracle, a pass without a gain is excluded and counted, a run over the violation budget is
not counted, cells aggregate with eval.stats, bad runs are refused by name, every learning task is
listed, and the outputs repeat byte for byte.  The unit tests use small synthetic compare rows;
one slow test trains two tiny PPO runs and runs the whole pipeline."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval import benchmark as B
from eval.score import (EXCLUDED_BASELINE_FAILED, EXCLUDED_NO_GAIN, MIN_GAIN_PCT, VIOLATION_BUDGET_PCT, normalised_score,
                        references, score_run, suite_violation_pct, violation_budget_pct)
from eval.stats import aggregate
from millenv.tasks import TASKS, learning_ids

ROOT = Path(__file__).resolve().parents[2]
MRR = "millenv/RoboticMilling-Traditional-MRR-v2"
REAL = "millenv/RoboticMilling-Traditional-Realistic-v2"
#: (scenario, seed, MRR_fixed, MRR_oracle) of a small synthetic suite
PASSES = [("flat_h0.5", 0, 10.0, 12.0), ("step", 0, 8.0, 12.0), ("random", 100, 6.0, 11.0),
          ("random", 101, 7.0, 10.0)]


def _row(policy: str, scenario: str, seed: int, mrr: float, *, viol: float = 0.0, cycle: float = 10.0,
         peak: float = 170.0, error: str = "", drive: str = "traditional") -> dict:
    return {"policy": policy, "drive": drive, "scenario": scenario, "seed": seed, "mrr_mm3_s": mrr,
            "cycle_time_s": cycle, "violation_time_s": viol, "peak_deviation_um": peak, "error": error}


def _baselines(passes=PASSES, drive: str = "traditional") -> list[dict]:
    rows = []
    for sc, sd, f, o in passes:
        rows += [_row("Oracle", sc, sd, o, drive=drive), _row("FixedFeed", sc, sd, f, drive=drive),
                 _row("AdaptiveFeedPI", sc, sd, f - 1.0, drive=drive),
                 _row("GreedyTwin", sc, sd, 0.5 * (f + o), drive=drive)]
    return rows


def _policy_rows(name: str, fractions, *, viol: float = 0.0, passes=PASSES, drive: str = "traditional") -> list[dict]:
    """Rows of a policy that closes ``fractions[i]`` of pass i's gap between the fixed feed and the Oracle."""
    return [_row(name, sc, sd, f + q * (o - f), viol=viol, drive=drive) for (sc, sd, f, o), q in zip(passes, fractions)]


def _runs(task: str = MRR, seeds=(0, 1, 2), algo: str = "ppo") -> list[B.TrainedRun]:
    return [B.TrainedRun(Path(f"/runs/{algo}/s{s}"), algo, task, s, 512, 512, 10.0 + s,
                         Path(f"/runs/{algo}/s{s}/m.zip")) for s in seeds]


def _result(seeds=(0, 1, 2), viol: float = 0.0) -> dict:
    runs = _runs(seeds=seeds)
    rows = {("ppo", r.seed): _policy_rows(f"PPO-s{r.seed}", [0.8 + 0.05 * r.seed + 0.01 * i for i in range(4)],
                                          viol=viol) for r in runs}
    return B.build_result({"suite_seeds": [100, 101], "length_mm": 5.0, "mismatch": ""},
                          {MRR: {"baselines": _baselines(), "runs": rows}}, B.check_cells(runs),
                          command="python -m eval.benchmark runs --out out", reps=500)


# ---------------------------------------------------------------------------------- the score
def test_the_score_is_0_at_the_fixed_feed_and_1_at_the_oracle():
    assert normalised_score(8.0, 8.0, 12.0) == 0.0
    assert normalised_score(12.0, 8.0, 12.0) == 1.0
    assert normalised_score(11.0, 8.0, 12.0) == pytest.approx(0.75)
    assert normalised_score(6.0, 8.0, 12.0) == pytest.approx(-0.5)        # slower than the fixed feed
    refs = references(_baselines())
    fixed = score_run(MRR, [r for r in _baselines() if r["policy"] == "FixedFeed"], refs)
    oracle = score_run(MRR, [r for r in _baselines() if r["policy"] == "Oracle"], refs)
    assert set(fixed.scores.values()) == {0.0} and set(oracle.scores.values()) == {1.0}
    for bad in (math.nan, math.inf, -1.0, "12", True):
        with pytest.raises(ValueError, match="mrr_policy"):
            normalised_score(bad, 8.0, 12.0)


def test_a_pass_where_the_oracle_gains_less_than_the_minimum_is_excluded_and_counted():
    assert MIN_GAIN_PCT == 2.0
    # ramp: the Oracle 1.9 % over the fixed feed (a 1 % MRR change would be 0.53 of score)
    passes = PASSES + [("flat_h1.0", 0, 10.0, 10.0), ("flat_h1.5", 0, 9.5, 9.2), ("ramp", 0, 10.0, 10.19)]
    assert normalised_score(9.0, 10.0, 10.0) is None and normalised_score(9.0, 9.5, 9.2) is None
    assert normalised_score(10.1, 10.0, 10.19) is None
    assert normalised_score(10.1, 10.0, 10.2) == pytest.approx(0.5)              # 2 %: scored
    assert normalised_score(10.1, 10.0, 10.19, min_gain_pct=0.0) == pytest.approx(0.1 / 0.19)
    base = _baselines(passes)                                    # flat_h1.0: an equal MRR is no gain either
    refs = references(base)
    assert refs.excluded == {("traditional", "flat_h1.0", 0): EXCLUDED_NO_GAIN,
                             ("traditional", "flat_h1.5", 0): EXCLUDED_NO_GAIN,
                             ("traditional", "ramp", 0): EXCLUDED_NO_GAIN}
    cell = B.aggregate_cell(MRR, refs, {s: _policy_rows(f"PPO-s{s}", [0.8] * 7, passes=passes) for s in (0, 1)},
                            reps=200)
    assert cell["passes"] == 7 and cell["passes_scored"] == 4
    assert "3 of 7 passes excluded (Oracle beats FixedFeed by < 2 %)" in cell["flags"]
    assert cell["score"]["iqm"] == pytest.approx(0.8)
    json.dumps(cell, allow_nan=False)                            # never an inf or a NaN
    # a failed reference row excludes its pass too
    base[1]["error"] = "infeasible: no admissible constant feed"
    assert references(base).excluded[("traditional", "flat_h0.5", 0)] == EXCLUDED_BASELINE_FAILED


def test_the_violation_budget_is_half_a_percent_on_every_learning_task_and_flags_a_run_over_it():
    assert dict(VIOLATION_BUDGET_PCT) == {tid: 0.5 for tid in learning_ids()}
    with pytest.raises(ValueError, match="learning task"):
        violation_budget_pct("millenv/RoboticMilling-Traditional-v0")
    refs = references(_baselines())
    assert suite_violation_pct(_policy_rows("P", [1.0] * 4, viol=0.05)) == pytest.approx(0.5)
    at = score_run(MRR, _policy_rows("P", [1.0] * 4, viol=0.05), refs)        # 0.5 % exactly: within
    over = score_run(MRR, _policy_rows("P", [1.0] * 4, viol=0.051), refs)
    assert at.within_budget and at.counts and not over.within_budget and not over.counts
    runs = {0: _policy_rows("P-s0", [0.9] * 4), 1: _policy_rows("P-s1", [0.8] * 4),
            2: _policy_rows("P-s2", [1.2] * 4, viol=0.2)}                     # 2 % of the cycle: over
    cell = B.aggregate_cell(MRR, refs, runs, reps=200)
    assert "1 of 3 runs over the 0.5 % violation budget: not counted" in cell["flags"]
    assert cell["counted_seeds"] == [0, 1] and cell["score"]["iqm"] == pytest.approx(0.85)
    assert [p["within_budget"] for p in cell["per_run"]] == [True, True, False]
    assert cell["violation_pct"]["value"] == pytest.approx(100 * 0.8 / 120)    # all runs, all passes
    none = B.aggregate_cell(MRR, refs, {0: runs[2], 1: _policy_rows("P-s1", [1.0] * 4, viol=1.0)}, reps=200)
    assert none["score"] is None and "no run counts: no score" in none["flags"]
    base = _baselines()
    afc = [dict(r, violation_time_s=0.1) for r in base if r["policy"] == "AdaptiveFeedPI"]   # 1 % of the cycle
    ref = B.aggregate_cell(MRR, references(base), {0: afc}, kind="reference", reps=200)
    assert ref["score"] is None and ref["flags"] == ["over the 0.5 % violation budget: not counted"]
    assert ref["per_run"][0]["score_iqm"] == pytest.approx(-(1 / 4 + 1 / 3) / 2, abs=1e-6)   # shown, not counted


def test_a_run_with_an_unfinished_pass_is_not_counted():
    refs = references(_baselines())
    rows = _policy_rows("P-s1", [0.9] * 4)
    rows[2]["error"] = "simulation diverged"
    cell = B.aggregate_cell(MRR, refs, {0: _policy_rows("P-s0", [0.9] * 4), 1: rows}, reps=200)
    assert cell["counted_seeds"] == [0] and "1 of 2 runs with unfinished passes: not counted" in cell["flags"]
    assert cell["per_run"][1]["unfinished_passes"] == ["traditional random 100"]
    with pytest.raises(ValueError, match="passes differ"):
        score_run(MRR, rows[:3], refs)


# ---------------------------------------------------------------------------------- aggregation
def test_a_cell_is_the_iqm_with_the_stratified_bootstrap_ci_of_eval_stats():
    refs = references(_baselines())
    fr = {0: [0.7, 0.9, 1.0, 0.6], 1: [0.8, 0.85, 0.95, 0.5], 2: [0.9, 0.7, 1.1, 0.65]}
    cell = B.aggregate_cell(MRR, refs, {s: _policy_rows(f"P-s{s}", f) for s, f in fr.items()})
    passes = sorted(refs.mrr)                                   # the score matrix's columns
    key = {("traditional", sc, sd): i for i, (sc, sd, _, _) in enumerate(PASSES)}
    M = np.array([[fr[s][key[p]] for p in passes] for s in (0, 1, 2)])
    a = aggregate(M, reps=B.BOOTSTRAP_REPS, seed=B.BOOTSTRAP_SEED)
    for k in ("iqm", "ci_low", "ci_high", "mean"):
        assert cell["score"][k] == pytest.approx(a[k], abs=1e-6)
    assert cell["score"]["ci_low"] < cell["score"]["iqm"] < cell["score"]["ci_high"]
    assert cell["flags"] == [] and cell["seeds"] == [0, 1, 2]


def test_a_one_seed_cell_is_flagged_and_has_no_interval():
    refs = references(_baselines())
    cell = B.aggregate_cell(MRR, refs, {0: _policy_rows("P-s0", [0.8, 0.9, 0.7, 1.0])})
    assert cell["flags"] == ["1 seed: no interval"]
    assert cell["score"]["iqm"] == pytest.approx(0.85) and cell["score"]["ci_low"] is None
    assert cell["violation_pct"]["ci_low"] is None
    text = B.markdown(_result(seeds=(0,)))
    assert "1 seed: no interval" in text
    with pytest.raises(ValueError, match="no runs"):
        B.aggregate_cell(MRR, refs, {})


def _fake_run(root: Path, task: str, seed: int, n: int = 512, *, algo: str = "ppo", status: str = "finished",
              exp_id: int | None = None, recipe: dict | None = None) -> Path:
    from train.common import env_slug
    d = root / algo / f"{env_slug(task)}_{exp_id or seed + 1}"
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({"algo": algo, "env": task, "seed": seed, "n_timesteps": n,
                                            "num_timesteps": n, "status": status, "wall_time_s_total": 1.5}))
    (d / "config.yml").write_text(json.dumps({"n_envs": 1, "n_timesteps": n, **(recipe or {})}))
    (d / f"{env_slug(task)}.zip").write_bytes(b"")
    return d


def test_a_cell_mixing_budgets_or_recipes_or_repeating_a_seed_is_refused_by_name(tmp_path):
    a = _fake_run(tmp_path / "a", MRR, 0, 512)
    b = _fake_run(tmp_path / "b", MRR, 1, 1024)
    runs, _ = B.discover_runs([tmp_path / "a", tmp_path / "b"])
    with pytest.raises(ValueError, match="mixed training budgets") as e:
        B.check_cells(runs)
    assert f"cell PPO x {MRR}" in str(e.value) and str(a) in str(e.value) and str(b) in str(e.value)
    _fake_run(tmp_path / "c", MRR, 1, 512, recipe={"learning_rate": 1e-4})
    with pytest.raises(ValueError, match=r"mixed recipes.*learning_rate"):
        B.check_cells(B.discover_runs([tmp_path / "a", tmp_path / "c"])[0])
    d = _fake_run(tmp_path / "d", MRR, 0, 512, exp_id=7)
    with pytest.raises(ValueError, match="seed 0 twice") as e:
        B.check_cells(B.discover_runs([tmp_path / "a", tmp_path / "d"])[0])
    assert str(d) in str(e.value)
    # the same run given twice (its folder and a parent) is one run
    runs, _ = B.discover_runs([tmp_path / "a", a])
    assert len(runs) == 1 and list(B.check_cells(runs)) == [("ppo", MRR)]


def test_runs_of_an_unknown_or_retired_task_are_refused_by_name(tmp_path):
    retired = next(k for k, t in TASKS.items() if t.status == "retired")
    r1 = _fake_run(tmp_path, retired, 0)
    r2 = _fake_run(tmp_path, "millenv/RoboticMilling-Traditional-v0", 1)
    r3 = _fake_run(tmp_path, "NoSuchEnv-v9", 2)
    _fake_run(tmp_path, MRR, 0)
    with pytest.raises(ValueError, match="no learning task") as e:
        B.discover_runs([tmp_path])
    msg = str(e.value)
    assert all(str(r) in msg for r in (r1, r2, r3)) and "retired: use" in msg and "unknown id" in msg
    assert str(learning_ids()) in msg


def test_runs_trained_with_another_interface_than_their_task_are_refused_by_name(tmp_path):
    ok = _fake_run(tmp_path / "ok", MRR, 0, recipe={"env_kwargs": {"reward": {"w_mrr": 10.0}}})   # no interface
    bad = _fake_run(tmp_path / "bad", MRR, 1, recipe={"env_kwargs": {"action": {"max_feed_change": 0.5},
                                                                      "observation": {"preview_points": 3}}})
    assert [r.run_dir for r in B.discover_runs([tmp_path / "ok"])[0]] == [ok]
    with pytest.raises(ValueError, match="another interface than their task") as e:
        B.discover_runs([tmp_path])
    msg = str(e.value)
    assert str(bad) in msg and str(ok) not in msg
    assert "max_feed_change" in msg and "-> 0.5" in msg and "preview_points" in msg


def test_discovery_skips_and_lists_unfinished_runs_and_sweep_trials(tmp_path):
    from train.common import env_slug
    ok = _fake_run(tmp_path / "sweep" / "t000_seed0", MRR, 0)
    _fake_run(tmp_path / "sweep" / "t001_seed1", MRR, 1, status="interrupted")
    (tmp_path / "sweep" / "sweep.json").write_text(json.dumps({"trials": [
        {"name": "t000_seed0", "status": "finished", "run_dir": str(ok)},
        {"name": "t002_seed2", "status": "pending", "run_dir": None},
        # a trial the sweep has not marked finished yet, whose run folder (below it) is finished
        {"name": "t003_seed3", "status": "running", "run_dir": None}]}))
    late = _fake_run(tmp_path / "sweep" / "t003_seed3", MRR, 3)
    no_model = _fake_run(tmp_path / "other", MRR, 3)
    (no_model / f"{env_slug(MRR)}.zip").unlink()
    runs, skipped = B.discover_runs([tmp_path / "sweep", tmp_path / "other"])
    assert [(r.seed, r.run_dir) for r in runs] == [(0, ok), (3, late)]
    assert runs[0].n_timesteps == 512 and runs[0].wall_time_s == 1.5 and runs[0].recipe == {"n_envs": 1}
    reasons = sorted(s["reason"] for s in skipped)
    assert len(reasons) == 3 and any("not finished" in r for r in reasons) and any("pending" in r for r in reasons)
    assert any("no final model" in r for r in reasons)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no python -m train run"):
        B.discover_runs([tmp_path / "empty"])


# ---------------------------------------------------------------------------------- outputs
def test_benchmark_json_lists_every_learning_task_even_without_runs(tmp_path):
    res = B.build_result({"suite_seeds": [100], "length_mm": 200.0, "mismatch": ""}, {}, {}, reps=200)
    B.write_outputs(res, tmp_path / "benchmark.md", tmp_path / "benchmark.json")
    data = json.loads((tmp_path / "benchmark.json").read_text())
    assert list(data["tasks"]) == sorted(learning_ids())                       # sorted keys
    assert set(data["tasks"]) == set(learning_ids())
    assert all(t["status"] == "no runs yet" and t["methods"] == {} for t in data["tasks"].values())
    assert data["tasks"][REAL]["filter"]["class"] == "agents.PredictiveSafetyFilter"
    assert data["tasks"][MRR]["filter"] is None
    md = (tmp_path / "benchmark.md").read_text()
    assert md.count("no runs yet") >= len(learning_ids()) and md.startswith("# Benchmark")
    for t in data["tasks"].values():
        assert (tmp_path / t["profile"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_learning_curves_score_every_checkpoint_and_end_at_the_final_model(tmp_path):
    runs = _runs(seeds=(0, 1))                                   # num_timesteps 512
    rows = {("ppo", s): _policy_rows(f"PPO-s{s}", [0.8] * 4) for s in (0, 1)}
    curves = {("ppo", s): {128: _policy_rows(f"PPO-s{s}-128", [-0.5] * 4, viol=1.0),
                           256: _policy_rows(f"PPO-s{s}-256", [0.2 + 0.1 * s] * 4)} for s in (0, 1)}
    res = B.build_result({"suite_seeds": [100], "length_mm": 5.0, "mismatch": ""},
                         {MRR: {"baselines": _baselines(), "runs": rows, "curves": curves}}, B.check_cells(runs),
                         reps=300)
    curve = res["tasks"][MRR]["curves"]["PPO"]
    assert [p["steps"] for p in curve] == [128, 256, 512] and all(p["runs"] == 2 for p in curve)
    assert curve[0]["iqm"] == pytest.approx(-0.5) and curve[0]["violation_pct"] == pytest.approx(10.0)
    assert curve[1]["ci_low"] == pytest.approx(0.2) and curve[1]["ci_high"] == pytest.approx(0.3)
    assert curve[2]["iqm"] == pytest.approx(0.8) and curve[2]["violation_pct"] == 0.0   # the final model
    assert res["tasks"][MRR]["curves_plot"] == "benchmark_curves_RoboticMilling-Traditional-MRR-v2.png"
    assert all(not t["curves"] and t["curves_plot"] is None for tid, t in res["tasks"].items() if tid != MRR)
    written = B.write_outputs(res, tmp_path / "b.md", tmp_path / "b.json")
    assert tmp_path / "b_curves_RoboticMilling-Traditional-MRR-v2.png" in written
    assert "![RoboticMilling-Traditional-MRR-v2: learning curves](b_curves_RoboticMilling-Traditional-MRR-v2.png)" in (tmp_path / "b.md").read_text()
    # a checkpoint that one seed lacks is no point of the curve
    del curves[("ppo", 1)][128]
    res = B.build_result({"suite_seeds": [100], "length_mm": 5.0, "mismatch": ""},
                         {MRR: {"baselines": _baselines(), "runs": rows, "curves": curves}}, B.check_cells(runs),
                         reps=300)
    assert [p["steps"] for p in res["tasks"][MRR]["curves"]["PPO"]] == [256, 512]


def test_the_outputs_are_the_same_bytes_when_written_again(tmp_path):
    names = None
    for k in (1, 2):
        out = tmp_path / f"o{k}"
        written = B.write_outputs(_result(), out / "benchmark.md", out / "benchmark.json")
        if names is None:
            names = [p.name for p in written]
    assert names and all((tmp_path / "o1" / n).read_bytes() == (tmp_path / "o2" / n).read_bytes() for n in names)
    md = (tmp_path / "o1" / "benchmark.md").read_text().splitlines()
    assert md[0] == "<!-- python -m eval.benchmark runs --out out -->"
    table = [line for line in md if line.startswith("| PPO |")]
    assert len(table) == 1 and "[" in table[0] and "viol 0.000 %" in table[0] and "3 seeds × 512 steps" in table[0]
    assert any(line.startswith("| PPO+filter |") and "no shipped filter" in line for line in md)


def test_bad_arguments_are_refused_before_any_work(tmp_path, capsys):
    runs = tmp_path / "runs"
    _fake_run(runs, MRR, 0)
    out = tmp_path / "out"
    for argv, what in (([str(tmp_path / "nope")], "RUN_DIR"), (["--suite-seeds", "-1"], "--suite-seeds"),
                       (["--suite-seeds", "1", "1"], "repeated"), (["--length-mm", "0"], "--length-mm"),
                       (["--length-mm", "301"], "--length-mm"), (["--workers", "0"], "--workers"),
                       (["--mismatch", "k_f_scale"], "--mismatch"), (["--md", str(tmp_path)], "--md")):
        head = argv if what == "RUN_DIR" else [str(runs), *argv]
        assert B.main([*head, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and what in err, (argv, err)
    assert not out.exists()                                  # nothing was made
    with pytest.raises(ValueError, match=r"--length-mm must lie in \(0.0, 300.0\], got nan"):
        B.run_benchmark([runs], out, length_mm=float("nan"))


# ---------------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_two_seed_reduced_budget_benchmark_end_to_end_and_a_rerun_gives_the_same_bytes(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    runs = tmp_path / "runs"
    for seed in (0, 1):
        subprocess.run([sys.executable, "-m", "train", "--algo", "ppo", "--env", MRR, "-n", "512", "-params",
                        "n_envs:1", "n_steps:64", "batch_size:64", "n_epochs:1", "--eval-freq", "0", "--env-kwargs",
                        "task.length_mm:5", "--seed", str(seed), "-f", str(runs), "--no-progress",
                        "--save-freq", "256"],
                       check=True, cwd=ROOT, env=env, capture_output=True)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "eval.benchmark", str(runs), "--out", str(out), "--length-mm", "5",
           "--suite-seeds", "100", "--workers", "2", "--curves"]
    first = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr[-3000:]
    files = sorted(p for p in out.iterdir() if p.is_file())
    assert [p.name for p in files] == ["benchmark.json", "benchmark.md", "benchmark_curves_RoboticMilling-Traditional-MRR-v2.png",
                                       *sorted(f"benchmark_profile_{t.split('/')[-1]}.png" for t in learning_ids())]
    data = json.loads((out / "benchmark.json").read_text())
    assert set(data["tasks"]) == set(learning_ids())
    cell = data["tasks"][MRR]["methods"]["PPO"]
    assert cell["runs"] == 2 and cell["seeds"] == [0, 1] and cell["n_timesteps"] == 512
    assert set(data["tasks"][MRR]["methods"]) == {"PPO", *B.REFERENCES}
    # either an interval over the two seeds, or the flags say why not
    assert (cell["score"] and cell["score"]["ci_low"] is not None) or cell["flags"]
    assert data["tasks"][MRR]["methods"]["FixedFeed"]["score"]["iqm"] == 0.0
    # the learning curve: the checkpoint at 256 steps, then the final model
    assert [p["steps"] for p in data["tasks"][MRR]["curves"]["PPO"]] == [256, 512]
    md = (out / "benchmark.md").read_text()
    assert md.splitlines()[0].startswith("<!-- python -m eval.benchmark ") and "| PPO |" in md
    before = {p: p.read_bytes() for p in files}
    evals = sorted((out / "evals").rglob("compare.csv"))
    # the baselines, one folder per run, and one per checkpoint (under the suite's curves/)
    assert len(evals) == 5 and sum(p.parts[-3] == "curves" for p in evals) == 2
    stamps = {p: p.stat().st_mtime_ns for p in evals}
    second = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert second.returncode == 0, second.stderr[-3000:]
    assert {p: p.read_bytes() for p in files} == before
    assert {p: p.stat().st_mtime_ns for p in evals} == stamps   # resumed: nothing evaluated again
