"""The case runner of :mod:`eval.compare`: :func:`run_compare` checks its settings, locks the
output folder, resumes what a previous run finished, schedules the passes (serially, or on the
workers of :mod:`eval.workers`) and writes the rows as cases complete.
"""

from __future__ import annotations

import json
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from millenv.io import atomic_write_json, atomic_write_text, check_out_dir, prepare_out_dir
from millenv.validation import shown

from .config import CaseConfig, RunConfig
from .models import BASELINES, EXTRA_BASELINES, FILTER_BASELINES, TRUE_PLANT_SUFFIX, _policy, parse_model
from .report import markdown_report, read_csv, write_csv
from .suites import SKIPPED_CASES
from .workers import _case_rows, _case_setup, _Job, _pass_cost_rank, _run_pass, _Workers

if TYPE_CHECKING:
    from agents.safety_filter import FilterConfig

__all__ = ["run_compare", "run_settings", "SETTINGS_FILE"]


def run_compare(out: str | os.PathLike, models: Sequence[str] = (), *, cases: CaseConfig | None = None,
                safety_filter: FilterConfig | None = None, run: RunConfig | None = None) -> list[dict]:
    """Evaluate the policies on the suite and write the CSV, the Markdown table and the plots.

    Parameters
    ----------
    out : path
        Output directory (created).
    models : sequence of str
        ``[NAME=]PATH[@DRIVE]`` model specs (see :func:`eval.models.parse_model`).
    cases : CaseConfig, optional
        Which passes run (drives, suite, scenarios, seeds, length, baselines, FixedFeed's start,
        shield, the plant's mismatch); default ``CaseConfig()``: the standard suite.
    safety_filter : agents.safety_filter.FilterConfig, optional
        Also evaluate every model behind :class:`agents.PredictiveSafetyFilter` with these
        settings, as a separate policy ``<name>+filter`` (its settings in the CSV's ``filter``
        column).
    run : RunConfig, optional
        How the passes run (workers, resume, the Oracle's cache, plots, progress, the command
        the report names); default ``RunConfig()``: serially, with plots and progress.

    Returns
    -------
    list of dict
        The CSV rows.

    Raises
    ------
    ValueError
        For a bad output folder, a model that cannot be used, or a config of the wrong type
        (each config checks its own fields when it is made).
    """
    from agents.safety_filter import FilterConfig
    cases = CaseConfig() if cases is None else cases
    run = RunConfig() if run is None else run
    for name, value, cls in (("cases", cases, CaseConfig), ("run", run, RunConfig),
                             ("safety_filter", safety_filter, FilterConfig)):
        if value is not None and not isinstance(value, cls):
            raise ValueError(f"{name} must be a {cls.__name__} or None, got {shown(value)}")
    if not out:
        raise ValueError("--out is required (an output directory)")
    check_out_dir(out)
    needs_filter = [b for b in cases.baselines if b in FILTER_BASELINES]
    if needs_filter and safety_filter is None:
        raise ValueError(f"baseline(s) {needs_filter} need the filter's settings (--filter MARGIN or --filter-config PATH)")
    specs = [parse_model(m) for m in models]
    names = [s.name for s in specs]
    if len(set(names)) != len(names) or {n.removesuffix(TRUE_PLANT_SUFFIX) for n in names} & set(BASELINES + EXTRA_BASELINES):
        raise ValueError(f"model names must be unique and differ from the baselines: {names}")
    # absolute paths: a Ray worker need not start in this directory
    models_abs = tuple((s.name, str(Path(s.path).resolve()), s.drives, dict(s.env_overrides)) for s in specs)
    out_abs = Path(out).resolve()
    cache = (Path(run.oracle_cache) if run.oracle_cache else out_abs / ".oracle_cache").resolve()
    job = _Job(cases, safety_filter, cache, out_abs, run.plots, models_abs)
    # the workers start (Ray, imports, model loads) while this process checks the models: a
    # parallel run's fixed cost overlaps the check instead of following it
    with ThreadPoolExecutor(max_workers=1) as ex:      # leaving it waits for the check
        # fail early on a model that does not load (in a thread: Ray starts in this one)
        check = ex.submit(lambda: [_policy(s) for s in specs])
        pool = _Workers(run.workers, run.address, job) if run.workers > 1 else None
    lock = None
    try:
        check.result()
        out = prepare_out_dir(out)
        prepare_out_dir(job.cache, "--oracle-cache")        # writable before the first plan is made
        lock = _lock_out_dir(out)
    except BaseException:
        if pool is not None:
            pool.close()
        raise
    try:
        return _run_locked(job, out, specs, run, pool)
    finally:
        Path(lock.name).unlink(missing_ok=True)             # while still held: no other run is inside
        lock.close()                                        # releases the flock


def _lock_out_dir(out: Path) -> Any:
    """An exclusive lock on ``out`` for this run (``out/.compare.lock``): two runs writing one
    folder would overwrite each other's rows."""
    import fcntl
    f = open(out / ".compare.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise ValueError(f"--out {out}: another eval.compare run is writing to this folder; wait for it "
                         f"or choose another --out") from None
    return f


#: the sidecar of compare.csv: the settings that shaped its rows (``--resume`` keeps rows only
#: where they all match)
SETTINGS_FILE = "compare.settings.json"


def _file_digest(path: str) -> str:
    from millenv.io import file_digest
    return file_digest(path)[:16]


