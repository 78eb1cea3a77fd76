"""Compiled time-domain loop of the robot-drive-milling system (numba, fixed step).

One call advances the coupled system by ``n_steps`` steps of semi-implicit (symplectic) Euler:
velocities are updated from the forces at the current positions, then positions from the new
velocities.  The slowly varying configuration-dependent matrices (from Pinocchio) come in as
tables along the path and are interpolated (cubic Hermite for the joint reference, linear for
M^-1, J, g, dg/dq and the Coriolis term).

All quantities are SI.  Motor angles are on the motor shaft (rad); gear deflection is on the
output (link) side: ``delta = theta_m / N - q``.

Switchable effects (all off in the "paper" preset, and then bit-identical to it): quantised and
noisy position sensors with tracking velocity observers, a first-order current loop, torque and
speed saturation, and the cutter's cantilever compliance in series with the robot.

Layouts: every index into the flat arrays shared with the Python side is a module constant
(``K.S_T``, ``K.D_N``, ...), so that no caller uses magic numbers.  Each layout is one ordered
tuple of names (``*_FIELDS``), turned into those constants by :func:`_layout` at import, before
any njit function compiles; numba reads module-level ints as compile-time constants.

:func:`run` is the step loop; each stage of a step is an ``inline="always"`` helper (inlined at
the numba IR level), so the compiled loop does the same operations as the single function it
replaced, in the same order: results are bit-identical.  See the note above the helpers on
keeping the loop free of refcount operations.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The layout constants (S_T, D_N, ...) are module globals defined by _layout(), which static
# checkers cannot see:
# ruff: noqa: F821

N_JOINTS = 4


def _layout(names: tuple, size_name: str | None = None) -> int:
    """Define the module constant ``names[i] = i`` for each name (``None``: a spare slot).

    Parameters
    ----------
    names : tuple of str or None
        The layout in index order.
    size_name : str, optional
        Also define this constant as the layout's length.

    Returns
    -------
    int
        The layout's length.
    """
    used = [n for n in names if n is not None]
    if len(set(used)) != len(used):
        raise ValueError(f"duplicate name in layout {names}")
    g = globals()
    for i, name in enumerate(names):
        if name is not None:
            g[name] = i
    if size_name is not None:
        g[size_name] = len(names)
    return len(names)


# ---- state vector ------------------------------------------------------------------------------
STATE_FIELDS = (
    "S_T",       # time
    "S_S",       # path position s
    "S_V",       # path speed
    "S_PHI",     # spindle angle
    "S_CUT",     # cutter deflection along Y
    "S_NEXT",    # next sensor sample time
    "S_RCMD",    # feed ramp: the command the current ramp runs to
    "S_RACC",    # feed ramp: its acceleration
    "S_ZPREV",   # ZV shaper: the command before the last change
    "S_ZT",      # ZV shaper: time of the last change
)
_layout(STATE_FIELDS, "S_JOINT0")   # then one block of JOINT_FIELDS per joint
JOINT_FIELDS = (
    "J_Q", "J_QD",                # link
    "J_THP", "J_OMP",             # primary motor
    "J_IV", "J_U",                # integrators: speed loop, dual drive's link-position loop
    "J_THL", "J_OML",             # loader motor
    "J_THE", "J_OME",             # motor-angle observer
    "J_QE", "J_QDE",              # link-angle observer
    "J_TQ", "J_TQL",              # actual torques (current loop)
    "J_NR", "J_NE",               # held sensor noise: resolver, encoder
    "J_DTH", "J_DOM",             # load-torque observer: motor angle and speed
    "J_DLD", "J_DLR",             # load-torque observer: gear torque on the motor (N m), its rate
)
_layout(JOINT_FIELDS, "S_JSTRIDE")
STATE_SIZE = S_JOINT0 + N_JOINTS * S_JSTRIDE

# ---- drive parameters (per joint row) ----------------------------------------------------------
DRIVE_FIELDS = ("D_N", "D_C", "D_CHI", "D_B", "D_JM", "D_BM", "D_KV", "D_TIV", "D_KPP", "D_TMAX",
                "D_DUAL", "D_TPC", "D_KIMP", "D_PRE", "D_KDL", "D_WMAX")
_layout(DRIVE_FIELDS, "DRIVE_SIZE")

# ---- force parameters --------------------------------------------------------------------------
FORCE_FIELDS = ("F_MODEL", "F_KF", "F_N1", "F_N2", "F_N3", "F_SIGN", "F_BMM", "F_OMEGA", "F_TEETH",
                "F_R", "F_TANB", "F_UP", "F_KTC", "F_KRC", "F_KAC", "F_KTE", "F_KRE", "F_KAE", "F_NSL",
                "F_EXT_X", "F_EXT_Y", "F_EXT_Z", "F_EXT_AMP", "F_EXT_HZ", "F_RIPPLE", "F_FEEDBACK",
                "F_RATIO_FEED", "F_RATIO_AX", "F_FADE", "F_INIT_X", "F_INIT_Y", "F_INIT_Z")
_layout(FORCE_FIELDS, "FORCE_SIZE")
MODEL_EMPIRICAL, MODEL_MECHANISTIC, MODEL_EXT_SINE, MODEL_EXT_SQUARE = 0, 1, 2, 3

# ---- force table channels (per immersion row, per angle over one tooth pitch) --------------------
TABLE_FIELDS = ("T_SHAPE", "T_CX", "T_CY", "T_CA", "T_EX", "T_EY", "T_EA", "T_CT", "T_ET")
_layout(TABLE_FIELDS, "TABLE_CHANNELS")
# ---- runout table channels (per immersion row, per angle over one revolution) ------------------
RUNOUT_FIELDS = ("RT_SHAPE", "RT_X", "RT_Y", "RT_A", "RT_T")
_layout(RUNOUT_FIELDS, "RUNOUT_CHANNELS")

# ---- effects -----------------------------------------------------------------------------------
EFFECT_FIELDS = ("E_RES_STEP", "E_ENC_STEP", "E_SAT", "E_AMAX", "E_DIVERGE", "E_ADM", "E_RES_NOISE",
                 "E_ENC_NOISE", "E_OBS_W", "E_CUR_A", "E_SPD_SAT", "E_KCUT", "E_FZ_MAX", "E_P_MAX",
                 "E_F_MAX", "E_LOBS_W", "E_DIVERGE_Q", "E_SENSOR_DT", "E_RAMP_T",
                 "E_ZV_HALF", "E_ZV_A1", "E_DOB_W")
_layout(EFFECT_FIELDS, "EFFECT_SIZE")

# ---- statistics accumulated at full rate -------------------------------------------------------
STATS_FIELDS = ("ST_INT_ABS", "ST_MAX_ABS", "ST_INT_FY", "ST_TIME", "ST_TIME_OVER", "ST_INT_DEPTH",
                "ST_MAX_FY", "ST_MAX_TORQ", "ST_MIN_DY", "ST_MAX_DY", "ST_INT_DY", "ST_INT_FX",
                "ST_INT_S", "ST_TIME_CHIP", "ST_MAX_POWER", "ST_TIME_POWER", "ST_TIME_SAT",
                "ST_TIME_FORCE", "ST_MAX_FORCE", "ST_INT_CUT")
_layout(STATS_FIELDS, "STATS_SIZE")
# how interval statistics combine into longer spans (see simulate.merge_stats)
STATS_SUMMED = (ST_INT_ABS, ST_INT_FY, ST_TIME, ST_TIME_OVER, ST_INT_DEPTH,
                ST_INT_DY, ST_INT_FX, ST_INT_S, ST_TIME_CHIP, ST_TIME_POWER,
                ST_TIME_SAT, ST_TIME_FORCE, ST_INT_CUT)
STATS_MAXIMA = (ST_MAX_ABS, ST_MAX_FY, ST_MAX_TORQ, ST_MAX_DY, ST_MAX_POWER, ST_MAX_FORCE)
STATS_MINIMA = (ST_MIN_DY,)

# ---- recorded channels (per record window) -----------------------------------------------------
REC_FIELDS = ("R_T", "R_S", "R_V", "R_DY_MEAN", "R_DY_MIN", "R_DY_MAX", "R_FY", "R_FX", "R_DEPTH",
              "R_CUT", "R_POWER")
_layout(REC_FIELDS, "R_JOINT0")       # then one block of REC_JOINT_FIELDS per joint
REC_JOINT_FIELDS = ("RJ_LINK_ERR", "RJ_MOTOR_ERR", "RJ_GEAR_P", "RJ_GEAR_L", "RJ_TAU_M", "RJ_TAU_L")
_layout(REC_JOINT_FIELDS, "R_JSTRIDE")
REC_SIZE = R_JOINT0 + N_JOINTS * R_JSTRIDE

STATUS_OK, STATUS_DIVERGED, STATUS_END = 0, 1, 2
MAT_REFRESH = 16


@njit(cache=True, inline="always")
def _deadzone(x: float, b: float) -> float:
    if x > b:
        return x - b
    if x < -b:
        return x + b
    return 0.0


@njit(cache=True, inline="always")
def _quant(x: float, step: float) -> float:
    if step > 0.0:
        return step * math.floor(x / step + 0.5)
    return x


@njit(cache=True, inline="always")
def engagement(ae: float, R: float, up: float) -> tuple[float, float]:
    """Entry and exit angles of a tooth for radial depth ``ae`` (up- or down-milling)."""
    c = 1.0 - ae / R
    if c < -1.0:
        c = -1.0
    phi_e = math.acos(c)
    if up > 0:
        return 0.0, phi_e
    return math.pi - phi_e, math.pi


@njit(cache=True)
def chip_area(phi: float, ae: float, R: float, teeth: int, tanb: float, width: float,
              nsl: int, up: float) -> float:
    """Instantaneous uncut-chip cross-section per unit feed per tooth (m), helical cutter."""
    if ae <= 0.0:
        return 0.0
    st, ex = engagement(ae, R, up)
    dz = width / nsl
    pitch = 2.0 * math.pi / teeth
    a = 0.0
    for k in range(nsl):
        lag = (k + 0.5) * dz * tanb / R
        for j in range(teeth):
            p = (phi + j * pitch - lag) % (2.0 * math.pi)
            if st <= p <= ex:
                a += math.sin(p) * dz
    return a


@njit(cache=True)
def mechanistic_force(phi: float, ae: float, fz: float, fp: np.ndarray) -> tuple[float, float, float, float]:
    """Altintas linear edge-force model summed over helical slices and teeth.

    Returns ``(f_feed, f_normal, f_axial, f_tangential)`` acting on the cutter: ``f_feed``
    along the direction of travel, ``f_normal`` toward the machined wall (+ pulls the tool into
    the wall), and the sum of the tangential (cutting-torque) forces.
    """
    if ae <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    R = fp[F_R]
    teeth = int(fp[F_TEETH])
    nsl = int(fp[F_NSL])
    width = fp[F_BMM] * 1e-3
    tanb = fp[F_TANB]
    up = fp[F_UP]
    st, ex = engagement(ae, R, up)
    dz = width / nsl
    pitch = 2.0 * math.pi / teeth
    dlag = dz * tanb / R                 # helix lag between adjacent slices
    cd = math.cos(dlag)
    sd = math.sin(dlag)
    two_pi = 2.0 * math.pi
    fx = 0.0
    fy = 0.0
    fa = 0.0
    ftan = 0.0
    for j in range(teeth):
        base = (phi + j * pitch - 0.5 * dlag) % two_pi     # angle of slice 0; slice k: base - k dlag
        for wrap in range(2):                              # the flute may wrap below 0
            b = base + wrap * two_pi
            if dlag > 0.0:
                k0 = int(math.ceil((b - ex) / dlag - 1e-12))
                k1 = int(math.floor((b - st) / dlag + 1e-12))
            elif wrap == 0 and st <= b <= ex:      # straight flutes: all slices together
                k0, k1 = 0, nsl - 1
            else:
                continue
            if k0 < 0:
                k0 = 0
            if k1 > nsl - 1:
                k1 = nsl - 1
            if k0 > k1:
                continue
            p = b - k0 * dlag
            s = math.sin(p)
            co = math.cos(p)
            for k in range(k0, k1 + 1):
                h = fz * s
                ft = (fp[F_KTC] * h + fp[F_KTE]) * dz
                fr = (fp[F_KRC] * h + fp[F_KRE]) * dz
                fx += -ft * co - fr * s
                fy += ft * s - fr * co
                fa += (fp[F_KAC] * h + fp[F_KAE]) * dz
                ftan += ft
                s, co = s * cd - co * sd, co * cd + s * sd   # next slice lags by dlag
    if up < 0:
        fy = -fy   # down-milling engages on the other side: mirror so + stays "into the wall"
    return fx, fy, fa, ftan


@njit(cache=True)
def chip_area_rows(phis: np.ndarray, depths: np.ndarray, R: float, teeth: int, tanb: float, width: float,
                   nsl: int, up: float) -> np.ndarray:
    """:func:`chip_area` at every depth and angle, ``(depths.size, phis.size)``, bit-identical.

    The force table needs it at some 10^5 points; one by one from Python that took about a
    second of every process's first ``reset`` (dispatch, and the angle reduction and sine of
    each slice).  The angle of slice k of tooth j does not depend on the depth, so it and its
    sine are computed once with :func:`chip_area`'s expressions; each depth then sums the
    engaged slices in :func:`chip_area`'s order, which gives the same floats.
    """
    dz = width / nsl
    pitch = 2.0 * math.pi / teeth
    n = phis.size
    ang = np.empty((n, nsl, teeth))
    sn = np.empty((n, nsl, teeth))
    for i in range(n):
        for k in range(nsl):
            lag = (k + 0.5) * dz * tanb / R
            for j in range(teeth):
                p = (phis[i] + j * pitch - lag) % (2.0 * math.pi)
                ang[i, k, j] = p
                sn[i, k, j] = math.sin(p)
    out = np.zeros((depths.size, n))
    for d in range(depths.size):
        ae = depths[d]
        if ae <= 0.0:
            continue
        st, ex = engagement(ae, R, up)
        for i in range(n):
            a = 0.0
            for k in range(nsl):
                for j in range(teeth):
                    p = ang[i, k, j]
                    if st <= p <= ex:
                        a += sn[i, k, j] * dz
            out[d, i] = a
    return out


@njit(cache=True)
def mechanistic_force_row(phis: np.ndarray, ae: float, fz: float, fp: np.ndarray) -> np.ndarray:
    """:func:`mechanistic_force` at each angle of ``phis``: ``(n, 4)`` rows of
    ``(f_feed, f_normal, f_axial, f_tangential)``: one compiled call per force-table row instead
    of one Python call per angle (the same scalar function: bit-identical values)."""
    out = np.empty((phis.size, 4))
    for i in range(phis.size):
        fx, fy, fa, ft = mechanistic_force(phis[i], ae, fz, fp)
        out[i, 0] = fx
        out[i, 1] = fy
        out[i, 2] = fa
        out[i, 3] = ft
    return out


@njit(cache=True, inline="always")
def _rand_unit(rng: np.ndarray) -> float:
    """Zero-mean, unit-variance draw from a per-simulator xorshift64* stream (deterministic per
    seed): a triangular variate (sum of two uniforms), cheaper than a Gaussian and, for
    sensor jitter of a fraction of a count, indistinguishable in effect."""
    a = 0.0
    for _ in range(2):
        x = rng[0]
        x ^= x >> np.uint64(12)
        x ^= x << np.uint64(25)
        x ^= x >> np.uint64(27)
        rng[0] = x
        a += ((x * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
    return (a - 1.0) * 2.449489742783178        # sqrt(6): unit variance


# ---- step helpers ------------------------------------------------------------------------------
# The helpers below are the stages of one step of :func:`run`, inlined into it at the numba IR
# level.  They evaluate every expression as the single loop did (so the result is bit-identical)
# and allocate nothing: the arrays they fill are preallocated by ``run``.
#
# Inlining binds each array argument to a new variable, i.e. one NRT incref/decref pair per call
# (atomic operations).  Numba's refcount pruning removes a pair that spans branches only when no
# path raises (hence ``run``'s error_model="numpy") and the decref sits in one block that ends
# the helper.  So a helper whose array arguments would die in different branches ends with
# ``_keep_alive(...)``, and the force laws read their parameter and table arrays before they
# branch.  The step loop then holds no refcount operation, like the single function it replaced;
# after changing a helper, check ``run.inspect_llvm()`` for NRT_incref/NRT_decref in the loop.


@njit(cache=True, inline="always")
def _keep_alive(arrays: tuple) -> None:
    """Use ``arrays`` here (a no-op), so that the inlined copies of a helper's array arguments
    all die in its last block, where numba's refcount pruning removes their incref/decref."""


