"""Gymnasium environment for online feed (path-velocity) control of a robotic milling pass.

A thin adapter over :class:`millenv.sim.simulate.PassSimulator`: the environment maps actions to
a commanded path velocity, advances the simulator through one control interval, and turns the
simulator's full-rate interval statistics and decimated record into an observation, a reward,
a constraint cost and an ``info`` dict.  It contains no physics.
"""

from __future__ import annotations

import dataclasses
import math
from bisect import bisect_right
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import params as P
from ..params import MillingParams
from ..sim.simulate import (COVER_TOL_MM, FEED_RANGE_MM_S, IntervalStats, PassSimulator, check_table_cost,
                            check_workspace, feed_shaper)
from ..sim.feasibility import FeasibilityReport, probe_feasibility
from ..sim.interp import interp1
from ..sim.steady import SteadyDeviationMap
from ..sim.workpiece import Workpiece, random_profile
from ..validation import as_float_array, check_choice, check_int, check_keys, check_number, check_pair, shown
from .actions import ACTION_TYPES, ActionState, ActionType, MrrAction, action_type, held_quantity

__all__ = ["MillingFeedEnv", "FORCE_SCALE_N", "SLOG_X0_RAD", "slog", "DEFAULT_FEED_RANGE_MM_S", "PRESET_DEFAULTS",
           "FIDELITIES", "DR_DEFAULT_RANGES", "DR_LIMITS", "INTERFACE_KWARGS", "ACTION_MODES"]

#: default action range [S_min, S_max] (mm/s) per drive: wide enough for the 180 um constraint to bind
DEFAULT_FEED_RANGE_MM_S = {"traditional": (0.5, 8.0), "dual": (1.0, 30.0)}

#: defaults per (physics preset, drive): feed range (mm/s) and admissible deviation (um).
#: "realistic": the feed range ends at the chip-load limit (0.04 mm/tooth x 5 x 10 000 rpm =
#: 33.3 mm/s); edge forces dominate the chip at these loads, so the deviation depends little on
#: the feed, and the bounds are set where they bind on the grid S = 2..40 mm/s, h0 = 0.5..1.5 mm:
#: dual peaks 9-23 um against a finishing tolerance of 20 um; traditional peaks 260-410 um
#: against 350 um.
PRESET_DEFAULTS = {
    ("paper", "traditional"): {"feed": (0.5, 8.0), "admissible_um": 180.0},
    ("paper", "dual"): {"feed": (1.0, 30.0), "admissible_um": 180.0},
    ("realistic", "traditional"): {"feed": (0.5, 33.3), "admissible_um": 350.0},
    ("realistic", "dual"): {"feed": (1.0, 33.3), "admissible_um": 20.0},
}
PHYSICS = ("paper", "realistic")

#: integration step per fidelity (s); "fast" is validated against "reference" by eval.bench_env
FIDELITIES = {"reference": None, "fast": 2e-4}

#: domain-randomisation ranges: multiplicative scales, except ``reach_offset_m`` (additive, m)
DR_DEFAULT_RANGES = {
    "k_f_scale": (0.8, 1.2),
    "backlash_scale": (0.5, 1.5),
    "gear_stiffness_scale": (0.8, 1.2),
    "reach_offset_m": (-0.05, 0.05),
}
#: the physical limits of the domain-randomisation ranges (``_check_dr``).  The material
#: coefficient: aluminium alloys' specific cutting forces span about a factor 2 either way of a
#: nominal alloy (assumed, from tool makers' ISO N tables); at 10 x the paper's traditional drive
#: diverged in its first interval at S_min.  The play: from none (a preloaded gear) to 3 x a
#: Harmonic Drive's ~1 arcmin (a worn one).  The gear stiffness: a harmonic drive's torsional
#: stiffness rises by about 2-3 x from its low-torque K1 to its K3 region (makers' stiffness
#: curves), and the nominal lies between; at 0.3 x the traditional drive's start at S_max had
#: no static equilibrium on 1.5 mm stock (at S_min the deviation was 670 um, at 0.1 x 8 450 um).
#: The reach: +-0.2 m of fixture placement around the path's mid-point (each extreme must keep
#: the pass in the arm's workspace).
DR_LIMITS = {
    "k_f_scale": (0.5, 2.0),
    "backlash_scale": (0.0, 3.0),
    "gear_stiffness_scale": (0.5, 2.0),
    "reach_offset_m": (-0.2, 0.2),
}
#: reach offsets are rounded to this grid so the (Pinocchio) path tables are cached and reused
DR_REACH_GRID_M = 0.005

WORKPIECE_KINDS = ("flat", "step", "ramp", "random")
#: the action modes (``millenv.envs.actions``: one class per mode)
ACTION_MODES = tuple(ACTION_TYPES)
#: "mrr" mode: the feed is set for the deepest nominal cut over the interval's travel at S_max
#: plus this much (mm), so a depth rise is met by the lower feed before the tool reaches it
#: (assumed: the same 0.5 mm as the Oracle's ``lookahead_mm``)
MRR_LOOKAHEAD_MM = 0.5
OBSERVATION_MODES = ("privileged", "sensors")
#: kwargs that define a policy's interface (what it sees and how it acts), not the physics: a
#: trained policy must be evaluated with the values it was trained with
INTERFACE_KWARGS = ("action_mode", "max_feed_change", "mrr_depth_exponent", "mrr_feedforward", "mrr_max_feed_rise",
                    "mrr_lookahead_mm", "mrr_hold_on_change", "mrr_hold_settle_intervals", "feed_ramp_s",
                    "feed_zv_period_s", "feed_zv_damping", "observation_mode", "force_sensor",
                    "preview_points", "preview_spacing_mm", "control_interval_s", "feed_min_mm_s", "feed_max_mm_s")

#: ``workpiece="random"`` redraws an infeasible profile up to this many times, then raises
MAX_FEASIBLE_DRAWS = 20
#: shortest pass (mm): 1 um (the tables of the nominal stock are sampled at L / 2000)
MIN_LENGTH_MM = 1e-3
#: smallest delta_ADM (um): 1 nm, below the paper's smallest deviation (0.01 um); the deviation
#: and excess terms divide by it, and a denormal one made them inf / NaN
MIN_ADMISSIBLE_UM = 1e-3

_DEV_BOUND = 20.0      # deviation / delta_ADM
#: the force observations are F / FORCE_SCALE_N
FORCE_SCALE_N = 100.0
_FORCE_BOUND = 20.0
#: the encoder-error observations are slog(error, SLOG_X0_RAD) (see :func:`slog`)
SLOG_X0_RAD = 1e-9
_SLOG_BOUND = 12.0
_TORQUE_BOUND = 10.0   # motor torque / rated torque
_POWER_BOUND = 5.0     # spindle power / rating
_DEPTH_BOUND = 6.0     # mm (cutter diameter)


def slog(x: np.ndarray | float, x0: float = SLOG_X0_RAD) -> np.ndarray | float:
    """Signed log10 compression ``sign(x) log10(1 + |x|/x0)`` of the sensors observation's
    encoder errors."""
    return np.sign(x) * np.log10(1.0 + np.abs(x) / x0)


