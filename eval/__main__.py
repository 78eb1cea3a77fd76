"""The main job: ``python -m eval --out DIR``.

1. The paper's fixed-feed reproduction (:mod:`eval.reproduce`), into ``DIR/reproduction``.
2. Every current learning task of :data:`millenv.TASKS`, in catalogue order: its shipped policy
   as shipped (behind the safety filter its metadata names, or alone) against the best
   admissible fixed feed, the adaptive feed controller and the Oracle (:mod:`eval.compare`), one
   folder per task (``DIR/<task>``), on one seed: the paper-preset task's six scenarios, and
   :data:`QUICK_REALISTIC` on the realistic tasks.
3. ``DIR/summary.md``: one row per task and policy, from those folders' ``compare.csv``.

The Oracle's plans and pass rows for the default job ship with the package
(``eval/data/oracle_cache``) and are copied into ``DIR/oracle_cache`` first; a plan whose key (the
parameters, the workpiece, the planner's version) has changed is recomputed, and so is its row.  ``--full`` runs the complete suites: seeds 0-2,
the held-out workpiece families too on the paper-preset task, and the GreedyTwin baseline.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from . import reproduce

#: the Oracle's plans and pass rows of the default job (a derived artefact: tests/eval/test_main_job.py
#: checks that today's code finds every one of them and recomputes some)
ORACLE_CACHE = Path(__file__).with_name("data") / "oracle_cache"
#: the default job's realistic scenarios: random stock and two held-out families, where the
#: filtered pass is cheapest (the whole suite: ``--full``)
QUICK_REALISTIC = ("realistic_random", "realistic_staircase", "realistic_sawtooth")


def task_jobs(full: bool = False) -> list[tuple[str, list[str]]]:
    """``(task id, eval.compare arguments without --out)`` for every current learning task."""
    from agents import POLICIES_DIR
    from agents.safety_filter import FilterConfig
    from agents.sb3 import policy_metadata
    from millenv.tasks import TASKS, learning_ids
    jobs = []
    for tid in learning_ids():
        t = TASKS[tid]
        path = POLICIES_DIR / f"{t.policy}.zip"
        spec = policy_metadata(path)["raw"].get("filter")          # the one metadata lookup
        suites = ["realistic"] if t.physics == "realistic" else (["standard", "heldout"] if full else ["standard"])
        baselines = ["Oracle", "FixedFeed", "AdaptiveFeedPI"] + (["GreedyTwin"] if full else [])
        for suite in suites:
            args = ["--drives", t.drive, "--suite", suite, "--seeds", *(["0", "1", "2"] if full else ["0"]),
                    "--baselines", *baselines, "--model", f"PPO={path}@{t.drive}", "--no-plots"]
            if suite == "realistic" and not full:
                args += ["--scenarios", *QUICK_REALISTIC]
            if spec:
                # eval.compare adds the "PPO+filter" row, the controller as shipped; the "PPO" row
                # is the request policy alone, shown for what the filter does
                args += FilterConfig.from_dict(spec).cli_args()
            jobs.append((tid, args))
    return jobs


def summary(folders: list[tuple[str, Path]]) -> str:
    """The Markdown summary of the task folders' ``compare.csv``: per task and policy, the mean
    MRR ratio to the Oracle, the violation share of the cycle and the largest peak / delta_ADM."""
    import math

    from millenv.tasks import TASKS

    from .report import _agg, read_csv
    lines = ["| task | policy | passes | MRR ÷ Oracle | violation % of the cycle | max peak ÷ δ_ADM |",
             "|---|---|---|---|---|---|"]
    for tid, folder in folders:
        rows = [r for r in read_csv(folder / "compare.csv") if not r.get("error")]
        adm = TASKS[tid].admissible_deviation_um
        shipped = "PPO+filter" if any(r["policy"] == "PPO+filter" for r in rows) else "PPO"
        for pol in dict.fromkeys(r["policy"] for r in rows):
            a = _agg([r for r in rows if r["policy"] == pol])       # compare.md's own aggregate
            ratio = "" if math.isnan(a["ratio"]) else f"{a['ratio']:.3f}"
            label = f"**{pol} (shipped)**" if pol == shipped else (f"{pol} alone" if pol == "PPO" else pol)
            lines.append(f"| `{tid.split('/')[-1]}` | {label} | {a['n']} | {ratio} | {a['viol_pct']:.3f} "
                         f"| {a['peak'] / adm:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out", help="output directory (default: ./out)")
    ap.add_argument("--full", action="store_true", help="the complete suites: seeds 0-2, held-out work, GreedyTwin")
    ap.add_argument("--workers", type=int, default=2, help="parallel passes (default 2: both cores)")
    a = ap.parse_args(argv)
    from millenv.validation import check_int
    check_int("--workers", a.workers, 1, 256)
    out = Path(a.out)
    jobs = task_jobs(a.full)
    n = 1 + len(jobs)
    t0 = time.time()
    print(f"== 1/{n} reproduction of the paper's fixed-feed results ==", flush=True)
    reproduce.main(["--out", str(out / "reproduction")])
    print(f"   report: {out / 'reproduction' / 'report.md'} ({time.time() - t0:.0f} s)", flush=True)

    from . import compare
    cache = out / "oracle_cache"
    cache.mkdir(parents=True, exist_ok=True)
    for f in sorted(ORACLE_CACHE.glob("*.json")):
        if not (cache / f.name).exists():
            shutil.copyfile(f, cache / f.name)
    folders = []
    for i, (tid, args) in enumerate(jobs, start=2):
        suite = args[args.index("--suite") + 1]
        folder = out / (tid.split("/")[-1] + ("" if suite in ("standard", "realistic") else f"_{suite}"))
        print(f"== {i}/{n} {tid} ({suite} suite): the shipped policy as shipped, fixed feed, adaptive "
              f"control, Oracle ==", flush=True)
        rc = compare.main(["--out", str(folder), "--workers", str(a.workers), "--oracle-cache", str(cache),
                           "--no-progress", *args])
        if rc:
            return rc
        folders.append((tid, folder))
        print(f"   report: {folder / 'compare.md'} ({time.time() - t0:.0f} s)", flush=True)
    from millenv.io import atomic_write_text, command_header
    text = command_header("eval", argv) + f"# Shipped policies on the learning tasks\n\n{summary(folders)}"
    atomic_write_text(out / "summary.md", text)
    print(text)
    print(f"main job done in {time.time() - t0:.0f} s -> {out}/summary.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