# ---- interpolation -----------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _lerp(f1: float, fr: float, a: float, b: float) -> float:
    """``f1 * a + fr * b``: linear interpolation between two table nodes with the weights
    ``f1 = 1 - fr`` and ``fr``, computed once per step by the caller for all tables."""
    return f1 * a + fr * b


@njit(cache=True, inline="always")
def _lookup(tab: np.ndarray, ds: float, x: float) -> float:
    """Linear interpolation at ``x`` in ``tab``, sampled every ``ds`` from 0 and held at its last
    value beyond its end (a feed schedule, a workpiece depth profile)."""
    n = tab.shape[0]
    u = x / ds
    k = int(u)
    if k >= n - 1:
        val = tab[n - 1]
    else:
        f = u - k
        val = _lerp(1.0 - f, f, tab[k], tab[k + 1])
    _keep_alive((tab,))
    return val


@njit(cache=True, inline="always")
def _node(s: float, node_ds: float, n_nodes: int) -> tuple[int, float, float]:
    """Interval ``kn`` of the path tables at path position ``s`` and its weights ``(f1, fr)``
    (past the last node the last interval extrapolates)."""
    un = s / node_ds
    kn = int(un)
    if kn > n_nodes - 2:
        kn = n_nodes - 2
    fr = un - kn
    return kn, 1.0 - fr, fr


