"""Drive models: parameter packing and controller tuning for the two drive structures.

``"traditional"``: one motor per joint, cascade position (P) / velocity (PI) loop closed on the
motor shaft (resolver); the elastic gear with internal damping chi and a backlash dead zone lies
outside the loop.

``"dual"``: a primary motor with the same inner loop, plus an outer integral position controller
W_PC = 1/(T p) on the link angle (link encoder) that shifts the motor reference; a corrective
link-velocity loop (impedance control) adds ``K_imp (qd_ref - qd)`` to the velocity reference;
a loader motor, torque-controlled, preloads the gear train with a constant torque so the primary
gear never crosses its dead zone, with active damping of its own rotor.

The ideal current loop of the ``"paper"`` preset makes the motor torque equal its command.
"""

from __future__ import annotations

import numpy as np

from ..params import MillingParams
from . import kernel as K

DRIVES = ("traditional", "dual")


def check_drive(drive: str) -> str:
    if drive not in DRIVES:
        raise ValueError(f"drive must be one of {list(DRIVES)}, got {drive!r}")
    return drive


def drive_array(params: MillingParams, drive: str, mass_mid: np.ndarray,
                preload_sign: np.ndarray) -> np.ndarray:
    """Pack per-joint drive parameters for the kernel (``(4, DRIVE_SIZE)``, SI, motor side).

    Parameters
    ----------
    mass_mid : (4, 4) array
        Mass matrix at mid-path, used to tune the loops on the reflected link inertia.
    preload_sign : (4,) array
        Sign of each joint's static load torque; the loader preloads in the same sense so the
        primary gear stays on one flank.
    """
    check_drive(drive)
    dual = drive == "dual"
    dp = np.zeros((4, K.DRIVE_SIZE))
    for j, jp in enumerate(params.joints):
        m, g, c, d = jp.motor, jp.gear, jp.ctrl, jp.dual
        N = g.ratio
        jm = m.rotor_inertia_kgm2 + g.wg_inertia_kgm2
        jlink = mass_mid[j, j]
        j_tot = jm + jlink / N**2
        wv = c.velocity_bandwidth_rad_s
        dp[j, K.D_N] = N
        dp[j, K.D_C] = g.stiffness_nm_per_rad
        dp[j, K.D_CHI] = 2.0 * g.damping_ratio * np.sqrt(g.stiffness_nm_per_rad * jlink)
        dp[j, K.D_B] = 0.5 * g.backlash_rad if params.effects.backlash else 0.0
        dp[j, K.D_JM] = jm
        dp[j, K.D_BM] = m.viscous_nms_per_rad
        dp[j, K.D_KV] = j_tot * wv
        dp[j, K.D_TIV] = c.pi_integral_ratio / wv
        dp[j, K.D_KPP] = wv / c.position_ratio
        dp[j, K.D_TMAX] = m.peak_torque_nm
        dp[j, K.D_DUAL] = 1.0 if dual else 0.0
        dp[j, K.D_TPC] = d.integral_time_s
        dp[j, K.D_KIMP] = d.impedance_gain
        dp[j, K.D_PRE] = (d.preload_fraction * m.rated_torque_nm * N * preload_sign[j]) if dual else 0.0
        c_motor = g.stiffness_nm_per_rad / N**2
        dp[j, K.D_KDL] = 2.0 * d.loader_damping_ratio * np.sqrt(c_motor * jm)
        dp[j, K.D_WMAX] = m.max_speed_rpm * 2 * np.pi / 60.0
    return dp
