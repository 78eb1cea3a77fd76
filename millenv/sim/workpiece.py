"""Workpiece: the radial depth of cut the program expects along the pass.

The depth at path position x is ``h0(x) + dh0(x)`` (rated allowance plus surface deviation);
the tool's own deviation adds to it inside the simulation (the "technological spring").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Workpiece:
    """Depth profile sampled over the path.

    Parameters
    ----------
    x_mm : array
        Strictly increasing path positions, starting at 0 (mm).
    depth_mm : array
        Radial depth of cut at those positions, h0 + dh0 (mm), each in [0, 6].
    """

    x_mm: np.ndarray
    depth_mm: np.ndarray

    def __post_init__(self) -> None:
        x = np.asarray(self.x_mm, dtype=float)
        h = np.asarray(self.depth_mm, dtype=float)
        if x.ndim != 1 or h.shape != x.shape or x.size < 2:
            raise ValueError(f"depth_mm must be a 1-D array matching x_mm (>= 2 points); "
                             f"got shapes {h.shape} and {x.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h))):
            raise ValueError("depth_mm and x_mm must be finite")
        if np.any(np.diff(x) <= 0) or x[0] != 0.0:
            raise ValueError("x_mm must start at 0 and increase strictly")
        if np.any(h < 0) or np.any(h > 6.0):
            raise ValueError(f"depth_mm must lie in [0, 6] mm (cutter diameter); got "
                             f"[{h.min():.3g}, {h.max():.3g}]")
        object.__setattr__(self, "x_mm", x)
        object.__setattr__(self, "depth_mm", h)

    @classmethod
    def flat(cls, depth_mm: float, length_mm: float = 200.0) -> "Workpiece":
        return cls(np.array([0.0, float(length_mm)]), np.array([depth_mm, depth_mm], dtype=float))

    def table(self, ds_m: float, length_m: float) -> np.ndarray:
        """Depth (m) on a uniform grid of spacing ``ds_m`` from 0 to ``length_m`` (held past the end)."""
        s_mm = np.arange(int(np.ceil(length_m / ds_m)) + 2) * ds_m * 1e3
        return np.interp(s_mm, self.x_mm, self.depth_mm) * 1e-3

    def mean_depth_mm(self, length_mm: float) -> float:
        xs = np.linspace(0.0, length_mm, 2001)
        return float(np.mean(np.interp(xs, self.x_mm, self.depth_mm)))