# ---- path and joint reference ------------------------------------------------------------------

@njit(cache=True, inline="always")
def _feed_command(feed_tab, feed_ds, s):
    """Commanded path speed at path position ``s``."""
    if feed_tab.shape[0] == 1:
        s_cmd = feed_tab[0]           # constant feed: no lookup
    else:
        s_cmd = _lookup(feed_tab, feed_ds, s)
    _keep_alive((feed_tab,))
    return s_cmd


@njit(cache=True, inline="always")
def _advance_path(st, feed_tab, feed_ds, amax, ramp_t, zv_half, zv_a1, omega, dt):
    """CNC interpolator: move the path speed toward the commanded feed, limited to ``amax``, then
    the path position, the time and the spindle angle.  Returns ``(s, v, phi)``.

    ``ramp_t > 0``: each change of the command starts a linear ramp from the current speed to it
    that lasts ``ramp_t`` (its acceleration ``|S_cmd - v| / ramp_t``, at most ``amax``), held
    until the command changes again (state ``S_RCMD``, ``S_RACC``).

    ``zv_half > 0``: a zero-vibration input shaper (Singer & Seering 1990) on the command: a change
    from ``u0`` to ``u1`` is applied as ``u0 + zv_a1 (u1 - u0)`` at once and ``u1`` ``zv_half``
    later (half the damped period of the mode it cancels; state ``S_RCMD``, ``S_ZPREV``,
    ``S_ZT``).  Exact (the shaper's convolution) for commands held at least ``zv_half``; a
    command that changes sooner restarts it from the previous command."""
    s = st[S_S]
    s_cmd = _feed_command(feed_tab, feed_ds, s)
    if zv_half > 0.0:
        if s_cmd != st[S_RCMD]:
            st[S_ZPREV] = st[S_RCMD]
            st[S_RCMD] = s_cmd
            st[S_ZT] = st[S_T]
        if st[S_T] - st[S_ZT] < zv_half:
            s_cmd = st[S_ZPREV] + zv_a1 * (s_cmd - st[S_ZPREV])
    v = st[S_V]
    dv = s_cmd - v
    if ramp_t > 0.0:
        if s_cmd != st[S_RCMD]:
            st[S_RCMD] = s_cmd
            a = abs(dv) / ramp_t
            st[S_RACC] = a if a < amax else amax
        lim = st[S_RACC] * dt
    else:
        lim = amax * dt
    if dv > lim:
        dv = lim
    elif dv < -lim:
        dv = -lim
    v += dv
    s += v * dt
    st[S_V] = v
    st[S_S] = s
    st[S_T] += dt
    phi = st[S_PHI] + omega * dt
    if phi >= 2.0 * math.pi:
        phi -= 2.0 * math.pi
    st[S_PHI] = phi
    return s, v, phi


