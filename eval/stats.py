"""Interval estimates over training seeds: the interquartile mean with stratified-bootstrap
confidence intervals.

Method: Agarwal, Schwarzer, Castro, Courville & Bellemare (2021), "Deep Reinforcement Learning
at the Edge of the Statistical Precipice", NeurIPS (the ``rliable`` package).  Scores form a
(runs x tasks) matrix, here (training seeds x evaluation passes).  The IQM is the mean of the
middle 50 % of all scores: ``scipy.stats.trim_mean(scores, 0.25)`` on the flattened matrix, as
rliable computes it.  The confidence interval is a percentile bootstrap in which
the runs are resampled with replacement *within each task* (stratified), so every replicate
keeps the task mix.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import stats as _st

__all__ = ["iqm", "stratified_bootstrap_ci", "aggregate"]


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all entries (``scipy.stats.trim_mean(x, 0.25)``)."""
    x = np.asarray(scores, float).reshape(-1)
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"iqm needs a non-empty array of finite scores, got {x!r}")
    return float(_st.trim_mean(x, 0.25))


def stratified_bootstrap_ci(scores: np.ndarray, statistic: Callable[[np.ndarray], float] = iqm, *,
                            reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile CI of ``statistic`` over ``scores`` (runs x tasks), runs resampled per task.

    Parameters
    ----------
    scores : array (n_runs, n_tasks)
    statistic : callable
        Of a (n_runs, n_tasks) matrix; default :func:`iqm`.
    reps : int
        Bootstrap replicates, >= 100.
    confidence : float
        In (0, 1).
    seed : int
        The resampling is deterministic for a seed.
    """
    s = np.asarray(scores, float)
    if s.ndim != 2 or min(s.shape) < 1:
        raise ValueError(f"scores must be a (runs, tasks) matrix, got shape {s.shape}")
    if int(reps) < 100:
        raise ValueError(f"reps must be >= 100, got {reps!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    rng = np.random.default_rng(seed)
    n_runs, n_tasks = s.shape
    cols = np.arange(n_tasks)
    vals = np.empty(int(reps))
    for b in range(int(reps)):
        idx = rng.integers(0, n_runs, size=(n_runs, n_tasks))
        vals[b] = statistic(s[idx, cols[None, :]])
    a = (1.0 - confidence) / 2.0
    return float(np.quantile(vals, a)), float(np.quantile(vals, 1.0 - a))


def aggregate(scores: np.ndarray, *, reps: int = 2000, seed: int = 0) -> dict[str, float]:
    """IQM, its 95 % stratified-bootstrap CI, the mean, and the per-run means (worst, best)."""
    s = np.asarray(scores, float)
    lo, hi = stratified_bootstrap_ci(s, iqm, reps=reps, seed=seed)
    per_run = s.mean(axis=1)
    return {"iqm": iqm(s), "ci_low": lo, "ci_high": hi, "mean": float(s.mean()),
            "run_min": float(per_run.min()), "run_max": float(per_run.max()), "runs": int(s.shape[0]),
            "tasks": int(s.shape[1])}
