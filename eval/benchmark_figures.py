"""The benchmark's figures: per task the performance profile and the learning curves
(:mod:`eval.benchmark_report` writes them beside the Markdown)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from millenv.io import atomic_write

from .benchmark_runs import _FIG_DPI, _FIG_SIZE_IN
from .score import FIXED, ORACLE

__all__ = ["profile_png", "curves_png", "figure_name", "profile_name"]


def _short(task_id: str) -> str:
    return task_id.split("/")[-1]


def profile_png(path: Path, task_id: str, task: Mapping[str, Any]) -> None:
    """One task's performance profile (rliable's): per method the fraction of its (seed, pass)
    scores above tau, against tau; a fixed canvas and no metadata, so the bytes repeat."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=_FIG_SIZE_IN, dpi=_FIG_DPI)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    curves = []
    for m, c in task["methods"].items():
        if m in (FIXED, ORACLE):
            continue                       # 0 and 1 by definition: the grid's lines
        vals = [x for pr in c["per_run"] if pr["counted"] for x in pr["scores"].values() if x is not None]
        if vals:
            curves.append((m, c["kind"], np.sort(np.array(vals)), sum(pr["counted"] for pr in c["per_run"])))
    if curves:
        allv = np.concatenate([v for _, _, v, _ in curves])
        # the range of the scores, but at most [-1, 2]: far tails would squeeze [0, 1] (the
        # fractions at the ends still count every score)
        lo, hi = max(-1.0, min(0.0, float(allv.min()))), min(2.0, max(1.0, float(allv.max())))
        pad = 0.05 * (hi - lo)
        tau = np.linspace(lo - pad, hi + pad, 401)
        for i, (m, kind, v, n) in enumerate(curves):
            frac = 1.0 - np.searchsorted(v, tau, side="right") / v.size      # share of scores > tau
            label = f"{m} ({n} seed{'s' if n != 1 else ''})" if kind == "learned" else m
            ax.plot(tau, frac, drawstyle="steps-post", color=f"C{i}", lw=1.4,
                    ls="-" if kind == "learned" else "--", label=label)
        ax.set_xlim(tau[0], tau[-1])
        ax.legend(fontsize=7, loc="lower left")
    else:
        ax.text(0.5, 0.5, "no runs yet" if task["status"] != "evaluated" else "no scores that count",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_xlim(-0.25, 1.25)
    ax.axvline(0.0, color="0.6", lw=0.8)
    ax.axvline(1.0, color="0.6", lw=0.8)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("normalised score τ (0: FixedFeed, 1: Oracle)")
    ax.set_ylabel("fraction of scores > τ")
    ax.set_title(f"{_short(task_id)}: performance profile", fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", metadata={"Software": None}))


def curves_png(path: Path, task_id: str, task: Mapping[str, Any]) -> None:
    """One task's learning curves: the score's IQM and CI (top) and the violation share (bottom)
    against training steps, per method; a fixed canvas and no metadata, so the bytes repeat."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(_FIG_SIZE_IN[0], _FIG_SIZE_IN[1] * 1.5), dpi=_FIG_DPI)
    FigureCanvasAgg(fig)
    ax, av = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for i, (m, pts) in enumerate(sorted(task["curves"].items())):
        pts = [p for p in pts if p["iqm"] is not None]
        if not pts:
            continue
        x = np.array([p["steps"] for p in pts], float)
        ax.plot(x, [p["iqm"] for p in pts], "o-", color=f"C{i}", ms=3, lw=1.4,
                label=f"{m} ({pts[-1]['runs']} seeds)")
        band = [(p["steps"], p["ci_low"], p["ci_high"]) for p in pts if p["ci_low"] is not None]
        if band:
            b = np.array(band, float)
            ax.fill_between(b[:, 0], b[:, 1], b[:, 2], color=f"C{i}", alpha=0.2, lw=0)
        av.plot(x, [p["violation_pct"] for p in pts], "o-", color=f"C{i}", ms=3, lw=1.2)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.axhline(1.0, color="0.6", lw=0.8)
    av.axhline(task["violation_budget_pct"], color="0.4", lw=0.8, ls="--")
    ax.set_ylabel("score IQM (0: FixedFeed, 1: Oracle)")
    av.set_ylabel("violation % of cycle")
    av.set_yscale("symlog", linthresh=0.1)
    av.set_xlabel("training steps")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"{_short(task_id)}: learning curves\n(dashed below: the violation budget)", fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", metadata={"Software": None}))


def figure_name(stem: str, kind: str, task_id: str) -> str:
    """A task's figure beside the Markdown ``<stem>.md``: ``<stem>_<kind>_<task>.png``."""
    return f"{stem}_{kind}_{_short(task_id)}.png"


def profile_name(stem: str, task_id: str) -> str:
    return figure_name(stem, "profile", task_id)
