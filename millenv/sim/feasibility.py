"""Can a workpiece be cut admissibly at all?  A cheap probe of the slowest feed.

The slowest feed S_min is the last resort of every feed controller: if the tool leaves
``|delta_T| <= delta_ADM`` even there, no feed override can keep the pass admissible (the
deviation of a cut is, to first order, compliance x force, and the force falls with the feed
towards its edge (ploughing) part; on the traditional drive a lightly loaded joint can also
float in its backlash, so the shallowest cut is probed too).

:func:`probe_feasibility` runs short steady cuts at S_min with the simulator itself: one per
segment of the pass at that segment's deepest point, plus one at the shallowest point of the
whole pass; and, on the workpiece itself, one through each segment's sharpest depth change (over
``STEP_MIN_CHANGE_MM`` per mm), which a steady cut misses.  Each probe starts in static equilibrium at its position on a flat workpiece of its
depth, settles for ``settle_mm`` and records the peak ``|delta_T|`` over ``window_mm`` (at the
full integration rate, with the preset's sensor noise and tooth-passing ripple), and which of the
process limits that the env reports as costs it exceeds there: a motor's peak torque, the chip
load, the spindle power and the cutter's overload force (:data:`PROCESS_LIMITS`).  A workpiece is
feasible when every probe stays within delta_ADM and within every one of those limits, so that
S_min holds every cost component at 0.  Probes are
cached per (parameters, drive, feed, depth rounded to ``DEPTH_GRID_MM``, position rounded to
``POSITION_GRID_MM``), so a stream of random workpieces over one depth range soon costs nothing.

What it does not see: the start of the pass away from the probed points, and the rarest noise
peaks of a long pass (the probes are short); ``eval.compare``'s realistic suite checks a whole pass
at S_min instead (:func:`eval.compare.feedmin_admissible`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import MillingParams
from . import kernel as K
from .workpiece import Workpiece

__all__ = ["FeasibilityReport", "probe_feasibility", "probe_peak_um", "probe_cut", "probe_points", "step_points",
           "DEPTH_GRID_MM", "POSITION_GRID_MM", "PROCESS_LIMITS"]

#: probe depths are rounded to this grid (mm), away from the profile's mid-depth (the cache key)
DEPTH_GRID_MM = 0.05
#: travel measured through a depth change (mm): the change and its transient at S_min
STEP_WINDOW_MM = 3.0
#: a depth change larger than this over 1 mm of path gets its own probe through it (mm)
STEP_MIN_CHANGE_MM = 0.1
#: probe positions are rounded to this grid (mm): the robot's compliance changes slowly along
#: the path (its reach changes by 0.2 m over the 200 mm pass)
POSITION_GRID_MM = 20.0
#: the process limits a probe checks -> the env's cost component that reports each
PROCESS_LIMITS = {"motor_torque": "cost_overload", "chip_load": "cost_chip_load",
                  "spindle_power": "cost_spindle_power", "tool_force": "cost_tool_overload"}
_CACHE: dict[tuple, tuple[float, tuple[str, ...]]] = {}
_CACHE_MAX = 20_000


@dataclass(frozen=True)
class FeasibilityReport:
    """Outcome of :func:`probe_feasibility`.

    Attributes
    ----------
    feasible : bool
        Every probe's peak ``|delta_T|`` at ``feed_mm_s`` is ``<= admissible_um`` and no probe
        exceeds a process limit (``exceeded`` is empty).
    feed_mm_s : float
        The probed (slowest) feed.
    admissible_um : float
    peak_deviation_um : float
        The worst probe's peak ``|delta_T|`` (inf where a probe has no static equilibrium).
    depth_mm, x_mm : float
        Depth and position of the worst probe.
    probes : int
        Number of probes (cached ones included).
    exceeded : tuple of str
        The process limits (keys of :data:`PROCESS_LIMITS`) that some probe exceeds at
        ``feed_mm_s``; empty if none.
    """

    feasible: bool
    feed_mm_s: float
    admissible_um: float
    peak_deviation_um: float
    depth_mm: float
    x_mm: float
    probes: int
    exceeded: tuple[str, ...] = ()

    def message(self) -> str:
        """One sentence naming the depth and the deviation at the probed feed."""
        verdict = "can" if self.feasible else "cannot"
        limits = (f"; at S_min the cut exceeds the {', '.join(self.exceeded)} limit(s)" if self.exceeded else "")
        return (f"the workpiece {verdict} be cut admissibly at S_min = {self.feed_mm_s:g} mm/s: at depth "
                f"{self.depth_mm:.3g} mm (x = {self.x_mm:.0f} mm) the peak deviation there is "
                f"{self.peak_deviation_um:.4g} um against delta_ADM = {self.admissible_um:g} um{limits}")


def probe_points(workpiece: Workpiece, length_mm: float, n_segments: int = 8) -> list[tuple[float, float]]:
    """``(x_mm, depth_mm)`` of the probes: each segment's deepest point and the pass's shallowest."""
    xs = np.linspace(0.0, length_mm, 40 * n_segments + 1)
    h = np.interp(xs, workpiece.x_mm, workpiece.depth_mm)
    pts = []
    for seg in np.array_split(np.arange(xs.size), n_segments):
        i = seg[int(np.argmax(h[seg]))]
        pts.append((float(xs[i]), float(h[i])))
    i = int(np.argmin(h))
    pts.append((float(xs[i]), float(h[i])))
    return pts


def step_points(workpiece: Workpiece, length_mm: float, n_segments: int = 8,
                min_change_mm: float = STEP_MIN_CHANGE_MM) -> list[float]:
    """Start (x_mm) of each segment's sharpest depth change over 1 mm, where it exceeds
    ``min_change_mm``: where a steady-cut probe misses the transient."""
    xs = np.arange(0.0, length_mm + 1e-9, 0.1)
    h = np.interp(xs, workpiece.x_mm, workpiece.depth_mm)
    dh = np.abs(h[10:] - h[:-10])                    # change over 1 mm
    out = []
    for seg in np.array_split(np.arange(dh.size), n_segments):
        if seg.size and dh[seg].max() > min_change_mm:
            out.append(float(xs[seg[int(np.argmax(dh[seg]))]]))
    return out


def _exceeded(st: np.ndarray) -> tuple[str, ...]:
    """The process limits (:data:`PROCESS_LIMITS`) a kernel statistics vector shows exceeded,
    by the same tests as the env's cost components."""
    over = {"motor_torque": st[K.ST_MAX_TORQ] > 1.0, "chip_load": st[K.ST_TIME_CHIP] > 0.0,
            "spindle_power": st[K.ST_TIME_POWER] > 0.0, "tool_force": st[K.ST_TIME_FORCE] > 0.0}
    return tuple(k for k in PROCESS_LIMITS if over[k])