@njit(cache=True, inline="always")
def _joint_reference(st, kn, f1, fr, v, node_ds, q_n, dq_n, q, qd, qref, qdref, dqv):
    """Fill the joint reference (cubic Hermite in s, exact at the nodes), its rate at path speed
    ``v``, the joint states and their error ``dqv = q - q_ref``."""
    h00 = (1 + 2 * fr) * f1 * f1
    h10 = fr * f1 * f1
    h01 = fr * fr * (3 - 2 * fr)
    h11 = fr * fr * (fr - 1)
    for j in range(N_JOINTS):
        qref[j] = (h00 * q_n[kn, j] + h10 * node_ds * dq_n[kn, j]
                   + h01 * q_n[kn + 1, j] + h11 * node_ds * dq_n[kn + 1, j])
        qdref[j] = _lerp(f1, fr, dq_n[kn, j], dq_n[kn + 1, j]) * v
        b = S_JOINT0 + j * S_JSTRIDE
        q[j] = st[b + J_Q]
        qd[j] = st[b + J_QD]
        dqv[j] = q[j] - qref[j]


@njit(cache=True, inline="always")
def _tool_jacobian(kn, f1, fr, jac_n, dqv, jx, jy, jz):
    """Fill the translational Jacobian rows and return the robot's tool deviation along Y,
    linearised about the reference (its error is ~ reach * dq^2)."""
    dy = 0.0
    for j in range(N_JOINTS):
        jx[j] = _lerp(f1, fr, jac_n[kn, 0, j], jac_n[kn + 1, 0, j])
        jy[j] = _lerp(f1, fr, jac_n[kn, 1, j], jac_n[kn + 1, 1, j])
        jz[j] = _lerp(f1, fr, jac_n[kn, 2, j], jac_n[kn + 1, 2, j])
        dy += jy[j] * dqv[j]
    return dy


# ---- cutting force -----------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _table_cell(depth, phi, tab_dh, n_rh, tab_np, pitch):
    """Cell of the step-averaged force table at radial depth ``depth`` and spindle angle ``phi``:
    immersion row ``kh`` with weight ``fh`` (held at the last row), and the two angle columns
    ``kp``, ``kp1`` (periodic over one tooth pitch) with weight ``fpp``."""
    uh = depth / tab_dh
    kh = int(uh)
    if kh > n_rh - 2:
        kh = n_rh - 2
        fh = 1.0
    else:
        fh = uh - kh
    up_ = phi / pitch
    up_ = (up_ - math.floor(up_)) * tab_np
    kp = int(up_)
    fpp = up_ - kp
    kp1 = kp + 1
    if kp >= tab_np:
        kp -= tab_np
    if kp1 >= tab_np:
        kp1 -= tab_np
    return kh, fh, kp, kp1, fpp


@njit(cache=True, inline="always")
def _bilinear(tab, kh, kp, kp1, w, ch):
    """Channel ``ch`` of ``tab`` in the cell ``(kh, kp, kp1)`` with the bilinear weights
    ``w = (w00, w01, w10, w11)``."""
    return (w[0] * tab[kh, kp, ch] + w[1] * tab[kh, kp1, ch]
            + w[2] * tab[kh + 1, kp, ch] + w[3] * tab[kh + 1, kp1, ch])


@njit(cache=True, inline="always")
def _runout_increments(rtab, kh, fh, phi, r_c):
    """Fill ``r_c`` with the runout increments (per-revolution table, the force table's immersion
    rows): bilinear in immersion and spindle angle."""
    rt_np = rtab.shape[1]
    ur = phi * (rt_np / (2.0 * math.pi))
    kr = int(ur)
    fra = ur - kr
    if kr >= rt_np:
        kr -= rt_np
    kr1 = kr + 1 if kr + 1 < rt_np else 0
    for ch in range(RUNOUT_CHANNELS):
        r_c[ch] = _lerp(1 - fh, fh, _lerp(1 - fra, fra, rtab[kh, kr, ch], rtab[kh, kr1, ch]),
                        _lerp(1 - fra, fra, rtab[kh + 1, kr, ch], rtab[kh + 1, kr1, ch]))


@njit(cache=True, inline="always")
def _cut_depth(wp_tab, wp_ds, s, dy, feedback):
    """Actual radial depth: the workpiece's at path position ``s``, plus the deviation ``dy``
    with ``feedback`` (the regenerative coupling), never negative."""
    depth = _lookup(wp_tab, wp_ds, s)
    if feedback:
        depth += dy
    if depth < 0.0:
        depth = 0.0
    return depth


@njit(cache=True, inline="always")
def _fade_in(t, fade):
    """Weight of the tooth-passing part of the force at time ``t``.

    The pass starts in steady cutting at the mean force; the tooth-passing part fades in over
    ``fade`` (raised cosine) so that switching it on does not kick the lightly damped link modes.
    """
    env = 1.0
    if t < fade:
        env = 0.5 - 0.5 * math.cos(math.pi * t / fade)
    return env


@njit(cache=True, inline="always")
def _empirical_force(fp, ftab, r_c, kh, kp, kp1, fh, fpp, depth, v, env, k_b, fz_per_v, v_cut, runout,
                     v_pow_at, v_pow):
    """Empirical force law (paper eq. 2) with the tooth-passing ripple of the force table.

    ``v_pow = (v_pow_at mm/s)^n3`` memoises the feed's power term: the feed is constant most of
    the time.  Returns ``(fx, fy, fz, spindle power, v_pow_at, v_pow)``.
    """
    n2 = fp[F_N2]
    n3 = fp[F_N3]
    ripple = fp[F_RIPPLE]
    ratio_feed = fp[F_RATIO_FEED]
    ratio_ax = fp[F_RATIO_AX]
    w = ((1 - fh) * (1 - fpp), (1 - fh) * fpp, fh * (1 - fpp), fh * fpp)
    g = _bilinear(ftab, kh, kp, kp1, w, T_SHAPE)
    r_shape = r_c[RT_SHAPE]
    if v != v_pow_at:
        v_pow_at = v
        v_pow = (v * 1e3) ** n3
    fmean = k_b * (depth * 1e3) ** n2 * v_pow
    if runout:                          # chip-area increment / (area per unit f_z) / f_z
        g += r_shape / (v * fz_per_v)
    fn = fmean * (1.0 + env * ripple * (g - 1.0))
    fyw = fn
    fxw = ratio_feed * abs(fn)          # opposes travel (travel is -X)
    fzw = ratio_ax * abs(fn)
    power = abs(fxw) * v_cut            # up-milling, small immersion: F_t ~ F_feed
    return fxw, fyw, fzw, power, v_pow_at, v_pow


