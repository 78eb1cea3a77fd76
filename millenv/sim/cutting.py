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


def ripple_table(params: MillingParams, max_depth_m: float | None = None) -> np.ndarray:
    """Normalised chip-area shape ``g[depth, angle]`` over one tooth pitch (mean 1 per row).

    Each entry is the average of the shape over the spindle rotation of one integration step
    starting at that angle (``Omega * dt``): the kernel samples the force once per step, and
    point samples of the kinked chip-area curve alias its harmonics onto DC (at dt = 1e-4 s a
    tooth period is exactly 12 steps), biasing the mean force by a step-dependent amount.
    """
    cu, pr = params.cutter, params.process
    R = cu.diameter_m / 2
    max_depth_m = cu.diameter_m if max_depth_m is None else max_depth_m
    depths = np.arange(0.0, max_depth_m + 2 * RIPPLE_DEPTH_STEP_M, RIPPLE_DEPTH_STEP_M)
    pitch = 2 * math.pi / cu.teeth
    fine = 16 * RIPPLE_ANGLE_POINTS
    phis = np.arange(fine) * pitch / fine
    tanb = math.tan(math.radians(cu.helix_deg))
    up = 1.0 if pr.up_milling else -1.0
    nsl = 4 * pr.axial_slices
    window = (cu.spindle_rpm * 2 * math.pi / 60.0) * params.sim.dt_s     # rad per step
    starts = np.arange(RIPPLE_ANGLE_POINTS) * pitch / RIPPLE_ANGLE_POINTS
    tab = np.ones((depths.size, RIPPLE_ANGLE_POINTS))
    for i, h in enumerate(depths):
        if h <= 0:
            continue
        row = np.array([K.chip_area(p, h, R, cu.teeth, tanb, pr.width_m, nsl, up) for p in phis])
        if row.mean() <= 0:
            continue
        row = row / row.mean()
        # periodic cumulative integral -> exact box average over [phi, phi + window]
        cum = np.concatenate([[0.0], np.cumsum(row) * (pitch / fine)])
        grid = np.arange(fine + 1) * pitch / fine

        def G(x: np.ndarray) -> np.ndarray:
            n, r = np.divmod(x, pitch)
            return n * cum[-1] + np.interp(r, grid, cum)

        tab[i] = (G(starts + window) - G(starts)) / window
    return tab


def empirical_mean_force(depth_mm: float, feed_mm_s: float, params: MillingParams) -> float:
    """Mean normal force of eq. (2), N (+ into the wall)."""
    em = params.process.empirical
    if depth_mm <= 0 or feed_mm_s <= 0:
        return 0.0
    return em.sign * em.k_f * (params.process.width_m * 1e3) ** em.n1 * depth_mm ** em.n2 * feed_mm_s ** em.n3


def mechanistic_forces(phi_rad: np.ndarray, depth_mm: float, feed_mm_s: float,
                       params: MillingParams) -> np.ndarray:
    """Mechanistic force on the cutter ``(n, 3)``: (feed, normal, axial), N, at spindle angles."""
    fp = force_array(params, "mechanistic")
    fz = feed_mm_s * 1e-3 / (params.cutter.teeth * params.cutter.spindle_rpm / 60.0)
    return np.array([K.mechanistic_force(float(p), depth_mm * 1e-3, fz, fp) for p in np.atleast_1d(phi_rad)])
