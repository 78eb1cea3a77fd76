"""Time-domain simulation of a milling pass: :func:`simulate_pass` and :class:`PassSimulator`
(a whole pass, or one control interval at a time with named statistics,
:meth:`PassSimulator.run_interval` -> :class:`IntervalStats`).

The pass starts in the cut at static equilibrium (cutter engaged, robot moving at the initial
feed), as the paper's computing experiment implies: its dual-drive Delta d_max of 0.01-0.05 um
leaves no room for an entry transient.  ``start="rest"`` instead applies the cutting force to a
robot with relaxed gears (a step load).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields
from typing import Callable, NamedTuple

import numpy as np

from ..params import MechanisticCoeffs, MillingParams, preset
from ..validation import as_float_array, check_choice, check_int, check_keys, check_number, shown
from ..params import replace as replace_params
from ..params import validate as validate_params
from . import kernel as K
from .cutting import (MODELS, RIPPLE_ANGLE_POINTS, RIPPLE_DEPTH_STEP_M, chip_load_m, cutter_overload_force_n,
                      cutter_stiffness_n_per_m, empirical_mean_force, force_array, force_table, runout_table)
from .drives import DRIVES, drive_array
from .metrics import pass_metrics
from .robot import PathTables, Robot, path_tables
from .workpiece import Workpiece

FEED_RANGE_MM_S = (0.1, 100.0)
#: where :meth:`PassSimulator.write_measured` takes the link angles from: the CNC's load-torque
#: observers through the gear model, or link-side encoders
LINK_SOURCES = ("observer", "encoder")


def has_link_encoders(drive: str, params: MillingParams) -> bool:
    """Whether link-side encoders read the links of ``drive`` with ``params``: the dual drive's
    own, or the traditional drive's optional ``effects.secondary_link_encoders``."""
    return bool(drive == "dual" or params.effects.secondary_link_encoders)


#: the CNC's log of the link encoders over the end of every control interval
#: (:attr:`PassSimulator.link_encoder_log`): one row per LINK_LOG_DT_S, the last at the interval's
#: end.  It covers the largest window a twin fits to (:meth:`PassSimulator.write_measured`).
LINK_LOG_DT_S = 1e-3
LINK_LOG_ROWS = 51
#: the longest window a twin may fit to the log (ms)
MAX_LINK_WINDOW_MS = int(round((LINK_LOG_ROWS - 1) * LINK_LOG_DT_S * 1e3))


def _log_line(measured: np.ndarray, model: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The least-squares line through ``measured - model`` (rows at :data:`LINK_LOG_DT_S`, the
    last at t = 0): its value at t = 0 and its slope (per s), per column; None if a row is
    missing (NaN)."""
    d = measured - model
    if not np.all(np.isfinite(d)):
        return None
    t = (np.arange(d.shape[0]) - (d.shape[0] - 1)) * LINK_LOG_DT_S
    tc = t - t.mean()
    slope = tc @ (d - d.mean(axis=0)) / float(tc @ tc)
    return d.mean(axis=0) - slope * t.mean(), slope


def check_link_fit(link_window_ms, link_speed_gain, link_gain: float, link_source: str) -> tuple[int, float]:
    """The checked ``(link_window_ms, link_speed_gain)`` of a twin that fits the link encoders'
    log (:meth:`PassSimulator.write_measured`), given the checked ``link_gain`` and
    ``link_source``: the one check of these settings (the filter's config and state estimator
    use it too).

    Raises
    ------
    ValueError
        If ``link_window_ms`` is no integer in [0, :data:`MAX_LINK_WINDOW_MS`],
        ``link_speed_gain`` outside [0, 1], a window without ``link_source="encoder"`` and
        ``link_gain > 0``, or a speed gain without a window.
    """
    window = check_int("link_window_ms", link_window_ms, 0, MAX_LINK_WINDOW_MS)
    speed_gain = check_number("link_speed_gain", link_speed_gain, 0.0, 1.0)
    if window > 0 and (link_source != "encoder" or link_gain == 0.0):
        raise ValueError(f"link_window_ms = {window} fits the link encoders' log; it needs link_source 'encoder' "
                         f"with link_gain > 0 (got {link_source!r}, link_gain {link_gain:g})")
    if speed_gain > 0.0 and window == 0:
        raise ValueError(f"link_speed_gain = {speed_gain:g} corrects the link speeds with the slope of a fit over "
                         f"the link encoders' log; link_window_ms is 0 (give it in [1, {MAX_LINK_WINDOW_MS}])")
    return window, speed_gain




DEPTH_RANGE_MM = (0.0, 6.0)
LENGTH_RANGE_MM = (0.0, 300.0)
FEED_TABLE_STEP_M = 1e-4
#: a schedule or workpiece may stop this short of the pass end (mm): rounding, not a gap
COVER_TOL_MM = 1e-6
#: the most work the cutting tables of one parameter set may take, in evaluations of one flute
#: slice at one angle and depth (a runout evaluation weighs 4, its NumPy loop's cost per
#: evaluation): a few seconds (a 50 mm cutter of the paper preset, 5.5e8, took 2.7-6.6 s on a
#: shared core); the presets' tables take 7e7 (paper) and 1.8e8 (realistic)
MAX_TABLE_EVALS = 6e8
#: the most memory the runout table's temporaries may take (bytes)
MAX_TABLE_BYTES = 2**30
#: the most integration steps a pass may take (its expected length at the mean feed): 3 x the
#: slowest pass at the reference step (300 mm at 0.1 mm/s, dt = 5e-5 s: 6.3e7 steps)
MAX_PASS_STEPS = 2e8
#: the most memory a pass's record may take (bytes)
MAX_RECORD_BYTES = 2**31


class FeedShaper(NamedTuple):
    """The commanded feed's shaper (see :class:`PassSimulator`'s ``feed_ramp_s``,
    ``feed_zv_period_s``, ``feed_zv_damping``): the ramp time, the ZV shaper's delay (half the
    mode's damped period) and its first impulse 1/(1+K), all s or dimensionless; 0: off."""

    ramp_s: float
    zv_half_s: float
    zv_a1: float

    @property
    def delay_s(self) -> float:
        """How long after a change of the command the new feed is in place (s)."""
        return self.zv_half_s if self.zv_half_s > 0.0 else self.ramp_s


def feed_shaper(feed_ramp_s: float = 0.0, feed_zv_period_s: float = 0.0, feed_zv_damping: float = 0.0) -> FeedShaper:
    """Validate the feed-shaper arguments (``ValueError`` naming the argument) and derive the
    :class:`FeedShaper`: for a mode of undamped period T and damping zeta, the ZV shaper's
    impulses 1/(1+K), K/(1+K) at 0 and half the damped period, ``K = exp(-zeta pi /
    sqrt(1 - zeta^2))`` (Singer & Seering 1990)."""
    ramp = check_number("feed_ramp_s", feed_ramp_s, 0.0, 1.0)
    zv_t = check_number("feed_zv_period_s", feed_zv_period_s, 0.0, 1.0)
    zv_z = check_number("feed_zv_damping", feed_zv_damping, 0.0, 1.0, hi_open=True)
    if zv_t > 0.0 and ramp > 0.0:
        raise ValueError(f"feed_ramp_s = {feed_ramp_s!r} and feed_zv_period_s = {feed_zv_period_s!r}: "
                         f"choose one feed shaper (set the other to 0)")
    root = math.sqrt(1.0 - zv_z**2)
    return FeedShaper(ramp, 0.5 * zv_t / root, 1.0 / (1.0 + math.exp(-zv_z * math.pi / root)))


#: per channel, the record columns of the four joints (index arrays built once: both functions
#: below run every control interval, and converting index lists was most of their cost)
_JOINT_COLUMNS: dict[int, np.ndarray] = {}
_SUMMED, _MAXIMA, _MINIMA = (np.array(ix, dtype=np.intp) for ix in (K.STATS_SUMMED, K.STATS_MAXIMA, K.STATS_MINIMA))


def joint_columns(rec: np.ndarray, channel: int) -> np.ndarray:
    """The four joints' ``channel`` (a ``kernel.RJ_*`` index) of record row(s) ``rec``: ``(..., 4)``."""
    cols = _JOINT_COLUMNS.get(channel)
    if cols is None:
        cols = _JOINT_COLUMNS[channel] = np.array([K.R_JOINT0 + j * K.R_JSTRIDE + channel for j in range(4)],
                                                  dtype=np.intp)
    return rec[..., cols]


def merge_stats(into: np.ndarray, part: np.ndarray) -> None:
    """Fold the kernel statistics of a later interval ``part`` into ``into`` (in place)."""
    into[_SUMMED] += part[_SUMMED]
    into[_MAXIMA] = np.maximum(into[_MAXIMA], part[_MAXIMA])
    into[_MINIMA] = np.minimum(into[_MINIMA], part[_MINIMA])


#: state fields (per joint) the drive controller holds itself: the speed- and link-loop
#: integrators, the motor- and link-angle observers, the current loops' torques
CONTROLLER_FIELDS = (K.J_IV, K.J_U, K.J_THE, K.J_OME, K.J_QE, K.J_QDE, K.J_TQ, K.J_TQL)


@dataclass(frozen=True)
class SimSnapshot:
    """The dynamic state of a :class:`PassSimulator` (see :meth:`PassSimulator.snapshot`)."""

    state: np.ndarray
    stats: np.ndarray
    rng: np.ndarray
    init_force: np.ndarray


def _span_fields(st: np.ndarray) -> dict:
    """The :class:`SpanStats` fields of a kernel statistics vector (means 0 over an empty span)."""
    dt = float(st[K.ST_TIME])
    mean = (lambda i: float(st[i] / dt)) if dt > 0 else (lambda i: 0.0)
    return dict(duration_s=dt, peak_abs_deviation_m=float(st[K.ST_MAX_ABS]),
                mean_abs_deviation_m=mean(K.ST_INT_ABS), mean_deviation_m=mean(K.ST_INT_DY),
                time_over_adm_s=float(st[K.ST_TIME_OVER]), mean_force_y_n=mean(K.ST_INT_FY),
                mean_speed_mm_s=float(st[K.ST_INT_S] / dt * 1e3) if dt > 0 else 0.0,
                max_torque_ratio=float(st[K.ST_MAX_TORQ]), chip_load_over_s=float(st[K.ST_TIME_CHIP]),
                spindle_power_over_s=float(st[K.ST_TIME_POWER]), tool_force_over_s=float(st[K.ST_TIME_FORCE]))


@dataclass(frozen=True)
class SpanStats:
    """Named full-rate statistics of a span of the pass: one control interval
    (:meth:`PassSimulator.run_interval`) or the pass so far (:attr:`PassSimulator.pass_stats`).

    Deviations are delta_T normal to the path (along Y, + into the wall) in metres; means are
    time means over the span, 0 for an empty span.
    """

    duration_s: float
    peak_abs_deviation_m: float
    mean_abs_deviation_m: float
    mean_deviation_m: float           # signed
    time_over_adm_s: float            # |delta_T| > delta_ADM (``admissible_deviation_um``)
    mean_force_y_n: float
    mean_speed_mm_s: float            # actual path speed (after the path-acceleration limit)
    max_torque_ratio: float           # largest motor torque demand / peak torque (> 1: overload)
    chip_load_over_s: float           # feed per tooth above ``cutter.max_chip_load_m``
    spindle_power_over_s: float       # above ``process.spindle_power_w``
    tool_force_over_s: float          # |F| above the cutter's bending limit

    @classmethod
    def from_stats(cls, st: np.ndarray) -> "SpanStats":
        """Name the entries of a statistics vector (:meth:`PassSimulator.new_stats` layout)."""
        return cls(**_span_fields(st))

    def fraction(self, time_s: float) -> float:
        """``time_s`` (e.g. ``time_over_adm_s``) as a fraction of the span (0 for an empty span)."""
        return time_s / self.duration_s if self.duration_s > 0 else 0.0