@njit(cache=True, inline="always")
def _mechanistic_force(fp, ftab, r_c, kh, kp, kp1, fh, fpp, v, env, fz_per_v, v_cut, runout):
    """Mechanistic (edge-force) law from the tabulated cutting and edge coefficients; the pass's
    initial mean force fades into it with ``env``.  Returns ``(fx, fy, fz, spindle power)``."""
    init_x = fp[F_INIT_X]
    init_y = fp[F_INIT_Y]
    init_z = fp[F_INIT_Z]
    w = ((1 - fh) * (1 - fpp), (1 - fh) * fpp, fh * (1 - fpp), fh * fpp)
    c_x = _bilinear(ftab, kh, kp, kp1, w, T_CX)
    c_y = _bilinear(ftab, kh, kp, kp1, w, T_CY)
    c_a = _bilinear(ftab, kh, kp, kp1, w, T_CA)
    e_x = _bilinear(ftab, kh, kp, kp1, w, T_EX)
    e_y = _bilinear(ftab, kh, kp, kp1, w, T_EY)
    e_a = _bilinear(ftab, kh, kp, kp1, w, T_EA)
    c_t = _bilinear(ftab, kh, kp, kp1, w, T_CT)
    e_t = _bilinear(ftab, kh, kp, kp1, w, T_ET)
    r_x = r_c[RT_X]
    r_y = r_c[RT_Y]
    r_a = r_c[RT_A]
    r_t = r_c[RT_T]                     # stays 0 without runout
    fz_tooth = v * fz_per_v
    f_feed = fz_tooth * c_x + e_x
    f_norm = fz_tooth * c_y + e_y
    f_ax = fz_tooth * c_a + e_a
    if runout:                          # faded in with the tooth-passing part (env below)
        f_feed += r_x
        f_norm += r_y
        f_ax += r_a
    fxw = (1.0 - env) * init_x - env * f_feed
    fyw = (1.0 - env) * init_y + env * f_norm
    fzw = (1.0 - env) * init_z + env * f_ax
    power = (fz_tooth * c_t + e_t + r_t) * v_cut
    return fxw, fyw, fzw, power


@njit(cache=True, inline="always")
def _external_load(fp, model, t):
    """Test load instead of cutting: constant ``F_EXT_*`` plus a sine on Fy, or Fy switching
    sign (square wave).  Returns ``(fx, fy, fz)``."""
    fxw = fp[F_EXT_X]
    fy0 = fp[F_EXT_Y]
    fzw = fp[F_EXT_Z]
    amp = fp[F_EXT_AMP]
    w = 2.0 * math.pi * fp[F_EXT_HZ] * t
    if model == MODEL_EXT_SINE:
        fyw = fy0 + amp * math.sin(w)
    else:
        fyw = fy0 if math.sin(w) >= 0.0 else -fy0
    return fxw, fyw, fzw


# ---- drives ------------------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _sample_sensor_noise(st, rng, res_noise, enc_noise, sensor_dt):
    """Draw new resolver and encoder noise when a sensor sample is due.

    The noise is drawn per sensor sample (drive rate, ``sensor_dt``) and held in between, so
    that its spectrum does not depend on the integration step.
    """
    if (res_noise > 0.0 or enc_noise > 0.0) and st[S_T] >= st[S_NEXT]:
        st[S_NEXT] += sensor_dt
        for j in range(N_JOINTS):
            b = S_JOINT0 + j * S_JSTRIDE
            st[b + J_NR] = res_noise * _rand_unit(rng)
            st[b + J_NE] = enc_noise * _rand_unit(rng)
    _keep_alive((st, rng))


@njit(cache=True, inline="always")
def _observe(st, i_pos, i_vel, meas, dt, k1, k2):
    """One step of a tracking observer (position ``st[i_pos]``, speed ``st[i_vel]``) toward the
    measured angle ``meas``; returns the speed estimate."""
    e = meas - st[i_pos]
    st[i_pos] += (st[i_vel] * dt + k1 * e)
    st[i_vel] += k2 * e
    return st[i_vel]


@njit(cache=True, inline="always")
def _current_loop(st, i, tau_cmd, cur_a, ideal):
    """Actual motor torque: the command itself, or the first-order current loop's state
    ``st[i]`` moved toward it by ``cur_a``."""
    if ideal:
        tau = tau_cmd
    else:
        tau = st[i] + cur_a * (tau_cmd - st[i])
        st[i] = tau
    _keep_alive((st,))
    return tau


@njit(cache=True, inline="always")
def _gear_torque(th, om, N, q, qd, C, chi, bl):
    """Gear torque on the link side from motor angle/speed ``th, om`` and link ``q, qd``:
    stiffness with a backlash dead zone, damping only while in contact."""
    x = _deadzone(th / N - q, bl)
    return C * x + (chi * (om / N - qd) if x != 0.0 else 0.0)


@njit(cache=True, inline="always")
def _rotor_speed(om, tau, tg, N, bm, Jm, dt):
    """Motor speed after one step under motor torque ``tau`` and gear torque ``tg``."""
    return om + (tau - tg / N - bm * om) / Jm * dt


@njit(cache=True, inline="always")
def _speed_command(st, b, dp, j, q, qd, qref, qdref, dt, sensors):
    """Sensors and position loop of joint ``j``: returns ``(om_ref, omp_meas, qd_meas,
    thp_meas)``, the motor-speed command, the measured motor speed and link speed, and the
    resolver's reading of the motor angle.

    ``sensors = (motor_obs, res_step, k1, k2, link_obs, enc_step, k1l, k2l)``: without a
    sensor effect (``*_obs`` False) the angle and speed are ideal.  The dual drive closes an
    outer loop on the link angle (``J_U`` integrates its error) with link-speed feedback.
    """
    motor_obs, res_step, k1, k2, link_obs, enc_step, k1l, k2l = sensors
    N = dp[j, D_N]
    thp = st[b + J_THP]
    if motor_obs:                       # motor-shaft sensor (resolver) and its observer
        th_meas = _quant(thp + st[b + J_NR], res_step)
        omp_meas = _observe(st, b + J_THE, b + J_OME, th_meas, dt, k1, k2)
        thp_meas = th_meas
    else:
        thp_meas = thp
        omp_meas = st[b + J_OMP]
    if dp[j, D_DUAL] > 0.5:
        if link_obs:                    # link sensor (encoder) and its observer
            q_m = _quant(q + st[b + J_NE], enc_step)
            qd_meas = _observe(st, b + J_QE, b + J_QDE, q_m, dt, k1l, k2l)
            q_meas = q_m
        else:
            q_meas = q
            qd_meas = qd
        st[b + J_U] += (qref - q_meas) / dp[j, D_TPC] * dt
        th_ref = N * (qref + st[b + J_U])
        om_ref = dp[j, D_KPP] * (th_ref - thp_meas) + N * qdref \
            + N * dp[j, D_KIMP] * (qdref - qd_meas)
    else:
        qd_meas = qd
        th_ref = N * qref
        om_ref = dp[j, D_KPP] * (th_ref - thp_meas) + N * qdref
    _keep_alive((st, dp))
    return om_ref, omp_meas, qd_meas, thp_meas


