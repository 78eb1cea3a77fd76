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

Layouts (indices are module constants so the Python side never uses magic numbers).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---- state vector ------------------------------------------------------------------------------
S_T, S_S, S_V, S_PHI, S_CUT, S_NEXT = 0, 1, 2, 3, 4, 5   # time, path position s, path speed,
S_JOINT0, S_JSTRIDE = 8, 16                    # spindle angle, cutter deflection along Y, next
(J_Q, J_QD, J_THP, J_OMP, J_IV, J_U, J_THL, J_OML,       # sensor sample time; per-joint blocks:
 J_THE, J_OME, J_QE, J_QDE, J_TQ, J_TQL,                # link, primary motor, integrators, loader,
 J_NR, J_NE) = range(16)                                # observers, actual torques, held noise
STATE_SIZE = S_JOINT0 + 4 * S_JSTRIDE

# ---- drive parameters (per joint row) ----------------------------------------------------------
(D_N, D_C, D_CHI, D_B, D_JM, D_BM, D_KV, D_TIV, D_KPP, D_TMAX, D_DUAL, D_TPC, D_KIMP, D_PRE, D_KDL,
 D_WMAX) = range(16)
DRIVE_SIZE = 16

# ---- force parameters --------------------------------------------------------------------------
(F_MODEL, F_KF, F_N1, F_N2, F_N3, F_SIGN, F_BMM, F_OMEGA, F_TEETH, F_R, F_TANB, F_UP, F_KTC, F_KRC,
 F_KAC, F_KTE, F_KRE, F_KAE, F_NSL, F_EXT_X, F_EXT_Y, F_EXT_Z, F_EXT_AMP, F_EXT_HZ, F_RIPPLE,
 F_FEEDBACK, F_RATIO_FEED, F_RATIO_AX, F_FADE, F_INIT_X, F_INIT_Y, F_INIT_Z) = range(32)
FORCE_SIZE = 32
MODEL_EMPIRICAL, MODEL_MECHANISTIC, MODEL_EXT_SINE, MODEL_EXT_SQUARE = 0, 1, 2, 3

# ---- force table channels (per immersion row, per angle over one tooth pitch) --------------------
T_SHAPE, T_CX, T_CY, T_CA, T_EX, T_EY, T_EA, T_CT, T_ET = range(9)
TABLE_CHANNELS = 9
# ---- runout table channels (per immersion row, per angle over one revolution) ------------------
RT_SHAPE, RT_X, RT_Y, RT_A, RT_T = range(5)
RUNOUT_CHANNELS = 5

# ---- effects -----------------------------------------------------------------------------------
(E_RES_STEP, E_ENC_STEP, E_SAT, E_AMAX, E_DIVERGE, E_ADM, E_RES_NOISE, E_ENC_NOISE, E_OBS_W,
 E_CUR_A, E_SPD_SAT, E_KCUT, E_FZ_MAX, E_P_MAX, E_F_MAX, E_LOBS_W, E_DIVERGE_Q, E_SENSOR_DT) = range(18)
EFFECT_SIZE = 18

# ---- statistics accumulated at full rate -------------------------------------------------------
(ST_INT_ABS, ST_MAX_ABS, ST_INT_FY, ST_TIME, ST_TIME_OVER, ST_INT_DEPTH, ST_MAX_FY, ST_MAX_TORQ,
 ST_MIN_DY, ST_MAX_DY, ST_INT_DY, ST_INT_FX, ST_INT_S, ST_TIME_CHIP, ST_MAX_POWER, ST_TIME_POWER,
 ST_TIME_SAT, ST_TIME_FORCE, ST_MAX_FORCE, ST_INT_CUT) = range(20)
STATS_SIZE = 20
# how interval statistics combine into longer spans (see simulate.merge_stats)
STATS_SUMMED = (ST_INT_ABS, ST_INT_FY, ST_TIME, ST_TIME_OVER, ST_INT_DEPTH, ST_INT_DY, ST_INT_FX,
                ST_INT_S, ST_TIME_CHIP, ST_TIME_POWER, ST_TIME_SAT, ST_TIME_FORCE, ST_INT_CUT)
STATS_MAXIMA = (ST_MAX_ABS, ST_MAX_FY, ST_MAX_TORQ, ST_MAX_DY, ST_MAX_POWER, ST_MAX_FORCE)
STATS_MINIMA = (ST_MIN_DY,)

