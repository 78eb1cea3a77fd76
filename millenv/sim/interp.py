"""Scalar linear interpolation on Python lists, equal bit for bit to ``np.interp``.

The env's per-step lookups (the depth ahead, the steady deviation map) interpolate one number
at a time in short tables, where ``np.interp``'s per-call overhead is most of the cost.
:func:`interp1` is the same arithmetic with numpy's edge cases (held end values, a NaN in, a
query on a node, the fallbacks for infinite values), tested against it.
"""

from __future__ import annotations

from bisect import bisect_right
from typing import Sequence

__all__ = ["interp1"]


def interp1(x: float, xp: Sequence[float], fp: Sequence[float]) -> float:
    """``float(np.interp(x, xp, fp))`` for a scalar ``x`` (``xp`` non-decreasing, as numpy needs)."""
    if x != x:
        return x
    if x < xp[0]:
        return fp[0]
    n = len(xp)
    j = bisect_right(xp, x) - 1                 # xp[j] <= x < xp[j+1]: numpy's binary search
    if j >= n - 1 or xp[j] == x:
        return fp[j if j < n else n - 1]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    v = slope * (x - xp[j]) + fp[j]
    if v != v:                                   # inf - inf: numpy's fallbacks
        v = slope * (x - xp[j + 1]) + fp[j + 1]
        if v != v and fp[j] == fp[j + 1]:
            v = fp[j]
    return v
