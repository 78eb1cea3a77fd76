"""The benchmark's aggregation and outputs: per (method, task) cells with intervals, the
Markdown table, the JSON and the performance profiles (:mod:`eval.benchmark`)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from millenv.io import atomic_write_text
from millenv.validation import shown

from .score import FIXED, ORACLE, References, RunScore, references, score_run, violation_budget_pct
from .stats import aggregate, iqm, stratified_bootstrap_ci
from .benchmark_figures import curves_png, figure_name, profile_name, profile_png
from .benchmark_runs import (BOOTSTRAP_REPS, BOOTSTRAP_SEED, CONFIDENCE, REFERENCES, TrainedRun, _model_name,
                             curve_model_name, task_cases)

if TYPE_CHECKING:
    from agents.safety_filter import FilterConfig


# ---------------------------------------------------------------------------------- aggregation
def _r(x: float | None, nd: int = 6) -> float | None:
    """A JSON number: rounded, and None for no value (never NaN or inf)."""
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _pass_name(k: tuple[str, str, int]) -> str:
    return f"{k[0]} {k[1]} {k[2]}"


def _violation_interval(runs: Sequence[RunScore], reps: int, seed: int) -> tuple[float, float | None, float | None]:
    """The violation share over every run and pass of a cell (total violation time over total
    cycle time, %), and its stratified-bootstrap CI over the runs (None for one run).

    The statistic is a ratio of sums, so the bootstrap (:func:`eval.stats.stratified_bootstrap_ci`)
    resamples the cells' indices and the statistic sums the times they point to: the same
    resampling as the score's interval.
    """
    common = sorted(set.intersection(*(set(r.cycle_s) for r in runs))) if runs else []
    if not common:
        return math.inf, None, None
    V = np.array([[r.violation_s[k] for k in common] for r in runs])
    T = np.array([[r.cycle_s[k] for k in common] for r in runs])
    value = 100.0 * float(V.sum()) / float(T.sum())
    if len(runs) < 2:
        return value, None, None
    v, t = V.ravel(), T.ravel()
    index = np.arange(V.size, dtype=float).reshape(V.shape)
    lo, hi = stratified_bootstrap_ci(index, lambda m: 100.0 * float(v[m.astype(int)].sum() / t[m.astype(int)].sum()),
                                     reps=reps, confidence=CONFIDENCE, seed=seed)
    return value, lo, hi


def aggregate_cell(task_id: str, refs: References, runs: Mapping[int, Sequence[Mapping[str, Any]]], *,
                   kind: str = "learned", reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED) -> dict:
    """One cell of the table: a method's runs on a task's suite.

    Parameters
    ----------
    task_id : str
        A learning task (its budget and delta_ADM).
    refs : References
        The suite's FixedFeed and Oracle MRRs (:func:`eval.score.references`).
    runs : mapping
        Training seed -> that run's compare rows (one policy, every pass of the suite); a
        baseline is one "run" (``kind="reference"``).
    kind : {"learned", "reference"}
    reps, seed : int
        The bootstrap's replicates and resampling seed.

    Returns
    -------
    dict
        ``score``: the IQM over (counted seeds x scored passes) with its 95 % stratified-bootstrap
        CI (:func:`eval.stats.aggregate`; ``ci_low``/``ci_high`` None for one counted seed), or
        None where nothing counts; ``violation_pct``: the share over all runs and passes with its
        CI; ``max_peak_over_adm``; ``flags`` (why a cell has no interval or no score, runs not
        counted, passes excluded); ``per_run``: each seed's scores, violation share, budget check.

    Raises
    ------
    ValueError
        For no runs, an unknown ``kind``, or rows that do not match the suite (:func:`eval.score.score_run`).
    """
    if kind not in ("learned", "reference"):
        raise ValueError(f"kind must be 'learned' or 'reference', got {shown(kind)}")
    if not runs:
        raise ValueError(f"aggregate_cell: no runs for {task_id}")
    budget = violation_budget_pct(task_id)
    scored = {int(s): score_run(task_id, rows, refs) for s, rows in sorted(runs.items())}
    seeds = list(scored)
    counted = [s for s in seeds if scored[s].counts]
    passes = sorted(refs.mrr)
    flags: list[str] = []
    n = len(seeds)
    if kind == "learned" and n == 1:
        flags.append("1 seed: no interval")
    over = [s for s in seeds if not scored[s].within_budget]
    failed = [s for s in seeds if scored[s].failed]
    if over:
        flags.append(f"{len(over)} of {n} runs over the {budget:g} % violation budget: not counted" if kind == "learned"
                     else f"over the {budget:g} % violation budget: not counted")
    if failed:
        flags.append(f"{len(failed)} of {n} runs with unfinished passes: not counted" if kind == "learned"
                     else "unfinished passes: not counted")
    reasons: dict[str, int] = {}
    for why in refs.excluded.values():
        reasons[why] = reasons.get(why, 0) + 1
    for why, k in sorted(reasons.items()):
        flags.append(f"{k} of {len(refs.passes)} passes excluded ({why})")
    score = None
    if not passes:
        flags.append("no pass where the Oracle beats FixedFeed: no score")
    elif not counted:
        if kind == "learned":                   # a baseline's flags above already say why
            flags.append("no run counts: no score")
    else:
        M = np.array([[scored[s].scores[k] for k in passes] for s in counted])
        if len(counted) >= 2:
            a = aggregate(M, reps=reps, seed=seed)
            score = {k: _r(a[k]) for k in ("iqm", "ci_low", "ci_high", "mean", "run_min", "run_max")}
        else:
            score = {"iqm": _r(iqm(M)), "ci_low": None, "ci_high": None, "mean": _r(float(M.mean())),
                     "run_min": None, "run_max": None}
            if kind == "learned" and n > 1:
                flags.append("1 seed counts: no interval")
    v, vlo, vhi = _violation_interval([scored[s] for s in seeds], reps, seed)
    per_run = []
    for s in seeds:
        rs = scored[s]
        vals = np.array(list(rs.scores.values()))
        per_run.append({"seed": s, "counted": rs.counts, "within_budget": rs.within_budget,
                        "unfinished_passes": [_pass_name(k) for k in rs.failed],
                        "violation_pct": _r(rs.violation_pct), "max_peak_over_adm": _r(rs.max_peak_over_adm),
                        "score_iqm": _r(iqm(vals)) if vals.size else None,
                        "score_mean": _r(float(vals.mean())) if vals.size else None,
                        "scores": {_pass_name(k): _r(x) for k, x in rs.scores.items()}})
    return {"kind": kind, "runs": n, "seeds": seeds if kind == "learned" else [], "counted_seeds":
            counted if kind == "learned" else [], "passes": len(refs.passes), "passes_scored": len(passes),
            "score": score, "violation_pct": {"value": _r(v), "ci_low": _r(vlo), "ci_high": _r(vhi)},
            "max_peak_over_adm": _r(max(scored[s].max_peak_over_adm for s in seeds)),
            "violation_budget_pct": budget, "flags": flags, "per_run": per_run}


def learning_curve(task_id: str, refs: References, runs: Sequence[TrainedRun],
                   points: Mapping[int, Mapping[int, Sequence[Mapping[str, Any]]]], *,
                   reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED) -> list[dict]:
    """A cell's learning curve: the score and the violation share against training steps.

    Parameters
    ----------
    task_id : str
        A learning task.
    refs : References
        The suite's FixedFeed and Oracle MRRs.
    runs : sequence of TrainedRun
        The cell's runs (one per seed).
    points : mapping
        Training seed -> ``{steps: compare rows of that model alone}`` (checkpoints and the final
        model, each row's policy name its own).
    reps, seed : int
        The bootstrap's replicates and resampling seed.

    Returns
    -------
    list of dict
        Per step count that every seed has (sorted): ``steps``, ``runs``, ``iqm`` with its CI
        (``ci_low``/``ci_high``, None for one seed) over (seeds x scored passes), every seed
        counted whatever its violation, and ``violation_pct`` over the seeds' passes.
    """
    common = sorted(set.intersection(*(set(points.get(r.seed, {})) for r in runs))) if runs else []
    curve = []
    for n in common:
        scored = [score_run(task_id, points[r.seed][n], refs) for r in runs]
        passes = sorted(set.intersection(*(set(x.scores) for x in scored)))
        entry: dict[str, Any] = {"steps": int(n), "runs": len(runs), "iqm": None, "ci_low": None, "ci_high": None}
        if passes:
            M = np.array([[x.scores[k] for k in passes] for x in scored])
            if len(runs) >= 2:
                a = aggregate(M, reps=reps, seed=seed)
                entry.update(iqm=_r(a["iqm"]), ci_low=_r(a["ci_low"]), ci_high=_r(a["ci_high"]))
            else:
                entry["iqm"] = _r(iqm(M))
        entry["violation_pct"] = _r(_violation_interval(scored, reps, seed)[0])
        curve.append(entry)
    return curve


def build_result(protocol: Mapping[str, Any], task_rows: Mapping[str, Mapping[str, Any]],
                 cells: Mapping[tuple[str, str], Sequence[TrainedRun]], *, skipped: Sequence[Mapping] = (),
                 command: str | None = None, filters: Mapping[str, FilterConfig | None] | None = None,
                 reps: int = BOOTSTRAP_REPS) -> dict:
    """The benchmark's result (what ``benchmark.json`` holds) from the compare rows.

    Parameters
    ----------
    protocol : mapping
        The settings the evaluation ran with (suite seeds, length, mismatch), recorded as given.
    task_rows : mapping
        Task id -> ``{"baselines": rows, "runs": {(algo, seed): rows}}``: the baseline folder's
        rows and each run's (policy ``<label>-s<seed>`` and ``<label>-s<seed>+filter``), and
        optionally ``"curves": {(algo, seed): {steps: rows}}`` of its checkpoints alone (policy
        :func:`eval.benchmark_runs.curve_model_name`): the learning curves.
    cells : mapping
        :func:`check_cells`'s cells.
    skipped : sequence of dict
        :func:`discover_runs`'s skipped runs.
    command : str, optional
        The command line (the Markdown's first line).
    filters : mapping, optional
        Task id -> the filter of its shipped policy (None: alone); default :func:`task_cases`'s.
    reps : int
        Bootstrap replicates.

    Returns
    -------
    dict
        ``tasks`` (every learning task of :data:`millenv.TASKS`, in catalogue order; one with no
        runs says so), ``runs``, ``skipped``, ``protocol``, ``command``.
    """
    from millenv.tasks import TASKS, learning_ids
    tasks: dict[str, dict] = {}
    for tid in learning_ids():
        t = TASKS[tid]
        flt = filters[tid] if filters is not None and tid in filters else task_cases(tid)[1]
        entry = {"drive": t.drive, "suite": "realistic" if t.physics == "realistic" else "standard",
                 "admissible_deviation_um": t.admissible_deviation_um,
                 "violation_budget_pct": violation_budget_pct(tid),
                 "filter": flt.to_dict() if flt is not None else None, "profile": profile_name("benchmark", tid),
                 "curves_plot": None, "methods": {}, "curves": {}}
        tasks[tid] = entry
        rows = task_rows.get(tid)
        if not rows:
            entry.update(status="no runs yet", passes=0, passes_scored=0, passes_excluded={})
            continue
        refs = references(rows["baselines"])
        entry.update(status="evaluated", passes=len(refs.passes), passes_scored=len(refs.mrr),
                     passes_excluded={_pass_name(k): why for k, why in sorted(refs.excluded.items())})
        for (algo, task), rs in sorted(cells.items()):
            if task != tid:
                continue
            label = rs[0].label
            variants = [(label, "")] + ([(f"{label}+filter", "+filter")] if flt is not None else [])
            for method, suffix in variants:
                per_seed = {r.seed: [x for x in rows["runs"][(algo, r.seed)] if x["policy"] == _model_name(r) + suffix]
                            for r in rs}
                cell = aggregate_cell(tid, refs, per_seed, reps=reps)
                walls = [r.wall_time_s for r in rs if r.wall_time_s is not None]
                cell.update(algo=algo, filter=suffix == "+filter", n_timesteps=rs[0].n_timesteps,
                            wall_time_s_mean=_r(float(np.mean(walls)), 1) if walls else None)
                for pr, r in zip(cell["per_run"], rs):
                    pr.update(run_dir=str(r.run_dir), num_timesteps=r.num_timesteps, wall_time_s=r.wall_time_s)
                entry["methods"][method] = cell
            if rows.get("curves"):
                pts = {r.seed: {n: [x for x in rws if x["policy"] == curve_model_name(r, n)]
                                for n, rws in rows["curves"].get((algo, r.seed), {}).items()} for r in rs}
                for r in rs:               # the final model alone is the curve's last point
                    pts[r.seed][r.num_timesteps] = [x for x in rows["runs"][(algo, r.seed)]
                                                    if x["policy"] == _model_name(r)]
                entry["curves"][label] = learning_curve(tid, refs, rs, pts, reps=reps)
        if entry["curves"]:
            entry["curves_plot"] = figure_name("benchmark", "curves", tid)
        for b in REFERENCES:
            cell = aggregate_cell(tid, refs, {0: [x for x in rows["baselines"] if x["policy"] == b]},
                                  kind="reference", reps=reps)
            cell.update(algo=None, filter=False, n_timesteps=None, wall_time_s_mean=None)
            entry["methods"][b] = cell
    runs = [{"run_dir": str(r.run_dir), "algo": r.algo, "task": r.task, "seed": r.seed, "n_timesteps": r.n_timesteps,
             "num_timesteps": r.num_timesteps, "wall_time_s": r.wall_time_s, "model": str(r.model)}
            for rs in cells.values() for r in rs]
    runs.sort(key=lambda d: (learning_ids().index(d["task"]), d["algo"], d["seed"], d["run_dir"]))
    from .score import VIOLATION_BUDGET_PCT
    return {"command": command, "protocol": {**dict(protocol), "references": list(REFERENCES),
                                             "violation_budget_pct": dict(VIOLATION_BUDGET_PCT),
                                             "bootstrap": {"reps": reps, "confidence": CONFIDENCE,
                                                           "seed": BOOTSTRAP_SEED},
                                             "score": "(MRR_policy - MRR_fixed) / (MRR_oracle - MRR_fixed)"},
            "tasks": tasks, "runs": runs, "skipped": [dict(s) for s in skipped]}


# ---------------------------------------------------------------------------------- outputs
def _short(task_id: str) -> str:
    return task_id.split("/")[-1]


def _steps(n: int | None) -> str:
    if n is None:
        return ""
    for unit, div in (("M", 10**6), ("k", 10**3)):
        if n >= div and n % (div // 100) == 0:
            return f"{n / div:g}{unit}"
    return str(n)


def _interval(d: Mapping[str, Any], key: str = "iqm", nd: int = 3, unit: str = "") -> str:
    """``v [lo, hi]`` of ``d[key]`` and its CI (the value alone where there is no interval)."""
    v, lo, hi = d[key], d.get("ci_low"), d.get("ci_high")
    text = f"{v:.{nd}f}{unit}"
    return text + (f" [{lo:.{nd}f}, {hi:.{nd}f}]" if lo is not None and hi is not None else "")


def _cell_text(cell: Mapping[str, Any] | None, task: Mapping[str, Any], method: str) -> str:
    if task["status"] != "evaluated" or (cell is None and not method.endswith("+filter")):
        return "no runs yet"
    if cell is None:
        return "no runs yet" if task["filter"] is not None else "– (no shipped filter on this task)"
    parts = [f"**{_interval(cell['score'])}**" if cell["score"] else "no score"]
    v = cell["violation_pct"]
    if v["value"] is not None:
        parts.append(f"viol {_interval(v, 'value', unit=' %')}, peak {cell['max_peak_over_adm']:.2f} δ_ADM")
    if cell["kind"] == "learned":
        wall = f", {cell['wall_time_s_mean']:.0f} s/run" if cell["wall_time_s_mean"] is not None else ""
        seeds = f"{cell['runs']} seed{'s' if cell['runs'] != 1 else ''}"
        parts.append(f"{seeds} × {_steps(cell['n_timesteps'])} steps{wall}")
    parts += [f"⚠ {f}" for f in cell["flags"] if "passes excluded" not in f]
    return "<br>".join(parts)


def markdown(result: Mapping[str, Any]) -> str:
    """The Markdown of a result: the command, what the numbers are, one table (method x task), the
    passes without a score, the skipped runs and the performance profiles.

    Parameters
    ----------
    result : mapping
        :func:`build_result`'s result (its ``command`` is the first line, as a comment).

    Returns
    -------
    str
    """
    # the catalogue's order (a JSON read back has its keys sorted)
    from millenv.tasks import learning_ids
    order = [t for t in learning_ids() if t in result["tasks"]]
    tasks = {tid: result["tasks"][tid] for tid in order + sorted(set(result["tasks"]) - set(order))}
    proto = result["protocol"]
    learned: list[str] = []
    for t in tasks.values():
        for m, c in t["methods"].items():
            if c["kind"] == "learned" and not c["filter"] and m not in learned:
                learned.append(m)
    any_filter = any(t["filter"] for t in tasks.values())
    rows = [x for m in sorted(learned) for x in ((m, f"{m}+filter") if any_filter else (m,))]
    budgets = sorted(set(proto["violation_budget_pct"].values()))
    seeds = ", ".join(str(s) for s in proto["suite_seeds"])
    plant = f"plant mismatch {proto['mismatch']} (not the headline score)" if proto.get("mismatch") else "nominal plant"
    intro = ("Score per pass: (MRR − MRR_FixedFeed) ÷ (MRR_Oracle − MRR_FixedFeed) on the same workpiece, 0 at "
             "the best admissible fixed feed and 1 at the Oracle (`eval/score.py`).  A cell is the interquartile mean "
             f"over training seeds × passes with its {CONFIDENCE * 100:g} % stratified-bootstrap CI "
             f"({proto['bootstrap']['reps']} replicates over the seeds within each pass; Agarwal et al. 2021).  "
             "viol: the share of the cycle with |δ_T| > δ_ADM over all the cell's passes, with its CI; peak: the "
             "largest |δ_T| ÷ δ_ADM.  A run counts only if its violation share over the suite is within the budget "
             f"({', '.join(f'{b:g} %' for b in budgets)} of the cycle) and it finished every pass; ⚠ marks what a "
             "cell leaves out.  Cells whose intervals overlap are not ranked.  Protocol: `docs/benchmark.md`.")
    L = [f"<!-- {result['command']} -->" if result.get("command") else None,
         "# Benchmark: learned feed control on the learning tasks", "",
         intro, "",
         f"Workpiece seeds {seeds}; {proto['length_mm']:g} mm passes; {plant}.  Suites: "
         + "; ".join(f"`{_short(tid)}` {t['suite']} ({t['passes']} passes)" if t["status"] == "evaluated"
                     else f"`{_short(tid)}` {t['suite']}" for tid, t in tasks.items()) + ".", "",
         "| method | " + " | ".join(f"`{_short(tid)}`" for tid in tasks) + " |",
         "|---" * (len(tasks) + 1) + "|"]
    L = [x for x in L if x is not None]
    for m in rows:
        L.append(f"| {m} | " + " | ".join(_cell_text(t["methods"].get(m), t, m) for t in tasks.values()) + " |")
    for b in REFERENCES:
        note = {FIXED: " (0 by definition)", ORACLE: " (1 by definition)"}.get(b, "")
        L.append(f"| {b}{note} | " + " | ".join(_cell_text(t["methods"].get(b), t, b) for t in tasks.values()) + " |")
    L.append("")
    excl = [(tid, t) for tid, t in tasks.items() if t.get("passes_excluded")]
    if excl:
        L += ["Passes without a score (excluded from every cell of the task):", ""]
        for tid, t in excl:
            L.append(f"- `{_short(tid)}`: {len(t['passes_excluded'])} of {t['passes']}: "
                     + "; ".join(f"{k} ({why})" for k, why in t["passes_excluded"].items()))
        L.append("")
    if result.get("skipped"):
        L += [f"Skipped runs: {len(result['skipped'])} (`benchmark.json` lists them with the reason).", ""]
    if any(t.get("curves") for t in tasks.values()):
        L += ["## Learning curves", "",
              "Per method, the score's IQM with its CI over (seeds × passes) against training steps: every "
              "checkpoint and the final model alone on the same suite, each seed counted whatever its "
              "violation; below, the violation share of the cycle.", ""]
        for tid, t in tasks.items():
            if t.get("curves_plot"):
                L.append(f"![{_short(tid)}: learning curves]({t['curves_plot']})")
        L.append("")
    L += ["## Performance profiles", "",
          "The fraction of a method's (seed, pass) scores above τ, for the seeds that count (rliable's "
          "performance profile); dashed: the baselines.", ""]
    for tid, t in tasks.items():
        L.append(f"![{_short(tid)}: performance profile]({t['profile']})")
    return "\n".join(L) + "\n"


def write_outputs(result: Mapping[str, Any], md: str | os.PathLike, json_path: str | os.PathLike) -> list[Path]:
    """Write the Markdown, the JSON and the profiles (atomically; the same result gives the same bytes).

    Parameters
    ----------
    result : mapping
        :func:`build_result`'s result.
    md, json_path : path
        The Markdown and the JSON.  The profiles go beside the Markdown, named after it
        (``benchmark.md``: ``benchmark_profile_<task>.png``), so a second table beside the first
        (a mismatch run) keeps its own figures.

    Returns
    -------
    list of Path
        The Markdown, the JSON, then per learning task its profile and, where it has learning
        curves, their figure (``benchmark_curves_<task>.png``).
    """
    import copy
    md, json_path = Path(md), Path(json_path)
    result = copy.deepcopy(dict(result))
    for tid, t in result["tasks"].items():
        t["profile"] = profile_name(md.stem, tid)
        if t.get("curves_plot"):
            t["curves_plot"] = figure_name(md.stem, "curves", tid)
    atomic_write_text(json_path, json.dumps(result, indent=2, sort_keys=True, allow_nan=False) + "\n")
    atomic_write_text(md, markdown(result))
    written = [md, json_path]
    for tid, t in result["tasks"].items():
        p = md.parent / t["profile"]
        profile_png(p, tid, t)
        written.append(p)
        if t.get("curves_plot"):
            p = md.parent / t["curves_plot"]
            curves_png(p, tid, t)
            written.append(p)
    return written