class MillingFeedEnv(gym.Env):
    r"""Adaptive feed control of a robotic up-milling pass (paper: "An Increase in Accuracy of
    Robotic Milling").

    The robot mills a straight pass of length ``length_mm`` (paper: 200 mm) along the lateral
    face of a plate.  Every control interval (default 50 ms) the agent sets the path velocity
    S (feed) for the next interval; the simulator integrates the robot, drive and milling
    dynamics through it.  The goal: finish the pass as fast as possible while the tool
    deviation normal to the path stays admissible, :math:`|\delta_T| \le \delta_{ADM}`
    (paper eq. 3; default 180 um).

    ## Action Space

    ``Box(-1, 1, (1,), float32)``.  One class per mode in :mod:`millenv.envs.actions`
    (``env.action_type``), shared with the feed policies and the shield:

    * ``action_mode="absolute"`` (default): ``S = S_min + (a + 1)/2 (S_max - S_min)``.
    * ``action_mode="relative"``: a feed-override change, as on a CNC override knob with a
      rate limit: ``S <- clip(S + a * max_feed_change * (S_max - S_min), S_min, S_max)``.
    * ``action_mode="mrr"``: a removal-rate override, as CAM feed optimisers schedule feeds
      from the stock model (constant volume per tooth): the policy changes the commanded
      removal rate ``Q <- Q (1 + a * max_feed_change)`` and the feed follows the nominal
      depth ahead, ``S = clip(Q / (B h_ahead), S_min, S_max)`` with ``h_ahead`` the largest
      nominal depth over the interval's travel at S_max plus ``MRR_LOOKAHEAD_MM`` (0.5 mm);
      Q is then reset to ``B h_ahead S`` (no wind-up at the feed limits).  A depth step thus
      changes S at once, and the policy corrects the rest.  Q starts at
      ``B h_ahead initial_feed``.  With ``mrr_depth_exponent`` γ ≠ 1 the held quantity is
      ``B h^γ S`` (h in mm) instead: γ = n2/n3 of eq. (2) (1.19/0.78 = 1.52 in the paper
      preset) holds the cutting force, as force-based feed optimisers do.  What holds the
      traditional drive's peak deviation is γ = 0.8-1.3 (h = 0.2-1.5 mm, measured at the start
      of the path): its deviation is a backlash offset plus compliance x force.

      Three options of the "mrr" mode's depth feed-forward (the interface of
      ``millenv/RoboticMilling-Traditional-MRR-v1``; the defaults are v0's):
      ``mrr_feedforward="iso_deviation"`` holds the nominal steady deviation
      (:class:`~millenv.sim.steady.SteadyDeviationMap` of ``base_params``, ``env.deviation_map``)
      instead of ``B h^γ S`` across a depth change; ``mrr_max_feed_rise`` limits the
      feed-forward's rise per interval (the target is kept, so the feed gets there over a few
      intervals) and then the depth ahead is taken over the travel at the fastest feed the next
      interval can reach instead of at S_max; ``mrr_lookahead_mm`` replaces the 0.5 mm added
      to that travel.  At action 0, over a 0.5 -> 1.0 mm rise at 2 mm/s, v0's deviation dips to
      0.90 of its steady value before the rise (the feed drops 0.9 mm early) and v1's to 0.96;
      over a 0.6 -> 0.3 mm drop at 4 mm/s v0 overshoots by 22 % and v1 by 9 %
      (``tests/test_feedforward.py``).  A fourth, ``mrr_hold_on_change``, counts a positive
      action as 0 during the feed-forward's transients (the depth ahead differs from the depth
      at the tool, or the rise limit caps the feed): the deviation just read says nothing about
      the stock the feed is set for, and policies that acted on it overshot where the transient
      ended.  ``mrr_hold_settle_intervals`` extends it to the interval(s) right after a
      transient and to the episode's first one(s).

    The commanded S is further limited inside the simulator by the CNC path-acceleration limit
    (``cell.max_path_accel_m_s2``, 0.5 m/s^2).  A feed change excites an acceleration
    transient of the tool deviation (on the dual drive tens of um for a 2 -> 7 mm/s step, over
    ~0.2 s), which the rate-limited relative mode tempers.  On the traditional drive a step of
    1.0 -> 1.45 mm/s at h = 0.9 mm rings the 13.4 Hz mode: the interval peak jumps to 190.9 um
    against 177.7 um steady, and decays over about 1 s; with ``feed_ramp_s`` = 0.0745 s (one
    period of the mode) it reaches 179.5 um, and with the ZV shaper ``feed_zv_period_s`` =
    0.0743 s, ``feed_zv_damping`` = 0.057 179.9 um, at the new feed after 37 ms
    (``tests/test_feed_ramp.py``).  Non-finite actions raise ``ValueError``;
    finite actions outside [-1, 1] are clipped to [-1, 1].

    ## Observation Space

    ``Box(low, high, (n,), float32)`` with finite bounds; every value is clipped to them.
    ``P = preview_points``.  Index ranges for ``observation_mode="privileged"``:

    ==========  ====================================================  ================
    index       observation                                           range
    ==========  ====================================================  ================
    0           commanded S / S_max                                   [0, 1]
    1           actual path speed / S_max (after the accel. limit)    [0, 1.5]
    2           progress s / L                                        [0, 1]
    3           nominal depth at the tool, h0 + dh0 (mm)              [0, 6]
    4 .. 3+P    nominal depth ahead at s + k*preview_spacing_mm (mm)  [0, 6]
    4+P         last interval: peak abs(delta_T) / delta_ADM          [0, 20]
    5+P         last interval: mean abs(delta_T) / delta_ADM          [0, 20]
    6+P         last interval: mean signed delta_T / delta_ADM        [-20, 20]
    7+P         last interval: fraction of time abs(delta_T) > ADM    [0, 1]
    8+P         last interval: mean cutting force F_Y / 100 N         [-20, 20]
    9+P         reach: column axis to tool, horizontal (m)            [0, 2]
    ==========  ====================================================  ================

    ``observation_mode="sensors"`` replaces indices 4+P .. 8+P (true delta_T and force) by what a
    real cell measures (interval means):

    ==============  ===================================================================  ===========
    index           observation                                                          range
    ==============  ===================================================================  ===========
    4+P .. 7+P      motor resolver error theta/N - q_ref per joint, slog (rad)           [-12, 12]
    8+P .. 11+P     link encoder error q - q_ref per joint, slog (rad); 0 on the          [-12, 12]
                    traditional drive (it has no link encoders)
    12+P .. 15+P    motor torque / rated torque per joint (motor-current proxy)          [-10, 10]
    16+P            spindle power / rating (``process.spindle_power_w``), the spindle    [0, 5]
                    drive's load reading (0 before the first interval)
    17+P            wrist force sensor F_Y / 100 N (only if ``force_sensor=True``)        [-20, 20]
    last            reach (m)                                                            [0, 2]
    ==============  ===================================================================  ===========

    ``slog(x) = sign(x) log10(1 + abs(x)/1e-9 rad)`` compresses errors spanning 1e-9..1e-2 rad.

    ## Rewards

    Per step, with the interval's path travel :math:`\Delta s` (counted up to L), its duration
    :math:`\Delta t`, the nominal stock removed in it :math:`\Delta V = B\int h\,ds`, the pass's
    stock :math:`V = B\int_0^L h\,ds`:

    .. math::

        r = w_{mrr}\frac{\Delta V}{V} - w_{time}\frac{\Delta t\,S_{max}}{L}
            - w_{violation}\,c_{dev} - w_{excess}\max(0, \frac{\max|\delta_T|}{\delta_{ADM}} - 1)
            - w_{overload}\,[\text{terminated by overload}] - w_{overload}\,[\text{diverged}]

    where :math:`c_{dev}` is the fraction of the interval with :math:`|\delta_T| > \delta_{ADM}`.
    Over a finished admissible pass of duration T the return is
    :math:`w_{mrr} - w_{time} T S_{max}/L`: strictly higher for a faster pass, whatever the
    discount (no term is a constant in disguise: :math:`\sum Q\Delta t = V` alone would teach
    nothing, it is the time term that rewards speed).  A pass at S_max with no violation earns
    :math:`w_{mrr} - w_{time}`.  The terms are in ``info`` as ``reward_mrr``, ``reward_time``,
    ``reward_violation``, ``reward_excess``, ``reward_overload``, ``reward_diverged``.  In an
    interval where the simulation diverged (see Episode End) the other terms cover its steps
    before the blow-up, and ``reward_diverged = -w_overload`` is added (the same penalty as a
    gross overload; the two never both apply).

    ## Cost (constraint)

    ``info["cost"]`` is the sum of its components, each for the last interval:

    * ``cost_deviation``: fraction of the interval with abs(delta_T) > delta_ADM (in [0, 1];
      full-rate, from the simulator's statistics);
    * ``cost_overload``: 1 when a motor's torque demand exceeded its peak torque, else 0;
    * ``cost_chip_load``: fraction of the interval with the feed per tooth above the cutter's
      limit (``cutter.max_chip_load_m``, 0.04 mm: S > 33.3 mm/s);
    * ``cost_spindle_power``: fraction above the spindle rating (``process.spindle_power_w``);
    * ``cost_tool_overload``: fraction with the cutting force above the cutter's bending limit
      (``millenv.sim.cutting.cutter_overload_force_n``, 700 N: a fatigue limit);
    * ``cost_diverged``: 1 in the interval where the simulation diverged, else 0.

    All but ``cost_deviation`` and ``cost_overload`` are 0 throughout the paper preset's default
    operating range.  Σ cost_deviation · Δt is the episode's violation time.
    :class:`millenv.envs.wrappers.SafetyGymnasiumWrapper` returns Safety-Gymnasium's 6-tuple
    ``(obs, reward, cost, terminated, truncated, info)``.

    ## Starting State

    The tool is in the cut at path position 0 in static equilibrium, moving at
    ``initial_feed_mm_s`` (default S_min), as in the paper's experiment.  With
    ``domain_randomization`` the material coefficient, backlash, gear stiffness and reach are
    drawn per episode from ``self.np_random``; with ``workpiece="random"`` so is the stock.

    ``reset`` raises ``ValueError`` when that start has no stable static equilibrium: the
    deviation deepens the cut and eq. (2)'s force grows faster than the depth, so on the
    traditional drive of the paper preset the technological spring runs away above a critical
    feed (about 40 mm/s at h0 = 0.5 mm, 32 mm/s at 1.5 mm; the message gives it).  Only an
    ``initial_feed_mm_s`` that high meets it (lower with a deeper start or a k_f raised by
    domain randomisation); the env is then not ready until a successful ``reset``.

    **Feasibility.**  With ``check_feasibility=True`` (default) ``reset`` probes, on the episode's
    plant, whether the workpiece can be cut with ``|delta_T| <= delta_ADM`` at S_min, the last
    resort of any feed controller (:func:`millenv.sim.feasibility.probe_feasibility`: short
    steady cuts at S_min at each eighth of the pass's deepest point and at its shallowest
    point, cached per depth and position; tens of ms for a new workpiece, nothing for a repeated
    one).  ``info["feasible"]`` (bool; None unchecked), ``info["feasibility_peak_um"]`` and
    ``info["feasibility_depth_mm"]`` report it, and ``env.feasibility`` holds the report.  An
    infeasible ``"random"`` draw is redrawn (up to ``MAX_FEASIBLE_DRAWS`` = 20 times, then a
    warning, or with ``require_feasible=True`` a ``ValueError``); an infeasible user workpiece
    with ``require_feasible=True`` gets a ``ValueError`` naming the depth and the deviation at
    S_min.  The probe is a steady-cut bound: it does not see the transient of a depth step, nor a
    long pass's rarest noise peaks (on the realistic dual drive, whose deviation is dithered by
    the link encoder's count, a full pass at S_min peaks up to 1.7x the probe's value; the
    realistic task sets delta_ADM above that, see ``millenv.envs.REALISTIC_TASKS``).

    ## Episode End

    * ``terminated``: the tool reached the end of the pass (s >= L); or, with
      ``terminate_on_overload=True``, a gross violation (peak abs(delta_T) >
      ``overload_factor`` * delta_ADM, a motor torque demand above its peak torque, or a tool
      overload force); or the simulation diverged in the interval (abs(delta_T) beyond
      ``sim.divergence_m``, a joint error beyond ``sim.divergence_rad``, or a non-finite
      value; e.g. the traditional drive's technological spring running away at a feed above
      its critical feed, about 40 mm/s at h0 = 0.5 mm): ``info["diverged"] = True``, penalty
      ``reward_diverged = -w_overload``, ``cost_diverged = 1``.  ``step`` never raises for a
      divergence, so an RL run survives a bad region of the action space.
    * ``truncated``: only by the time limit (``max_episode_steps`` of the registration).

    At the end (terminated) ``info`` has ``is_success`` (finished, no violation),
    ``cycle_time_s``, ``violation_time_s``, ``d_um``/``dd_max_um``/``peak_deviation_um``
    (paper eqs. 10-11 over the episode, full rate) and ``terminated_by`` (``"pass_end"``,
    ``"overload"`` or ``"diverged"``; after a divergence the statistics cover the steps before
    the blow-up and ``is_success`` is False).

    ## Info (every step)

    ``deviation_um`` (interval peak abs(delta_T)), ``deviation_mean_um``, ``feed_mm_s``
    (commanded), ``feed_actual_mm_s`` (mean actual), ``mrr_mm3_s`` (B h_nominal S, interval mean),
    ``x_mm``, ``depth_mm`` (nominal at the tool), ``time_s``, ``force_y_n``, ``spindle_power_w``
    (interval mean), ``cost``,
    ``cost_deviation``, ``cost_overload``, ``cost_chip_load``, ``cost_spindle_power``,
    ``cost_tool_overload``, ``cost_diverged``, ``diverged`` (bool), ``interval_s``, ``reward_*``,
    and the episode's ``domain``, ``feasible``, ``feasibility_peak_um``, ``feasibility_depth_mm``.
    ``reset``'s ``info`` has the same keys with the same types (0 / False for the interval's
    statistics, costs and reward terms: no interval has run), so a vector env's autoreset never
    hides a key; the terminal step adds the episode keys listed under Episode End.

    ## Arguments

    Parameters
    ----------
    drive : {"traditional", "dual"}
        Drive structure (paper: one motor per joint, or the precision dual-motor drive).
    feed_min_mm_s, feed_max_mm_s : float, optional
        Action range [S_min, S_max] in mm/s, within [0.1, 100]; defaults per physics preset and
        drive (``PRESET_DEFAULTS``: paper traditional 0.5-8, dual 1-30; realistic 0.5-33.3 and
        1-33.3, up to the chip-load limit).
    action_mode : {"absolute", "relative", "mrr"}
    max_feed_change : float
        Relative mode: largest change of S per step, as a fraction of S_max - S_min; mrr mode:
        largest relative change of Q per step; (0, 1].
    mrr_depth_exponent : float
        mrr mode: exponent γ of the depth in the held quantity ``B h^γ S``, [0, 3] (default 1:
        the removal rate).
    mrr_feedforward : {"removal_rate", "iso_deviation"}
        mrr mode: what a change of the depth ahead holds (``"iso_deviation"`` needs γ = 1).
    mrr_max_feed_rise : float, optional
        mrr mode: largest factor by which the depth feed-forward raises the feed per interval,
        (1, 100]; None (default): unlimited.
    mrr_lookahead_mm : float
        mrr mode: distance added to the next interval's travel over which the deepest nominal
        depth sets the feed, [0, 50] mm (default ``MRR_LOOKAHEAD_MM``, 0.5).
    mrr_hold_on_change : float, optional
        mrr mode: while the depth ahead differs from the nominal depth at the tool by more than
        this fraction, or the rise limit caps the feed, a positive action counts as 0 (see
        :class:`~millenv.envs.actions.MrrAction`), (0, 10]; None (default): no hold.
    mrr_hold_settle_intervals : int
        mrr mode with ``mrr_hold_on_change``: the hold also covers this many intervals after a
        transient (an interval the hold held, or through which the nominal depth at the tool
        moved by more than ``mrr_hold_on_change``), and the first ones of the episode (before
        any reading), [0, 100] (default 0: the hold alone).  The interval after a transient
        reads a deviation cut during it (or across two depths); the first one reads nothing
        (zeros).  Traced on held-out work, policies
        answered both with a full positive action, and the start at S_min on deep stock then
        overshot delta_ADM for 0.3 s (a third of the shipped policy's held-out violation time).
    feed_ramp_s : float
        The CNC interpolator's ramp for each new commanded feed, [0, 1] s (``PassSimulator``'s
        ``feed_ramp_s``): the path speed runs linearly from where it is to the new feed over this
        time.  0 (default): it follows at the path-acceleration limit, a near step.  One period
        of the structure's dominant mode does not excite it (a ramp input shaper; 1/13.4 Hz =
        0.0745 s for the traditional drive of the paper preset,
        ``LinearModel("traditional").dominant_mode_hz()``); the "mrr" mode then sets the feed
        for the depth over the travel during the ramp too.
    feed_zv_period_s, feed_zv_damping : float
        A zero-vibration input shaper on the commanded feed instead of the ramp (``PassSimulator``'s
        kwargs): undamped period [0, 1] s (0: off) and damping ratio [0, 1) of the mode it
        cancels; the new feed is reached half a damped period after the command (traditional
        drive, paper preset: ``LinearModel("traditional").dominant_mode()`` = 0.0743 s, 0.057,
        so 37 ms, against the ramp's 74.5 ms).
    initial_feed_mm_s : float, optional
        Feed at the start of the episode, in [S_min, S_max]; default S_min.
    observation_mode : {"privileged", "sensors"}
    force_sensor : bool
        Sensors mode: include a wrist force sensor's F_Y.
    preview_points : int
        Depth preview points ahead of the tool, [0, 20].
    preview_spacing_mm : float
        Spacing of the preview points, (0, 50] mm.
    control_interval_s : float
        Control interval, [1 ms, 1 s].  Default 50 ms: about three position-loop time constants
        of the drives (K_p = 60 1/s: 17 ms) and 40 tooth periods (1.2 ms), so an interval's
        statistics are settled and the ripple averages out, while 0.1-0.4 mm of path at 2-8 mm/s
        keeps the agent ahead of a depth change (a 20 Hz adaptive-feed loop, as CNC
        adaptive-control units run).  A 200 mm pass is 500-8000 steps.
    length_mm : float
        Path length [0.001, 300] mm (paper 200).  Short lengths make fast tests.
    depth_mm : float
        Rated depth h0 (0, 6] mm (default 0.5, the paper's).
    depth_range_mm : (float, float), optional
        ``workpiece="random"``: the range of the stock's knot depths, and the profile is clipped
        to it (mm, ``0 < low <= high <= 6``); default ``h0 * (0.5, 2.5)``, clipped to [0, 6].
    workpiece : {"flat", "step", "ramp", "random"}, dict or Workpiece
        ``"flat"``: constant h0; ``"step"``: h0, jumping to 2 h0 at L/2; ``"ramp"``: h0 rising
        linearly to 3 h0 at L; ``"random"``: a random allowance profile (piecewise linear,
        ``depth_range_mm``) plus smooth surface deviations dh0 (+-0.1 mm), drawn per episode from
        ``self.np_random``; or a user profile ``{"x_mm": ..., "depth_mm": ...}`` (x from 0,
        depth in [0, 6] mm, covering ``[0, length_mm]``: ``ValueError`` naming the covered range
        otherwise; a longer profile is fine), whose arrays the env copies (read-only: a later
        change of the caller's arrays does not reach it).  Can be changed per episode by
        ``reset(options={"workpiece": ...})``.
    admissible_deviation_um : float, optional
        delta_ADM, [0.001, 1e4] um.  Default per preset and drive: 180 um under "paper" (the
        paper's); under "realistic" 20 um for the dual drive (a finishing tolerance: its
        deviation is then set by the link-encoder count and the cutter's bending, 9-23 um) and
        350 um for the traditional drive (its deviation, 260-410 um, is then set by edge forces
        pushing the tool out of the wall and barely depends on S).
    check_feasibility : bool
        Probe at every reset whether the workpiece can be cut admissibly at S_min (see Starting
        State); ``info["feasible"]``.
    require_feasible : bool
        An infeasible workpiece raises ``ValueError`` at ``reset`` (needs ``check_feasibility``).
    w_mrr, w_time, w_violation, w_excess, w_overload : float
        Reward weights, each in [0, 1e6] (defaults 1, 1, 1, 0.1, 100).
    terminate_on_overload : bool
    overload_factor : float
        Gross violation threshold as a multiple of delta_ADM, [1, 1000] (default 5).
    domain_randomization : bool or dict
        ``True`` uses ``DR_DEFAULT_RANGES``; a dict overrides some of its ranges
        (``{"k_f_scale": (lo, hi), ...}``).  Scales: the material (``k_f_scale``: the empirical
        k_f, or every mechanistic coefficient), backlash (play), gear stiffness; ``reach_offset_m`` adds to ``cell.reach_mid_m`` (rounded to 5 mm so path
        tables are cached).  The drawn values are in ``info["domain"]`` after reset.  Each range
        must lie in its physical limits, ``DR_LIMITS`` (``ValueError`` naming the key, the value
        and the limits): k_f_scale [0.5, 2], backlash_scale [0, 3], gear_stiffness_scale
        [0.5, 2], reach_offset_m [-0.2, 0.2] m (the reach's extremes must keep the pass in the
        arm's workspace).
    fidelity : {"fast", "reference"}, optional
        ``"reference"``: the parameter set's ``sim.dt_s`` (5e-5 s in the presets); ``"fast"``:
        ``sim.dt_s = 2e-4`` s, d within 1 % of the reference over the paper's grid (see
        ``python -m eval.bench_env``), about 4x the speed.  Default: ``"fast"`` for the paper
        preset, ``"reference"`` for the realistic one (its quantised, noisy sensors sampled at
        16 kHz make d depend on the step: +5 % at 1e-4 s, +13 % at 2e-4 s on the dual drive).
        A ``sim.dt_s`` of ``params`` other than the presets' 5e-5 s is the user's own step and
        is honoured: the default is then the fidelity of that step (``"fast"`` for 2e-4 s, else
        ``"reference"``, which integrates with it), and an explicit ``fidelity="fast"`` that
        would replace it raises ``ValueError``.
    physics : {"paper", "realistic"}
        Parameter preset when ``params`` is not given (``millenv.params.preset``).
    params : MillingParams, str or mapping, optional
        Base parameter set (default ``preset(physics)``); its ``name`` selects the defaults.  A
        preset name, a mapping of dotted-path overrides (``{"preset": "realistic",
        "joints.*.gear.backlash_rad": 0.0}``) or a ``dataclasses.asdict`` tree are resolved by
        :func:`millenv.envs.resolve_params` (JSON-friendly, so ``env.spec`` survives
        ``EnvSpec.to_json``).  Checked at construction: every leaf against its bounds and
        physical range (:func:`millenv.params.validate`), the cost of its cutting tables
        (:func:`millenv.sim.simulate.check_table_cost`) and the pass's workspace
        (:func:`millenv.sim.simulate.check_workspace`).
    render_mode : {"rgb_array", "human"}, optional

    ## Version History

    * v0: initial version (``physics="realistic"`` and the process-limit costs included;
      ``action_mode="mrr"`` added later, the default unchanged).  Later, without a version bump
      (results in the default operating range unchanged): a diverged simulation ends the episode
      (``info["diverged"]``, ``reward_diverged``, ``cost_diverged``) instead of raising
      ``SimulationDivergedError`` out of ``step``; ``reset`` raises a ``ValueError`` naming the
      critical feed for a start without equilibrium (was ``OverflowError``); a workpiece profile
      shorter than the pass is refused.  Then: the feasibility probe at reset
      (``info["feasible"]``, ``check_feasibility``, ``require_feasible``; random draws are
      feasible), ``depth_range_mm``, ``info["spindle_power_w"]``, and the sensors observation
      gained ``spindle_power`` (before the optional force sensor: a sensors-mode policy trained
      before this has one input fewer).  The realistic preset's cutter has 5 um runout.
      ``domain_randomization``'s ``k_f_scale`` scales the mechanistic coefficients too (before,
      it changed only the empirical k_f, so it had no effect under the realistic preset).
      The "mrr" mode's ``mrr_feedforward``, ``mrr_max_feed_rise`` and ``mrr_lookahead_mm``
      (defaults: v0's mapping, bit for bit).
    * ``millenv/RoboticMilling-Traditional-MRR-v1``: the MRR-v0 interface with the iso-deviation
      feed-forward, a rise limit of 1.25 per interval and a 0.1 mm lookahead.
    * ``millenv/RoboticMilling-Traditional-Realistic-v1``: the traditional realistic task on
      radial depths of 3-3.4 mm with delta_ADM = 500 um (v0: 2-3 mm, 400 um), where F_Y keeps
      the column's gear loaded at every feed of the range; on v0's depths it reverses inside the
      range and the column floats in its backlash gap (``millenv.envs.REALISTIC_TASKS``).
    * Later, without a version bump: the "mrr" mode's ``mrr_hold_on_change`` (default None:
      the earlier mapping, bit for bit).  Then the feed shapers ``feed_ramp_s`` and
      ``feed_zv_period_s`` / ``feed_zv_damping`` (default 0: the earlier dynamics, bit for bit)
      and ``mrr_hold_settle_intervals`` (default 0).
    * Later, without a version bump (results on valid input bit for bit): a kwarg or an action
      of any type fails with a ``ValueError`` naming it; a user workpiece's arrays are copied;
      the domain-randomisation ranges must lie in ``DR_LIMITS`` (k_f_scale and
      gear_stiffness_scale [0.5, 2], backlash_scale [0, 3]; they were [0.1, 10], [0.1, 10],
      [0, 10]); a ``sim.dt_s`` of ``params`` is honoured instead of being replaced by the fast
      fidelity's step.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, drive: str = "traditional", *, feed_min_mm_s: float | None = None,
                 feed_max_mm_s: float | None = None, action_mode: str = "absolute",
                 max_feed_change: float = 0.05, mrr_depth_exponent: float = 1.0,
                 mrr_feedforward: str = "removal_rate", mrr_max_feed_rise: float | None = None,
                 mrr_lookahead_mm: float = MRR_LOOKAHEAD_MM, mrr_hold_on_change: float | None = None,
                 mrr_hold_settle_intervals: int = 0, feed_ramp_s: float = 0.0,
                 feed_zv_period_s: float = 0.0, feed_zv_damping: float = 0.0,
                 initial_feed_mm_s: float | None = None,
                 observation_mode: str = "privileged", force_sensor: bool = True,
                 preview_points: int = 5, preview_spacing_mm: float = 1.0,
                 control_interval_s: float = 0.05, length_mm: float = 200.0, depth_mm: float = 0.5,
                 workpiece: str | Mapping | Workpiece = "flat", depth_range_mm: tuple[float, float] | None = None,
                 admissible_deviation_um: float | None = None, check_feasibility: bool = True,
                 require_feasible: bool = False,
                 w_mrr: float = 1.0, w_time: float = 1.0, w_violation: float = 1.0,
                 w_excess: float = 0.1, w_overload: float = 100.0,
                 terminate_on_overload: bool = False, overload_factor: float = 5.0,
                 domain_randomization: bool | Mapping = False, fidelity: str | None = None,
                 physics: str = "paper", params: MillingParams | str | Mapping | None = None,
                 render_mode: str | None = None):
        super().__init__()
        self.drive = check_choice("drive", drive, tuple(DEFAULT_FEED_RANGE_MM_S))
        self.physics = check_choice("physics", physics, PHYSICS)
        if params is not None and not isinstance(params, MillingParams):
            from . import resolve_params     # preset name, dotted overrides or an asdict tree
            params = resolve_params(params, self.physics)
        elif params is not None:             # a tree built by hand has not been through replace()
            P.validate(params)
        defaults = PRESET_DEFAULTS.get((params.name if params is not None else self.physics, drive),
                                       PRESET_DEFAULTS[("paper", drive)])
        lo_def, hi_def = defaults["feed"]
        flo, fhi = FEED_RANGE_MM_S
        self.feed_min = check_number("feed_min_mm_s", lo_def if feed_min_mm_s is None else feed_min_mm_s, flo, fhi)
        try:
            self.feed_max = check_number("feed_max_mm_s", hi_def if feed_max_mm_s is None else feed_max_mm_s,
                                         self.feed_min, fhi, lo_open=True)
        except ValueError as e:          # the lower end is feed_min_mm_s: say so (its default too)
            default = " (its default here)" if feed_max_mm_s is None else ""
            raise ValueError(f"{e}{default}: feed_max_mm_s must exceed feed_min_mm_s = {self.feed_min:g}") from None
        self.action_mode = check_choice("action_mode", action_mode, ACTION_MODES)
        self.max_feed_change = check_number("max_feed_change", max_feed_change, 0.0, 1.0, lo_open=True)
        self.mrr_depth_exponent = check_number("mrr_depth_exponent", mrr_depth_exponent, 0.0, 3.0)
        self.mrr_feedforward = check_choice("mrr_feedforward", mrr_feedforward, MrrAction.FEEDFORWARDS)
        self.mrr_max_feed_rise = None if mrr_max_feed_rise is None else check_number(
            "mrr_max_feed_rise", mrr_max_feed_rise, 1.0, 100.0, lo_open=True)
        self.mrr_lookahead_mm = check_number("mrr_lookahead_mm", mrr_lookahead_mm, 0.0, 50.0)
        self.mrr_hold_on_change = None if mrr_hold_on_change is None else check_number(
            "mrr_hold_on_change", mrr_hold_on_change, 0.0, 10.0, lo_open=True)
        check_int("mrr_hold_settle_intervals", mrr_hold_settle_intervals, 0, 100)
        if mrr_hold_settle_intervals and (self.mrr_hold_on_change is None or self.action_mode != "mrr"):
            raise ValueError(f"mrr_hold_settle_intervals = {mrr_hold_settle_intervals!r} extends the hold of "
                             f"mrr_hold_on_change (action_mode='mrr' only), which is off here")
        self.mrr_hold_settle_intervals = int(mrr_hold_settle_intervals)
        self._settle_left = 0
        self._hold_start = (False, math.nan)
        # the simulator's validator: a bad shaper fails here, not at the first reset
        self._shaper_delay_s = feed_shaper(feed_ramp_s, feed_zv_period_s, feed_zv_damping).delay_s
        self.feed_ramp_s, self.feed_zv_period_s, self.feed_zv_damping = (
            float(feed_ramp_s), float(feed_zv_period_s), float(feed_zv_damping))
        if self.mrr_feedforward == "iso_deviation" and self.mrr_depth_exponent != 1.0:
            raise ValueError(f"mrr_depth_exponent = {mrr_depth_exponent!r} has no effect with "
                             f"mrr_feedforward='iso_deviation' (which holds the steady deviation); leave it at 1")
        self.initial_feed = check_number("initial_feed_mm_s",
                                 self.feed_min if initial_feed_mm_s is None else initial_feed_mm_s,
                                 self.feed_min, self.feed_max)
        self.observation_mode = check_choice("observation_mode", observation_mode, OBSERVATION_MODES)
        self.force_sensor = check_choice("force_sensor", force_sensor, (True, False))
        self.preview_points = check_int("preview_points", preview_points, 0, 20)
        self.preview_spacing_mm = check_number("preview_spacing_mm", preview_spacing_mm, 0.0, 50.0, lo_open=True)
        self.control_interval_s = check_number("control_interval_s", control_interval_s, 1e-3, 1.0)
        # 1 um, not 0: the stock and preview tables sample the pass at L / 2000, which underflows
        # for a denormal length (5e-324 mm gave an OverflowError in step)
        self.length_mm = check_number("length_mm", length_mm, MIN_LENGTH_MM, 300.0)
        self.depth_mm = check_number("depth_mm", depth_mm, 0.0, 6.0, lo_open=True)
        self.depth_range_mm = None if depth_range_mm is None else check_pair(
            "depth_range_mm", depth_range_mm, 0.0, 6.0, lo_open=True, what="in mm")
        self.check_feasibility = check_choice("check_feasibility", check_feasibility, (True, False))
        self.require_feasible = check_choice("require_feasible", require_feasible, (True, False))
        if self.require_feasible and not self.check_feasibility:
            raise ValueError("require_feasible=True needs check_feasibility=True")
        self.admissible_um = check_number("admissible_deviation_um", defaults["admissible_um"]
                                  if admissible_deviation_um is None else admissible_deviation_um,
                                  MIN_ADMISSIBLE_UM, 1e4)
        self.w = {k: check_number(k, v, 0.0, 1e6) for k, v in
                  dict(w_mrr=w_mrr, w_time=w_time, w_violation=w_violation, w_excess=w_excess,
                       w_overload=w_overload).items()}
        self.terminate_on_overload = check_choice("terminate_on_overload", terminate_on_overload, (True, False))
        self.overload_factor = check_number("overload_factor", overload_factor, 1.0, 1000.0)
        self.dr_ranges = self._check_dr(domain_randomization)
        preset_name = params.name if params is not None else self.physics
        # the user's own step (the presets' is 5e-5 s): honoured, never silently replaced
        own_dt = params.sim.dt_s if params is not None and params.sim.dt_s != P.SimParams().dt_s else None
        if fidelity is None and own_dt is not None:
            fidelity = next((k for k, v in FIDELITIES.items() if v == own_dt), "reference")
        elif fidelity is None:      # "fast" is validated for the paper preset only (eval.bench_env)
            fidelity = "fast" if preset_name == "paper" else "reference"
        self.fidelity = check_choice("fidelity", fidelity, tuple(FIDELITIES))
        step = FIDELITIES[self.fidelity]
        if own_dt is not None and step is not None and step != own_dt:
            raise ValueError(f"fidelity={self.fidelity!r} would replace params' own sim.dt_s = {own_dt:g} s by "
                             f"{step:g} s: pass fidelity='reference' (or leave fidelity out) to integrate with "
                             f"params' step, or leave sim.dt_s out of params")
        base = P.preset(self.physics) if params is None else params
        if step is not None:
            base = P.replace(base, {"sim.dt_s": step})
        # what the episode's tables will cost, and the randomised plants' parameters and workspace
        # at the ranges' ends (each scale moves its own fields monotonically): refused here, not
        # at some reset
        check_table_cost(base)
        ends = [None] if self.dr_ranges is None else [
            {k: r[i] for k, r in self.dr_ranges.items()} for i in (0, 1)]
        for end, d in zip(("low", "high"), ends):
            try:
                q = base
                if d is not None:
                    d["reach_offset_m"] = round(d["reach_offset_m"] / DR_REACH_GRID_M) * DR_REACH_GRID_M
                    q = P.replace(base, self._dr_changes(base, d))
                check_workspace(q, self.length_mm * 1e-3 + 2e-3)
            except ValueError as e:
                if d is None:
                    raise
                draw = ", ".join(f"{k} = {v:g}" for k, v in d.items())
                raise ValueError(f"{e} (domain_randomization at its ranges' {end} ends: {draw})") from None
        self.base_params = base
        # "iso_deviation": the nominal steady map (what a controller knows), rows probed when needed
        self.deviation_map = (SteadyDeviationMap(self.drive, base, (self.feed_min, self.feed_max), self.length_mm)
                              if self.action_mode == "mrr" and self.mrr_feedforward == "iso_deviation" else None)
        self.render_mode = check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        self._workpiece_spec = self._check_workpiece(workpiece, "workpiece")

        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        low, high, self.obs_names = self._obs_layout()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._obs_low, self._obs_high = low.astype(np.float64), high.astype(np.float64)

        self._sim: PassSimulator | None = None
        self._sim_key: tuple | None = None
        self._feed, self._q = self.initial_feed, math.nan
        self._params = base
        self._actions = self._make_action_type(base)
        self._wp: Workpiece | None = None
        #: the last reset's :class:`~millenv.sim.feasibility.FeasibilityReport` (None if unchecked)
        self.feasibility: FeasibilityReport | None = None
        self._fig = None
        self._history: dict[str, list] = {}
        self._ready = False

    @property
    def workpiece(self) -> Workpiece | None:
        """The current episode's workpiece (depth profile), or None before the first reset."""
        return self._wp

    # ------------------------------------------------------------------ validation helpers
    @staticmethod
    def _check_dr(dr: bool | Mapping) -> dict | None:
        """The randomisation ranges of ``domain_randomization``: each a (low, high) pair inside
        its physical limits (``DR_LIMITS``), else a ValueError naming the key and the limits."""
        if dr is None or (isinstance(dr, (bool, np.bool_)) and not dr):
            return None
        if isinstance(dr, (bool, np.bool_)):
            return dict(DR_DEFAULT_RANGES)
        if not isinstance(dr, Mapping):
            raise ValueError(f"domain_randomization must be a bool or a dict with keys "
                             f"{sorted(DR_DEFAULT_RANGES)}, got {shown(dr)}")
        out = dict(DR_DEFAULT_RANGES)
        for k, v in check_keys("domain_randomization", dr, DR_DEFAULT_RANGES).items():
            out[k] = check_pair(f"domain_randomization[{k!r}]", v, *DR_LIMITS[k],
                                what=f"in its physical limits {list(DR_LIMITS[k])}")
        return out

    def _check_workpiece(self, wp: Any, name: str) -> str | Workpiece:
        if isinstance(wp, str):
            return check_choice(name, wp, WORKPIECE_KINDS)
        if isinstance(wp, Mapping):
            if set(wp) != {"x_mm", "depth_mm"}:
                raise ValueError(f"{name} as a dict must have exactly the keys 'x_mm' and 'depth_mm', "
                                 f"got {sorted(wp)}")
            try:                            # Workpiece copies the arrays: the caller's stay theirs
                wp = Workpiece(wp["x_mm"], wp["depth_mm"])
            except ValueError as e:
                raise ValueError(f"{name}: {e}") from None
        if isinstance(wp, Workpiece):
            x_end = float(wp.x_mm[-1])
            if x_end < self.length_mm - COVER_TOL_MM:     # the depth past x_end would be made up
                raise ValueError(f"{name} covers x_mm in [0, {x_end:g}] mm but the pass is {self.length_mm:g} mm "
                                 f"long (length_mm); give a profile over the whole pass (it may extend beyond it)")
            return wp
        raise ValueError(f"{name} must be one of {list(WORKPIECE_KINDS)}, a dict with 'x_mm' and "
                         f"'depth_mm', or a Workpiece; got {shown(wp)}")

    # ------------------------------------------------------------------ spaces
    def _obs_layout(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        rows: list[tuple[str, float, float]] = [
            ("feed_cmd", 0.0, 1.0), ("feed_actual", 0.0, 1.5), ("progress", 0.0, 1.0),
            ("depth_at_tool_mm", 0.0, _DEPTH_BOUND)]
        rows += [(f"depth_preview_{k + 1}_mm", 0.0, _DEPTH_BOUND) for k in range(self.preview_points)]
        if self.observation_mode == "privileged":
            rows += [("dev_peak", 0.0, _DEV_BOUND), ("dev_mean", 0.0, _DEV_BOUND),
                     ("dev_signed_mean", -_DEV_BOUND, _DEV_BOUND), ("violation_fraction", 0.0, 1.0),
                     ("force_y", -_FORCE_BOUND, _FORCE_BOUND)]
        else:
            rows += [(f"motor_error_{j}", -_SLOG_BOUND, _SLOG_BOUND) for j in range(4)]
            rows += [(f"link_error_{j}", -_SLOG_BOUND, _SLOG_BOUND) for j in range(4)]
            rows += [(f"motor_torque_{j}", -_TORQUE_BOUND, _TORQUE_BOUND) for j in range(4)]
            rows.append(("spindle_power", 0.0, _POWER_BOUND))
            if self.force_sensor:
                rows.append(("force_y", -_FORCE_BOUND, _FORCE_BOUND))
        rows.append(("reach_m", 0.0, 2.0))
        names = [r[0] for r in rows]
        return (np.array([r[1] for r in rows], np.float32), np.array([r[2] for r in rows], np.float32), names)

    # ------------------------------------------------------------------ episode set-up
    def _make_workpiece(self, spec: str | Workpiece) -> Workpiece:
        L, h0 = self.length_mm, self.depth_mm
        if isinstance(spec, Workpiece):
            return spec
        if spec == "flat":
            return Workpiece.flat(h0, L)
        if spec == "step":
            xs = np.array([0.0, 0.5 * L, 0.5 * L + min(1e-3, 0.25 * L), L])
            return Workpiece(xs, np.clip(np.array([h0, h0, 2 * h0, 2 * h0]), 0.0, 6.0))
        if spec == "ramp":
            return Workpiece(np.array([0.0, L]), np.clip(np.array([h0, 3 * h0]), 0.0, 6.0))
        # random allowance: piecewise linear knots + smooth surface deviations dh0
        clip = (0.0, 6.0) if self.depth_range_mm is None else self.depth_range_mm
        return random_profile(self.np_random, L, self._random_depth_range, clip_mm=clip)

    @property
    def _random_depth_range(self) -> tuple[float, float]:
        """Knot depths of ``workpiece="random"``: ``depth_range_mm``, else h0 * (0.5, 2.5) within 6 mm."""
        if self.depth_range_mm is not None:
            return self.depth_range_mm
        return 0.5 * self.depth_mm, min(2.5 * self.depth_mm, 6.0)

    def _feasible_workpiece(self, spec: Any, wp: Workpiece) -> tuple[Workpiece, FeasibilityReport | None]:
        """Probe ``wp`` at S_min on this episode's plant; redraw an infeasible random one."""
        if not self.check_feasibility:
            return wp, None
        probe = lambda w: probe_feasibility(self.drive, w, self._params, feed_mm_s=self.feed_min,   # noqa: E731
                                            admissible_um=self.admissible_um, length_mm=self.length_mm)
        rep = probe(wp)
        draws = 1
        while not rep.feasible and spec == "random" and draws < MAX_FEASIBLE_DRAWS:
            wp = self._make_workpiece(spec)
            rep, draws = probe(wp), draws + 1
        if not rep.feasible and (spec == "random" or self.require_feasible):
            what = (f"{MAX_FEASIBLE_DRAWS} random workpieces in a row were infeasible on this episode's plant "
                    f"(depth_range_mm = {self._random_depth_range}); "
                    f"the last one: " if spec == "random" else "")
            msg = (f"reset: {what}{rep.message()}.  Lower the depth or feed_min_mm_s, or raise "
                   f"admissible_deviation_um")
            if self.require_feasible:
                raise ValueError(msg)
            # a randomised plant may make every draw infeasible: say so, and let the episode run
            # (info["feasible"] is False) rather than kill a training run
            gym.logger.warn(msg)
        return wp, rep

    def _draw_params(self) -> tuple[MillingParams, dict]:
        if self.dr_ranges is None:
            return self.base_params, {}
        rng, r, p = self.np_random, self.dr_ranges, self.base_params
        d = {k: float(rng.uniform(*r[k])) for k in ("k_f_scale", "backlash_scale",
                                                     "gear_stiffness_scale", "reach_offset_m")}
        d["reach_offset_m"] = round(d["reach_offset_m"] / DR_REACH_GRID_M) * DR_REACH_GRID_M
        return P.replace(p, self._dr_changes(p, d)), d

    @staticmethod
    def _dr_changes(p: MillingParams, d: Mapping[str, float]) -> dict[str, Any]:
        """The :func:`~millenv.params.replace` changes of the domain draw ``d`` (one value per
        ``DR_DEFAULT_RANGES`` key, the reach offset on its grid) on ``p``."""
        # k_f_scale scales the material under either force model (empirical k_f, or every
        # mechanistic coefficient): the realistic preset is mechanistic
        changes: dict[str, Any] = {**P.force_scale_changes(p, d["k_f_scale"]),
                                   "cell.reach_mid_m": p.cell.reach_mid_m + d["reach_offset_m"]}
        for j, jp in enumerate(p.joints):
            changes[f"joints.{j}.gear.backlash_rad"] = jp.gear.backlash_rad * d["backlash_scale"]
            changes[f"joints.{j}.gear.stiffness_nm_per_rad"] = jp.gear.stiffness_nm_per_rad * d["gear_stiffness_scale"]
        return changes

    def _build_sim(self, params: MillingParams, wp: Workpiece) -> None:
        if self._sim is not None and self._sim.workpiece is wp and self._sim_key == params:
            return
        # The ripple table is cached on geometry only, so a randomised k_f costs no rebuild.
        self._sim = PassSimulator(self.drive, wp, params, length_mm=self.length_mm,
                                  admissible_deviation_um=self.admissible_um, **self.shaper_kwargs)
        self._sim_key = params
        self._n_interval = max(1, int(round(self.control_interval_s / self._sim.dt)))

    def _set_workpiece_tables(self, wp: Workpiece) -> None:
        xs = np.linspace(0.0, self.length_mm, max(2001, int(self.length_mm * 20) + 1))
        h = np.interp(xs, wp.x_mm, wp.depth_mm)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (h[1:] + h[:-1]) * np.diff(xs))])
        self._wp_x, self._wp_h = wp.x_mm, wp.depth_mm
        # the same as Python lists: the depth-ahead lookup of every step (see _depth_ahead)
        self._wp_xl, self._wp_hl = np.asarray(wp.x_mm, float).tolist(), np.asarray(wp.depth_mm, float).tolist()
        self._cum_x, self._cum_v = xs, cum
        self._cum_dx = xs[1] - xs[0]
        self._area_total = float(cum[-1])
        self._preview_off = self.preview_spacing_mm * np.arange(0, self.preview_points + 1)

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = {} if options is None else check_keys("reset options", options, ("workpiece",))
        if "workpiece" in options:
            self._workpiece_spec = self._check_workpiece(options["workpiece"], "options['workpiece']")
        self._ready = False              # until the new episode's start is set up (it may raise)
        spec = self._workpiece_spec
        if isinstance(spec, str) and spec != "random" and self._wp is not None \
                and getattr(self, "_wp_kind", None) == spec:
            wp = self._wp                      # deterministic profile: reuse (and its simulator)
        else:
            wp = self._make_workpiece(spec)
        self._params, self._domain = self._draw_params()
        wp, self.feasibility = self._feasible_workpiece(spec, wp)
        self._wp, self._wp_kind = wp, spec
        self._build_sim(self._params, wp)
        self._set_workpiece_tables(wp)
        sim = self._sim
        self._feed = self.initial_feed
        # the sensor-noise stream (realistic preset) is seeded from np_random: same seed, same episode
        try:
            sim.reset(self._feed, seed=int(self.np_random.integers(2**62)))
        except ValueError as e:        # no stable equilibrium to start from (the simulator says why)
            raise ValueError(f"reset: initial_feed_mm_s = {self._feed:g} mm/s cannot start this episode: "
                             f"{e}") from None
        self._width_mm = self._params.process.width_m * 1e3
        self._actions = self._make_action_type(self._params)
        # "mrr" mode's held quantity B h^gamma S (the removal rate in mm^3/s for gamma = 1), or the
        # steady deviation (um) with mrr_feedforward="iso_deviation"
        self._q = (self._actions.held_quantity(self._feed, self._depth_ahead()) if isinstance(self._actions, MrrAction)
                   else held_quantity(self._feed, self._width_mm, self._depth_ahead(), self.mrr_depth_exponent))
        # no reading yet: the first mrr_hold_settle_intervals intervals hold as after a transient
        self._settle_left = self.mrr_hold_settle_intervals
        self._last = {"peak": 0.0, "mean": 0.0, "signed": 0.0, "viol": 0.0, "fy": 0.0, "power": 0.0,
                      "motor": np.zeros(4), "link": np.zeros(4), "torque": np.zeros(4)}
        self._init_sensors_from_state()
        self._done = False
        self._ready = True
        self._history = {"x_mm": [0.0], "feed_mm_s": [self._feed], "dev_um": [np.nan],
                         "depth_mm": [float(np.interp(0.0, self._wp_x, self._wp_h))]}
        info = self._reset_info()
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def _episode_start_info(self) -> dict[str, Any]:
        """The episode's draw and feasibility (``domain``, ``feasible``, ``feasibility_*``):
        fixed at reset, repeated in every step's ``info`` so that all share one key set."""
        f = self.feasibility
        return {"domain": dict(self._domain), "feasible": None if f is None else f.feasible,
                "feasibility_peak_um": math.nan if f is None else float(f.peak_deviation_um),
                "feasibility_depth_mm": math.nan if f is None else float(f.depth_mm)}

    def _reset_info(self) -> dict[str, Any]:
        """The ``info`` of ``reset``: every key of a step's :meth:`_info`, with the same types.

        A vector env's autoreset hands the reset ``info`` where a step's was expected, so code
        reading ``info["cost"]`` must find it.  No interval has run yet: its statistics, costs
        and reward terms are 0 (False for ``diverged``), like the observation's readings; the
        state entries (position, time, feeds, depth at the tool) are the start's.
        """
        zero = ("deviation_um", "deviation_mean_um", "mrr_mm3_s", "force_y_n", "cost", "cost_deviation",
                "cost_overload", "cost_chip_load", "cost_spindle_power", "cost_tool_overload", "cost_diverged",
                "interval_s", "reward_mrr", "reward_time", "reward_violation", "reward_excess",
                "reward_overload", "reward_diverged")
        return {**dict.fromkeys(zero, 0.0),
                "feed_mm_s": float(self._feed), "feed_actual_mm_s": float(self._sim.path_speed_mm_s),
                "x_mm": 0.0, "depth_mm": float(self._history["depth_mm"][0]), "time_s": 0.0,
                "spindle_power_w": float(self._last["power"]), "diverged": False,
                **self._episode_start_info()}

    def _init_sensors_from_state(self) -> None:
        """Initial readings at the equilibrium start: a zero-length "interval" (force from
        one kernel step would move the state, so the first obs uses the static values)."""
        sim = self._sim
        self._last["torque"][:] = sim.integrator_torque_nm / sim.rated_torque_nm

    @staticmethod
    def check_action(action: Any) -> float:
        """The action as a float, or a ValueError naming ``action`` (the one check of ``step``'s
        action: any object, a wrong shape, a non-finite value)."""
        # any object: a ValueError naming the action, not NumPy's TypeError (a dict, a complex
        # number, an object) or a silently dropped imaginary part
        a = as_float_array("action", action, ndim=None, finite=False)
        if a.size != 1:
            raise ValueError(f"action must have shape (1,), got shape {a.shape}")
        a0 = float(a.reshape(-1)[0])
        if not math.isfinite(a0):
            raise ValueError(f"action must be finite, got {shown(action)}")
        return a0

    def _map_action(self, action: Any) -> float:
        a0 = self.check_action(action)
        if self.mrr_hold_settle_intervals:
            # the interval's own transient (the mapping holds it) starts the settle count at its
            # end; the mapping itself holds while the count runs (one state lookup for both)
            plain = self._action_state(settling=False)
            self._hold_start = (self._actions.holds(plain), plain.depth_tool_mm)
            feed, state = self._actions.to_feed(a0, dataclasses.replace(plain, settling=self._settle_left > 0))
            self._q = state.q
            return feed
        feed, self._q = self.feed_for_action(a0)
        return feed

    # ------------------------------------------------------------------ action mapping (public)
    @property
    def simulator(self) -> PassSimulator | None:
        """The episode's :class:`~millenv.sim.simulate.PassSimulator` (the plant), or None before
        the first reset.  For observers and digital twins: read it, snapshot it; stepping it
        directly bypasses the env's bookkeeping."""
        return self._sim

    #: the force observations (``force_y``) are F_Y / force_scale_n
    force_scale_n = FORCE_SCALE_N
    #: the encoder-error observations are ``slog(error, slog_x0_rad)``
    slog_x0_rad = SLOG_X0_RAD

    @property
    def shaper_kwargs(self) -> dict[str, float]:
        """The feed shaper's :class:`~millenv.sim.simulate.PassSimulator` kwargs (``feed_ramp_s``,
        ``feed_zv_period_s``, ``feed_zv_damping``): a digital twin of the plant builds with them."""
        return {"feed_ramp_s": self.feed_ramp_s, "feed_zv_period_s": self.feed_zv_period_s,
                "feed_zv_damping": self.feed_zv_damping}

    @property
    def spindle_power_scale_w(self) -> float:
        """The ``spindle_power`` observation is P / spindle_power_scale_w (the spindle's rating)."""
        return self._params.process.spindle_power_w

    @property
    def feed_mm_s(self) -> float:
        """The feed commanded for the current interval (mm/s)."""
        return self._feed

    @property
    def held_quantity(self) -> float:
        """"mrr" mode: the held quantity ``B h^gamma S`` (mm^3/s for gamma = 1)."""
        return self._q

    @property
    def action_type(self) -> ActionType:
        """The :class:`~millenv.envs.actions.ActionType` of ``action_mode`` (the episode's B for "mrr")."""
        return self._actions

    def _make_action_type(self, params: MillingParams) -> ActionType:
        return action_type(self.action_mode, self.feed_min, self.feed_max, self.max_feed_change,
                           width_mm=params.process.width_m * 1e3, depth_exponent=self.mrr_depth_exponent,
                           feedforward=self.mrr_feedforward, deviation_map=self.deviation_map,
                           max_feed_rise=self.mrr_max_feed_rise, hold_on_change=self.mrr_hold_on_change)

    def _action_state(self, s_mm: float | None = None, feed_mm_s: float | None = None,
                      q: float | None = None, settling: bool | None = None) -> ActionState:
        """The action mapping's state: the given values, else the env's current ones.  ``settling``
        (None): the settle count's, for the env's own current state; False for a prediction (any
        of ``s_mm``, ``feed_mm_s``, ``q`` given)."""
        ahead = tool = math.nan
        if self._actions.needs_depth:
            ahead, at_tool = self._depths(s_mm, feed_mm_s)
            if self.mrr_hold_on_change is not None:      # the hold compares the two
                tool = at_tool
        if settling is None:
            settling = self._settle_left > 0 and s_mm is None and feed_mm_s is None and q is None
        return ActionState(self._feed if feed_mm_s is None else float(feed_mm_s), self._q if q is None else float(q),
                           ahead, tool, settling)

    def feed_for_action(self, action: float, *, s_mm: float | None = None, feed_mm_s: float | None = None,
                        q: float | None = None) -> tuple[float, float]:
        """The feed (mm/s) an action commands, and the "mrr" mode's new held quantity; pure.

        Parameters
        ----------
        action : float
            Normalised action (clipped to [-1, 1]).
        s_mm, feed_mm_s, q : float, optional
            Path position, current commanded feed and held quantity to map from (a twin's
            prediction); default: the env's current ones.

        Returns
        -------
        (feed_mm_s, q)
        """
        action = float(action)
        at = self._actions
        if not at.needs_state:           # absolute: works before the first reset
            return at.to_feed(action, ActionState())[0], self._q
        if not self._ready and (s_mm is None or feed_mm_s is None or q is None):
            raise RuntimeError("call reset() before mapping a relative or mrr action")
        feed, state = at.to_feed(action, self._action_state(s_mm, feed_mm_s, q))
        return feed, state.q

    def action_for_feed(self, feed_mm_s: float) -> float:
        """The action in [-1, 1] whose feed is closest to ``feed_mm_s`` from the current state
        (the inverse of :meth:`feed_for_action`, saturated at the action's reach)."""
        feed_mm_s = float(feed_mm_s)
        at = self._actions
        return at.to_action(feed_mm_s, self._action_state() if at.needs_state else ActionState())

    def _depth_ahead(self, s_mm: float | None = None, feed_mm_s: float | None = None) -> float:
        """Largest nominal depth (mm, >= 0.01) over the next interval's travel plus
        ``mrr_lookahead_mm`` (and the travel during ``feed_ramp_s``) from ``s_mm`` (default: the
        tool): what the "mrr" action mode sets the feed for.  The travel is at S_max, or, with ``mrr_max_feed_rise``, at the fastest
        feed the next interval can reach from ``feed_mm_s`` (default: the current feed)."""
        return self._depths(s_mm, feed_mm_s)[0]

    def _depths(self, s_mm: float | None = None, feed_mm_s: float | None = None) -> tuple[float, float]:
        """(:meth:`_depth_ahead`, the nominal depth at ``s_mm`` itself), from one lookup."""
        x0 = self._sim.s_mm if s_mm is None else float(s_mm)
        at = self._actions
        reach = (at.reach_feed_mm_s(self._feed if feed_mm_s is None else float(feed_mm_s))
                 if isinstance(at, MrrAction) else self.feed_max)
        # a shaped feed reaches the new feed later (the ramp, or the ZV's half period): the travel
        # until then counts too
        x1 = x0 + reach * (self.control_interval_s + self._shaper_delay_s) + self.mrr_lookahead_mm
        # on Python lists, bit for bit np.interp / np.searchsorted (a third of a step's own cost)
        xs, hs = self._wp_xl, self._wp_hl
        h_tool = interp1(x0, xs, hs)
        h = max(h_tool, interp1(x1, xs, hs))
        i0, i1 = bisect_right(xs, x0), bisect_right(xs, x1)
        if i1 > i0:
            h = max(h, max(hs[i0:i1]))
        return max(h, 0.01), h_tool

    def step(self, action):
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("episode is over: call reset()")
        self._feed = feed = self._map_action(action)
        iv = self._simulate(feed)
        if self.mrr_hold_settle_intervals:
            self._count_settle()
        terminated, term_overload = self._is_terminated(iv)
        dv, frac_v = self._stock_removed(iv)
        terms = self._rewards(iv, frac_v, term_overload)
        reward = float(sum(terms.values()))
        obs = self._obs()
        info = self._info(iv, feed, dv, terms)
        if terminated:
            self._done = True
            info.update(self._episode_info(iv, term_overload))
        self._log(iv, feed)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, False, info

    # ------------------------------------------------------------------ step parts
    def _count_settle(self) -> None:
        """After an interval: restart the settle count if it was a transient (the mapping held
        it) or the depth at the tool moved through it by more than the hold's fraction (its
        reading mixes two cuts), else count down."""
        held, h0 = self._hold_start
        h1 = interp1(self._sim.s_mm, self._wp_xl, self._wp_hl)
        moved = abs(h1 - h0) > self.mrr_hold_on_change * max(h1, h0)
        n = self.mrr_hold_settle_intervals
        self._settle_left = n if (held or moved) else max(0, self._settle_left - 1)

    def _simulate(self, feed: float) -> IntervalStats:
        """Advance one control interval at ``feed`` and update the readings the next observation
        shows.  A divergence ends the interval (``iv.diverged``) instead of killing the RL run."""
        iv = self._sim.run_interval(self._n_interval, feed)
        adm = self.admissible_um * 1e-6
        lst = self._last
        lst["peak"], lst["mean"] = iv.peak_abs_deviation_m / adm, iv.mean_abs_deviation_m / adm
        lst["viol"], lst["fy"] = iv.fraction(iv.time_over_adm_s), iv.mean_force_y_n
        lst["signed"] = iv.mean_deviation_m / adm
        if iv.recorded:                  # a full interval was recorded: sensor means (else keep the last)
            lst["motor"][:] = iv.motor_error_rad
            # the traditional drive has no link encoders
            lst["link"][:] = iv.link_error_rad if self.drive == "dual" else 0.0
            lst["torque"][:] = iv.motor_torque_ratio
            lst["power"] = iv.spindle_power_w
        return iv

    def _is_terminated(self, iv: IntervalStats) -> tuple[bool, bool]:
        """``(terminated, terminated by a gross overload)`` after interval ``iv``."""
        gross = (iv.max_torque_ratio > 1.0 or iv.fraction(iv.tool_force_over_s) > 0
                 or iv.peak_abs_deviation_m > self.overload_factor * self.admissible_um * 1e-6)
        term_overload = self.terminate_on_overload and gross and not iv.finished and not iv.diverged
        return bool(iv.finished or term_overload or iv.diverged), term_overload

    def _stock_removed(self, iv: IntervalStats) -> tuple[float, float]:
        """The nominal stock area removed in ``iv`` (mm^2 per mm of width) and its fraction of
        the pass's (of the path, for a pass without stock)."""
        L = self.length_mm
        s0, s1 = min(iv.s_start_mm, L), min(iv.s_end_mm, L)
        dv = self._cum_at(s1) - self._cum_at(s0)
        return dv, dv / self._area_total if self._area_total > 0 else (s1 - s0) / L

    def _rewards(self, iv: IntervalStats, frac_v: float, term_overload: bool) -> dict[str, float]:
        """The reward terms of interval ``iv`` (see Rewards); the reward is their sum."""
        w, adm = self.w, self.admissible_um * 1e-6
        return {
            "reward_mrr": w["w_mrr"] * frac_v,
            "reward_time": -w["w_time"] * iv.duration_s * self.feed_max / self.length_mm,
            "reward_violation": -w["w_violation"] * iv.fraction(iv.time_over_adm_s),
            "reward_excess": -w["w_excess"] * max(0.0, iv.peak_abs_deviation_m / adm - 1.0),
            "reward_overload": -w["w_overload"] if term_overload else 0.0,
            "reward_diverged": -w["w_overload"] if iv.diverged else 0.0,
        }

    def _info(self, iv: IntervalStats, feed: float, dv: float, terms: dict[str, float]) -> dict[str, Any]:
        """The per-step ``info`` (see Info and Cost); call after :meth:`_obs` (the depth at the tool)."""
        dt = iv.duration_s
        viol = iv.fraction(iv.time_over_adm_s)
        cost_overload = 1.0 if iv.max_torque_ratio > 1.0 else 0.0
        cost_chip, cost_power = iv.fraction(iv.chip_load_over_s), iv.fraction(iv.spindle_power_over_s)
        cost_tool = iv.fraction(iv.tool_force_over_s)
        cost_diverged = 1.0 if iv.diverged else 0.0
        return {
            "deviation_um": iv.peak_abs_deviation_m * 1e6, "deviation_mean_um": iv.mean_abs_deviation_m * 1e6,
            "feed_mm_s": float(feed), "feed_actual_mm_s": float(iv.mean_speed_mm_s),
            "mrr_mm3_s": (self.base_params.process.width_m * 1e3 * dv / dt) if dt > 0 else 0.0,
            "x_mm": iv.s_end_mm, "depth_mm": self._depth_tool, "time_s": float(self._sim.time_s),
            "force_y_n": iv.mean_force_y_n, "spindle_power_w": float(self._last["power"]),
            "cost": viol + cost_overload + cost_chip + cost_power + cost_tool + cost_diverged,
            "cost_deviation": viol, "cost_overload": cost_overload, "cost_chip_load": cost_chip,
            "cost_spindle_power": cost_power, "cost_tool_overload": cost_tool, "cost_diverged": cost_diverged,
            "diverged": iv.diverged, "interval_s": dt, **terms, **self._episode_start_info(),
        }

    def _episode_info(self, iv: IntervalStats, term_overload: bool) -> dict[str, Any]:
        """The end-of-episode ``info`` entries (paper eqs. 10-11 over the pass, full rate)."""
        ps = self._sim.pass_stats
        d = ps.mean_abs_deviation_m            # 0 only for a blow-up at once (an empty pass)
        return dict(
            is_success=bool(iv.finished and ps.time_over_adm_s == 0.0 and not term_overload),
            cycle_time_s=self._sim.time_s, violation_time_s=float(ps.time_over_adm_s),
            d_um=float(d * 1e6), dd_max_um=float((ps.peak_abs_deviation_m - d) * 1e6),
            peak_deviation_um=float(ps.peak_abs_deviation_m * 1e6),
            chip_load_violation_time_s=float(ps.chip_load_over_s),
            spindle_power_violation_time_s=float(ps.spindle_power_over_s),
            tool_overload_time_s=float(ps.tool_force_over_s),
            terminated_by="diverged" if iv.diverged else "overload" if term_overload else "pass_end")

    def _log(self, iv: IntervalStats, feed: float) -> None:
        """Append the step to the rendered history."""
        h = self._history
        h["x_mm"].append(iv.s_end_mm)
        h["feed_mm_s"].append(feed)
        h["dev_um"].append(iv.peak_abs_deviation_m * 1e6)
        h["depth_mm"].append(self._depth_tool)

    def _cum_at(self, x: float) -> float:
        """Nominal stock area removed from 0 to x (mm^2 per mm of width), linear on the grid."""
        u = x / self._cum_dx
        k = int(u)
        cv = self._cum_v
        if k >= len(cv) - 1:
            return float(cv[-1])
        f = u - k
        return float(cv[k] * (1.0 - f) + cv[k + 1] * f)

    def _obs(self) -> np.ndarray:
        sim = self._sim
        s = sim.s_mm
        lst = self._last
        depth = np.interp(s + self._preview_off, self._wp_x, self._wp_h)
        self._depth_tool = float(depth[0])
        parts = [self._feed / self.feed_max, sim.path_speed_mm_s / self.feed_max, min(s / self.length_mm, 1.0)]
        if self.observation_mode == "privileged":
            tail = [lst["peak"], lst["mean"], lst["signed"], lst["viol"], lst["fy"] / FORCE_SCALE_N]
        else:
            tail = list(slog(lst["motor"], SLOG_X0_RAD)) + list(slog(lst["link"], SLOG_X0_RAD)) \
                + list(lst["torque"]) + [lst["power"] / self.spindle_power_scale_w]
            if self.force_sensor:
                tail.append(lst["fy"] / FORCE_SCALE_N)
        obs = np.concatenate([parts, depth, tail, [sim.reach_m_at(s)]])
        if not np.isfinite(obs).all():    # defensive: never hand out NaN/inf
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(obs, self._obs_low, self._obs_high).astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        import matplotlib
        if self.render_mode == "rgb_array" or self._fig is None and matplotlib.get_backend().lower() == "agg":
            from matplotlib.figure import Figure
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            if self._fig is None:
                self._fig = Figure(figsize=(6.4, 4.8), dpi=80)
                FigureCanvasAgg(self._fig)
        else:
            import matplotlib.pyplot as plt
            if self._fig is None:
                self._fig = plt.figure(figsize=(6.4, 4.8), dpi=80)
        fig = self._fig
        fig.clear()
        ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
        h = self._history or {"x_mm": [0.0], "feed_mm_s": [0.0], "dev_um": [np.nan], "depth_mm": [0.0]}
        x = np.asarray(h["x_mm"])
        ax1.step(x, h["feed_mm_s"], where="pre", color="C0")
        ax1.set_ylabel("S (mm/s)")
        ax1.set_ylim(0, self.feed_max * 1.05)
        ax2.plot(x, h["dev_um"], color="C3")
        ax2.axhspan(0, self.admissible_um, color="C2", alpha=0.15, label="admissible")
        ax2.axhline(self.admissible_um, color="C2", lw=1)
        ax2.set_ylabel("|δ_T| peak (µm)")
        ax2.legend(loc="upper right", fontsize=7)
        ax3.plot(x, h["depth_mm"], color="C1")
        ax3.set_ylabel("depth (mm)")
        ax3.set_xlabel("x (mm)")
        ax3.set_xlim(0, self.length_mm)
        fig.suptitle(f"millenv {self.drive} drive")
        fig.canvas.draw()
        if self.render_mode == "rgb_array":
            buf = np.asarray(fig.canvas.buffer_rgba())
            return np.ascontiguousarray(buf[..., :3])
        import matplotlib.pyplot as plt
        plt.pause(1e-3)
        return None

    def close(self):
        if self._fig is not None and self.render_mode == "human":
            import matplotlib.pyplot as plt
            plt.close(self._fig)
        self._fig = None
        super().close()

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["_fig"] = None                 # figures are not picklable (and are re-created)
        return d