@dataclass(frozen=True, eq=False)     # eq=False: a generated __eq__ would ask arrays for a truth value
class IntervalStats(SpanStats):
    """One control interval at a constant commanded feed (:meth:`PassSimulator.run_interval`).

    The sensor readings are the interval's means (one record row at the full rate); they are
    NaN when the interval was not recorded whole (``recorded`` False: the pass ended or the
    simulation diverged inside it).
    """

    s_start_mm: float
    s_end_mm: float
    finished: bool                    # the tool reached the end of the pass
    diverged: bool                    # the integration blew up; the statistics cover the steps before
    recorded: bool
    motor_error_rad: np.ndarray       # (4,) theta_primary/N - q_ref (true; a motor resolver's quantity)
    link_error_rad: np.ndarray        # (4,) q - q_ref (true; only the dual drive has link encoders)
    motor_torque_nm: np.ndarray       # (4,) primary motor torque
    motor_torque_ratio: np.ndarray    # (4,) motor torque / rated torque (a motor-current reading)
    spindle_power_w: float


class SimulationDivergedError(RuntimeError):
    """The integration blew up (non-finite or absurd deviation)."""


class _NoEquilibrium(Exception):
    """The start's fixed point does not exist, or is unstable, within the divergence limits."""


class _Equilibrium(NamedTuple):
    """The static equilibrium of a start (see :meth:`PassSimulator._start_offsets`)."""

    dq: np.ndarray        # (4,) link offsets from the reference (rad)
    cut: float            # cutter deflection (m)
    force_n: np.ndarray   # (3,) cutting force, world axes (N)
    tau: np.ndarray       # (4,) link torque (N m)
    rate_c: np.ndarray    # (4,) gear wind-up rate (rad/s)
    eps: np.ndarray       # (4,) PI velocity error under the torque ramp
    e_in: np.ndarray      # (4,) inner position error (motor rad)


def _fd_jacobian(m: Callable[[np.ndarray], np.ndarray], x: np.ndarray, mx: np.ndarray) -> np.ndarray:
    """Forward-difference Jacobian of ``m`` at ``x`` (``mx = m(x)``)."""
    J = np.empty((mx.size, x.size))
    for i in range(x.size):
        h = 1e-7 * max(abs(x[i]), 1e-5)
        xh = x.copy()
        xh[i] += h
        J[:, i] = (m(xh) - mx) / h
    return J


def _newton_fixed_point(m: Callable[[np.ndarray], np.ndarray], x: np.ndarray, *, tol: float = 1e-15,
                        max_iter: int = 100) -> np.ndarray:
    """Solve ``x = m(x)`` by Newton's method from ``x``, and check the root is a stable fixed point.

    The step is halved until the residual falls (``m`` may raise :class:`_NoEquilibrium`
    outside its domain; such trial points are rejected).  Near a saddle-node pair the plain
    iteration crawls (its rate is the loop gain, close to 1) while Newton still converges;
    past it there is no root, the residual stalls at its positive minimum, and this raises
    :class:`_NoEquilibrium`, as it does for a root where dm/dx has a real eigenvalue >= 1
    (the upper, unstable member of the pair).
    """
    r = m(x) - x
    for _ in range(max_iter):
        n0 = float(np.max(np.abs(r)))
        if n0 < tol:
            break
        J = _fd_jacobian(m, x, r + x)
        try:
            dx = np.linalg.solve(J - np.eye(x.size), -r)
        except np.linalg.LinAlgError:
            raise _NoEquilibrium("the equilibrium equations are singular (at the stability limit)") from None
        lam = 1.0
        while True:
            xt = x + lam * dx
            try:
                rt = m(xt) - xt
                if np.all(np.isfinite(rt)) and float(np.max(np.abs(rt))) < n0:
                    break
            except _NoEquilibrium:
                pass
            lam *= 0.5
            if lam < 1e-6:
                raise _NoEquilibrium(f"the equilibrium residual stalls at {n0:.3g} (no root)")
        x, r = xt, rt
    else:
        raise _NoEquilibrium(f"the equilibrium iteration did not converge (residual {n0:.3g})")
    eig = np.linalg.eigvals(_fd_jacobian(m, x, r + x))
    gain = eig.real[np.abs(eig.imag) <= 1e-9 * np.maximum(1.0, np.abs(eig))]
    if gain.size and gain.max() >= 1.0:
        raise _NoEquilibrium(f"the only equilibrium found is unstable (static loop gain {gain.max():.3g} >= 1)")
    return x


def _creeping_fixed_point(m: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                          budget: int = 2000) -> np.ndarray | None:
    """Fixed point of ``m`` from a plain iteration that creeps monotonically at ``x``.

    Newton's method first; if it finds no stable root, the plain iteration goes on for up to
    ``budget`` steps: leaving the divergence limits (``m`` raises :class:`_NoEquilibrium`)
    confirms the run-away, converging gives the root; neither returns None (undecided).
    """
    try:
        return _newton_fixed_point(m, x)
    except _NoEquilibrium as e:
        reason = str(e)
    try:
        for _ in range(budget):
            x1 = m(x)
            if np.max(np.abs(x1 - x)) < 1e-15:
                return x1
            x = x1
    except _NoEquilibrium as e:
        raise _NoEquilibrium(f"{reason}, and {e}") from None
    return None


def check_table_cost(p: MillingParams) -> None:
    """Refuse, before any table is built, cutting tables that would take more than a few seconds
    or ``MAX_TABLE_BYTES`` (``ValueError`` naming the parameters that set their size).

    The force table has a row per ``RIPPLE_DEPTH_STEP_M`` of the diameter, each over one tooth
    pitch at 768 angles of every slice of every tooth (4 x ``axial_slices`` for the chip area,
    2 x for the mechanistic rows); the runout table (``cutter.radial_runout_m`` > 0) a row per
    depth over a revolution, 384 x teeth angles of every slice of every tooth.
    """
    cu, slices = p.cutter, p.process.axial_slices
    rows = int(cu.diameter_m / RIPPLE_DEPTH_STEP_M) + 2
    fine = 8 * RIPPLE_ANGLE_POINTS
    evals = rows * fine * cu.teeth * 6 * slices
    runout_elems = 4 * RIPPLE_ANGLE_POINTS * cu.teeth * cu.teeth * slices if cu.radial_runout_m > 0 else 0
    evals += 4 * rows * runout_elems
    nbytes = 8 * 8 * runout_elems          # ~8 float arrays of (angles, teeth, slices)
    if evals > MAX_TABLE_EVALS or nbytes > MAX_TABLE_BYTES:
        runout = f" with cutter.radial_runout_m = {cu.radial_runout_m:g} m" if runout_elems else ""
        raise ValueError(
            f"cutter.diameter_m = {cu.diameter_m:g} m, cutter.teeth = {cu.teeth} and process.axial_slices = "
            f"{slices}{runout} make cutting tables of about {evals:.2g} evaluations and {nbytes / 2**20:.0f} MiB "
            f"(limits {MAX_TABLE_EVALS:.2g} and {MAX_TABLE_BYTES / 2**20:.0f} MiB, a few seconds; the realistic "
            f"preset's take 1.8e8): lower process.axial_slices (the cost grows with it), the teeth or the diameter")


def _path_span_m(cell, length_m: float, ds: float) -> tuple[float, float]:
    """The reach (m) of the first and of the last node of :func:`~millenv.sim.robot.path_tables`
    (the path runs from reach_mid + path_length / 2 toward the column)."""
    x0 = cell.reach_mid_m + cell.path_length_m / 2.0
    n = int(np.ceil(length_m / ds + 1e-9)) + 2
    return x0, x0 - (n - 1) * ds


def check_workspace(p: MillingParams, length_m: float) -> None:
    """Refuse a cell layout whose path leaves the arm's workspace (``ValueError`` naming
    ``cell.elbow_angle_mid_deg`` with the angles that reach the whole path).

    The path lies at the height where the elbow angle is ``cell.elbow_angle_mid_deg`` at reach
    ``cell.reach_mid_m``; along it the elbow's cosine is ``cos(q3_mid) + (wx^2 - dx^2) / (2 l1
    l2)`` (wx, dx: the wrist's and the mid-path's horizontal distances from the shoulder axis),
    which must stay in [-1, 1] over the path (``robot.Robot.ik``); and the mid-path itself must
    be within reach (``cell.reach_mid_m``, ``robot.shoulder_offset_m``: ``robot.Robot``'s check).
    """
    rp, cell = p.robot, p.cell
    l1, l2, off = rp.shoulder_length_m, rp.elbow_length_m, rp.shoulder_offset_m
    dx = cell.reach_mid_m - off
    c = math.cos(math.radians(cell.elbow_angle_mid_deg))
    dist = math.sqrt(l1**2 + l2**2 + 2 * l1 * l2 * c)      # shoulder to wrist at mid-path
    if not 0.05 < dx < dist:       # robot.Robot's own check, with every parameter it involves
        raise ValueError(f"cell.reach_mid_m = {cell.reach_mid_m!r} is not reachable with robot.shoulder_offset_m = "
                         f"{off!r} m and a {cell.elbow_angle_mid_deg!r} deg elbow angle (cell.elbow_angle_mid_deg; "
                         f"robot.shoulder_length_m = {l1!r}, robot.elbow_length_m = {l2!r}): cell.reach_mid_m must "
                         f"lie in ({off + 0.05:.4g}, {off + dist:.4g}) m")
    x_hi, x_lo = _path_span_m(cell, length_m, p.sim.node_spacing_m)
    w = sorted(((x_hi + 1e-6) - off, (x_lo - 1e-6) - off))           # ik's finite differences
    w2_max, w2_min = max(w[0] ** 2, w[1] ** 2), 0.0 if w[0] <= 0.0 <= w[1] else min(w[0] ** 2, w[1] ** 2)
    k = 2 * l1 * l2
    c_hi = min(1.0, 1.0 - (w2_max - dx**2) / k)        # cos(q3_mid) at most: the far end reached
    c_lo = max(-1.0, -1.0 - (w2_min - dx**2) / k)      # at least: the near end not folded past 180
    c_lo = max(c_lo, (dx**2 - l1**2 - l2**2) / k)      # and the mid-path within reach (Robot's check)
    # a margin of 1e-12 on the cosine: the IK's own rounding decides right at the edge
    if c_lo + 1e-12 <= c <= c_hi - 1e-12:
        return
    span = (f"the pass runs from reach {x_hi:.4g} m to {x_lo:.4g} m (cell.reach_mid_m = {cell.reach_mid_m:g} m "
            f"+ cell.path_length_m / 2 = {cell.path_length_m / 2:g} m, then length_mm toward the column)")
    if c_lo < c_hi:
        angles = f"must lie in ({math.degrees(math.acos(c_hi)):.4g}, {math.degrees(math.acos(c_lo)):.4g}) deg here"
    else:
        angles = "cannot reach the whole pass at any angle here: shorten the pass or move cell.reach_mid_m"
    raise ValueError(f"cell.elbow_angle_mid_deg = {cell.elbow_angle_mid_deg!r} puts the tool outside the arm's "
                     f"workspace (robot.shoulder_length_m + robot.elbow_length_m = {l1 + l2:g} m): {span}; "
                     f"cell.elbow_angle_mid_deg {angles}")