@njit(cache=True, inline="always")
def _load_observer(st, b, th_meas, tau_m, Jm, bm, dt, dob):
    """One step of the CNC's load-torque observer of a motor: a model of the rotor driven by
    the known motor torque ``tau_m``, corrected toward the measured angle ``th_meas``, with the
    gear's torque on the rotor (``J_DLD``) and its rate (``J_DLR``) as states that the model
    does not drive.  ``dob = (on, w)``: the error dynamics' four poles at ``-w``."""
    w = dob[1]
    e = th_meas - st[b + J_DTH]
    om = st[b + J_DOM]
    ld = st[b + J_DLD]
    st[b + J_DTH] += (om + 4.0 * w * e) * dt
    st[b + J_DOM] += ((tau_m - bm * om - ld) / Jm + 6.0 * w * w * e) * dt
    st[b + J_DLD] += (st[b + J_DLR] - 4.0 * Jm * w * w * w * e) * dt
    st[b + J_DLR] -= Jm * w * w * w * w * e * dt
    _keep_alive((st,))


@njit(cache=True, inline="always")
def _joint_drive(st, dp, j, q, qd, qref, qdref, dqv, dt, sensors, loops, dob, acc, rec_n):
    """Advance the drive of joint ``j`` (primary motor, and the loader motor of a dual drive).

    ``loops = (spd_sat, sat, ideal_current, cur_a)``; ``dob``: the load-torque observer
    (:func:`_load_observer`; traditional drive with a resolver only).  Adds the joint's recorded channels to
    ``acc`` when recording.  Returns ``(tau_link, torque_ratio)``: the gear torque(s) on the
    link and the primary's |torque command| / peak torque.
    """
    spd_sat, sat, ideal_current, cur_a = loops
    b = S_JOINT0 + j * S_JSTRIDE
    N = dp[j, D_N]
    C = dp[j, D_C]
    chi = dp[j, D_CHI]
    bl = dp[j, D_B]
    Jm = dp[j, D_JM]
    bm = dp[j, D_BM]
    thp = st[b + J_THP]
    omp = st[b + J_OMP]
    om_ref, omp_meas, qd_meas, thp_meas = _speed_command(st, b, dp, j, q, qd, qref, qdref, dt, sensors)
    if spd_sat:
        wmax_j = dp[j, D_WMAX]
        if om_ref > wmax_j:
            om_ref = wmax_j
        elif om_ref < -wmax_j:
            om_ref = -wmax_j
    e_om = om_ref - omp_meas
    tau_cmd = dp[j, D_KV] * (e_om + st[b + J_IV] / dp[j, D_TIV])
    tmax = dp[j, D_TMAX]
    saturated = abs(tau_cmd) >= tmax
    if sat and saturated:
        tau_cmd = tmax if tau_cmd > 0 else -tmax     # no integration while saturated
    else:
        st[b + J_IV] += e_om * dt
    tau_m = _current_loop(st, b + J_TQ, tau_cmd, cur_a, ideal_current)
    ratio = abs(tau_cmd) / tmax
    tg = _gear_torque(thp, omp, N, q, qd, C, chi, bl)
    if dob[0] and sensors[0] and dp[j, D_DUAL] < 0.5:
        _load_observer(st, b, thp_meas, tau_m, Jm, bm, dt, dob)
    st[b + J_OMP] = _rotor_speed(omp, tau_m, tg, N, bm, Jm, dt)
    tl_link = tg
    tau_l = 0.0
    tgl = 0.0
    if dp[j, D_DUAL] > 0.5:
        thl = st[b + J_THL]
        oml = st[b + J_OML]
        # loader: constant preload with active damping of its rotor on the gear (its own
        # resolver speed against the link speed)
        tau_lc = -dp[j, D_PRE] / N - dp[j, D_KDL] * (oml - N * qd_meas)
        tau_l = _current_loop(st, b + J_TQL, tau_lc, cur_a, ideal_current)
        tgl = _gear_torque(thl, oml, N, q, qd, C, chi, bl)
        st[b + J_OML] = _rotor_speed(oml, tau_l, tgl, N, bm, Jm, dt)
        st[b + J_THL] = thl + st[b + J_OML] * dt
        tl_link += tgl
    st[b + J_THP] = thp + st[b + J_OMP] * dt
    if rec_n > 0:
        ra = R_JOINT0 + j * R_JSTRIDE
        acc[ra + RJ_LINK_ERR] += dqv
        acc[ra + RJ_MOTOR_ERR] += thp / N - qref
        acc[ra + RJ_GEAR_P] += tg
        acc[ra + RJ_GEAR_L] += tgl
        acc[ra + RJ_TAU_M] += tau_m
        acc[ra + RJ_TAU_L] += tau_l
    _keep_alive((st, dp, acc))
    return tl_link, ratio


# ---- manipulator dynamics (Pinocchio tables) ---------------------------------------------------

@njit(cache=True, inline="always")
def _interp_matrices(kn, f1, fr, minv_n, cm_n, minv, cm):
    """Fill M^-1 and dg/dq at the path position (weights ``f1, fr`` in interval ``kn``)."""
    for i in range(N_JOINTS):
        for j in range(N_JOINTS):
            minv[i, j] = _lerp(f1, fr, minv_n[kn, i, j], minv_n[kn + 1, i, j])
            cm[i, j] = _lerp(f1, fr, cm_n[kn, i, j], cm_n[kn + 1, i, j])


@njit(cache=True, inline="always")
def _rigid_body(st, kn, f1, fr, v, dt, g_n, cor_n, minv, cm, tlink, text, q, qd, dqv, rhs):
    """Semi-implicit Euler step of the links: ``qdd = M^-1 (tau_gear + J^T F - g - dg/dq dq -
    C v^2)``, velocity first, then position from the new velocity.

    Gravity is expanded about the reference (``g`` at the reference plus ``dg/dq dq``) and the
    Coriolis term follows the path speed ``v``; ``rhs`` is scratch.
    """
    v2 = v * v
    for i in range(N_JOINTS):
        acc_i = tlink[i] + text[i] - _lerp(f1, fr, g_n[kn, i], g_n[kn + 1, i]) \
            - _lerp(f1, fr, cor_n[kn, i], cor_n[kn + 1, i]) * v2
        for j in range(N_JOINTS):
            acc_i -= cm[i, j] * dqv[j]
        rhs[i] = acc_i
    for i in range(N_JOINTS):
        a = 0.0
        for j in range(N_JOINTS):
            a += minv[i, j] * rhs[j]
        b = S_JOINT0 + i * S_JSTRIDE
        qd_new = qd[i] + a * dt
        st[b + J_QD] = qd_new
        st[b + J_Q] = q[i] + qd_new * dt


