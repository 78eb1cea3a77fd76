"""Benchmark of ``eval.compare --workers N`` against the serial run, side by side in one run.

Run ``python -m eval.bench_compare [--workers 2] [--pairs K] [COMPARE ARGS ...]``: each pair is
one serial ``python -m eval.compare`` and then the same with ``--workers N``, back to back in a
temporary folder, each with a cold Oracle cache (the Oracle's planning is part of the job).
Unknown arguments go to ``eval.compare`` as they are (the suite, ``--model``, ``--filter``...);
``--out``, ``--workers``, ``--resume`` and ``--merge`` are this benchmark's.  For each pair it
prints both wall times (process start to exit), their ratio, and how much slower the passes
themselves ran summed over the workers than serially (``wall_time_s`` of ``compare.csv``: what
the other core's load costs each process), and it checks that the two CSVs agree row by row on
every column but ``wall_time_s``.  The default suite is the main job's (``python -m eval``).
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["main", "run_pair", "MAIN_JOB_ARGS"]

#: a comparison of the main job's kind: the paper-preset learning task's shipped policy, with the
#: predictive safety filter around it too (the costliest pass of that suite)
MAIN_JOB_ARGS = ("--model", "PPO=agents/policies/Traditional-MRR-v2.zip@traditional", "--filter", "0.98")
_OWN = ("--out", "--workers", "--resume", "--merge")


def _rows(csv_path: Path) -> tuple[list[list[str]], float]:
    """The CSV's rows without ``wall_time_s``, and that column's sum."""
    with open(csv_path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return [], 0.0
    keys = [k for k in rows[0] if k != "wall_time_s"]
    return [[r[k] for k in keys] for r in rows], sum(float(r["wall_time_s"] or 0.0) for r in rows)


def run_pair(compare_args: list[str], workers: int, tmp: Path) -> dict:
    """One serial and one ``--workers`` comparison, back to back; their timings and agreement."""
    got = {}
    for tag, extra in (("serial", []), ("parallel", ["--workers", str(workers)])):
        d = tmp / tag
        cmd = [sys.executable, "-m", "eval.compare", "--out", str(d), "--no-progress", *compare_args, *extra]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
        rows, passes_s = _rows(d / "compare.csv")
        got[tag] = (wall, rows, passes_s)
    (s_wall, s_rows, s_pass), (p_wall, p_rows, p_pass) = got["serial"], got["parallel"]
    return {"serial_s": s_wall, "parallel_s": p_wall, "ratio": p_wall / s_wall,
            "contention": p_pass / s_pass if s_pass else float("nan"), "rows": len(s_rows),
            "identical": s_rows == p_rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.bench_compare", description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2, help="workers of the parallel run, >= 2")
    ap.add_argument("--pairs", type=int, default=1, help="serial/parallel pairs to time, [1, 20]")
    args, compare_args = ap.parse_known_args(argv)
    own = [a for a in compare_args if a.split("=")[0] in _OWN]
    if args.workers < 2 or args.workers > 256:
        print(f"error: --workers must be in [2, 256], got {args.workers}", file=sys.stderr)
        return 2
    if not 1 <= args.pairs <= 20:
        print(f"error: --pairs must be in [1, 20], got {args.pairs}", file=sys.stderr)
        return 2
    if own:
        print(f"error: {own[0]} is set by the benchmark, not passed to eval.compare", file=sys.stderr)
        return 2
    compare_args = compare_args or list(MAIN_JOB_ARGS)
    print(f"eval.compare serial vs --workers {args.workers}: {' '.join(compare_args)}")
    print(f"{'pair':>4} {'serial s':>9} {'parallel s':>10} {'ratio':>6} {'passes x':>8} {'rows':>5}  identical")
    bad = 0
    for k in range(args.pairs):
        with tempfile.TemporaryDirectory(prefix="bench_compare_") as tmp:
            try:
                r = run_pair(compare_args, args.workers, Path(tmp))
            except RuntimeError as e:
                print(f"error: {e}", file=sys.stderr)
                return 1
        bad += not r["identical"]
        print(f"{k + 1:>4} {r['serial_s']:9.1f} {r['parallel_s']:10.1f} {r['ratio']:6.3f} {r['contention']:8.2f} "
              f"{r['rows']:>5}  {'yes' if r['identical'] else 'NO'}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
