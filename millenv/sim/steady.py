"""The nominal steady-cut deviation map ``d(h, S)``: peak |delta_T| of a steady cut at depth h and
feed S, from the simulator itself.

What it is for: a depth feed-forward that keeps the deviation, not the removal rate, across a
change of depth (the "mrr" action mode's ``mrr_feedforward="iso_deviation"``).  On the traditional
drive the deviation is a backlash offset plus compliance x force, so at a constant removal rate
it still changes with the depth: measured on this map, the exponent gamma that holds it in
``B h^gamma S`` runs from about 0.8 on shallow cuts to about 1.3 on deep ones, and a constant
removal rate overshoots a rise of the stock by several per cent.

How: each depth row is a set of steady probes (:func:`millenv.sim.feasibility.probe_peak_um`:
static equilibrium, 1 mm of settling, the peak over 1.5 mm) at ``FEEDS_PER_ROW`` feeds spaced
geometrically over the feed range, at one path position, mid-pass.  The deviation itself changes
along the path (about -25 % from x = 10 to 190 mm at 0.9 mm, 2.28 mm/s, traditional drive), so the
map's absolute values hold at mid-pass only; the feed-forward uses it for ratios between depths,
which cancel a compliance scale but not a change of the backlash offset.  Rows are computed when
first needed (depths on a ``DEPTH_STEP_MM`` grid) and cached per (drive, parameters, feed range, position), so a controller pays about 0.1 s per
distinct depth row once per process.  Between rows and feeds the map interpolates linearly in
(h, log S).  The map is of the parameters it is given: a controller builds it from the nominal
ones (``env.base_params``), never from the episode's randomised truth.
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from ..params import MillingParams
from .interp import interp1
from .workpiece import Workpiece

__all__ = ["SteadyDeviationMap", "DEPTH_STEP_MM", "FEEDS_PER_ROW"]

#: depth grid of the map's rows (mm; assumed: the feasibility probes' DEPTH_GRID_MM)
DEPTH_STEP_MM = 0.05
#: probes per row, geometric over [0.8 S_min, 1.25 S_max] (assumed: numerical resolution)
FEEDS_PER_ROW = 13
_ROWS: dict[tuple, np.ndarray] = {}
_ROWS_MAX = 50_000


class SteadyDeviationMap:
    """Steady-cut peak |delta_T| (um) over depth and feed, for one drive and parameter set.

    Parameters
    ----------
    drive : {"traditional", "dual"}
    params : MillingParams
        The plant the map describes (a controller passes the nominal parameters).
    feed_range_mm_s : (float, float)
        The controller's [S_min, S_max]; the map's feeds span 0.8 S_min .. 1.25 S_max.
    length_mm : float
        Pass length; the probes sit at its middle.

    Notes
    -----
    Picklable (the rows travel with it); equal parameters share the process-wide row cache.
    """

    def __init__(self, drive: str, params: MillingParams, feed_range_mm_s: tuple[float, float],
                 length_mm: float = 200.0):
        lo, hi = float(feed_range_mm_s[0]), float(feed_range_mm_s[1])
        if not (0.0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"feed_range_mm_s must satisfy 0 < S_min < S_max, got {feed_range_mm_s!r}")
        self.drive, self.params, self.length_mm = drive, params, float(length_mm)
        self.feeds = np.geomspace(0.8 * lo, 1.25 * hi, FEEDS_PER_ROW)
        self._log_feeds = np.log(self.feeds)
        self.x_mm = 0.5 * self.length_mm
        self._rows: dict[int, np.ndarray] = {}
        self._lists: dict[int, list[float]] = {}
        self._feed_list, self._log_list = self.feeds.tolist(), self._log_feeds.tolist()

    def row(self, k: int) -> np.ndarray:
        """The deviations (um) at depth ``k * DEPTH_STEP_MM`` and :attr:`feeds`, non-decreasing in
        the feed (a running maximum: the inverse needs a monotone row; a cut whose equilibrium
        runs away is ``inf``)."""
        r = self._rows.get(k)
        if r is None:
            key = (self.drive, self.params, float(self.feeds[0]), float(self.feeds[-1]), self.length_mm, k)
            r = _ROWS.get(key)
            if r is None:
                from .feasibility import probe_peak_um
                from .simulate import PassSimulator
                h = k * DEPTH_STEP_MM
                if h <= 0.0:
                    r = np.zeros(self.feeds.size)
                else:
                    sim = PassSimulator(self.drive, Workpiece.flat(h, self.length_mm), self.params,
                                        length_mm=self.length_mm)
                    r = np.array([probe_peak_um(sim, self.x_mm, float(s), 1.0, 1.5) for s in self.feeds])
                r = np.maximum.accumulate(r)
                if len(_ROWS) >= _ROWS_MAX:
                    _ROWS.clear()
                _ROWS[key] = r
            self._rows[k] = r
        return r

    def _bracket(self, depth_mm: float) -> tuple[int, float]:
        g = max(0.0, float(depth_mm)) / DEPTH_STEP_MM
        k = int(math.floor(g))
        return k, g - k

    def _row_list(self, k: int) -> list[float]:
        # the row as Python floats: the per-step lookups below touch 13 numbers, where numpy's
        # per-call overhead was most of their cost (11.1 -> 4.9 us a step for the two lookups)
        r = self._lists.get(k)
        if r is None:
            r = self._lists[k] = self.row(k).tolist()
        return r

    def deviation_um(self, depth_mm: float, feed_mm_s: float) -> float:
        """Steady peak |delta_T| (um) at ``depth_mm`` and ``feed_mm_s`` (linear in h and log S;
        held at the end feeds outside the map's span)."""
        k, w = self._bracket(depth_mm)
        ls = math.log(max(float(feed_mm_s), 1e-9))
        d0 = interp1(ls, self._log_list, self._row_list(k))
        if w == 0.0:
            return d0
        return (1.0 - w) * d0 + w * interp1(ls, self._log_list, self._row_list(k + 1))

    def feed_mm_s(self, depth_mm: float, deviation_um: float) -> float:
        """The feed (mm/s) whose steady deviation at ``depth_mm`` is ``deviation_um``: the inverse
        of :meth:`deviation_um` in the feed, saturated at the map's end feeds (NaN: the slowest)."""
        k, w = self._bracket(depth_mm)
        r0 = self._row_list(k)
        if w == 0.0:
            row = r0
        else:
            v = 1.0 - w
            row = [v * a + w * b for a, b in zip(r0, self._row_list(k + 1))]
        d = float(deviation_um)
        feeds, lf = self._feed_list, self._log_list
        if not d > row[0]:
            return feeds[0]
        if not d < row[-1] or not math.isfinite(d):
            return feeds[-1]
        j = bisect_right(row, d)                     # row[j-1] <= d < row[j]
        d0, d1 = row[j - 1], row[j]
        if not math.isfinite(d1) or d1 <= d0:
            return feeds[j - 1]
        return math.exp(lf[j - 1] + (d - d0) / (d1 - d0) * (lf[j] - lf[j - 1]))

    def __repr__(self) -> str:
        return (f"SteadyDeviationMap(drive={self.drive!r}, feeds {self.feeds[0]:.3g}-{self.feeds[-1]:.3g} mm/s, "
                f"{len(self._rows)} depth rows)")