# ---- statistics and records --------------------------------------------------------------------

@njit(cache=True, inline="always")
def _accumulate_stats(stats, dt, dy, dcut, fxw, fyw, fzw, depth, power, v, max_torq, adm,
                      fz_per_v, fz_max, p_max, f_max2, f2_max_seen):
    """Add one step to the full-rate statistics; returns the new largest |F|^2 seen.

    The maximum force is tracked as |F|^2 (``f2_max_seen``) so that the square root is taken
    only when it grows.
    """
    ady = abs(dy)
    stats[ST_INT_ABS] += ady * dt
    stats[ST_INT_DY] += dy * dt
    stats[ST_INT_FY] += fyw * dt
    stats[ST_INT_FX] += fxw * dt
    stats[ST_INT_DEPTH] += depth * dt
    stats[ST_INT_S] += v * dt
    stats[ST_INT_CUT] += dcut * dt
    stats[ST_TIME] += dt
    if ady > stats[ST_MAX_ABS]:
        stats[ST_MAX_ABS] = ady
    if dy < stats[ST_MIN_DY]:
        stats[ST_MIN_DY] = dy
    if dy > stats[ST_MAX_DY]:
        stats[ST_MAX_DY] = dy
    if abs(fyw) > stats[ST_MAX_FY]:
        stats[ST_MAX_FY] = abs(fyw)
    if max_torq > stats[ST_MAX_TORQ]:
        stats[ST_MAX_TORQ] = max_torq
    if ady > adm:
        stats[ST_TIME_OVER] += dt
    if max_torq >= 1.0:
        stats[ST_TIME_SAT] += dt
    if v * fz_per_v > fz_max and depth > 0.0:
        stats[ST_TIME_CHIP] += dt
    if power > stats[ST_MAX_POWER]:
        stats[ST_MAX_POWER] = power
    if power > p_max:
        stats[ST_TIME_POWER] += dt
    f2 = fxw * fxw + fyw * fyw + fzw * fzw
    if f2 > f2_max_seen:
        f2_max_seen = f2
        stats[ST_MAX_FORCE] = math.sqrt(f2)
    if f2 > f_max2:
        stats[ST_TIME_FORCE] += dt
    _keep_alive((stats,))
    return f2_max_seen


@njit(cache=True, inline="always")
def _record(out, rec_pos, acc, cnt, wmin, wmax, rec_n, t, s, v, dy, fxw, fyw, depth, dcut, power):
    """Add one step to the record window (``acc`` sums, ``cnt`` steps, deviation range
    ``wmin..wmax``); after ``rec_n`` steps write its means to ``out[rec_pos]`` (while there is
    room) and start a new window.  Returns ``(rec_pos, cnt, wmin, wmax)``."""
    acc[R_DY_MEAN] += dy
    acc[R_FY] += fyw
    acc[R_FX] += fxw
    acc[R_DEPTH] += depth
    acc[R_CUT] += dcut
    acc[R_POWER] += power
    if dy < wmin:
        wmin = dy
    if dy > wmax:
        wmax = dy
    cnt += 1
    if cnt == rec_n:
        if rec_pos < out.shape[0]:
            out[rec_pos, R_T] = t
            out[rec_pos, R_S] = s
            out[rec_pos, R_V] = v
            out[rec_pos, R_DY_MIN] = wmin
            out[rec_pos, R_DY_MAX] = wmax
            for c_ in range(R_DY_MEAN, REC_SIZE):
                if c_ != R_DY_MIN and c_ != R_DY_MAX:
                    out[rec_pos, c_] = acc[c_] / cnt
            rec_pos += 1
        for c_ in range(REC_SIZE):
            acc[c_] = 0.0
        cnt = 0
        wmin = 1e300
        wmax = -1e300
    _keep_alive((out, acc))
    return rec_pos, cnt, wmin, wmax


# ---- the step loop -----------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _log_links(st, llog, left, every, read, enc_step):
    """With ``left`` steps of the run to go: if a row of ``llog`` is due (every ``every``
    steps, the last at the end) and the log reaches back that far, write the link angles
    into it, as the link encoders read them (``read``: the held noise added, quantised) or
    the true ones."""
    if llog.shape[0] > 0 and left % every == 0:        # no log (the hot path's case): one test
        row = llog.shape[0] - 1 - left // every
        if row >= 0:
            for j in range(N_JOINTS):
                b = S_JOINT0 + j * S_JSTRIDE
                llog[row, j] = _quant(st[b + J_Q] + st[b + J_NE], enc_step) if read else st[b + J_Q]
    _keep_alive((st, llog))


