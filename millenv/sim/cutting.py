"""Milling-force models behind one interface.

``"empirical"``
    The paper's eq. (2), ``F_Y = k_F B^n1 h^n2 S^n3`` (B, h in mm, S in mm/s, F in N), gives the
    mean force normal to the path; the tooth-passing shape is the instantaneous uncut-chip area
    of the 5-flute helical cutter divided by its mean (a purely geometric ripple, tabulated over
    immersion and spindle angle).
``"mechanistic"``
    Altintas' linear edge-force model, ``dF_t = (K_tc h + K_te) dz`` etc., summed over axial
    slices of each helical flute, tooth by tooth, with chip thickness ``h = f_z sin(phi)``.

Both give the force on the cutter; + normal pulls the tool into the wall.  The radial depth is
``h0 + dh0 + delta_T``: the tool's own deviation changes the chip it takes.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import MillingParams
from . import kernel as K

MODELS = {"empirical": K.MODEL_EMPIRICAL, "mechanistic": K.MODEL_MECHANISTIC}
RIPPLE_DEPTH_STEP_M = 5e-5     # table resolution in immersion
RIPPLE_ANGLE_POINTS = 96       # table resolution over one tooth pitch
FEED_FORCE_RATIO = 1.0         # assumed: feed-direction / normal force magnitude (empirical model)
AXIAL_FORCE_RATIO = 0.3        # assumed: axial / normal (tan of the 20 deg helix, rounded)
RIPPLE_FADE_S = 0.05           # assumed: fade-in of the tooth-passing part at the start (~40 teeth)


def force_array(params: MillingParams, model: str | None = None) -> np.ndarray:
    """Pack force-model parameters for the kernel."""
    model = params.process.force_model if model is None else model
    if model not in MODELS:
        raise ValueError(f"force_model must be one of {sorted(MODELS)}, got {model!r}")
    pr, cu, em, me = params.process, params.cutter, params.process.empirical, params.process.mechanistic
    fp = np.zeros(K.FORCE_SIZE)
    fp[K.F_MODEL] = MODELS[model]
    fp[K.F_KF] = em.k_f
    fp[K.F_N1] = em.n1
    fp[K.F_N2] = em.n2
    fp[K.F_N3] = em.n3
    fp[K.F_SIGN] = em.sign
    fp[K.F_RIPPLE] = em.ripple
    fp[K.F_BMM] = pr.width_m * 1e3
    fp[K.F_OMEGA] = cu.spindle_rpm * 2 * math.pi / 60.0
    fp[K.F_TEETH] = cu.teeth
    fp[K.F_R] = cu.diameter_m / 2
    fp[K.F_TANB] = math.tan(math.radians(cu.helix_deg))
    fp[K.F_UP] = 1.0 if pr.up_milling else -1.0
    fp[K.F_KTC] = me.ktc_n_mm2 * 1e6
    fp[K.F_KRC] = me.krc_n_mm2 * 1e6
    fp[K.F_KAC] = me.kac_n_mm2 * 1e6
    fp[K.F_KTE] = me.kte_n_mm * 1e3
    fp[K.F_KRE] = me.kre_n_mm * 1e3
    fp[K.F_KAE] = me.kae_n_mm * 1e3
    fp[K.F_NSL] = pr.axial_slices
    fp[K.F_FEEDBACK] = 1.0
    fp[K.F_RATIO_FEED] = FEED_FORCE_RATIO
    fp[K.F_RATIO_AX] = AXIAL_FORCE_RATIO
    fp[K.F_FADE] = RIPPLE_FADE_S
    return fp


def _table_depths(params: MillingParams, max_depth_m: float | None) -> np.ndarray:
    """Immersion rows of the force tables (m): every ``RIPPLE_DEPTH_STEP_M`` up to the cutter
    diameter (or ``max_depth_m``) and one step beyond."""
    max_depth_m = params.cutter.diameter_m if max_depth_m is None else max_depth_m
    return np.arange(0.0, max_depth_m + 2 * RIPPLE_DEPTH_STEP_M, RIPPLE_DEPTH_STEP_M)


def _box_average(row: np.ndarray, period: float, starts: np.ndarray, window: float) -> np.ndarray:
    """Mean of the periodic ``row`` (samples on a uniform grid over ``period``) over each
    ``[start, start + window]``: what one integration step starting at that angle sees."""
    fine = row.size
    grid = np.arange(fine + 1) * period / fine
    cum = np.concatenate([[0.0], np.cumsum(row) * (period / fine)])
    n, r = np.divmod(starts + window, period)
    n0, r0 = np.divmod(starts, period)
    return ((n * cum[-1] + np.interp(r, grid, cum)) - (n0 * cum[-1] + np.interp(r0, grid, cum))) / window


def force_table(params: MillingParams, max_depth_m: float | None = None) -> np.ndarray:
    """Step-averaged force table ``T[depth, angle, channel]`` over one tooth pitch.

    Channels (``kernel.T_*``): the chip-area shape ``g`` (mean 1 per row; the empirical model's
    tooth-passing shape), and the mechanistic model split into its parts, which is exact because
    Altintas' model is linear in the feed per tooth f_z: ``F = f_z * T_C + T_E`` for the feed,
    normal and axial components and the tangential sum (spindle torque / R).

    Each entry is the average over the spindle rotation of one integration step starting at that
    angle (``Omega * dt``): the kernel samples the force once per step, and point samples of the
    kinked chip-area curve alias its harmonics onto DC (at dt = 1e-4 s a tooth period is exactly
    12 steps), biasing the mean force by a step-dependent amount.
    """
    cu, pr = params.cutter, params.process
    R = cu.diameter_m / 2
    depths = _table_depths(params, max_depth_m)
    pitch = 2 * math.pi / cu.teeth
    fine = 8 * RIPPLE_ANGLE_POINTS
    phis = np.arange(fine) * pitch / fine
    tanb = math.tan(math.radians(cu.helix_deg))
    up = 1.0 if pr.up_milling else -1.0
    window = (cu.spindle_rpm * 2 * math.pi / 60.0) * params.sim.dt_s     # rad per step
    starts = np.arange(RIPPLE_ANGLE_POINTS) * pitch / RIPPLE_ANGLE_POINTS
    fp_c = force_array(params, "mechanistic")
    fp_c[[K.F_KTE, K.F_KRE, K.F_KAE]] = 0.0      # cutting part only ...
    fp_e = force_array(params, "mechanistic")
    fp_e[[K.F_KTC, K.F_KRC, K.F_KAC]] = 0.0      # ... and edge part only
    tab = np.zeros((depths.size, RIPPLE_ANGLE_POINTS, K.TABLE_CHANNELS))
    tab[:, :, K.T_SHAPE] = 1.0

    def box_average(row: np.ndarray) -> np.ndarray:
        return _box_average(row, pitch, starts, window)

    # compiled over the whole table (one Python call per angle dominated a process's first reset)
    areas = K.chip_area_rows(phis, depths, R, int(cu.teeth), tanb, pr.width_m, 4 * pr.axial_slices, up)
    for i, h in enumerate(depths):
        if h <= 0:
            continue
        area = areas[i]
        if area.mean() > 0:
            tab[i, :, K.T_SHAPE] = box_average(area / area.mean())
        fc = K.mechanistic_force_row(phis, float(h), 1.0, fp_c)    # per unit f_z (m)
        fe = K.mechanistic_force_row(phis, float(h), 0.0, fp_e)
        for ch, col in ((K.T_CX, 0), (K.T_CY, 1), (K.T_CA, 2), (K.T_CT, 3)):
            tab[i, :, ch] = box_average(fc[:, col])
        for ch, col in ((K.T_EX, 0), (K.T_EY, 1), (K.T_EA, 2), (K.T_ET, 3)):
            tab[i, :, ch] = box_average(fe[:, col])
    return tab


def runout_offsets_m(params: MillingParams) -> np.ndarray:
    """Chip-thickness increment of each tooth from radial runout (m), ``(teeth,)``.

    Tooth j's edge sits at ``R + TIR/2 cos(2 pi j / Z - runout_angle)``; it cuts the surface that
    the tooth ahead of it (j + 1 in the kernel's angle convention) left, so its chip is thicker
    by ``r_j - r_{j+1}`` (Kline & DeVor's runout model, one tooth of memory).  The increments
    sum to zero: runout moves load between teeth and leaves the mean force unchanged.
    """
    cu = params.cutter
    z = cu.teeth
    r = 0.5 * cu.radial_runout_m * np.cos(2 * math.pi * np.arange(z) / z - math.radians(cu.runout_angle_deg))
    return r - np.roll(r, -1)


def runout_table(params: MillingParams, max_depth_m: float | None = None) -> np.ndarray:
    """Runout part of the force, ``T[depth, angle, channel]`` over one spindle revolution.

    Channels (``kernel.RT_*``): ``RT_SHAPE``, the empirical model's chip-area increment over the
    chip area per unit feed per tooth (m: the kernel divides by f_z and adds it to the shape
    ``g``); and the mechanistic model's feed, normal, axial and tangential force increments (N).
    Both are linear superpositions ``sum_j dr_j U_j(phi)`` with ``U_j`` tooth j's engaged edge
    per unit of constant chip thickness (:func:`runout_offsets_m`); a tooth whose chip would
    turn negative (``f_z sin(phi) < -dr_j``) is not clipped, so the model holds for runout
    below about the feed per tooth.  Averaged over one integration step, as
    :func:`force_table`.  All zeros without runout.
    """
    cu, pr = params.cutter, params.process
    R = cu.diameter_m / 2
    depths = _table_depths(params, max_depth_m)
    z = cu.teeth
    n_ang = z * RIPPLE_ANGLE_POINTS
    tab = np.zeros((depths.size, n_ang, K.RUNOUT_CHANNELS))
    dr = runout_offsets_m(params)
    if not np.any(dr):
        return tab
    two_pi = 2 * math.pi
    pitch = two_pi / z
    fine = 4 * n_ang                 # 4 points per table step (0.003 rad), < the step's window
    phis = np.arange(fine) * two_pi / fine
    tanb = math.tan(math.radians(cu.helix_deg))
    up = 1.0 if pr.up_milling else -1.0
    me = pr.mechanistic
    ktc, krc, kac = me.ktc_n_mm2 * 1e6, me.krc_n_mm2 * 1e6, me.kac_n_mm2 * 1e6
    window = (cu.spindle_rpm * two_pi / 60.0) * params.sim.dt_s
    starts = np.arange(n_ang) * two_pi / n_ang

    def box_average(row: np.ndarray) -> np.ndarray:
        return _box_average(row, two_pi, starts, window)

    # angles (fine, teeth, slices) of every slice of every tooth, sliced as the kernel slices the
    # flute: slice k lags (k + 1/2) dz tan(b) / R
    dz = pr.width_m / pr.axial_slices
    lag = (np.arange(pr.axial_slices) + 0.5) * dz * tanb / R
    p_m = (phis[:, None, None] + np.arange(z)[None, :, None] * pitch - lag[None, None, :]) % two_pi
    s_, c_ = np.sin(p_m), np.cos(p_m)
    drw = dr[None, :, None] * dz
    ux, uy = drw * (-ktc * c_ - krc * s_), drw * (ktc * s_ - krc * c_) * (1.0 if up > 0 else -1.0)
    for i, h in enumerate(depths):
        if h <= 0:
            continue
        st, ex = K.engagement(h, R, up)
        eng = (p_m >= st) & (p_m <= ex)
        area_fz = (s_ * eng).sum(axis=(1, 2)) * dz                   # chip area per unit f_z
        if area_fz.mean() <= 0:
            continue
        w = (eng * drw).sum(axis=(1, 2))                             # sum_j dr_j x engaged edge
        tab[i, :, K.RT_SHAPE] = box_average(w / area_fz.mean())
        for ch, row in ((K.RT_X, (ux * eng).sum(axis=(1, 2))), (K.RT_Y, (uy * eng).sum(axis=(1, 2))),
                        (K.RT_A, kac * w), (K.RT_T, ktc * w)):
            tab[i, :, ch] = box_average(row)
    return tab


def ripple_table(params: MillingParams, max_depth_m: float | None = None) -> np.ndarray:
    """The empirical model's tooth-passing shape ``g[depth, angle]`` (mean 1 per row)."""
    return force_table(params, max_depth_m)[:, :, K.T_SHAPE]


def cutter_stiffness_n_per_m(params: MillingParams) -> float:
    """Bending stiffness of the cutter at the centre of the engaged flutes (cantilever).

    ``k = 3 E I / L^3`` with ``I = pi d^4 / 64`` for the equivalent diameter of the fluted
    section ``d = core_diameter_ratio * D`` and the lever ``L = stickout - B / 2`` (the force
    acts at the middle of the engaged width B), Euler-Bernoulli beam.
    """
    cu = params.cutter
    d = cu.core_diameter_ratio * cu.diameter_m
    lever = cu.stickout_m - params.process.width_m / 2
    if lever <= 0:
        raise ValueError(f"cutter.stickout_m must exceed half the engaged width ({params.process.width_m / 2} m)")
    return 3 * cu.youngs_modulus_pa * math.pi * d**4 / 64 / lever**3


def cutter_overload_force_n(params: MillingParams) -> float:
    """Force at which the cutter's root bending stress reaches ``allowed_stress_pa``."""
    cu = params.cutter
    d = cu.core_diameter_ratio * cu.diameter_m
    lever = cu.stickout_m - params.process.width_m / 2
    return cu.allowed_stress_pa * math.pi * d**3 / 32 / lever


def chip_load_m(feed_mm_s: float, params: MillingParams) -> float:
    """Feed per tooth f_z (m) at a path velocity (the one feed-per-tooth formula)."""
    cu = params.cutter
    return feed_mm_s * 1e-3 / (cu.teeth * cu.spindle_rpm / 60.0)


def feed_for_chip_load_mm_s(chip_load: float, params: MillingParams) -> float:
    """Path velocity (mm/s) at a feed per tooth ``chip_load`` (m): the inverse of :func:`chip_load_m`."""
    cu = params.cutter
    return chip_load * (cu.teeth * cu.spindle_rpm / 60.0) * 1e3


def min_chip_thickness_m(params: MillingParams) -> float:
    """Minimum chip thickness h_min = ``min_chip_ratio`` x ``edge_radius_m`` (m): a feed per tooth
    below it ploughs and rubs rather than cuts, so it bounds a realistic feed range from below."""
    return params.cutter.min_chip_ratio * params.cutter.edge_radius_m


def feed_range_mm_s(params: MillingParams) -> tuple[float, float]:
    """The feeds at which the cutter forms a chip and is not overloaded: from the minimum chip
    thickness to the chip-load limit (``cutter.max_chip_load_m``), mm/s."""
    return (feed_for_chip_load_mm_s(min_chip_thickness_m(params), params),
            feed_for_chip_load_mm_s(params.cutter.max_chip_load_m, params))


def empirical_mean_force(depth_mm: float, feed_mm_s: float, params: MillingParams) -> float:
    """Mean normal force of eq. (2), N (+ into the wall); +-inf where the power overflows a
    float (an absurd depth or feed), as the kernel's arithmetic gives, rather than OverflowError."""
    em = params.process.empirical
    if depth_mm <= 0 or feed_mm_s <= 0:
        return 0.0
    try:
        return em.sign * em.k_f * (params.process.width_m * 1e3) ** em.n1 * depth_mm ** em.n2 * feed_mm_s ** em.n3
    except OverflowError:
        return math.copysign(math.inf, em.sign * em.k_f)


def mechanistic_forces(phi_rad: np.ndarray, depth_mm: float, feed_mm_s: float,
                       params: MillingParams) -> np.ndarray:
    """Mechanistic force on the cutter ``(n, 3)``: (feed, normal, axial), N, at spindle angles."""
    fp = force_array(params, "mechanistic")
    fz = chip_load_m(feed_mm_s, params)
    return np.array([K.mechanistic_force(float(p), depth_mm * 1e-3, fz, fp)[:3] for p in np.atleast_1d(phi_rad)])