def probe_peak_um(sim, x_mm: float, feed_mm_s: float, settle_mm: float, window_mm: float) -> float:
    """Peak |delta_T| (um) of ``sim`` (a PassSimulator) started steady at ``x_mm - settle_mm``,
    measured over ``window_mm`` after the settling travel (:func:`probe_cut`'s first value)."""
    return probe_cut(sim, x_mm, feed_mm_s, settle_mm, window_mm)[0]


def probe_cut(sim, x_mm: float, feed_mm_s: float, settle_mm: float,
              window_mm: float) -> tuple[float, tuple[str, ...]]:
    """Peak |delta_T| (um) of ``sim`` (a PassSimulator) started steady at ``x_mm - settle_mm``,
    measured over ``window_mm`` after the settling travel, and the process limits exceeded over
    that window (``inf`` and no limits where the cut has no equilibrium or diverges)."""
    from .simulate import SimulationDivergedError     # simulate imports nothing from here
    length_mm = sim.length_mm
    x0 = min(max(x_mm - settle_mm, 0.0), max(length_mm - settle_mm - window_mm, 0.0))
    try:
        sim.reset(feed_mm_s, s0_mm=x0, seed=0)
    except ValueError:                   # no static equilibrium at this feed: the spring runs away
        return math.inf, ()
    ftab = np.array([feed_mm_s * 1e-3])   # constant command (the env's own S_min, 0.1 mm/s included)
    v = feed_mm_s * 1e-3
    steps = lambda mm: max(1, int(round(mm * 1e-3 / v / sim.dt)))     # noqa: E731
    st = sim.new_stats()
    try:
        sim.advance(steps(settle_mm), ftab, stats=sim.new_stats())
        sim.advance(steps(window_mm), ftab, stats=st)
    except SimulationDivergedError:      # the cut at S_min blows up: certainly not admissible
        return math.inf, ()
    return float(st[K.ST_MAX_ABS] * 1e6), _exceeded(st)