@njit(cache=True, error_model="numpy")
def run(st, n_steps, dt, dp, fp, eff,
        node_ds, q_n, dq_n, minv_n, jac_n, g_n, cm_n, cor_n,
        wp_tab, wp_ds, feed_tab, feed_ds, ftab, tab_dh, tab_np, rtab, rng,
        s_end, stats, out, rec_n, rec_pos, llog, llog_every, llog_read):
    """Advance the system; returns ``(status, steps_done, records_written)``.

    ``llog`` (rows, N_JOINTS), if it has rows, receives the link angles every ``llog_every``
    steps over the last rows of the ``n_steps``, its last row at the end: the link encoders'
    reading with ``llog_read`` (what a CNC logs), else the true angles (a twin's own).  Rows
    the run does not reach (it ended early, or is shorter) are left as they were.

    Stops early with ``STATUS_END`` when the path position reaches ``s_end`` and with
    ``STATUS_DIVERGED`` when the deviation is not finite or exceeds ``eff[E_DIVERGE]``.

    Compiled with ``error_model="numpy"``: a float division by zero would give inf/nan instead
    of raising ZeroDivisionError.  No divisor here can be zero (each is a parameter validated
    positive, a table step, or guarded by a test: ``k_cut > 0``, ``t < fade``, ``v > 0``, a
    window of ``cnt >= 1`` steps); the model only drops the raise paths, which would keep
    numba from pruning the refcount operations of the inlined helpers (see above).
    """
    n_nodes = q_n.shape[0]
    model = int(fp[F_MODEL])
    omega = fp[F_OMEGA]
    teeth = fp[F_TEETH]
    pitch = 2.0 * math.pi / teeth
    v_cut = fp[F_R] * omega                       # cutting speed at the cutter periphery
    amax = eff[E_AMAX]
    ramp_t = eff[E_RAMP_T]
    zv_half = eff[E_ZV_HALF]
    zv_a1 = eff[E_ZV_A1]
    res_noise = eff[E_RES_NOISE]
    enc_noise = eff[E_ENC_NOISE]
    w_o = eff[E_OBS_W]
    w_l = eff[E_LOBS_W]
    # without quantisation or noise a sensor is ideal (no observer); the observers are
    # critically damped trackers
    sensors = (eff[E_RES_STEP] > 0.0 or res_noise > 0.0, eff[E_RES_STEP], 2.0 * w_o * dt, w_o * w_o * dt,
               eff[E_ENC_STEP] > 0.0 or enc_noise > 0.0, eff[E_ENC_STEP], 2.0 * w_l * dt, w_l * w_l * dt)
    cur_a = eff[E_CUR_A]
    dob = (eff[E_DOB_W] > 0.0, eff[E_DOB_W])
    loops = (eff[E_SPD_SAT] > 0.5, eff[E_SAT] > 0.5, cur_a >= 1.0, cur_a)
    k_cut = eff[E_KCUT]
    runout = rtab.shape[0] > 1                    # a (1, 1, RUNOUT_CHANNELS) table: no runout
    n_rh = ftab.shape[0]
    k_b = fp[F_SIGN] * fp[F_KF] * fp[F_BMM] ** fp[F_N1]
    fz_per_v = 2.0 * math.pi / (teeth * omega)       # feed per tooth per unit path speed
    sensor_dt = eff[E_SENSOR_DT]
    adm = eff[E_ADM]
    fz_max = eff[E_FZ_MAX]
    p_max = eff[E_P_MAX]
    f_max2 = eff[E_F_MAX] * eff[E_F_MAX]
    f2_max_seen = stats[ST_MAX_FORCE] ** 2

    q = np.empty(N_JOINTS)
    qd = np.empty(N_JOINTS)
    qref = np.empty(N_JOINTS)
    qdref = np.empty(N_JOINTS)
    tlink = np.empty(N_JOINTS)
    text = np.empty(N_JOINTS)
    rhs = np.empty(N_JOINTS)
    dqv = np.empty(N_JOINTS)
    jx = np.empty(N_JOINTS)
    jy = np.empty(N_JOINTS)
    jz = np.empty(N_JOINTS)
    acc = np.zeros(REC_SIZE)
    minv = np.empty((N_JOINTS, N_JOINTS))
    cm = np.empty((N_JOINTS, N_JOINTS))
    r_c = np.zeros(RUNOUT_CHANNELS)
    v_pow_at = -1.0                               # no path speed yet
    v_pow = 0.0
    enc_step = eff[E_ENC_STEP]
    k_last = -1
    wmin = 1e300
    wmax = -1e300
    cnt = 0
    status = STATUS_OK
    step = 0
    _log_links(st, llog, n_steps, llog_every, llog_read, enc_step)        # the reading at the start
    while step < n_steps:
        s, v, phi = _advance_path(st, feed_tab, feed_ds, amax, ramp_t, zv_half, zv_a1, omega, dt)
        kn, f1, fr = _node(s, node_ds, n_nodes)
        _joint_reference(st, kn, f1, fr, v, node_ds, q_n, dq_n, q, qd, qref, qdref, dqv)
        # tool deviation along Y: the robot's plus the cutter's own bending (quasi-static, from
        # the previous step's force)
        dy = _tool_jacobian(kn, f1, fr, jac_n, dqv, jx, jy, jz)
        dcut = st[S_CUT]
        if k_cut > 0.0:
            dy += dcut

        # blow-up anywhere (a joint that does not move the tool along Y included)
        if not (abs(dy) < eff[E_DIVERGE]) or not (abs(dqv[0]) + abs(dqv[1]) + abs(dqv[2]) + abs(dqv[3])
                                                   < eff[E_DIVERGE_Q]):
            status = STATUS_DIVERGED
            break

        if model > MODEL_MECHANISTIC:
            fxw, fyw, fzw = _external_load(fp, model, st[S_T])
            depth = 0.0
            power = 0.0
        else:
            depth = _cut_depth(wp_tab, wp_ds, s, dy, fp[F_FEEDBACK] > 0.5)
            fxw = fyw = fzw = power = 0.0
            if v > 0.0 and depth > 0.0:
                kh, fh, kp, kp1, fpp = _table_cell(depth, phi, tab_dh, n_rh, tab_np, pitch)
                if runout:
                    _runout_increments(rtab, kh, fh, phi, r_c)
                env = _fade_in(st[S_T], fp[F_FADE])
                if model == MODEL_EMPIRICAL:
                    fxw, fyw, fzw, power, v_pow_at, v_pow = _empirical_force(
                        fp, ftab, r_c, kh, kp, kp1, fh, fpp, depth, v, env, k_b, fz_per_v, v_cut, runout,
                        v_pow_at, v_pow)
                else:
                    fxw, fyw, fzw, power = _mechanistic_force(fp, ftab, r_c, kh, kp, kp1, fh, fpp, v, env,
                                                              fz_per_v, v_cut, runout)
        if k_cut > 0.0:
            st[S_CUT] = fyw / k_cut
        for j in range(N_JOINTS):
            text[j] = jx[j] * fxw + jy[j] * fyw + jz[j] * fzw

        _sample_sensor_noise(st, rng, res_noise, enc_noise, sensor_dt)
        max_torq = 0.0
        for j in range(N_JOINTS):
            tlink[j], ratio = _joint_drive(st, dp, j, q[j], qd[j], qref[j], qdref[j], dqv[j], dt,
                                           sensors, loops, dob, acc, rec_n)
            if ratio > max_torq:
                max_torq = ratio

        # M^-1 and dg/dq change by ~0.2 %/mm: re-interpolated every MAT_REFRESH steps (< 6 um of
        # path at 7 mm/s).  g, J and the Coriolis term are interpolated every step because their
        # torques must stay continuous.
        if step % MAT_REFRESH == 0 or kn != k_last:
            k_last = kn
            _interp_matrices(kn, f1, fr, minv_n, cm_n, minv, cm)
        _rigid_body(st, kn, f1, fr, v, dt, g_n, cor_n, minv, cm, tlink, text, q, qd, dqv, rhs)

        f2_max_seen = _accumulate_stats(stats, dt, dy, dcut, fxw, fyw, fzw, depth, power, v, max_torq,
                                        adm, fz_per_v, fz_max, p_max, f_max2, f2_max_seen)
        step += 1
        _log_links(st, llog, n_steps - step, llog_every, llog_read, enc_step)
        if rec_n > 0:
            rec_pos, cnt, wmin, wmax = _record(out, rec_pos, acc, cnt, wmin, wmax, rec_n, st[S_T], s, v,
                                               dy, fxw, fyw, depth, dcut, power)
        if s >= s_end:
            status = STATUS_END
            break
    return status, step, rec_pos