def _robot_and_tables(robot_params, cell_params, length_m: float, ds: float) -> tuple[Robot, PathTables]:
    """The robot and its path tables (cached); a mass matrix that cannot be inverted, or a path
    node the IK cannot reach (rounding right at the edge of :func:`check_workspace`), is a
    ValueError naming the parameters."""
    try:
        return _robot_and_tables_cached(robot_params, cell_params, length_m, ds)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"robot: the mass matrix along the path is singular ({e}): check the robot's masses, "
                         f"inertias and lengths ({robot_params})") from None
    except ValueError as e:
        if "workspace" not in str(e):
            raise
        raise ValueError(f"{e}: the pass leaves the arm's workspace; check cell.elbow_angle_mid_deg, "
                         f"cell.reach_mid_m, cell.path_length_m and the robot's lengths ({cell_params}, "
                         f"{robot_params})") from None


@functools.lru_cache(maxsize=16)
def _robot_and_tables_cached(robot_params, cell_params, length_m: float, ds: float) -> tuple[Robot, PathTables]:
    robot = Robot(replace_params(preset("paper"), {"robot": robot_params, "cell": cell_params}))
    return robot, path_tables(robot, length_m, ds)


def _force_table(p: MillingParams) -> np.ndarray:
    """The force table depends on geometry, the mechanistic coefficients and the step only (not
    on the empirical law's coefficients)."""
    scale, key = _table_key(p)
    return _scaled(_table_cached("force", *key), scale, K.T_CX)


_NO_RUNOUT = np.zeros((1, 1, K.RUNOUT_CHANNELS))


def _runout_table(p: MillingParams) -> np.ndarray:
    """The runout part of the force table, or a (1, 1, n) placeholder that switches it off."""
    if p.cutter.radial_runout_m == 0.0:
        return _NO_RUNOUT
    scale, key = _table_key(p)
    return _scaled(_table_cached("runout", *key), scale, K.RT_X)


def _scaled(tab: np.ndarray, scale: float, first: int) -> np.ndarray:
    """``tab`` with its coefficient channels (``first`` on; the lower ones are geometry) times
    ``scale`` (a copy; the cached table itself when ``scale`` is 1)."""
    if scale == 1.0:
        return tab
    out = tab.copy()
    out[..., first:] *= scale
    return out


def _table_key(p: MillingParams) -> tuple[float, tuple]:
    """What the cutting tables depend on: ``(scale, key)``, the table being ``scale`` times the
    cached table of ``key`` (hashable).

    The tables are linear in a common scale of the mechanistic coefficients.  A set that is the
    default set (:class:`~millenv.params.MechanisticCoeffs`) times one factor (a harder or softer
    material: ``params.force_scale_changes``, the env's ``k_f_scale`` randomisation) shares the
    default set's table, so a randomised episode builds no table.
    """
    pr = p.process
    me, ref = pr.mechanistic, MechanisticCoeffs()
    scale = me.ktc_n_mm2 / ref.ktc_n_mm2
    if me != ref and scale > 0 and all(math.isclose(getattr(me, f.name), scale * getattr(ref, f.name),
                                                     rel_tol=1e-12, abs_tol=0.0) for f in fields(ref)):
        me = ref
    else:
        scale = 1.0
    return scale, (p.cutter, pr.width_m, pr.up_milling, pr.axial_slices, me, p.sim.dt_s)


@functools.lru_cache(maxsize=32)
def _table_cached(kind: str, cutter, width_m: float, up_milling: bool, axial_slices: int, mech,
                  dt_s: float) -> np.ndarray:
    p = replace_params(preset("paper"), {"cutter": cutter, "process.width_m": width_m,
                                         "process.up_milling": up_milling, "process.mechanistic": mech,
                                         "process.axial_slices": axial_slices, "sim.dt_s": dt_s})
    return force_table(p) if kind == "force" else runout_table(p)


def feed_table(feed_mm_s, length_mm: float, schedule_x_mm=None) -> np.ndarray:
    """Commanded feed (m/s) on a uniform path grid of ``FEED_TABLE_STEP_M``.

    ``feed_mm_s`` is a number, an array sampled uniformly over ``[0, length_mm]`` (or at
    ``schedule_x_mm``, which must cover the whole pass), or a callable ``f(x_mm) -> feed_mm_s``
    returning one number per position.  Every value, scalar or scheduled, lies in
    ``FEED_RANGE_MM_S`` as the half-open range (0.1, 100] mm/s.

    Raises
    ------
    ValueError
        For a value outside (0.1, 100] or non-finite, a callable that does not return one
        number per position, a ``schedule_x_mm`` that is not finite, not strictly increasing,
        does not match the array or does not cover ``[0, length_mm]``, or a ``schedule_x_mm``
        given with a scalar or callable feed (where it would be ignored).
    """
    lo, hi = FEED_RANGE_MM_S
    # a sequence is a schedule; anything else (a number, numeric text, None, an object) a scalar
    sequence = not callable(feed_mm_s) and isinstance(feed_mm_s, (np.ndarray, list, tuple, range))
    arr = as_float_array("feed_mm_s", feed_mm_s, ndim=None, finite=False) if sequence else None
    if arr is not None and arr.ndim == 0:
        feed_mm_s, arr = arr[()], None
    if schedule_x_mm is not None and arr is None:
        raise ValueError("schedule_x_mm applies to an array feed_mm_s only; it would be ignored for a "
                         f"{'callable' if callable(feed_mm_s) else 'scalar'} feed_mm_s")
    if callable(feed_mm_s):
        xs = np.arange(0.0, length_mm + 1e-9, FEED_TABLE_STEP_M * 1e3)
        vals = [feed_mm_s(float(x)) for x in xs]
        bad = next((v for v in vals if np.ndim(v) != 0), None)
        if bad is not None:   # an array per x would be flattened into a table of the wrong length
            raise ValueError(f"feed_mm_s callable must return one number per x_mm, got shape {np.shape(bad)}")
        try:
            vals = as_float_array("feed_mm_s", vals, finite=False)
        except ValueError:
            raise ValueError(f"feed_mm_s callable must return numbers, got {shown(vals[0])} at x = 0") from None
        _check_schedule(vals, lo, hi)
        return np.append(vals, vals[-1]) * 1e-3
    if arr is None:
        return np.array([check_number("feed_mm_s", feed_mm_s, lo, hi, lo_open=True) * 1e-3])
    if arr.ndim != 1 or arr.size < 2:
        raise ValueError(f"feed_mm_s schedule must be a 1-D array of >= 2 values over x, got shape {arr.shape}")
    if schedule_x_mm is None:
        xs_in = np.linspace(0.0, length_mm, arr.size)
    else:
        xs_in = as_float_array("schedule_x_mm", schedule_x_mm, ndim=None, finite=False)
        if xs_in.shape != arr.shape:
            raise ValueError(f"feed_mm_s schedule has {arr.size} values but schedule_x_mm has "
                             f"{xs_in.size}; they must match")
        if not np.all(np.isfinite(xs_in)):
            raise ValueError(f"schedule_x_mm must be finite, got {xs_in.tolist()!r}")
        if np.any(np.diff(xs_in) <= 0):
            raise ValueError("schedule_x_mm must increase strictly")
        # np.interp would hold the end values over the uncovered part of the pass
        if xs_in[0] > COVER_TOL_MM or xs_in[-1] < length_mm - COVER_TOL_MM:
            raise ValueError(f"schedule_x_mm covers [{xs_in[0]:g}, {xs_in[-1]:g}] mm but the pass runs over "
                             f"[0, {length_mm:g}] mm (length_mm); it must cover the whole pass "
                             f"(it may extend beyond it)")
    _check_schedule(arr, lo, hi)
    xs = np.arange(0.0, length_mm + 1e-9, FEED_TABLE_STEP_M * 1e3)
    vals = np.interp(xs, xs_in, arr)
    return np.append(vals, vals[-1]) * 1e-3


def _check_schedule(vals: np.ndarray, lo: float, hi: float) -> None:
    """The scalar feed's range (lo, hi] for every scheduled value."""
    finite = np.isfinite(vals)
    if not np.all(finite) or vals.min() <= lo or vals.max() > hi:
        got = (f"range [{vals.min():.4g}, {vals.max():.4g}]" if np.all(finite) else
               f"{np.count_nonzero(~finite)} non-finite value(s)")
        raise ValueError(f"feed_mm_s schedule values must lie in ({lo}, {hi}] mm/s and be finite, got {got}")


@dataclass(frozen=True)
class PassResult:
    """Outcome of a simulated pass.  Arrays are per record window (``sim.record_dt_s``);
    the scalar metrics are computed at the full integration rate."""

    drive: str
    time_s: np.ndarray
    x_mm: np.ndarray
    feed_mm_s: np.ndarray
    deviation_um: np.ndarray          # delta_T along Y, window mean, + into the wall
    deviation_min_um: np.ndarray
    deviation_max_um: np.ndarray
    force_y_n: np.ndarray
    force_x_n: np.ndarray
    depth_mm: np.ndarray              # actual radial depth (includes the deviation)
    cutter_deflection_um: np.ndarray  # the cutter's own bending along Y (part of deviation_um)
    spindle_power_w: np.ndarray
    link_error_rad: np.ndarray        # (n, 4) q - q_ref
    motor_error_rad: np.ndarray       # (n, 4) theta_primary/N - q_ref
    gear_torque_nm: np.ndarray        # (n, 4) primary gear, link side
    loader_gear_torque_nm: np.ndarray  # (n, 4) loader gear (dual), link side
    motor_torque_nm: np.ndarray       # (n, 4) primary motor
    loader_torque_nm: np.ndarray      # (n, 4) loader motor (dual)
    preload_nm: np.ndarray            # (4,) loader preload at the link (dual; 0 traditional)
    d_um: float
    dd_max_um: float
    peak_deviation_um: float
    force_y_mean_n: float
    stiffness_n_per_m: float              # |force_y_mean_n| / d; NaN when d = 0 (undefined)
    mrr_mm3_s: float
    duration_s: float
    mean_deviation_signed_um: float
    max_torque_ratio: float
    violation_time_s: float
    cutter_deflection_mean_um: float
    chip_load_violation_time_s: float     # feed per tooth above cutter.max_chip_load_m
    spindle_power_max_w: float
    spindle_power_violation_time_s: float  # above process.spindle_power_w
    torque_saturation_time_s: float       # some motor at its peak torque
    force_max_n: float
    overload_time_s: float                # |F| above the cutter's bending limit
    chip_load_mm: float                   # commanded feed per tooth at the pass's mean feed
    steps: int
    extra: dict = field(default_factory=dict)