# ---- recorded channels (per record window) -----------------------------------------------------
R_T, R_S, R_V, R_DY_MEAN, R_DY_MIN, R_DY_MAX, R_FY, R_FX, R_DEPTH, R_CUT, R_POWER = range(11)
R_JOINT0, R_JSTRIDE = 11, 6
RJ_LINK_ERR, RJ_MOTOR_ERR, RJ_GEAR_P, RJ_GEAR_L, RJ_TAU_M, RJ_TAU_L = range(6)
REC_SIZE = R_JOINT0 + 4 * R_JSTRIDE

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


@njit(cache=True)
def run(st, n_steps, dt, dp, fp, eff,
        node_ds, q_n, dq_n, minv_n, jac_n, g_n, cm_n, cor_n,
        wp_tab, wp_ds, feed_tab, feed_ds, ftab, tab_dh, tab_np, rtab, rng,
        s_end, stats, out, rec_n, rec_pos):
    """Advance the system; returns ``(status, steps_done, records_written)``.

    Stops early with ``STATUS_END`` when the path position reaches ``s_end`` and with
    ``STATUS_DIVERGED`` when the deviation is not finite or exceeds ``eff[E_DIVERGE]``.
    """
    n_nodes = q_n.shape[0]
    model = int(fp[F_MODEL])
    omega = fp[F_OMEGA]
    teeth = fp[F_TEETH]
    pitch = 2.0 * math.pi / teeth
    v_cut = fp[F_R] * omega                       # cutting speed at the cutter periphery
    amax = eff[E_AMAX]
    res_step = eff[E_RES_STEP]
    enc_step = eff[E_ENC_STEP]
    res_noise = eff[E_RES_NOISE]
    enc_noise = eff[E_ENC_NOISE]
    motor_obs = res_step > 0.0 or res_noise > 0.0     # else: ideal motor angle and speed
    link_obs = enc_step > 0.0 or enc_noise > 0.0      # else: ideal link angle and speed
    w_o = eff[E_OBS_W]
    k1 = 2.0 * w_o * dt                               # critically damped tracking observers
    k2 = w_o * w_o * dt
    w_l = eff[E_LOBS_W]
    k1l = 2.0 * w_l * dt
    k2l = w_l * w_l * dt
    cur_a = eff[E_CUR_A]
    ideal_current = cur_a >= 1.0
    sat = eff[E_SAT] > 0.5
    spd_sat = eff[E_SPD_SAT] > 0.5
    k_cut = eff[E_KCUT]
    fz_max = eff[E_FZ_MAX]
    p_max = eff[E_P_MAX]
    f_max = eff[E_F_MAX]
    adm = eff[E_ADM]
    n_wp = wp_tab.shape[0]
    n_feed = feed_tab.shape[0]
    n_rh = ftab.shape[0]
    runout = rtab.shape[0] > 1                    # a (1, 1, RUNOUT_CHANNELS) table: no runout
    rt_np = rtab.shape[1]
    r_c = np.zeros(RUNOUT_CHANNELS)
    max_rec = out.shape[0]
    k_b = fp[F_SIGN] * fp[F_KF] * fp[F_BMM] ** fp[F_N1]
    fz_per_v = 2.0 * math.pi / (teeth * omega)       # feed per tooth per unit path speed
    f_max2 = f_max * f_max
    f2_max_seen = stats[ST_MAX_FORCE] ** 2
    v_pow_at = -1.0
    v_pow = 0.0

    q = np.empty(4)
    qd = np.empty(4)
    qref = np.empty(4)
    qdref = np.empty(4)
    tlink = np.empty(4)
    text = np.empty(4)
    rhs = np.empty(4)
    dqv = np.empty(4)
    jx = np.empty(4)
    jy = np.empty(4)
    jz = np.empty(4)
    acc = np.zeros(REC_SIZE)
    minv = np.empty((4, 4))
    cm = np.empty((4, 4))
    c = np.empty(TABLE_CHANNELS)
    k_last = -1
    wmin = 1e300
    wmax = -1e300
    cnt = 0
    status = STATUS_OK
    step = 0
    while step < n_steps:
        # ---------------- path reference (CNC interpolator with acceleration limit) ----------
        s = st[S_S]
        if n_feed == 1:
            s_cmd = feed_tab[0]
        else:
            uf = s / feed_ds
            kf = int(uf)
            if kf >= n_feed - 1:
                s_cmd = feed_tab[n_feed - 1]
            else:
                ff = uf - kf
                s_cmd = feed_tab[kf] * (1.0 - ff) + feed_tab[kf + 1] * ff
        v = st[S_V]
        dv = s_cmd - v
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

        un = s / node_ds
        kn = int(un)
        if kn > n_nodes - 2:
            kn = n_nodes - 2
        fr = un - kn
        f1 = 1.0 - fr
        h00 = (1 + 2 * fr) * f1 * f1
        h10 = fr * f1 * f1
        h01 = fr * fr * (3 - 2 * fr)
        h11 = fr * fr * (fr - 1)
        for j in range(4):
            qref[j] = (h00 * q_n[kn, j] + h10 * node_ds * dq_n[kn, j]
                       + h01 * q_n[kn + 1, j] + h11 * node_ds * dq_n[kn + 1, j])
            qdref[j] = (f1 * dq_n[kn, j] + fr * dq_n[kn + 1, j]) * v
            b = S_JOINT0 + j * S_JSTRIDE
            q[j] = st[b + J_Q]
            qd[j] = st[b + J_QD]
            dqv[j] = q[j] - qref[j]

        # tool deviation along Y: robot (linearised about the reference; error ~ reach dq^2)
        # plus the cutter's own bending (quasi-static, from the previous step's force)
        dy = 0.0
        for j in range(4):
            jx[j] = f1 * jac_n[kn, 0, j] + fr * jac_n[kn + 1, 0, j]
            jy[j] = f1 * jac_n[kn, 1, j] + fr * jac_n[kn + 1, 1, j]
            jz[j] = f1 * jac_n[kn, 2, j] + fr * jac_n[kn + 1, 2, j]
            dy += jy[j] * dqv[j]
        dcut = st[S_CUT]
        if k_cut > 0.0:
            dy += dcut

        # blow-up anywhere (a joint that does not move the tool along Y included)
        if not (abs(dy) < eff[E_DIVERGE]) or not (abs(dqv[0]) + abs(dqv[1]) + abs(dqv[2]) + abs(dqv[3])
                                                   < eff[E_DIVERGE_Q]):
            status = STATUS_DIVERGED
            break

        # ---------------- cutting force ------------------------------------------------------
        fxw = 0.0
        fyw = 0.0
        fzw = 0.0
        depth = 0.0
        power = 0.0
        if model <= MODEL_MECHANISTIC:
            # The pass starts in steady cutting at the mean force; the tooth-passing part fades
            # in over F_FADE (raised cosine) so that switching it on does not kick the
            # lightly damped link modes.
            env = 1.0
            if st[S_T] < fp[F_FADE]:
                env = 0.5 - 0.5 * math.cos(math.pi * st[S_T] / fp[F_FADE])
            uw = s / wp_ds
            kw = int(uw)
            if kw >= n_wp - 1:
                depth = wp_tab[n_wp - 1]
            else:
                fw = uw - kw
                depth = wp_tab[kw] * (1.0 - fw) + wp_tab[kw + 1] * fw
            if fp[F_FEEDBACK] > 0.5:
                depth += dy
            if depth < 0.0:
                depth = 0.0
            if v > 0.0 and depth > 0.0:
                # bilinear weights into the step-averaged force table (immersion x angle)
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
                w00 = (1 - fh) * (1 - fpp)
                w01 = (1 - fh) * fpp
                w10 = fh * (1 - fpp)
                w11 = fh * fpp
                if runout:                  # per-revolution table, same immersion rows
                    ur = phi * (rt_np / (2.0 * math.pi))
                    kr = int(ur)
                    fra = ur - kr
                    if kr >= rt_np:
                        kr -= rt_np
                    kr1 = kr + 1 if kr + 1 < rt_np else 0
                    for ch in range(RUNOUT_CHANNELS):
                        r_c[ch] = ((1 - fh) * ((1 - fra) * rtab[kh, kr, ch] + fra * rtab[kh, kr1, ch])
                                   + fh * ((1 - fra) * rtab[kh + 1, kr, ch] + fra * rtab[kh + 1, kr1, ch]))
                if model == MODEL_EMPIRICAL:
                    if v != v_pow_at:          # the feed is constant most of the time
                        v_pow_at = v
                        v_pow = (v * 1e3) ** fp[F_N3]
                    fmean = k_b * (depth * 1e3) ** fp[F_N2] * v_pow
                    g = (w00 * ftab[kh, kp, T_SHAPE] + w01 * ftab[kh, kp1, T_SHAPE]
                         + w10 * ftab[kh + 1, kp, T_SHAPE] + w11 * ftab[kh + 1, kp1, T_SHAPE])
                    if runout:              # chip-area increment / (area per unit f_z) / f_z
                        g += r_c[RT_SHAPE] / (v * fz_per_v)
                    fn = fmean * (1.0 + env * fp[F_RIPPLE] * (g - 1.0))
                    fyw = fn
                    fxw = fp[F_RATIO_FEED] * abs(fn)   # opposes travel (travel is -X)
                    fzw = fp[F_RATIO_AX] * abs(fn)
                    power = abs(fxw) * v_cut            # up-milling, small immersion: F_t ~ F_feed
                else:
                    fz_tooth = v * fz_per_v
                    for ch in range(T_CX, TABLE_CHANNELS):
                        c[ch] = (w00 * ftab[kh, kp, ch] + w01 * ftab[kh, kp1, ch]
                                 + w10 * ftab[kh + 1, kp, ch] + w11 * ftab[kh + 1, kp1, ch])
                    f_feed = fz_tooth * c[T_CX] + c[T_EX]
                    f_norm = fz_tooth * c[T_CY] + c[T_EY]
                    f_ax = fz_tooth * c[T_CA] + c[T_EA]
                    if runout:              # faded in with the tooth-passing part (env below)
                        f_feed += r_c[RT_X]
                        f_norm += r_c[RT_Y]
                        f_ax += r_c[RT_A]
                    fxw = (1.0 - env) * fp[F_INIT_X] - env * f_feed
                    fyw = (1.0 - env) * fp[F_INIT_Y] + env * f_norm
                    fzw = (1.0 - env) * fp[F_INIT_Z] + env * f_ax
                    power = (fz_tooth * c[T_CT] + c[T_ET] + r_c[RT_T]) * v_cut
        else:
            fxw = fp[F_EXT_X]
            fzw = fp[F_EXT_Z]
            w = 2.0 * math.pi * fp[F_EXT_HZ] * st[S_T]
            if model == MODEL_EXT_SINE:
                fyw = fp[F_EXT_Y] + fp[F_EXT_AMP] * math.sin(w)
            else:
                fyw = fp[F_EXT_Y] if math.sin(w) >= 0.0 else -fp[F_EXT_Y]
        if k_cut > 0.0:
            st[S_CUT] = fyw / k_cut

        for j in range(4):
            text[j] = jx[j] * fxw + jy[j] * fyw + jz[j] * fzw

        # ---------------- drives -------------------------------------------------------------
        # sensor noise is drawn per sensor sample (drive rate, eff[E_SENSOR_DT]) and held in
        # between, so its spectrum does not depend on the integration step
        if (res_noise > 0.0 or enc_noise > 0.0) and st[S_T] >= st[S_NEXT]:
            st[S_NEXT] += eff[E_SENSOR_DT]
            for j in range(4):
                b = S_JOINT0 + j * S_JSTRIDE
                st[b + J_NR] = res_noise * _rand_unit(rng)
                st[b + J_NE] = enc_noise * _rand_unit(rng)
        max_torq = 0.0
        for j in range(4):
            b = S_JOINT0 + j * S_JSTRIDE
            N = dp[j, D_N]
            C = dp[j, D_C]
            chi = dp[j, D_CHI]
            bl = dp[j, D_B]
            Jm = dp[j, D_JM]
            bm = dp[j, D_BM]
            thp = st[b + J_THP]
            omp = st[b + J_OMP]
            # motor-shaft sensor (resolver) and its tracking velocity observer
            if motor_obs:
                th_meas = _quant(thp + st[b + J_NR], res_step)
                e_o = th_meas - st[b + J_THE]
                st[b + J_THE] += (st[b + J_OME] * dt + k1 * e_o)
                st[b + J_OME] += k2 * e_o
                thp_meas = th_meas
                omp_meas = st[b + J_OME]
            else:
                thp_meas = thp
                omp_meas = omp
            dual = dp[j, D_DUAL] > 0.5
            if dual:
                # link sensor (encoder) and its observer
                if link_obs:
                    q_m = _quant(q[j] + st[b + J_NE], enc_step)
                    e_l = q_m - st[b + J_QE]
                    st[b + J_QE] += (st[b + J_QDE] * dt + k1l * e_l)
                    st[b + J_QDE] += k2l * e_l
                    q_meas = q_m
                    qd_meas = st[b + J_QDE]
                else:
                    q_meas = q[j]
                    qd_meas = qd[j]
                st[b + J_U] += (qref[j] - q_meas) / dp[j, D_TPC] * dt
                th_ref = N * (qref[j] + st[b + J_U])
                om_ref = dp[j, D_KPP] * (th_ref - thp_meas) + N * qdref[j] \
                    + N * dp[j, D_KIMP] * (qdref[j] - qd_meas)
            else:
                qd_meas = qd[j]
                th_ref = N * qref[j]
                om_ref = dp[j, D_KPP] * (th_ref - thp_meas) + N * qdref[j]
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
            if ideal_current:
                tau_m = tau_cmd
            else:
                tau_m = st[b + J_TQ] + cur_a * (tau_cmd - st[b + J_TQ])
                st[b + J_TQ] = tau_m
            r = abs(tau_cmd) / tmax
            if r > max_torq:
                max_torq = r
            dl = thp / N - q[j]
            x = _deadzone(dl, bl)
            tg = C * x + (chi * (omp / N - qd[j]) if x != 0.0 else 0.0)
            st[b + J_OMP] = omp + (tau_m - tg / N - bm * omp) / Jm * dt
            tl_link = tg
            tau_l = 0.0
            tgl = 0.0
            if dual:
                thl = st[b + J_THL]
                oml = st[b + J_OML]
                # loader: constant preload with active damping of its rotor on the gear (its
                # own resolver speed against the link speed)
                tau_lc = -dp[j, D_PRE] / N - dp[j, D_KDL] * (oml - N * qd_meas)
                if ideal_current:
                    tau_l = tau_lc
                else:
                    tau_l = st[b + J_TQL] + cur_a * (tau_lc - st[b + J_TQL])
                    st[b + J_TQL] = tau_l
                xl = _deadzone(thl / N - q[j], bl)
                tgl = C * xl + (chi * (oml / N - qd[j]) if xl != 0.0 else 0.0)
                st[b + J_OML] = oml + (tau_l - tgl / N - bm * oml) / Jm * dt
                st[b + J_THL] = thl + st[b + J_OML] * dt
                tl_link += tgl
            st[b + J_THP] = thp + st[b + J_OMP] * dt
            tlink[j] = tl_link
            if rec_n > 0:
                ra = R_JOINT0 + j * R_JSTRIDE
                acc[ra + RJ_LINK_ERR] += dqv[j]
                acc[ra + RJ_MOTOR_ERR] += thp / N - qref[j]
                acc[ra + RJ_GEAR_P] += tg
                acc[ra + RJ_GEAR_L] += tgl
                acc[ra + RJ_TAU_M] += tau_m
                acc[ra + RJ_TAU_L] += tau_l

        # ---------------- manipulator dynamics (Pinocchio tables) ----------------------------
        # M^-1 and dg/dq change by ~0.2 %/mm: re-interpolated every MAT_REFRESH steps (< 6 um of
        # path at 7 mm/s).  g, J and the Coriolis term are interpolated every step because their
        # torques must stay continuous.
        if step % MAT_REFRESH == 0 or kn != k_last:
            k_last = kn
            for i in range(4):
                for j in range(4):
                    minv[i, j] = f1 * minv_n[kn, i, j] + fr * minv_n[kn + 1, i, j]
                    cm[i, j] = f1 * cm_n[kn, i, j] + fr * cm_n[kn + 1, i, j]
        v2 = v * v
        for i in range(4):
            acc_i = tlink[i] + text[i] - (f1 * g_n[kn, i] + fr * g_n[kn + 1, i]) \
                - (f1 * cor_n[kn, i] + fr * cor_n[kn + 1, i]) * v2
            for j in range(4):
                acc_i -= cm[i, j] * dqv[j]
            rhs[i] = acc_i
        for i in range(4):
            a = 0.0
            for j in range(4):
                a += minv[i, j] * rhs[j]
            b = S_JOINT0 + i * S_JSTRIDE
            qd_new = qd[i] + a * dt
            st[b + J_QD] = qd_new
            st[b + J_Q] = q[i] + qd_new * dt

        # ---------------- statistics and records --------------------------------------------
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
        step += 1

        if rec_n > 0:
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
                if rec_pos < max_rec:
                    out[rec_pos, R_T] = st[S_T]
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
        if s >= s_end:
            status = STATUS_END
            break
    return status, step, rec_pos
