"""The one validator of scalar arguments: a ValueError that names the argument, its value and the
allowed range (used by the simulator, the environment, the agents and the training wrappers)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["check_number", "check_int", "check_choice", "interval"]


def interval(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> str:
    """``[lo, hi]`` with round brackets on the open ends."""
    return f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"


def check_number(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False,
                 hi_open: bool = False) -> float:
    """``float(value)`` if it is a finite number in the interval, else a ValueError naming
    ``name``, the value and the interval (closed ends unless ``lo_open`` / ``hi_open``)."""
    rng = interval(lo, hi, lo_open, hi_open)
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number in {rng}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in {rng}, got {value!r}") from None
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ValueError(f"{name} must lie in {rng}, got {value!r}")
    return v


def check_int(name: str, value: Any, lo: int, hi: int) -> int:
    """``int(value)`` if it is an integer (not a bool) in ``[lo, hi]``, else a ValueError naming
    ``name``, the value and the interval."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_choice(name: str, value: Any, allowed: tuple) -> Any:
    """``value`` if it is one of ``allowed``, else a ValueError listing them."""
    if value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")
    return value