class PassSimulator:
    """Stepwise simulator of one pass (what the environment drives).

    Parameters
    ----------
    drive : {"traditional", "dual"}
    workpiece : Workpiece
        Depth profile; its ``x_mm`` must reach ``length_mm`` (a longer profile is fine).
    params : MillingParams, optional
        Defaults to ``preset("paper")``.  Never mutated.
    length_mm : float
        Path length, (0, 300].
    force_model : {"empirical", "mechanistic"}, optional
        Overrides ``params.process.force_model``.
    admissible_deviation_um : float
        Threshold for the violation-time statistic.
    external_force : dict, optional
        Replace cutting by a test load: ``{"force_n": (Fx, Fy, Fz), "amplitude_n": A,
        "frequency_hz": f, "waveform": "sine" | "square"}`` (no depth feedback).
    feed_ramp_s : float
        The CNC interpolator's ramp for a change of the commanded feed, [0, 1] s: each change
        starts a linear ramp from the current path speed to the new command lasting this long
        (at most ``cell.max_path_accel_m_s2``), as a feed override is blended in; on a feed
        schedule that changes every step it acts as a first-order lag of this time constant.
        0 (default): the command is followed at the acceleration limit (a near step at the
        paper's feeds).  A ramp of one period of the structure's dominant mode does not excite
        it (a ramp input shaper, Singer & Seering 1990): see
        :meth:`millenv.sim.linear.LinearModel.dominant_mode_hz`.
    feed_zv_period_s, feed_zv_damping : float
        A zero-vibration input shaper on the commanded feed instead (Singer & Seering 1990): the
        undamped period [0, 1] s (0: off) and damping ratio [0, 1) of the mode it cancels.  A
        change of the command is applied as 1/(1+K) of it at once and the rest half a damped
        period later, ``K = exp(-zeta pi / sqrt(1 - zeta^2))``: the mode is not excited, and the
        new feed is reached in half the ramp's time.  Not with ``feed_ramp_s``.

    Raises
    ------
    ValueError
        Before any table is built: for any argument outside its range or of the wrong type
        (naming it), for cutting tables beyond ``MAX_TABLE_EVALS`` / ``MAX_TABLE_BYTES``
        (:func:`check_table_cost`) and for a pass that leaves the arm's workspace
        (:func:`check_workspace`).
    """

    def __init__(self, drive: str, workpiece: Workpiece, params: MillingParams | None = None, *,
                 length_mm: float = 200.0, force_model: str | None = None,
                 admissible_deviation_um: float = math.inf, external_force: dict | None = None,
                 start: str = "steady", feed_ramp_s: float = 0.0, feed_zv_period_s: float = 0.0,
                 feed_zv_damping: float = 0.0):
        self.drive = check_choice("drive", drive, DRIVES)
        # a MillingParams built by hand has not been through replace()/preset(): check its leaves
        self.params = preset("paper") if params is None else validate_params(params)
        if not isinstance(workpiece, Workpiece):
            raise ValueError("workpiece must be a millenv.sim.workpiece.Workpiece")
        self.workpiece = workpiece
        self.length_mm = check_number("length_mm", length_mm, *LENGTH_RANGE_MM, lo_open=True)
        x_end = float(workpiece.x_mm[-1])
        if x_end < self.length_mm - COVER_TOL_MM:   # the table would hold the last depth past x_end
            raise ValueError(f"workpiece covers x_mm in [0, {x_end:g}] mm but the pass is {self.length_mm:g} mm "
                             f"long (length_mm); give a depth profile over the whole pass (it may extend "
                             f"beyond it)")
        self.start = check_choice("start", start, ("steady", "rest"))
        # inf (the default): no threshold, the violation time is 0
        adm = check_number("admissible_deviation_um", admissible_deviation_um, 0.0, math.inf, lo_open=True)
        if force_model is not None:
            check_choice("force_model", force_model, tuple(MODELS))
        p = self.params
        self.dt = check_number("sim.dt_s", p.sim.dt_s, 0.0, 1e-3, lo_open=True)
        self.rec_n = max(1, int(round(p.sim.record_dt_s / self.dt)))
        # what the tables will cost, before any is built (each check is a ValueError naming the
        # parameters, where an unchecked setting hung, ran out of memory or failed in Pinocchio)
        shaper = feed_shaper(feed_ramp_s, feed_zv_period_s, feed_zv_damping)
        ext = None if external_force is None else self._check_external(external_force)
        check_table_cost(p)
        path_m = self.length_mm * 1e-3 + 2e-3
        check_workspace(p, path_m)
        self.robot, self.tables = _robot_and_tables(p.robot, p.cell, path_m, p.sim.node_spacing_m)
        t = self.tables
        self._nodes = (t.ds, t.q, t.dq_ds, t.minv, t.jac, t.grav, t.grav_stiff, t.coriolis_unit)
        self.fp = force_array(p, force_model)
        if ext is not None:
            self._set_external(ext)
        self.ftab = _force_table(p)
        self.rtab = _runout_table(p)
        self.tab_dh = 5e-5
        self._ftab_means = self.ftab.mean(axis=1)            # tooth-period means per depth row
        self._ftab_depths = np.arange(self.ftab.shape[0]) * self.tab_dh
        self.wp_ds = 1e-4
        self.wp_tab = workpiece.table(self.wp_ds, self.length_mm * 1e-3)
        self.eff = np.zeros(K.EFFECT_SIZE)
        e = p.effects
        res = 2 * math.pi / e.resolver_counts if e.resolver_counts > 0 else 0.0
        enc = 2 * math.pi / e.encoder_counts if e.encoder_counts > 0 else 0.0
        if e.sensor_noise_counts < 0 or e.observer_hz <= 0 or e.link_observer_hz <= 0 or e.current_loop_hz < 0:
            raise ValueError("effects: sensor_noise_counts must be >= 0, observer_hz and link_observer_hz > 0, "
                             "current_loop_hz >= 0")
        self.eff[K.E_RES_STEP] = res
        self.eff[K.E_ENC_STEP] = enc
        self.eff[K.E_RES_NOISE] = e.sensor_noise_counts * res
        self.eff[K.E_ENC_NOISE] = e.sensor_noise_counts * enc
        self.eff[K.E_OBS_W] = 2 * math.pi * e.observer_hz
        self.eff[K.E_LOBS_W] = 2 * math.pi * e.link_observer_hz
        self.eff[K.E_DOB_W] = 2 * math.pi * check_number("effects.load_observer_hz", e.load_observer_hz, 0.0, 1e4)
        self.eff[K.E_SENSOR_DT] = 1.0 / check_number("effects.sensor_rate_hz", e.sensor_rate_hz, 0.0, 1e7,
                                                     lo_open=True)
        self.eff[K.E_CUR_A] = (1.0 - math.exp(-2 * math.pi * e.current_loop_hz * self.dt)
                               if e.current_loop_hz > 0 else 1.0)
        self.eff[K.E_SAT] = 1.0 if e.torque_saturation else 0.0
        self.eff[K.E_SPD_SAT] = 1.0 if e.speed_saturation else 0.0
        self.eff[K.E_KCUT] = cutter_stiffness_n_per_m(p) if e.cutter_compliance else 0.0
        self.eff[K.E_FZ_MAX] = p.cutter.max_chip_load_m
        self.eff[K.E_P_MAX] = p.process.spindle_power_w
        self.eff[K.E_F_MAX] = cutter_overload_force_n(p)
        self.eff[K.E_AMAX] = p.cell.max_path_accel_m_s2
        self.eff[K.E_RAMP_T], self.eff[K.E_ZV_HALF], self.eff[K.E_ZV_A1] = shaper
        self.eff[K.E_DIVERGE] = p.sim.divergence_m
        self.eff[K.E_DIVERGE_Q] = p.sim.divergence_rad
        self.eff[K.E_ADM] = adm * 1e-6
        self.rng = np.array([0x9E3779B97F4A7C15], dtype=np.uint64)
        # Preload in the sense of each joint's static load at mid-path (nominal force).
        mid = len(t.s) // 2
        tau_needed = self._static_torque(mid, self._nominal_force(workpiece.mean_depth_mm(self.length_mm), 5.0))
        sign = np.where(tau_needed >= 0, 1.0, -1.0)
        self.dp = drive_array(p, self.drive, t.mass[mid], sign)
        self.state = np.zeros(K.STATE_SIZE)
        self.stats = np.zeros(K.STATS_SIZE)
        self._force_scale = 1.0
        self._rated = np.array([jp.motor.rated_torque_nm for jp in p.joints])
        # run_interval's reused buffers: the constant feed table and its one record row
        self._iv_feed = np.zeros(1)
        self._iv_rec = np.zeros((1, K.REC_SIZE))
        # the CNC's log of the link encoders over the last interval's end (none without encoders)
        self._llog_every = max(1, int(round(LINK_LOG_DT_S / self.dt)))
        self._link_log = np.full((LINK_LOG_ROWS if self.link_encoders_on else 0, K.N_JOINTS), np.nan)

    # ------------------------------------------------------------------ set-up helpers
    #: the largest test load (N): 100 x the cutter's bending limit in the presets, beyond any cell
    EXTERNAL_FORCE_MAX_N = 1e5
    #: the kernel's link log when none is asked for (no rows: never written)
    _no_log = np.zeros((0, K.N_JOINTS))

    @classmethod
    def _check_external(cls, ext) -> dict:
        """The checked ``external_force`` (see the class docstring): ``{"force_n": (3,) array,
        "amplitude_n", "frequency_hz", "waveform"}``, defaults filled in."""
        ext = check_keys("external_force", ext, ("force_n", "amplitude_n", "frequency_hz", "waveform"))
        f_max = cls.EXTERNAL_FORCE_MAX_N
        f = as_float_array("external_force['force_n']", ext.get("force_n", (0.0, 0.0, 0.0)))
        if f.shape != (3,) or np.max(np.abs(f)) > f_max:
            raise ValueError(f"external_force['force_n'] must be 3 numbers (Fx, Fy, Fz) in [-{f_max:g}, {f_max:g}] N, "
                             f"got {shown(ext['force_n'])}")
        return {"force_n": f,
                "amplitude_n": check_number("external_force['amplitude_n']", ext.get("amplitude_n", 0.0),
                                            -f_max, f_max),
                "frequency_hz": check_number("external_force['frequency_hz']", ext.get("frequency_hz", 0.0),
                                             0.0, 1e4),
                "waveform": check_choice("external_force['waveform']", ext.get("waveform", "sine"),
                                         ("sine", "square"))}

    def _set_external(self, ext: dict) -> None:
        """Switch the force model to the checked test load ``ext`` (:meth:`_check_external`)."""
        self.fp[K.F_MODEL] = K.MODEL_EXT_SINE if ext["waveform"] == "sine" else K.MODEL_EXT_SQUARE
        self.fp[K.F_EXT_X], self.fp[K.F_EXT_Y], self.fp[K.F_EXT_Z] = ext["force_n"]
        self.fp[K.F_EXT_AMP] = ext["amplitude_n"]
        self.fp[K.F_EXT_HZ] = ext["frequency_hz"]

    def _nominal_force(self, depth_mm: float, feed_mm_s: float) -> np.ndarray:
        """Mean force on the cutter in world axes (N) at a depth and feed."""
        fp = self.fp
        model = int(fp[K.F_MODEL])
        if model == K.MODEL_EMPIRICAL:
            fy = empirical_mean_force(depth_mm, feed_mm_s, self.params)
            return np.array([fp[K.F_RATIO_FEED] * abs(fy), fy, fp[K.F_RATIO_AX] * abs(fy)])
        if model == K.MODEL_MECHANISTIC:
            fz = feed_mm_s * 1e-3 / (fp[K.F_TEETH] * fp[K.F_OMEGA] / (2 * math.pi))
            rows, hs = self._ftab_means, self._ftab_depths
            m = [np.interp(depth_mm * 1e-3, hs, rows[:, ch]) for ch in range(K.TABLE_CHANNELS)]
            return np.array([-(fz * m[K.T_CX] + m[K.T_EX]), fz * m[K.T_CY] + m[K.T_EY],
                             fz * m[K.T_CA] + m[K.T_EA]])
        fy = fp[K.F_EXT_Y]
        return np.array([fp[K.F_EXT_X], fy, fp[K.F_EXT_Z]])

    def _static_torque(self, k: int, f_world: np.ndarray, dq: np.ndarray | None = None,
                       v: float = 0.0) -> np.ndarray:
        """Link torque the drives must supply to hold node ``k`` against gravity and ``f``."""
        t = self.tables
        dq = np.zeros(4) if dq is None else dq
        return t.grav[k] + t.grav_stiff[k] @ dq + t.coriolis_unit[k] * v**2 - t.jac[k].T @ f_world

    # ------------------------------------------------------------------ public API
    def _start_offsets(self, v0: float, k: int) -> tuple:
        """Static equilibrium of the start at node ``k`` and feed ``v0`` (m/s).

        Returns ``(dq, cut, f, tau, rate_c, eps, e_in)``: link offsets (rad), cutter deflection
        (m), force (N), link torque (N m) and the drives' ramp state.  Raises
        :class:`_NoEquilibrium` if there is no stable one within the kernel's divergence limits.
        """
        t = self.tables
        dp = self.dp
        N, C, B = dp[:, K.D_N], dp[:, K.D_C], dp[:, K.D_B]
        kv, tiv, kpp = dp[:, K.D_KV], dp[:, K.D_TIV], dp[:, K.D_KPP]
        dual = self.drive == "dual"
        steady = self.start == "steady"
        loaded = steady and (v0 > 0 or self.fp[K.F_MODEL] >= K.MODEL_EXT_SINE)
        feedback = self.fp[K.F_FEEDBACK] > 0.5 and int(self.fp[K.F_MODEL]) <= K.MODEL_MECHANISTIC
        ka, kb = max(k - 1, 0), min(k + 1, len(t.s) - 1)
        k_cut = self.eff[K.E_KCUT]
        y_max, q_max = self.eff[K.E_DIVERGE], self.eff[K.E_DIVERGE_Q]

        def load(kk: int, dq: np.ndarray, cut: float) -> tuple[np.ndarray, np.ndarray]:
            """Force and required link torque at node kk with link offset dq."""
            dk = float(np.interp(t.s[kk] * 1e3, self.workpiece.x_mm, self.workpiece.depth_mm))
            if feedback:
                y = float(t.jac[kk, 1] @ dq) + cut
                # the kernel's divergence test: beyond it the run-away has no equilibrium to find
                if not (abs(y) < y_max and float(np.sum(np.abs(dq))) < q_max):
                    raise _NoEquilibrium(f"the deviation would exceed sim.divergence_m = {y_max:g} m")
                dk = max(dk + y * 1e3, 0.0)
            f = self._nominal_force(dk, v0 * 1e3) if loaded else np.zeros(3)
            return f, self._static_torque(kk, f, dq, v0)

        def fp_map(dq: np.ndarray, cut: float) -> tuple:
            f, tau = load(k, dq, cut)
            cut_new = f[1] / k_cut if k_cut > 0 else 0.0
            tau_rate = np.zeros(4)
            if loaded and v0 > 0:
                tau_rate = (load(kb, dq, cut)[1] - load(ka, dq, cut)[1]) / (t.s[kb] - t.s[ka]) * v0
            rate_c = tau_rate / C                        # gear wind-up rate, rad/s
            eps = tau_rate * tiv / (N * kv)              # PI velocity error under a torque ramp
            if dual:
                e_in = (eps + N * rate_c) / kpp          # inner position error, motor rad
                lag = dp[:, K.D_TPC] * rate_c            # type-1 link loop behind a ramp: T dtau/dt / C
                new_dq = -lag
            else:
                e_in = eps / kpp
                new_dq = -(tau / C + B * np.sign(tau)) - e_in / N
            return new_dq, cut_new, rate_c, eps, e_in

        # Fixed point: the force depends on the depth, the depth on the deviation, and the
        # deviation on the torque and on its rate along the path (reach, gravity and the
        # depth profile change): the loops start in their steady ramp state, not with zero lag.
        # Plain iteration first: it converges in a few steps at ordinary feeds.
        dq, cut = np.zeros(4), 0.0
        ys = []
        for _ in range(60):
            new_dq, cut_new, rate_c, eps, e_in = fp_map(dq, cut)
            done = np.max(np.abs(new_dq - dq)) < 1e-15 and abs(cut_new - cut) < 1e-15
            dq, cut = new_dq, cut_new
            ys.append(float(t.jac[k, 1] @ dq) + cut)
            if done:
                break
        else:
            steps = np.diff(ys[-10:])
            if feedback and loaded and (np.all(steps > 0) or np.all(steps < 0)):
                # A monotone creep: the spring's loop gain is close to 1 (near the critical
                # feed) and the iteration crawls, or there is no root and it runs away.
                def m(z: np.ndarray) -> np.ndarray:
                    new_dq, cut_new = fp_map(z[:4], float(z[4]))[:2]
                    return np.append(new_dq, cut_new)
                x = _creeping_fixed_point(m, np.append(dq, cut))
                if x is not None:
                    dq, cut = x[:4], float(x[4])
                    rate_c, eps, e_in = fp_map(dq, cut)[2:]
            # else an oscillation the static model cannot settle (a joint torque crossing zero
            # flips the sign of its backlash: the joint floats in its gap): keep the iterate, the
            # dynamics settle it
        f, tau = load(k, dq, cut)
        return dq, cut, f, tau, rate_c, eps, e_in

    def _critical_start_feed(self, v0: float, k: int, iterations: int = 10) -> float:
        """Largest start feed (mm/s) below ``v0`` with a stable equilibrium, by bisection (for
        the error message: ``v0 / 2**iterations`` resolution)."""
        lo, hi = 0.0, v0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            try:
                self._start_offsets(mid, k)
                lo = mid
            except _NoEquilibrium:
                hi = mid
        return lo * 1e3

    def reset(self, feed_mm_s: float, s0_mm: float = 0.0, seed: int | None = None) -> None:
        """Put the system at the start of the pass (or at ``s0_mm``) in static equilibrium.

        ``seed`` restarts the sensor-noise stream (deterministic per seed).

        Raises
        ------
        ValueError
            For ``feed_mm_s`` outside [0, 100] mm/s or ``s0_mm`` outside [0, length_mm]; and
            (``start="steady"``) when the start has no stable static equilibrium.  The depth
            grows with the deviation it causes (the technological spring) and eq. (2)'s force
            grows faster than the depth (n2 = 1.19), so above a critical feed the spring runs
            away: on the traditional drive of the paper preset from about 40 mm/s at h0 = 0.5 mm
            (32 mm/s at h0 = 1.5 mm).  The message gives the critical feed for this start.
        """
        if seed is not None:
            self.rng[0] = np.uint64((int(seed) * 0x9E3779B97F4A7C15 + 1) % 2**64 or 1)
        v0 = check_number("feed_mm_s", feed_mm_s, 0.0, FEED_RANGE_MM_S[1], lo_open=False) * 1e-3
        s0 = check_number("s0_mm", s0_mm, 0.0, self.length_mm, lo_open=False) * 1e-3
        k = int(round(s0 / self.tables.ds))
        eq = self._equilibrium(v0, s0, k)          # may raise: the state is then left as it was
        self.fp[K.F_INIT_X:K.F_INIT_Z + 1] = eq.force_n
        self.state = self._initial_state(v0, s0, k, eq)
        self.stats = self.new_stats()
        self._link_log.fill(np.nan)                 # no interval run yet

    def _equilibrium(self, v0: float, s0: float, k: int) -> "_Equilibrium":
        """The static equilibrium the pass starts in at node ``k`` (path position ``s0``, m) and
        feed ``v0`` (m/s).

        Raises
        ------
        ValueError
            When there is none that is stable (see :meth:`reset`); the message names the
            critical start feed.
        """
        try:
            return _Equilibrium(*self._start_offsets(v0, k))
        except _NoEquilibrium as e:
            h0 = float(np.interp(s0 * 1e3, self.workpiece.x_mm, self.workpiece.depth_mm))
            v_crit = self._critical_start_feed(v0, k)
            if v_crit == 0.0:
                # not the spring: the parameter set's plant cannot hold the tool even at the slowest feeds
                try:
                    self._start_offsets(0.0, k)
                    why = "even at the slowest feeds (the cut alone runs away: check the force law's coefficients)"
                except _NoEquilibrium:
                    why = ("even at rest without a cut, under gravity alone (check the parameters: the gears' "
                           "stiffness and backlash, the robot's masses and lengths, sim.divergence_m)")
                raise ValueError(
                    f"feed_mm_s = {v0 * 1e3:g} mm/s has no stable static equilibrium at the start of the pass "
                    f"({self.drive} drive, depth {h0:g} mm at x = {s0 * 1e3:g} mm): {e}; there is none {why}"
                ) from None
            raise ValueError(
                f"feed_mm_s = {v0 * 1e3:g} mm/s has no stable static equilibrium at the start of the pass "
                f"({self.drive} drive, depth {h0:g} mm at x = {s0 * 1e3:g} mm): {e}.  The deviation deepens "
                f"the cut and the deeper cut's force deepens it further (the technological spring); above "
                f"about {v_crit:.3g} mm/s here it runs away.  Lower the feed or the depth, or use the dual "
                f"drive") from None

    def _initial_state(self, v0: float, s0: float, k: int, eq: "_Equilibrium") -> np.ndarray:
        """The state vector of the equilibrium ``eq`` at node ``k``, path position ``s0`` (m) and
        feed ``v0`` (m/s): links at their offsets, gears wound up to carry the load, motors,
        PI integrators and observers on the steady values (no start transient)."""
        t = self.tables
        st = np.zeros(K.STATE_SIZE)
        st[K.S_S] = s0
        st[K.S_V] = v0
        st[K.S_RCMD] = st[K.S_ZPREV] = v0          # the shapers start settled on the start feed
        st[K.S_ZT] = -1e9
        qref, qdref = t.q[k], t.dq_ds[k] * v0
        dp = self.dp
        N, C, B = dp[:, K.D_N], dp[:, K.D_C], dp[:, K.D_B]
        kv, tiv = dp[:, K.D_KV], dp[:, K.D_TIV]
        dual = self.drive == "dual"
        k_cut = self.eff[K.E_KCUT]
        dq, f, tau, rate_c, eps, e_in = eq.dq, eq.force_n, eq.tau, eq.rate_c, eq.eps, eq.e_in
        st[K.S_CUT] = f[1] / k_cut if k_cut > 0 else 0.0
        for j in range(4):
            b = K.S_JOINT0 + j * K.S_JSTRIDE
            q_j = qref[j] + dq[j]
            st[b + K.J_Q] = q_j
            st[b + K.J_QD] = qdref[j] + (0.0 if dual else -rate_c[j])
            if dual:
                tgl = -dp[j, K.D_PRE]
                defl_l = tgl / C[j] + B[j] * np.sign(tgl)
                tgp = tau[j] - tgl
                defl_p = tgp / C[j] + B[j] * np.sign(tgp)
                st[b + K.J_THP] = N[j] * (q_j + defl_p)
                st[b + K.J_U] = defl_p + dq[j] + e_in[j] / N[j]
                st[b + K.J_THL] = N[j] * (q_j + defl_l)
                st[b + K.J_OML] = N[j] * qdref[j]
                st[b + K.J_OMP] = N[j] * (qdref[j] + rate_c[j])
            else:
                tgp = tau[j]
                st[b + K.J_THP] = N[j] * qref[j] - e_in[j]
                st[b + K.J_OMP] = N[j] * qdref[j]
            tau_m = tgp / N[j] + dp[j, K.D_BM] * st[b + K.J_OMP]
            st[b + K.J_IV] = tiv[j] * (tau_m / kv[j] - eps[j])
            st[b + K.J_TQ] = tau_m
            st[b + K.J_TQL] = -dp[j, K.D_PRE] / N[j] if dual else 0.0
            st[b + K.J_THE] = st[b + K.J_THP]      # observers start on the true state
            st[b + K.J_OME] = st[b + K.J_OMP]
            st[b + K.J_QE] = st[b + K.J_Q]
            st[b + K.J_QDE] = st[b + K.J_QD]
            st[b + K.J_DTH] = st[b + K.J_THP]      # the load observer too, on the equilibrium's gear torque
            st[b + K.J_DOM] = st[b + K.J_OMP]
            st[b + K.J_DLD] = tgp / N[j]
        return st

    def snapshot(self) -> "SimSnapshot":
        """A copy of the dynamic state (state vector, statistics, noise stream and the start
        load), cheap enough to take every control interval (a few hundred bytes, no deepcopy
        of tables).  :meth:`restore` puts it back, also into another simulator of the same
        drive and path (a digital twin with other parameters)."""
        return SimSnapshot(self.state.copy(), self.stats.copy(), self.rng.copy(),
                           self.fp[K.F_INIT_X:K.F_INIT_Z + 1].copy())

    def restore(self, snap: "SimSnapshot") -> None:
        """Restore a :meth:`snapshot` (of this simulator or of one with the same layout)."""
        if not isinstance(snap, SimSnapshot) or snap.state.shape != self.state.shape:
            raise ValueError("restore() needs a SimSnapshot taken from a PassSimulator")
        self.state[:] = snap.state
        self.stats[:] = snap.stats
        self.rng[:] = snap.rng
        self.fp[K.F_INIT_X:K.F_INIT_Z + 1] = snap.init_force
        self._link_log.fill(np.nan)                 # the log was of another state's interval

    @property
    def _resolver_on(self) -> bool:
        """Whether the motor angles are read through a resolver and its observer (quantised or
        noisy; else the controller sees the true ones), as the kernel decides."""
        return bool(self.eff[K.E_RES_STEP] > 0.0 or self.eff[K.E_RES_NOISE] > 0.0)

    @property
    def load_observer_on(self) -> bool:
        """Whether the CNC runs its load-torque observers (``effects.load_observer_hz > 0``, a
        traditional drive with a resolver)."""
        return bool(self.eff[K.E_DOB_W] > 0.0 and self.drive != "dual" and self._resolver_on)

    def link_estimate(self, model: "PassSimulator | None" = None) -> tuple[np.ndarray, np.ndarray]:
        """(4,), (4,): the link angles (rad) and speeds (rad/s) the CNC's load-torque observers
        imply: the observed rotor angle through the gear, less the elastic wind-up that carries
        the observed gear torque and the backlash on its side.  Needs :attr:`load_observer_on`.

        ``model``: the simulator whose gear parameters (ratio, stiffness, damping, backlash)
        interpret the observers, as the CNC knows them (a digital twin's nominal ones: a plant's
        own may differ, e.g. under ``eval.compare --mismatch``); default this one's."""
        if not self.load_observer_on:
            raise ValueError("link_estimate needs the load-torque observer (effects.load_observer_hz > 0, "
                             "traditional drive with a resolver)")
        if model is not None and (not isinstance(model, PassSimulator) or model.drive != self.drive):
            raise ValueError(f"model must be a PassSimulator of the {self.drive} drive")
        st, dp = self.state, (self if model is None else model).dp
        b = K.S_JOINT0 + np.arange(K.N_JOINTS) * K.S_JSTRIDE
        N, C, chi, B = dp[:, K.D_N], dp[:, K.D_C], dp[:, K.D_CHI], dp[:, K.D_B]
        x_rate = N * st[b + K.J_DLR] / C                  # wind-up rate from the gear torque's rate
        x = (N * st[b + K.J_DLD] - chi * x_rate) / C
        q = st[b + K.J_DTH] / N - (x + B * np.sign(x))
        return q, st[b + K.J_DOM] / N - x_rate

    @property
    def link_encoders_on(self) -> bool:
        """Whether link-side encoders read this plant's link angles (:func:`has_link_encoders`)."""
        return has_link_encoders(self.drive, self.params)

    def link_encoder_reading(self) -> np.ndarray:
        """(4,): the link angles (rad) the link encoders report now, the true ones plus the
        sensor sample's held noise, quantised to ``effects.encoder_counts`` (what the
        kernel's dual-drive loop reads).  Needs :attr:`link_encoders_on`.

        Raises
        ------
        ValueError
            On a traditional drive without ``effects.secondary_link_encoders``."""
        self._require_link_encoders("link_encoder_reading")
        b = K.S_JOINT0 + np.arange(K.N_JOINTS) * K.S_JSTRIDE
        q = self.state[b + K.J_Q] + self.state[b + K.J_NE]
        step = float(self.eff[K.E_ENC_STEP])
        return step * np.floor(q / step + 0.5) if step > 0.0 else q      # the kernel's _quant

    @property
    def link_encoder_log(self) -> np.ndarray:
        """(:data:`LINK_LOG_ROWS`, 4): the link angles (rad) the link encoders read every
        :data:`LINK_LOG_DT_S` over the end of the last :meth:`run_interval`, the last row at its
        end (a copy).  NaN rows are readings the log does not hold: before the first interval,
        after :meth:`reset` or :meth:`restore` (the log was of another state), beyond an
        interval's start, and after a diverged one.  Needs :attr:`link_encoders_on`.

        Raises
        ------
        ValueError
            On a traditional drive without ``effects.secondary_link_encoders``."""
        self._require_link_encoders("link_encoder_log")
        return self._link_log.copy()

    def _require_link_encoders(self, what: str) -> None:
        """Refuse ``what`` on a plant without link encoders (:attr:`link_encoders_on`)."""
        if not self.link_encoders_on:
            raise ValueError(f"{what} needs link encoders: the dual drive, or effects.secondary_link_encoders = "
                             "True on the traditional drive (it is False here)")

    def write_measured(self, state: np.ndarray, link_gain: float = 0.0,
                       model: "PassSimulator | None" = None, link_source: str = "observer", *,
                       link_window_ms: int = 0, link_speed_gain: float = 0.0,
                       model_log: np.ndarray | None = None) -> None:
        """Write what the cell's CNC knows of this plant's drives into ``state``, a digital
        twin's state vector of the same layout: the controller's own states (speed- and
        link-loop integrators, the motor- and link-angle observers, the current loops' torques)
        and the primary motors' angles and speeds as the resolver observers estimate them (the
        true values where the sensors are ideal).  The links and the loader motors stay the
        twin's own.  A version of this method that also wrote the link encoders' estimates
        into the link states made the dual drive's next-interval predictions worse (21.6 %
        rms error against 12.5 % without, realistic task, ``python -m eval.predictability``):
        one encoder count moves the tool by about half of that task's delta_ADM.

        ``link_gain`` in [0, 1] moves the link angles that fraction toward :meth:`link_estimate`
        (interpreted with ``model``'s gear parameters; it needs :attr:`load_observer_on`), and
        leaves the link speeds the twin's own: on the traditional realistic task the estimate's
        speed, the rotor's less the wind-up's rate, errs by more than the link speed's own spread
        (2.6 against 1.4 mm/s at the tool), while its angle errs by about half the twin's
        (11.4 against 20.3 um rms; 40 Hz observers, staircase seed 1).

        ``link_source="encoder"`` moves them toward :meth:`link_encoder_reading` instead, the
        link encoders' angles (it needs :attr:`link_encoders_on`): they measure the links
        whatever the gear's stiffness, which the load observer's estimate assumes.

        ``link_window_ms`` > 0 (with ``link_source="encoder"``, an integer up to
        :data:`MAX_LINK_WINDOW_MS`) fits a
        line to the encoders' reading less the twin's own link angles over the last
        ``link_window_ms`` of the interval (:attr:`link_encoder_log` against ``model_log``, the
        twin's true link angles at the same times, ``advance(link_log=...)``): the link angles
        move ``link_gain`` of the line's value at the end, and the link speeds
        ``link_speed_gain`` (in [0, 1]) of its slope.  The twin's trajectory carries the links'
        ringing, which a difference of readings cannot follow, so that what is left to fit is
        the slow drift between model and plant; fitting many readings also averages the
        encoder's quantisation.  On the traditional realistic task with the optional encoders,
        only the column's speed moves the next interval's peak (the one joint that moves the
        tool normal to the path), and a 30 ms window at gains 0.6 and 0.6 predicts it as well
        as the true link speeds do (``python -m eval.predictability --link-encoders``).  Where
        the log lacks a reading of the window (an interval shorter than it, the pass's first),
        the last reading is used instead, for the angles only."""
        if not isinstance(state, np.ndarray) or state.shape != self.state.shape:
            raise ValueError(f"write_measured needs a state vector of shape {self.state.shape}")
        link_gain = check_number("link_gain", link_gain, 0.0, 1.0)
        link_source = check_choice("link_source", link_source, LINK_SOURCES)
        if link_gain > 0.0 and link_source == "encoder":
            self._require_link_encoders(f"link_gain = {link_gain:g} with link_source='encoder'")
        elif link_gain > 0.0 and not self.load_observer_on:
            raise ValueError(f"link_gain = {link_gain:g} needs the CNC's load-torque observer "
                             "(effects.load_observer_hz > 0, traditional drive with a resolver)")
        window, link_speed_gain = check_link_fit(link_window_ms, link_speed_gain, link_gain, link_source)
        rows = int(round(window * 1e-3 / LINK_LOG_DT_S)) + 1      # the window's readings, both ends
        if window > 0 and not (isinstance(model_log, np.ndarray) and model_log.ndim == 2
                               and model_log.shape[0] >= rows and model_log.shape[1] == K.N_JOINTS):
            raise ValueError(f"link_window_ms = {window} needs model_log, the twin's link angles over the "
                             f"window: an array of shape (>= {rows}, {K.N_JOINTS}), got {np.shape(model_log)}")
        st, motor_obs = self.state, self._resolver_on
        for j in range(K.N_JOINTS):
            b = K.S_JOINT0 + j * K.S_JSTRIDE
            for f in CONTROLLER_FIELDS:
                state[b + f] = st[b + f]
            state[b + K.J_THP] = st[b + (K.J_THE if motor_obs else K.J_THP)]
            state[b + K.J_OMP] = st[b + (K.J_OME if motor_obs else K.J_OMP)]
        if link_gain > 0.0:
            bq = K.S_JOINT0 + np.arange(K.N_JOINTS) * K.S_JSTRIDE + K.J_Q
            fit = _log_line(self._link_log[-rows:], model_log[-rows:]) if window > 0 else None
            if fit is not None:
                offset, slope = fit
                state[bq] += link_gain * offset
                state[bq + (K.J_QD - K.J_Q)] += link_speed_gain * slope
            else:
                # the angle only: the estimate's speed (rotor speed less the wind-up rate) is noisier
                # than the twin's own (traditional drive, realistic task, docstring)
                q = self.link_encoder_reading() if link_source == "encoder" else self.link_estimate(model)[0]
                state[bq] += link_gain * (q - state[bq])

    @property
    def feed_zv_half_s(self) -> float:
        """The ZV shaper's delay, half the mode's damped period (s; 0: no shaper)."""
        return float(self.eff[K.E_ZV_HALF])

    @property
    def feed_ramp_s(self) -> float:
        """The interpolator's ramp time for a change of the commanded feed (s; 0: none)."""
        return float(self.eff[K.E_RAMP_T])

    @property
    def force_scale(self) -> float:
        """Multiplier on the cutting-force coefficients (1 = the parameter set's material)."""
        return self._force_scale

    def set_force_scale(self, scale: float) -> None:
        """Scale the cutting-force coefficients (material coefficient k_f of eq. 2, or every
        coefficient of the mechanistic model) by ``scale`` relative to the parameter set: what an
        online estimate of the material changes in a digital twin.  ``scale`` in (0, 100]."""
        scale = check_number("force scale", scale, 0.0, 100.0, lo_open=True)
        base = getattr(self, "_ftab_base", None)
        if base is None:
            self._ftab_base, self._kf_base, self._rtab_base = self.ftab, float(self.fp[K.F_KF]), self.rtab
            base = self.ftab
        self.fp[K.F_KF] = self._kf_base * scale
        if int(self.fp[K.F_MODEL]) == K.MODEL_MECHANISTIC:
            self.ftab = _scaled(base, scale, K.T_CX)     # T_SHAPE is geometry
            self._ftab_means = self.ftab.mean(axis=1)
            self.rtab = _scaled(self._rtab_base, scale, K.RT_X)
        self._force_scale = scale

    @staticmethod
    def new_stats() -> np.ndarray:
        """An empty statistics vector for :meth:`advance` (sums 0, extrema at their identities)."""
        s = np.zeros(K.STATS_SIZE)
        s[K.ST_MIN_DY] = np.inf
        s[K.ST_MAX_DY] = -np.inf
        return s

    @property
    def s_mm(self) -> float:
        return self.state[K.S_S] * 1e3

    @property
    def time_s(self) -> float:
        return self.state[K.S_T]

    def advance(self, n_steps: int, feed_tab: np.ndarray, *, stats: np.ndarray | None = None,
                record: np.ndarray | None = None, rec_pos: int = 0,
                s_end_mm: float | None = None, record_n: int | None = None,
                link_log: np.ndarray | None = None, link_log_read: bool = False) -> tuple[int, int, int]:
        """Advance up to ``n_steps``; returns ``(status, steps_done, records_written_until)``.

        ``record`` rows are means over ``record_n`` steps (default ``rec_n``, the
        ``sim.record_dt_s`` window).  ``link_log``, a float array of shape (rows, 4), receives
        the link angles (rad) every :data:`LINK_LOG_DT_S` over the last rows of the
        ``n_steps``, its last row at the end: as the link encoders read them
        (``link_log_read``, which needs :attr:`link_encoders_on`) or the true ones; rows the
        run does not reach are left as they were.

        Raises
        ------
        SimulationDivergedError
            If the integration blew up.
        """
        stats = self.stats if stats is None else stats
        out = np.zeros((0, K.REC_SIZE)) if record is None else record
        rec_n = (self.rec_n if record_n is None else int(record_n)) if record is not None else 0
        s_end = (self.length_mm if s_end_mm is None else s_end_mm) * 1e-3
        if link_log is None:
            link_log = self._no_log
        elif not (isinstance(link_log, np.ndarray) and link_log.dtype == np.float64 and link_log.ndim == 2
                  and link_log.shape[1] == K.N_JOINTS and link_log.flags.c_contiguous):
            raise ValueError(f"link_log must be a C-contiguous float64 array of shape (rows, {K.N_JOINTS}), got "
                             f"{getattr(link_log, 'dtype', type(link_log).__name__)} {np.shape(link_log)}")
        if link_log_read:
            self._require_link_encoders("link_log_read")
        status, done, pos = K.run(self.state, int(n_steps), self.dt, self.dp, self.fp, self.eff,
                                  *self._nodes, self.wp_tab, self.wp_ds, feed_tab, FEED_TABLE_STEP_M,
                                  self.ftab, self.tab_dh, self.ftab.shape[1], self.rtab, self.rng, s_end, stats, out,
                                  rec_n, rec_pos, link_log, self._llog_every, bool(link_log_read))
        if status == K.STATUS_DIVERGED:
            raise SimulationDivergedError(
                f"simulation diverged at t = {self.state[K.S_T]:.4f} s, x = {self.s_mm:.2f} mm "
                f"({self.drive} drive, dt = {self.dt:g} s): |deviation| exceeded "
                f"{self.eff[K.E_DIVERGE] * 1e3:g} mm, a joint error exceeded {self.eff[K.E_DIVERGE_Q]:g} rad, "
                f"or a value became non-finite; reduce sim.dt_s or check the gains "
                f"(millenv.sim.linear.LinearModel.closed_loop_poles)")
        return status, done, pos

    def run_interval(self, n_steps: int, feed_mm_s: float) -> IntervalStats:
        """Advance one control interval of ``n_steps`` steps at a constant commanded feed.

        The interval's statistics are also folded into the pass's (:attr:`pass_stats`).  A
        divergence does not raise: the interval ends there with ``diverged`` True and its
        statistics cover the steps before the blow-up (all finite), so an RL run survives it.

        Parameters
        ----------
        n_steps : int
            Integration steps (>= 1); the interval ends early at the end of the pass.
        feed_mm_s : float
            Commanded path velocity, [0, 100] mm/s.

        Returns
        -------
        IntervalStats

        Raises
        ------
        ValueError
            For ``n_steps < 1`` or a feed outside [0, 100] mm/s (or not finite).
        """
        if not n_steps >= 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps!r}")
        if not 0.0 <= feed_mm_s <= FEED_RANGE_MM_S[1]:
            raise ValueError(f"feed_mm_s must lie in [0, {FEED_RANGE_MM_S[1]:g}] mm/s, got {feed_mm_s!r}")
        s0 = self.s_mm
        part = self.new_stats()
        self._iv_feed[0] = feed_mm_s * 1e-3
        log = self._link_log
        log.fill(np.nan)                            # rows the interval does not reach stay unknown
        try:
            # one record row of n_steps: the interval's means
            status, _, pos = self.advance(n_steps, self._iv_feed, stats=part, record=self._iv_rec,
                                          record_n=n_steps, link_log=log, link_log_read=log.shape[0] > 0)
            diverged = False
        except SimulationDivergedError:
            status, pos, diverged = K.STATUS_DIVERGED, 0, True   # the record row is incomplete
            log.fill(np.nan)                                     # ... and so is the log
        merge_stats(self.stats, part)
        if pos > 0:
            r = self._iv_rec[0]
            motor, link, torque = (joint_columns(r, c) for c in (K.RJ_MOTOR_ERR, K.RJ_LINK_ERR, K.RJ_TAU_M))
            power = float(r[K.R_POWER])
        else:
            motor = link = torque = np.full(4, np.nan)
            power = math.nan
        return IntervalStats(
            **_span_fields(part), s_start_mm=float(s0), s_end_mm=float(self.s_mm),
            finished=not diverged and (status == K.STATUS_END or self.s_mm >= self.length_mm),
            diverged=diverged, recorded=pos > 0, motor_error_rad=motor, link_error_rad=link,
            motor_torque_nm=torque, motor_torque_ratio=torque / self._rated, spindle_power_w=power)

    @property
    def pass_stats(self) -> SpanStats:
        """Statistics of the pass since :meth:`reset` (every :meth:`run_interval`, and every
        :meth:`advance` that used the default ``stats``)."""
        return SpanStats.from_stats(self.stats)

    @property
    def path_speed_mm_s(self) -> float:
        """Actual path speed (mm/s), after the CNC's path-acceleration limit."""
        return self.state[K.S_V] * 1e3

    def reach_m_at(self, s_mm: float) -> float:
        """Horizontal reach from the column axis to the tool (m) at path position ``s_mm`` (the
        path table's node at or before it; the last node beyond the table)."""
        reach = self.tables.reach
        k = min(int(s_mm / (self.tables.ds * 1e3)), len(reach) - 1)
        return float(reach[k])

    @property
    def rated_torque_nm(self) -> np.ndarray:
        """(4,) rated motor torques (N m), the scale of a motor-current reading."""
        return self._rated.copy()

    @property
    def integrator_torque_nm(self) -> np.ndarray:
        """(4,) the motor torque each velocity PI's integrator holds, ``K_v i_v / T_iv`` (N m).

        In a steady state (such as the equilibrium start of :meth:`reset`) it is the motor
        torque a current reading shows, without the proportional part's ripple; the first
        sensors observation of a pass, before any interval has been recorded, uses it.
        """
        dp = self.dp
        iv = self.state[[K.S_JOINT0 + j * K.S_JSTRIDE + K.J_IV for j in range(4)]]
        return iv * dp[:, K.D_KV] / dp[:, K.D_TIV]

    def run_pass(self, feed_mm_s, *, schedule_x_mm=None, record: bool = True,
                 max_time_s: float | None = None,
                 progress: Callable[[float], None] | None = None) -> PassResult:
        """Simulate the whole pass from the equilibrium start and return a :class:`PassResult`.

        Raises
        ------
        ValueError
            For a bad feed or schedule (:func:`feed_table`), ``max_time_s`` outside (0, 1e6] s,
            and before any step for a pass of more than ``MAX_PASS_STEPS`` steps or a record of
            more than ``MAX_RECORD_BYTES`` (:func:`check_pass_cost`).
        """
        return self._run_table(feed_table(feed_mm_s, self.length_mm, schedule_x_mm), record=record,
                               max_time_s=max_time_s, progress=progress)

    def _run_table(self, ftab: np.ndarray, *, record: bool = True, max_time_s: float | None = None,
                   progress: Callable[[float], None] | None = None) -> PassResult:
        """:meth:`run_pass` on a checked :func:`feed_table`."""
        record = check_choice("record", record, (True, False))
        if progress is not None and not callable(progress):
            raise ValueError(f"progress must be a callable f(fraction) or None, got {shown(progress)}")
        t_est = check_pass_cost(self.params, self.length_mm, ftab, record)
        t_max = t_est * 2 + 1.0 if max_time_s is None else check_number("max_time_s", max_time_s, 0.0, 1e6,
                                                                        lo_open=True)
        self.reset(ftab[0] * 1e3)
        n_total = int(t_max / self.dt) + 1
        chunk = self.rec_n * 20000
        recs = []
        done_total = 0
        while done_total < n_total:
            n = min(chunk, n_total - done_total)
            buf = np.zeros((n // self.rec_n + 1, K.REC_SIZE)) if record else None
            status, done, pos = self.advance(n, ftab, record=buf)
            done_total += done
            if record:
                recs.append(buf[:pos])
            if progress is not None:
                progress(min(self.s_mm / self.length_mm, 1.0))
            if status == K.STATUS_END:
                break
        rec = np.concatenate(recs) if record and recs else np.zeros((0, K.REC_SIZE))
        return self._result(rec, done_total)

    def _result(self, rec: np.ndarray, steps: int) -> PassResult:
        st = self.stats
        m = pass_metrics(st, width_mm=self.params.process.width_m * 1e3,
                         nominal_depth_mm=self.workpiece.mean_depth_mm(self.length_mm),
                         length_mm=min(self.s_mm, self.length_mm))
        jcols = lambda c: joint_columns(rec, c)     # noqa: E731
        return PassResult(
            drive=self.drive,
            time_s=rec[:, K.R_T].copy(), x_mm=rec[:, K.R_S] * 1e3, feed_mm_s=rec[:, K.R_V] * 1e3,
            deviation_um=rec[:, K.R_DY_MEAN] * 1e6, deviation_min_um=rec[:, K.R_DY_MIN] * 1e6,
            deviation_max_um=rec[:, K.R_DY_MAX] * 1e6, force_y_n=rec[:, K.R_FY].copy(),
            force_x_n=rec[:, K.R_FX].copy(), depth_mm=rec[:, K.R_DEPTH] * 1e3,
            cutter_deflection_um=rec[:, K.R_CUT] * 1e6, spindle_power_w=rec[:, K.R_POWER].copy(),
            chip_load_mm=chip_load_m(st[K.ST_INT_S] / max(st[K.ST_TIME], 1e-300) * 1e3, self.params) * 1e3,
            link_error_rad=jcols(K.RJ_LINK_ERR), motor_error_rad=jcols(K.RJ_MOTOR_ERR),
            gear_torque_nm=jcols(K.RJ_GEAR_P), loader_gear_torque_nm=jcols(K.RJ_GEAR_L),
            motor_torque_nm=jcols(K.RJ_TAU_M), loader_torque_nm=jcols(K.RJ_TAU_L),
            preload_nm=self.dp[:, K.D_PRE].copy(), steps=int(steps), **m)


def check_pass_cost(p: MillingParams, length_mm: float, ftab: np.ndarray, record: bool = True) -> float:
    """The expected duration (s) of a pass over ``length_mm`` at the commanded feeds ``ftab``
    (m/s, :func:`feed_table`), after refusing one of more than ``MAX_PASS_STEPS`` steps of
    ``sim.dt_s`` or, with ``record``, a record of more than ``MAX_RECORD_BYTES`` (rows of
    ``sim.record_dt_s``): a ValueError naming them, before any table is built or step taken."""
    lo = FEED_RANGE_MM_S[0] * 1e-3
    slowness = np.mean(1.0 / np.maximum(ftab, lo))          # s/m: 1 / the harmonic-mean feed
    t_est = length_mm * 1e-3 * slowness * 1.05 + 0.1
    dt = p.sim.dt_s
    steps = t_est / dt
    what = (f"a {length_mm:g} mm pass at a mean feed of {1e-3 / slowness:.3g} mm/s (length_mm, feed_mm_s) "
            f"lasts about {t_est:.3g} s")
    if steps > MAX_PASS_STEPS:
        raise ValueError(f"{what}: {steps:.3g} steps of sim.dt_s = {dt:g} s, more than {MAX_PASS_STEPS:.3g}; "
                         f"raise sim.dt_s or the feed, or shorten the pass")
    rec_n = max(1, int(round(p.sim.record_dt_s / dt)))
    nbytes = 2 * (steps / rec_n + 1) * K.REC_SIZE * 8       # the chunks and their concatenation
    if record and nbytes > MAX_RECORD_BYTES:
        raise ValueError(f"{what}: its record, a row per sim.record_dt_s = {p.sim.record_dt_s:g} s, would take "
                         f"{nbytes / 2**30:.3g} GiB, more than {MAX_RECORD_BYTES / 2**30:g} GiB; raise "
                         f"sim.record_dt_s, shorten the pass or pass record=False")
    return t_est


def simulate_pass(drive: str, feed_mm_s, depth_mm=None, *, length_mm: float = 200.0,
                  params: MillingParams | None = None, **options) -> PassResult:
    """Simulate one milling pass of the paper's experiment.

    Parameters
    ----------
    drive : {"traditional", "dual"}
        Drive structure of all four joints.
    feed_mm_s : float, array or callable
        Path velocity S: a number, an array sampled uniformly over ``[0, length_mm]`` (or at
        ``schedule_x_mm``, which must then cover the whole pass), or ``f(x_mm) -> S`` returning
        one number; each value in (0.1, 100] mm/s (``FEED_RANGE_MM_S``, the same for a number
        and for a schedule).
    depth_mm : float or Workpiece
        Rated radial depth h0 in (0, 6] mm, or a :class:`Workpiece` with a depth profile that
        covers ``[0, length_mm]`` (a longer one is fine).
    length_mm : float
        Path length in (0, 300] mm (paper: 200).
    params : MillingParams, optional
        Defaults to ``preset("paper")``.
    **options
        ``surface_mm`` (array or callable dh0 over x, added to h0), ``schedule_x_mm``,
        ``force_model``, ``admissible_deviation_um``, ``record`` (bool), ``start``
        ("steady" | "rest"), ``external_force`` (see :class:`PassSimulator`).

    Returns
    -------
    PassResult

    Raises
    ------
    ValueError
        For an input outside its range or of the wrong type (the message names it, its value
        and the range), and before any table is built for a pass too costly to run
        (:func:`check_pass_cost`: steps of ``sim.dt_s``, the record's memory;
        :func:`check_table_cost`); and when the steady start has no stable static equilibrium: in the paper preset the
        traditional drive's technological spring runs away above a critical feed that falls
        with the depth (about 40 mm/s at h0 = 0.5 mm, 35 at 1 mm, 32 at 1.5 mm, 23 at 6 mm at
        the start of the paper's path; the message gives it for the case at hand).
    SimulationDivergedError
        If the integration blows up later in the pass (e.g. a schedule that rises past the
        critical feed).
    """
    known = {"surface_mm", "schedule_x_mm", "force_model", "admissible_deviation_um", "record",
             "start", "external_force", "progress"}
    unknown = set(options) - known
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}; allowed: {sorted(known)}")
    length_mm = check_number("length_mm", length_mm, *LENGTH_RANGE_MM, lo_open=True)
    check_choice("drive", drive, DRIVES)
    p = preset("paper") if params is None else validate_params(params)
    # the feeds, and what the pass will cost, before any table is built
    ftab = feed_table(feed_mm_s, length_mm, options.get("schedule_x_mm"))
    record = check_choice("record", options.get("record", True), (True, False))
    check_pass_cost(p, length_mm, ftab, record)
    wp = make_workpiece(depth_mm, length_mm, options.get("surface_mm"))
    sim = PassSimulator(drive, wp, p, length_mm=length_mm, force_model=options.get("force_model"),
                        admissible_deviation_um=options.get("admissible_deviation_um", math.inf),
                        external_force=options.get("external_force"), start=options.get("start", "steady"))
    return sim._run_table(ftab, record=record, progress=options.get("progress"))


def make_workpiece(depth_mm, length_mm: float, surface_mm=None) -> Workpiece:
    """Build a :class:`Workpiece` from a rated depth and an optional surface deviation.

    A :class:`Workpiece` ``depth_mm`` is returned as is; it must cover ``[0, length_mm]``
    (``ValueError`` otherwise, naming the covered range; a longer profile is fine).
    """
    if isinstance(depth_mm, Workpiece):
        if surface_mm is not None:
            raise ValueError("surface_mm cannot be combined with a Workpiece depth_mm")
        x_end = float(depth_mm.x_mm[-1])
        if x_end < length_mm - COVER_TOL_MM:
            raise ValueError(f"workpiece (depth_mm) covers x_mm in [0, {x_end:g}] mm but the pass is "
                             f"{length_mm:g} mm long (length_mm); give a depth profile over the whole pass")
        return depth_mm
    if depth_mm is None:
        raise ValueError("depth_mm is required: a rated depth in (0, 6] mm or a Workpiece")
    h0 = check_number("depth_mm", depth_mm, *DEPTH_RANGE_MM, lo_open=True)
    if surface_mm is None:
        return Workpiece.flat(h0, length_mm)
    xs = np.linspace(0.0, length_mm, 2001)
    if callable(surface_mm):
        vals = [surface_mm(float(x)) for x in xs]
        bad = next((v for v in vals if np.ndim(v) != 0), None)
        if bad is not None:
            raise ValueError(f"surface_mm callable must return one number per x_mm, got shape {np.shape(bad)}")
        try:
            dh = as_float_array("surface_mm", vals, finite=False)
        except ValueError:
            raise ValueError(f"surface_mm callable must return numbers, got {shown(vals[0])} at x = 0") from None
    else:
        try:
            arr = as_float_array("surface_mm", surface_mm, ndim=None, finite=False)
        except ValueError:
            raise ValueError(f"surface_mm must be a 1-D array of numbers or a callable, "
                             f"got {shown(surface_mm)}") from None
        if arr.ndim != 1 or arr.size < 2:
            raise ValueError(f"surface_mm must be a 1-D array of >= 2 values over x, got shape {arr.shape}")
        dh = np.interp(xs, np.linspace(0.0, length_mm, arr.size), arr)
    if not np.all(np.isfinite(dh)):
        raise ValueError("surface_mm must be finite")
    return Workpiece(xs, h0 + dh)


def simulate_fixed_pose(drive: str, force_n=(0.0, 0.0, 0.0), *, x_mm: float = 100.0,
                        amplitude_n: float = 0.0, frequency_hz: float = 0.0, waveform: str = "sine",
                        duration_s: float = 1.0, params: MillingParams | None = None,
                        start: str = "steady") -> PassResult:
    """Hold the robot still at path position ``x_mm`` and load the tool with a test force.

    The load is ``force_n`` (world Fx, Fy, Fz) plus ``amplitude_n * sin(2 pi f t)`` on Fy
    (``waveform="square"``: Fy switches between +Fy and -Fy at ``frequency_hz``).  With
    ``start="steady"`` the robot starts in equilibrium with ``force_n``; with ``"rest"`` the
    load is applied as a step at t = 0.
    """
    wp = Workpiece.flat(0.0, 300.0)
    sim = PassSimulator(drive, wp, params, length_mm=max(x_mm, 1.0) + 1.0, start=start,
                        external_force={"force_n": force_n, "amplitude_n": amplitude_n,
                                        "frequency_hz": frequency_hz, "waveform": waveform})
    sim.reset(0.0, s0_mm=x_mm)
    duration_s = check_number("duration_s", duration_s, 0.0, 1e4, lo_open=True)
    n = int(round(duration_s / sim.dt))
    buf = np.zeros((n // sim.rec_n + 1, K.REC_SIZE))
    _, done, pos = sim.advance(n, np.array([0.0]), record=buf, s_end_mm=1e9)
    return sim._result(buf[:pos], done)