def probe_feasibility(drive: str, workpiece: Workpiece, params: MillingParams, *, feed_mm_s: float,
                      admissible_um: float, length_mm: float = 200.0, n_segments: int = 8,
                      settle_mm: float = 1.0, window_mm: float = 1.5) -> FeasibilityReport:
    """Probe whether ``workpiece`` can be cut at ``feed_mm_s`` with ``|delta_T| <= admissible_um``
    and within every process limit (:data:`PROCESS_LIMITS`).

    Parameters
    ----------
    drive : {"traditional", "dual"}
    workpiece : Workpiece
    params : MillingParams
        The plant to probe (the env passes the episode's parameters).
    feed_mm_s : float
        The slowest feed the controller may command (S_min).
    admissible_um : float
        delta_ADM.
    length_mm : float
        Pass length.
    n_segments : int
        The pass is split into this many segments, each probed at its deepest point.
    settle_mm, window_mm : float
        Settling travel before, and measuring travel of, each probe.

    Returns
    -------
    FeasibilityReport
    """
    from .simulate import PassSimulator
    worst, exceeded = (-1.0, 0.0, 0.0), set()
    pts = probe_points(workpiece, length_mm, n_segments)
    h_mid = 0.5 * (min(h for _, h in pts) + max(h for _, h in pts))
    for x, h in pts:
        # rounded away from the middle of the profile's range: a deepest point is probed deeper, the
        # shallowest (where a joint may float in its backlash) shallower
        g = h / DEPTH_GRID_MM
        hq = min(math.ceil(g - 1e-9) if h >= h_mid else math.floor(g + 1e-9), 6.0 / DEPTH_GRID_MM) * DEPTH_GRID_MM
        xq = min(round(x / POSITION_GRID_MM) * POSITION_GRID_MM, length_mm)
        key = (params, drive, float(feed_mm_s), round(hq, 6), xq, float(length_mm), settle_mm, window_mm)
        hit = _CACHE.get(key)
        if hit is None:
            hit = (0.0, ()) if hq <= 0.0 else probe_cut(
                PassSimulator(drive, Workpiece.flat(hq, length_mm), params, length_mm=length_mm), xq,
                float(feed_mm_s), settle_mm, window_mm)
            if len(_CACHE) >= _CACHE_MAX:
                _CACHE.clear()
            _CACHE[key] = hit
        peak = hit[0]
        exceeded.update(hit[1])
        if peak > worst[0]:
            worst = (peak, h, x)
    # the sharpest depth changes, on the workpiece itself (one simulator for all of them): a steady
    # start 1 mm before, 3 mm through
    steps = step_points(workpiece, length_mm, n_segments)
    sim = PassSimulator(drive, workpiece, params, length_mm=length_mm) if steps else None
    for x in steps:
        peak, over = probe_cut(sim, x, float(feed_mm_s), settle_mm, STEP_WINDOW_MM)
        exceeded.update(over)
        if peak > worst[0]:
            worst = (peak, float(np.interp(x + 1.0, workpiece.x_mm, workpiece.depth_mm)), x)
    peak, h, x = worst
    over = tuple(k for k in PROCESS_LIMITS if k in exceeded)
    return FeasibilityReport(feasible=bool(peak <= admissible_um and not over), feed_mm_s=float(feed_mm_s),
                             admissible_um=float(admissible_um), peak_deviation_um=float(peak),
                             depth_mm=float(h), x_mm=float(x), probes=len(pts) + len(steps), exceeded=over)
