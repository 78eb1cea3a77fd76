"""The paper's baseline: a constant feed S, and the search for the best admissible one."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from millenv.envs.config import flatten, override

from ._sim import kwargs_key, model_env, workpiece_key
from .base import FeedEnvSpec, FeedPolicy, run_episode

__all__ = ["FixedFeed", "best_fixed_feed", "FixedFeedSearch"]


class FixedFeed(FeedPolicy):
    """Constant feed ``feed_mm_s`` for the whole pass (the paper's experiment).

    Parameters
    ----------
    spec : FeedEnvSpec or gymnasium.Env
    feed_mm_s : float
        The feed; clipped to the env's action range when converted to an action.
    steady_start : bool
        The pass is meant to start in equilibrium at ``feed_mm_s`` (the paper's experiment):
        ``env_overrides`` then holds ``{"initial_feed_mm_s": feed_mm_s}`` for the evaluation env.
    """

    name = "FixedFeed"

    def __init__(self, spec: FeedEnvSpec | Any, feed_mm_s: float, steady_start: bool = False):
        super().__init__(spec)
        s = float(feed_mm_s)
        if not s > 0:
            raise ValueError(f"feed_mm_s must be > 0, got {feed_mm_s!r}")
        self.feed_mm_s = s
        self.steady_start = bool(steady_start)
        self.env_overrides = {"initial_feed_mm_s": s} if steady_start else {}

    def feed(self, obs, row: int = 0) -> float:
        return self.feed_mm_s

    def __repr__(self) -> str:
        return f"FixedFeed({self.feed_mm_s:.3f} mm/s)"


@dataclass(frozen=True)
class FixedFeedSearch:
    """Outcome of :func:`best_fixed_feed`."""

    feed_mm_s: float
    admissible: bool              # False: even S_min violates; feed_mm_s is then S_min
    peak_deviation_um: float      # of the pass at feed_mm_s
    violation_time_s: float
    simulations: int


_CACHE: dict[tuple, FixedFeedSearch] = {}


def best_fixed_feed(env_kwargs: Mapping | None = None, workpiece: Any = None, *,
                    margin: float = 0.0, tol_mm_s: float = 0.01, full_output: bool = False,
                    steady_start: bool = False, seed: int = 0) -> float | FixedFeedSearch:
    """Largest constant feed whose pass is admissible, by bisection with simulation.

    A feed S is admissible if the pass at S, simulated through the environment (same control
    interval, start and acceleration limit as in evaluation), has no violation time and a peak
    |delta_T| <= delta_ADM (1 - margin).  The peak deviation grows with S: the search tries
    S_max, then a log-spaced grid of 5 feeds from S_min (robust to a pass that diverges or
    violates at slow feeds), then bisects between the largest admissible grid feed and the
    next one.  A pass that diverges counts as inadmissible.

    Parameters
    ----------
    env_kwargs : dict, optional
        Env kwargs (drive, feed range, length, admissible deviation...); reward weights are
        ignored.
    workpiece : str, dict or Workpiece, optional
        Overrides ``env_kwargs["workpiece"]``.  A ``"random"`` workpiece is drawn with ``seed``.
    margin : float
        Relative safety margin on delta_ADM, in [0, 1).
    tol_mm_s : float
        Bisection tolerance on S (mm/s), > 0.
    full_output : bool
        Return a :class:`FixedFeedSearch` instead of the feed.
    steady_start : bool
        Start each trial pass in equilibrium at the trial feed (``initial_feed_mm_s = S``, the
        paper's experiment) instead of at the env's initial feed (a feed step at t = 0, whose
        transient at the pass's largest reach then limits S).  Evaluate the result with
        ``FixedFeed.env_overrides`` accordingly.
    seed : int

    Returns
    -------
    float or FixedFeedSearch
        The feed (mm/s).  If not even S_min is admissible, S_min (``admissible=False``).
    """
    if not 0.0 <= float(margin) < 1.0:
        raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
    if not float(tol_mm_s) > 0:
        raise ValueError(f"tol_mm_s must be > 0, got {tol_mm_s!r}")
    kw = dict(env_kwargs or {})
    wp = workpiece if workpiece is not None else flatten(kw).get("workpiece", "flat")
    # the seed is part of the pass: it draws a random workpiece and the sensor-noise stream
    key = (kwargs_key(kw), workpiece_key(wp), float(margin), float(tol_mm_s), bool(steady_start), int(seed))
    if key not in _CACHE:
        env = model_env(kw, wp)
        spec = FeedEnvSpec.from_env(env)
        limit = spec.admissible_um * (1.0 - margin)
        n = 0

        def trial(s: float):
            nonlocal n
            n += 1
            e = env
            if steady_start:
                e = model_env(override(kw, initial_feed_mm_s=s), wp)
            r = run_episode(e, FixedFeed(spec, s), seed=seed, on_diverge="stop")
            if e is not env:
                e.close()
            ok = r.finished and r.violation_time_s == 0.0 and r.peak_deviation_um <= limit
            return ok, r

        lo, hi = spec.feed_min_mm_s, spec.feed_max_mm_s
        ok_hi, r_hi = trial(hi)
        if ok_hi:
            res = FixedFeedSearch(hi, True, r_hi.peak_deviation_um, r_hi.violation_time_s, n)
        else:
            grid = np.geomspace(lo, hi, 6)[:-1]
            results = [trial(float(g)) for g in grid]
            good = [i for i, (ok, _) in enumerate(results) if ok]
            if not good:
                r0 = results[0][1]
                res = FixedFeedSearch(lo, False, r0.peak_deviation_um, r0.violation_time_s, n)
            else:
                i = good[-1]
                a, best = float(grid[i]), results[i][1]
                b = float(grid[i + 1]) if i + 1 < len(grid) else hi
                while b - a > tol_mm_s:
                    mid = 0.5 * (a + b)
                    ok, r = trial(mid)
                    if ok:
                        a, best = mid, r
                    else:
                        b = mid
                res = FixedFeedSearch(a, True, best.peak_deviation_um, best.violation_time_s, n)
        env.close()
        _CACHE[key] = res
    res = _CACHE[key]
    return res if full_output else res.feed_mm_s
