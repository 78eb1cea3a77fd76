"""Learning curves over training seeds: mean with a 95 % bootstrap band, from the runs' logs.

``python -m eval.curves RUN_DIR [RUN_DIR ...] --tb TB_DIR --out DIR [--tags TAG ...]``

Each run directory is a ``python -m train`` run (``{f}/{algo}/{env_slug}_{exp_id}``); its
TensorBoard events are looked up under ``--tb`` (``{tb}/{algo}/{env_slug}_{exp_id}_*``, the
layout ``python -m train -tb`` writes) or inside the run directory.  Every scalar is binned on
a common step grid (``--bins``), averaged per run within a bin, and the runs' mean is drawn
with a 95 % percentile-bootstrap band over the runs (seeds resampled with replacement).  One
PNG per tag (``DIR/curves_<tag>.png``) and a CSV of the plotted numbers (``DIR/curves.csv``).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from millenv.io import atomic_write, atomic_write_text

__all__ = ["main", "load_scalars", "binned_curves"]

DEFAULT_TAGS = ("milling/episode_mrr_mm3_s", "milling/violation_fraction", "eval/episode_mrr_mm3_s",
                "eval/violation_fraction", "lagrangian/lambda", "milling/ep_cost")


def _event_dirs(run: Path, tb: Path | None) -> list[Path]:
    dirs = []
    if tb is not None:
        algo = run.parent.name
        dirs += [p for p in (tb / algo).glob(f"{run.name}_*") if p.is_dir()]
    dirs += sorted({p.parent for p in run.rglob("events.out.tfevents.*")})
    return dirs


def load_scalars(run: str | Path, tb: str | Path | None = None) -> dict[str, np.ndarray]:
    """``{tag: array (n, 2) of (step, value)}`` of one run's TensorBoard events."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    run = Path(run)
    if not run.is_dir():
        raise ValueError(f"run directory not found: {run}")
    dirs = _event_dirs(run, Path(tb) if tb else None)
    if not dirs:
        raise ValueError(f"no TensorBoard events for {run} (looked under {tb} and in the run folder)")
    out: dict[str, list] = {}
    for d in dirs:
        ea = EventAccumulator(str(d), size_guidance={"scalars": 0})
        ea.Reload()
        for tag in ea.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in ea.Scalars(tag))
    return {k: np.array(sorted(v), float) for k, v in out.items()}


def binned_curves(runs: Sequence[dict[str, np.ndarray]], tag: str, bins: int = 40, reps: int = 1000,
                  seed: int = 0) -> dict[str, np.ndarray] | None:
    """Mean over runs and a 95 % bootstrap band per step bin; None if no run has the tag."""
    series = [r[tag] for r in runs if tag in r and len(r[tag])]
    if not series:
        return None
    hi = max(s[:, 0].max() for s in series)
    edges = np.linspace(0.0, hi, bins + 1)
    per_run = np.full((len(series), bins), np.nan)
    for i, s in enumerate(series):
        k = np.clip(np.searchsorted(edges, s[:, 0], side="right") - 1, 0, bins - 1)
        for b in range(bins):
            v = s[k == b, 1]
            if len(v):
                per_run[i, b] = v.mean()
    rng = np.random.default_rng(seed)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)      # bins no run reached stay NaN
            mean = np.nanmean(per_run, axis=0)
    lo, up = np.full(bins, np.nan), np.full(bins, np.nan)
    for b in range(bins):
        col = per_run[:, b][np.isfinite(per_run[:, b])]
        if len(col) >= 2:
            boots = rng.choice(col, size=(reps, len(col)), replace=True).mean(axis=1)
            lo[b], up[b] = np.quantile(boots, [0.025, 0.975])
    return {"step": 0.5 * (edges[1:] + edges[:-1]), "mean": mean, "low": lo, "high": up,
            "runs": np.sum(np.isfinite(per_run), axis=0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.curves", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories (one per seed)")
    ap.add_argument("--tb", default=None, help="the -tb folder of the runs")
    ap.add_argument("--out", required=True)
    ap.add_argument("--tags", nargs="+", default=list(DEFAULT_TAGS))
    ap.add_argument("--bins", type=int, default=40)
    args = ap.parse_args(argv)
    try:
        if args.bins < 2:
            raise ValueError(f"--bins must be >= 2, got {args.bins}")
        runs = [load_scalars(r, args.tb) for r in args.runs]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    out = Path(args.out)
    buf = io.StringIO()
    buf.write("tag,step,mean,ci_low,ci_high,runs\n")
    written = []
    for tag in args.tags:
        c = binned_curves(runs, tag, bins=args.bins)
        if c is None:
            print(f"note: no run logged {tag}", file=sys.stderr)
            continue
        for row in zip(c["step"], c["mean"], c["low"], c["high"], c["runs"]):
            buf.write(f"{tag},{row[0]:.0f},{row[1]:.6g},{row[2]:.6g},{row[3]:.6g},{int(row[4])}\n")
        fig = Figure(figsize=(6.4, 3.6), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.plot(c["step"], c["mean"], color="C0", label=f"mean of {len(args.runs)} runs")
        ax.fill_between(c["step"], c["low"], c["high"], color="C0", alpha=0.25, label="95 % bootstrap CI")
        ax.set_xlabel("timesteps")
        ax.set_ylabel(tag)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"curves_{tag.replace('/', '_')}.png"
        atomic_write(path, lambda tmp, f=fig: f.savefig(tmp, format="png"))
        written.append(path)
    atomic_write_text(out / "curves.csv", buf.getvalue())
    print("\n".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