def run_settings(job: _Job) -> dict:
    """Every setting that shapes a row of this run, except which cases it has: the pass length,
    the FixedFeed start, the shield, the plant's mismatch, each policy's filter, each model's
    file (by content) and interface, the simulator's parameter sets, the Oracle's version."""
    import hashlib

    import millenv
    from agents.oracle import ORACLE_VERSION
    from millenv import params as P
    cfg = job.cases
    models = {name: {"sha1": _file_digest(path), "overrides": json.loads(json.dumps(ov, default=str))}
              for name, path, _, ov in job.models}
    policies = sorted({n for d in cfg.drives for n in job.policy_names(d)})
    return {"length_mm": cfg.length_mm, "fixed_start": cfg.fixed_start, "shield": cfg.shield,
            "mismatch": cfg.mismatch_text, "filters": {n: job.filter_text(n) for n in policies},
            "models": models, "oracle_version": ORACLE_VERSION, "millenv": millenv.__version__,
            "params": {k: hashlib.sha1(P.dynamics_key(P.preset(k)).encode()).hexdigest()[:16] for k in P.PRESETS},
            # only where it is set: the nominal plan's folders keep their settings
            **({"oracle_plant": cfg.oracle_plant} if cfg.oracle_plant != "nominal" else {}),
            **({"link_encoders": True} if cfg.link_encoders else {})}


def _run_locked(job: _Job, out: Path, specs: list, run: RunConfig, pool: _Workers | None) -> list[dict]:
    """:func:`run_compare` once ``out`` is locked: resume, run the cases, write the report."""
    from tqdm.auto import tqdm

    cfg = job.cases
    cases = cfg.cases()
    for (d, sc), why in SKIPPED_CASES.items():
        if d in cfg.drives and sc in cfg.scenarios:
            print(f"skipped: {d} {sc}: {why}", file=sys.stderr)
    resume = run.resume
    done: dict[tuple, list[dict]] = {}
    csv_path = out / "compare.csv"
    settings = run_settings(job)
    if resume and csv_path.is_file():
        try:
            before = json.loads((out / SETTINGS_FILE).read_text())
        except (OSError, ValueError):
            before = None
        if before != settings:
            changed = sorted(k for k in settings if not isinstance(before, dict) or before.get(k) != settings[k])
            print(f"--resume: {csv_path} was made with other settings ({', '.join(changed)}): every case "
                  f"runs again", file=sys.stderr)
            resume = False
    if resume and csv_path.is_file():
        for r in read_csv(csv_path):
            done.setdefault((r["drive"], r["scenario"], int(r["seed"])), []).append(r)
        done = {c: rs for c, rs in done.items() if c in cases and {r["policy"] for r in rs} == set(job.policy_names(c[0]))
                and all(r.get("mismatch", "") == cfg.mismatch_text and r.get("filter", "") == job.filter_text(r["policy"])
                        for r in rs)}
    else:
        for stale in (csv_path, out / "compare.md"):     # never leave a previous run's table beside new plots
            if stale.is_file():
                stale.unlink()
    atomic_write_json(out / SETTINGS_FILE, settings)      # before the first row: the CSV always matches it
    todo = [c for c in cases if c not in done]
    bar = tqdm(total=len(cases), initial=len(cases) - len(todo), disable=not run.progress, unit="case",
               dynamic_ncols=True)
    passes = {c: job.policy_names(c[0]) for c in todo}
    got: dict[tuple, dict[str, tuple]] = {c: {} for c in todo}

    def finished(case: tuple, name: str, setup: tuple, result: tuple) -> None:
        got[case][name] = result
        if len(got[case]) < len(passes[case]):
            return
        res = got.pop(case)
        done[case] = _case_rows(job, case, [res[n] for n in passes[case]], setup)
        write_csv(csv_path, [r for c in cases if c in done for r in done[c]])     # grows as cases finish
        bar.update(1)

    try:
        for c, n, setup, result in _schedule(job, todo, passes, pool, bar):
            finished(c, n, setup, result)
    finally:
        if pool is not None:
            pool.close()
    bar.close()
    rows = [r for c in cases for r in done[c]]
    header = f"<!-- {run.command} -->\n" if run.command else ""
    atomic_write_text(out / "compare.md", header + markdown_report(rows, specs, length_mm=cfg.length_mm,
                                                                   fixed_start=cfg.fixed_start))
    return rows


def _schedule(job: _Job, todo: list[tuple], passes: dict[tuple, list[str]], pool: _Workers | None,
              bar: Any):
    """Run the cases' passes, yielding ``(case, name, setup, result)`` as each finishes.

    A case is first set up (its workpiece: a realistic one is drawn until a pass at S_min is
    admissible), then each of its passes is a task, the costly ones first (the Oracle plans, the
    twins simulate ahead), so the last tasks are short and no worker idles long at the end.  At
    most ``pool.workers`` tasks run at once; the next case is set up when a worker would
    otherwise wait.
    """
    queue: list[tuple] = []                  # (case, name, setup) ready to run, in order
    cases = list(todo)
    if pool is None:
        for c in cases:
            setup = _case_setup(job, c)
            for n in sorted(passes[c], key=_pass_cost_rank):
                bar.set_description(f"{c[0]} {c[1]} seed {c[2]}: {n}")
                yield c, n, setup, _run_pass(job, c, n, setup)
        return
    running: dict[Any, tuple] = {}
    while cases or queue or running:
        while len(running) < pool.workers and (queue or cases):
            if queue:
                c, n, setup = queue.pop(0)
                running[pool.submit(_run_pass, c, n, setup)] = ("pass", c, n, setup)
            else:
                c = cases.pop(0)
                running[pool.submit(_case_setup, c)] = ("setup", c, None, None)
        handle, result = pool.wait_one(list(running))
        kind, c, n, setup = running.pop(handle)
        if kind == "setup":
            queue += [(c, name, result) for name in sorted(passes[c], key=_pass_cost_rank)]
        else:
            yield c, n, setup, result
