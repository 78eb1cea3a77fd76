"""The main job (``python -m eval``): it runs every learning task's shipped policy as shipped, and
the Oracle plans it ships (``eval/data/oracle_cache``) are the ones today's code computes."""

from __future__ import annotations

import itertools
import json
import shutil

import numpy as np
import pytest

from eval.__main__ import ORACLE_CACHE, summary, task_jobs
from millenv.tasks import TASKS, learning_ids


def _arg(args: list[str], flag: str) -> str:
    return args[args.index(flag) + 1]


def test_the_main_job_runs_every_learning_task_with_its_shipped_policy_as_shipped():
    from agents import POLICIES_DIR
    from agents.safety_filter import FilterConfig
    from eval.compare import build_parser, configs
    jobs = task_jobs()
    assert [tid for tid, _ in jobs] == learning_ids()
    for tid, args in jobs:
        t = TASKS[tid]
        name, rest = _arg(args, "--model").split("=", 1)
        assert rest == f"{POLICIES_DIR / t.policy}.zip@{t.drive}"
        spec = json.loads((POLICIES_DIR / f"{t.policy}.json").read_text()).get("filter")
        # behind its own filter (the options rebuild the shipped FilterConfig), or alone
        cases, filt, _ = configs(build_parser().parse_args(["--out", "x", *args]))
        assert filt == (FilterConfig.from_dict(spec) if spec else None)
        assert cases.drives == (t.drive,) and cases.seeds == (0,)
        assert cases.suite == ("realistic" if t.physics == "realistic" else "standard")
        assert {"Oracle", "FixedFeed", "AdaptiveFeedPI"} <= set(cases.baselines)
    full = task_jobs(full=True)
    assert {_arg(a, "--suite") for _, a in full} == {"standard", "heldout", "realistic"}
    assert all(_arg(a, "--seeds") == "0" and a[a.index("--seeds") + 1:a.index("--seeds") + 4] == ["0", "1", "2"]
               for _, a in full)


def _cases(fast: bool) -> list[tuple[str, str, list[str]]]:
    """(task id, drive, scenarios) of the default job; ``fast``: its first scenario per task."""
    from eval.compare import SUITES
    out = []
    for tid, args in task_jobs():
        if "--scenarios" in args:
            scen = list(itertools.takewhile(lambda a: not a.startswith("--"), args[args.index("--scenarios") + 1:]))
        else:
            scen = list(SUITES[_arg(args, "--suite")])
        out.append((tid, TASKS[tid].drive, scen[:1] if fast else scen))
    return out


def _rows_and_plans(folder) -> tuple[set, set]:
    names = {p.name for p in folder.glob("oracle_*.json")}
    rows = {n for n in names if n.startswith("oracle_row_")}
    return rows, names - rows


@pytest.mark.parametrize("fast", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_the_shipped_oracle_cache_is_what_the_code_computes_now(tmp_path, fast):
    """Every Oracle plan and pass row of the default job is in the shipped cache under today's key
    (the parameters' hash, the workpiece, the planner's version, the plan's content: a stale one
    would be computed again and show up as a new file); the rows, computed again from the shipped
    plans, are the shipped rows, admissible."""
    from eval.compare import CaseConfig, RunConfig, run_compare
    shipped_rows, shipped_plans = _rows_and_plans(ORACLE_CACHE)
    assert shipped_plans and shipped_rows
    full, plans_only = tmp_path / "full", tmp_path / "plans"
    shutil.copytree(ORACLE_CACHE, full)
    plans_only.mkdir()
    for name in shipped_plans:
        shutil.copy(ORACLE_CACHE / name, plans_only / name)
    for tid, drive, scenarios in _cases(fast):
        for cache in (full, plans_only):
            rows = run_compare(tmp_path / f"{cache.name}_{tid.split('/')[-1]}",
                               cases=CaseConfig(drives=[drive], scenarios=scenarios, seeds=[0], baselines=["Oracle"]),
                               run=RunConfig(oracle_cache=cache, plots=False, progress=False))
            for r in rows:
                assert r["violation_time_s"] == 0.0 and r["peak_deviation_um"] <= TASKS[tid].admissible_deviation_um
    assert _rows_and_plans(full) == (shipped_rows, shipped_plans), "a plan or a row was computed again"
    recomputed, plans = _rows_and_plans(plans_only)
    assert plans == shipped_plans and recomputed and recomputed <= shipped_rows
    for name in recomputed:
        a, b = (json.loads((d / name).read_text()) for d in (ORACLE_CACHE, plans_only))
        a.pop("wall_time_s"), b.pop("wall_time_s")
        assert a == b, name


@pytest.mark.slow
def test_one_shipped_plan_recomputed_from_scratch_equals_the_cache():
    """The cheapest plan of the shipped cache, planned again without the cache: the same knots."""
    from agents.oracle import oracle_schedule
    from eval.compare import scenario_workpiece
    kw, wp = scenario_workpiece("flat_h0.5", "traditional", 0, 200.0)
    fresh = oracle_schedule(kw, wp, seed=0)
    hits = [json.loads(p.read_text()) for p in ORACLE_CACHE.glob("oracle_*.json") if "_row_" not in p.name]
    same = [h for h in hits if np.isclose(h["mrr_mm3_s"], fresh["mrr_mm3_s"], rtol=1e-9, atol=0)]
    assert len(same) == 1
    np.testing.assert_array_equal(np.asarray(same[0]["feed_mm_s"]), np.asarray(fresh["feed_mm_s"]))


def test_summary_marks_the_shipped_row(tmp_path):
    import csv

    from eval.compare import CSV_COLUMNS
    folder = tmp_path / "t"
    folder.mkdir()
    rows = [dict.fromkeys(CSV_COLUMNS, "") | {"policy": p, "mrr_ratio_oracle": ratio, "violation_time_s": v,
                                              "cycle_time_s": 100.0, "peak_deviation_um": peak,
                                              "mrr_mm3_s": 10.0 * ratio, "is_success": v == 0.0}
            for p, ratio, v, peak in (("Oracle", 1.0, 0.0, 499.0), ("PPO", 0.97, 1.0, 560.0),
                                      ("PPO+filter", 0.93, 0.02, 507.0))]
    with open(folder / "compare.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    text = summary([("millenv/RoboticMilling-Traditional-Realistic-v2", folder)])
    assert "| `RoboticMilling-Traditional-Realistic-v2` | **PPO+filter (shipped)** | 1 | 0.930 | 0.020 | 1.014 |" in text
    assert "| PPO alone | 1 | 0.970 | 1.000 | 1.120 |" in text
