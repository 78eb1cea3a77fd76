"""Training wrappers: a workpiece curriculum drawn per episode.

The wrappers only choose ``reset(options={"workpiece": ...})``; they leave observations, actions
and rewards untouched, so a policy trained through them runs on the plain environment.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

__all__ = ["WorkpieceMixture", "make_profile", "PROFILE_KINDS"]

#: profile families drawn by :class:`WorkpieceMixture`
PROFILE_KINDS = ("flat", "step", "ramp", "random")


def make_profile(kind: str, rng: np.random.Generator, length_mm: float,
                 depth_range_mm: tuple[float, float] = (0.25, 1.6)) -> dict:
    """Draw a depth profile ``{"x_mm", "depth_mm"}`` of one family.

    Parameters
    ----------
    kind : {"flat", "step", "ramp", "random"}
        ``flat``: constant h; ``step``: h1 -> h2 at a random x; ``ramp``: linear h1 -> h2;
        ``random``: piecewise linear over 2-6 knots plus smooth surface deviations (+-0.1 mm),
        like the environment's ``"random"`` workpiece.
    rng : numpy.random.Generator
    length_mm : float
        Pass length (mm).
    depth_range_mm : (float, float)
        Depths are drawn uniformly in this range (mm).

    Returns
    -------
    dict
        ``{"x_mm": array, "depth_mm": array}``, accepted by the environment's ``workpiece``.
    """
    lo, hi = depth_range_mm
    L = float(length_mm)
    if kind == "flat":
        h = rng.uniform(lo, hi)
        return {"x_mm": np.array([0.0, L]), "depth_mm": np.array([h, h])}
    if kind == "step":
        h1, h2 = rng.uniform(lo, hi, 2)
        xs = rng.uniform(0.2, 0.8) * L
        return {"x_mm": np.array([0.0, xs, xs + min(1e-3, 0.25 * L), L]),
                "depth_mm": np.array([h1, h1, h2, h2])}
    if kind == "ramp":
        h1, h2 = rng.uniform(lo, hi, 2)
        return {"x_mm": np.array([0.0, L]), "depth_mm": np.array([h1, h2])}
    if kind == "random":
        n = int(rng.integers(2, 7))
        xk = np.linspace(0.0, L, n)
        hk = rng.uniform(lo, hi, n)
        xs = np.linspace(0.0, L, 401)
        h = np.interp(xs, xk, hk)
        amp = rng.uniform(0.0, 0.1, 4) / 2.0
        wl = rng.uniform(2.0, 40.0, 4)
        ph = rng.uniform(0.0, 2 * np.pi, 4)
        h = h + np.sum(amp[:, None] * np.sin(2 * np.pi * xs[None, :] / wl[:, None] + ph[:, None]), axis=0)
        return {"x_mm": xs, "depth_mm": np.clip(h, 0.05, 6.0)}
    raise ValueError(f"kind must be one of {list(PROFILE_KINDS)}, got {kind!r}")


class WorkpieceMixture(gym.Wrapper):
    """Draw the workpiece of every episode from a mixture of profile families.

    Parameters
    ----------
    env : gymnasium.Env
        A ``millenv`` milling environment (possibly wrapped).
    kinds : sequence of str
        Families to draw from (see :func:`make_profile`).
    weights : sequence of float, optional
        Probabilities of the families (normalised); uniform by default.
    depth_range_mm : (float, float)
        Depth range of the drawn profiles (mm).
    cycle : bool
        Go through ``kinds`` in order instead of drawing at random (for evaluation envs); the
        depths are still drawn from the wrapper's generator, seeded by the first ``reset(seed)``.
    """

    def __init__(self, env: gym.Env, kinds: Sequence[str] = PROFILE_KINDS,
                 weights: Sequence[float] | None = None,
                 depth_range_mm: Sequence[float] = (0.25, 1.6), cycle: bool = False):
        super().__init__(env)
        kinds = list(kinds)
        bad = [k for k in kinds if k not in PROFILE_KINDS]
        if not kinds or bad:
            raise ValueError(f"kinds must be a non-empty list of {list(PROFILE_KINDS)}, got {kinds!r}")
        self.kinds = kinds
        if weights is None:
            w = np.ones(len(kinds))
        else:
            w = np.asarray(weights, dtype=float)
            if w.shape != (len(kinds),) or np.any(w < 0) or w.sum() <= 0:
                raise ValueError(f"weights must be {len(kinds)} non-negative numbers, got {weights!r}")
        self.weights = w / w.sum()
        lo, hi = (float(v) for v in depth_range_mm)
        if not 0.0 < lo <= hi <= 6.0:
            raise ValueError(f"depth_range_mm must satisfy 0 < low <= high <= 6, got {depth_range_mm!r}")
        self.depth_range_mm = (lo, hi)
        self.cycle = bool(cycle)
        self._rng = np.random.default_rng()
        self._k = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._k = 0
        options = dict(options or {})
        if "workpiece" not in options:
            if self.cycle:
                kind = self.kinds[self._k % len(self.kinds)]
                self._k += 1
            else:
                kind = self.kinds[int(self._rng.choice(len(self.kinds), p=self.weights))]
            L = float(self.env.unwrapped.length_mm)
            options["workpiece"] = make_profile(kind, self._rng, L, self.depth_range_mm)
        return self.env.reset(seed=seed, options=options)
