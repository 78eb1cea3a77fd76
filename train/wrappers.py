"""Training wrappers: a workpiece curriculum drawn per episode, and a reward shaping term.

:class:`WorkpieceMixture` only chooses ``reset(options={"workpiece": ...})``;
:class:`DeviationGapShaping` only adds a term to the reward.  Neither touches observations or
actions, so a policy trained through them runs on the plain environment (and is evaluated there,
on the physical metrics of :mod:`eval.compare`, not on the shaped reward).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from millenv.sim.workpiece import random_profile
from millenv.validation import check_number

__all__ = ["WorkpieceMixture", "DeviationGapShaping", "make_profile", "PROFILE_KINDS"]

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
        wp = random_profile(rng, L, (lo, hi))
        return {"x_mm": wp.x_mm, "depth_mm": wp.depth_mm}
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


class DeviationGapShaping(gym.Wrapper):
    """Shape the reward towards a target deviation: the unused budget below it is penalised.

    ``r -= w_gap * max(0, target - peak/delta_ADM) + w_above * max(0, peak/delta_ADM - target)``

    The env's own reward pays for removed stock in proportion to the feed, so near the limit a
    few per cent more feed earns a few per cent of a small per-step reward, while an excess
    costs a large one: PPO then settles well inside the admissible band (the policy shipped
    first rode 5-10 % below it on shallow cuts).  The interval's peak deviation grows
    monotonically with the feed, so with ``target=1, w_above=0`` this term has the optimum of
    the true objective (the largest admissible feed) but a gradient towards it that does not
    vanish; above delta_ADM the env's violation and excess terms act.  ``target < 1`` with
    ``w_above > 0`` makes it a tracking term around a deliberate margin (constraint
    tightening: a policy that tracks within +-1 % then stays admissible).  Where even S_max stays
    below the target the term is a constant the policy cannot change.

    Parameters
    ----------
    env : gymnasium.Env
        A ``millenv`` milling environment (possibly wrapped); ``info["deviation_um"]`` is read.
    w_gap : float
        Weight of the unused budget below the target, in [0, 1e3].
    target : float
        Target peak deviation as a fraction of delta_ADM, in (0, 1].
    w_above : float
        Weight of the excess over the target, in [0, 1e3].

    Notes
    -----
    The term is reported in ``info["reward_gap"]``.
    """

    def __init__(self, env: gym.Env, w_gap: float = 1.0, target: float = 1.0, w_above: float = 0.0):
        super().__init__(env)
        self.w_gap = check_number("w_gap", w_gap, 0.0, 1e3)
        self.target = check_number("target", target, 0.0, 1.0, lo_open=True)
        self.w_above = check_number("w_above", w_above, 0.0, 1e3)
        self._adm = float(env.unwrapped.admissible_um)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        ratio = float(info["deviation_um"]) / self._adm
        gap = -self.w_gap * max(0.0, self.target - ratio) - self.w_above * max(0.0, ratio - self.target)
        info["reward_gap"] = gap
        return obs, float(reward) + gap, terminated, truncated, info
