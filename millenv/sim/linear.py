"""The paper's linearised model of the system "technological robot - milling process".

With the link error ``delta = q_ref - q`` the drives, the manipulator and the technological
spring give (eqs. 4-5)::

    C_Eq(q, p) delta = -M_F ,
    C_Eq(q, p) = H(p) - L(q) + [I + (C + chi p) Phi W_EI]^-1 (C + chi p) [I + W_PC Phi]  (+ K_load)

where, per joint and in link-side units (``J' = J_m N^2``, ``K_v' = K_v N^2``)::

    A(p)   = K_v' (1 + 1/(T_i p))                      velocity PI
    D(p)   = J' p^2 + b' p + A(p) (p + K_p)            motor + cascade loop
    Phi    = A K_p / D,   W_EI = 1 / (A K_p)           so that Phi W_EI = 1/D
    W_PC   = 0                                         traditional
    W_PC   = 1/(T p) + K_imp p / K_p                   dual: integral link loop (eq. 9) plus the
                                                       corrective link-velocity (impedance) loop
    K_load = (C + chi p)(J' p^2 + b' p) / (J' p^2 + (b' + K_dL') p + C + chi p)
                                                       dual only: the torque-controlled loader
                                                       seen from the link (0 at p = 0)

``H(p) = M p^2 + B_M p + C_M`` from Pinocchio (eq. 6); ``L = J^T K_t J`` with the
technological spring ``K_t = dF_Y/d delta_Y`` of the force law (eq. 2: ``n2 F / h``).
The same parameter arrays feed the time-domain kernel, so the two models share every number.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..params import MillingParams, preset
from . import kernel as K
from .cutting import empirical_mean_force
from .drives import check_drive, drive_array
from .robot import JOINT_NAMES, Robot


class LinearModel:
    """Linearised dynamics at one point of the path.

    Parameters
    ----------
    drive : {"traditional", "dual"}
    params : MillingParams, optional
    x_mm : float
        Path position (0 = start, reach = reach_mid + 100 mm).
    depth_mm, feed_mm_s : float, optional
        Operating point of the technological spring; omitted: no spring (L = 0).
    """

    def __init__(self, drive: str, params: MillingParams | None = None, *, x_mm: float = 100.0,
                 depth_mm: float | None = None, feed_mm_s: float | None = None):
        self.drive = check_drive(drive)
        self.params = preset("paper") if params is None else params
        robot = Robot(self.params)
        cell = self.params.cell
        reach = cell.reach_mid_m + cell.path_length_m / 2 - x_mm * 1e-3
        self.reach_m = reach
        q = robot.ik(robot.tool_position(reach))
        self.q = q
        v = np.zeros(4)
        if feed_mm_s:
            h = 1e-6
            dq = (robot.ik(robot.tool_position(reach - h)) - robot.ik(robot.tool_position(reach + h))) / (2 * h)
            v = dq * feed_mm_s * 1e-3
        self.M = robot.mass_matrix(q)
        dtau_dq, dtau_dv, _ = pin.computeRNEADerivatives(robot.model, robot.data, q, v, np.zeros(4))
        self.C_M = np.array(dtau_dq)
        self.B_M = np.array(dtau_dv)
        self.J = robot.jacobian(q)
        self.k_t = 0.0
        if depth_mm is not None and feed_mm_s is not None:
            f = empirical_mean_force(depth_mm, feed_mm_s, self.params)
            self.k_t = self.params.process.empirical.n2 * f / (depth_mm * 1e-3)
        self.L = self.k_t * np.outer(self.J[1], self.J[1])
        self.dp = drive_array(self.params, self.drive, self.M, np.ones(4))

    # ------------------------------------------------------------------ drive transfer functions
    def _parts(self, p: complex):
        dp = self.dp
        N = dp[:, K.D_N]
        Jp = dp[:, K.D_JM] * N**2
        bp = dp[:, K.D_BM] * N**2
        A = dp[:, K.D_KV] * N**2 * (1 + 1 / (dp[:, K.D_TIV] * p))
        Kp = dp[:, K.D_KPP]
        D = Jp * p**2 + bp * p + A * (p + Kp)
        Phi = A * Kp / D
        W_EI = 1 / (A * Kp)
        Cc = dp[:, K.D_C] + dp[:, K.D_CHI] * p
        if self.drive == "dual":
            W_PC = 1 / (dp[:, K.D_TPC] * p) + dp[:, K.D_KIMP] * p / Kp
            KdL = dp[:, K.D_KDL] * N**2
            K_load = Cc * (Jp * p**2 + bp * p) / (Jp * p**2 + (bp + KdL) * p + Cc)
        else:
            W_PC = np.zeros(4)
            K_load = np.zeros(4)
        return Phi, W_EI, Cc, W_PC, K_load

    def H(self, p: complex) -> np.ndarray:
        """Operator matrix of the manipulator (eq. 6)."""
        return self.M * p**2 + self.B_M * p + self.C_M

    def c_eq(self, omega: float) -> np.ndarray:
        """Equivalent dynamic stiffness C_Eq(q, j omega) (eq. 5), N m/rad, 4x4 complex."""
        p = 1j * omega
        Phi, W_EI, Cc, W_PC, K_load = self._parts(p)
        k_drv = Cc * (1 + W_PC * Phi) / (1 + Cc * Phi * W_EI) + K_load
        return self.H(p) - self.L + np.diag(k_drv)

    def q_matrix(self, omega: float) -> np.ndarray:
        """Reference-influence stiffness Q(q, j omega) (eq. 7), with L(q, p) = L_q here."""
        p = 1j * omega
        Phi, W_EI, Cc, _, _ = self._parts(p)
        return self.H(p) - self.L + self.L + np.diag(Cc / (1 + Cc * Phi * W_EI))

    def static_stiffness(self) -> np.ndarray:
        """C_Eq(q, 0) of eq. (8): ``C [E + W_PC(0)] + C_M - L_q``; inf on the diagonal where an
        integral link loop makes the static stiffness unbounded (dual drive)."""
        C = np.diag(self.dp[:, K.D_C])
        base = C + self.C_M - self.L
        if self.drive == "dual":
            return base + np.diag(np.full(4, np.inf))
        return base

    def compliance_y(self, omega: float) -> complex:
        """delta_Y / F_Y at the tool, m/N (omega in rad/s; omega = 0 allowed)."""
        jy = self.J[1]
        if omega == 0.0:
            if self.drive == "dual":
                return 0.0
            return complex(jy @ np.linalg.solve(self.static_stiffness(), jy))
        return complex(jy @ np.linalg.solve(self.c_eq(omega), jy))

    def dominant_mode_hz(self, f_lo_hz: float = 1.0, f_hi_hz: float = 200.0) -> float:
        """Frequency (Hz) of the peak of ``abs(compliance_y)`` over ``[f_lo_hz, f_hi_hz]``: the
        mode that dominates the tool's deviation along Y (traditional drive, paper preset,
        mid-path: about 13.4 Hz).  A feed ramp of one period of it does not excite it
        (:class:`~millenv.sim.simulate.PassSimulator`'s ``feed_ramp_s``).  A log grid of 400
        points, then a golden-section refinement to 0.01 %."""
        if not 0.0 < f_lo_hz < f_hi_hz:
            raise ValueError(f"need 0 < f_lo_hz < f_hi_hz, got {f_lo_hz!r}, {f_hi_hz!r}")
        mag = lambda f: abs(self.compliance_y(2.0 * np.pi * f))   # noqa: E731
        fs = np.geomspace(f_lo_hz, f_hi_hz, 400)
        i = int(np.argmax([mag(f) for f in fs]))
        a, b = fs[max(0, i - 1)], fs[min(len(fs) - 1, i + 1)]
        g = (np.sqrt(5.0) - 1.0) / 2.0
        while b - a > 1e-4 * b:
            c, d = b - g * (b - a), a + g * (b - a)
            if mag(c) >= mag(d):
                b = d
            else:
                a = c
        return float(0.5 * (a + b))

    def dominant_mode(self) -> tuple[float, float]:
        """``(undamped period in s, damping ratio)`` of the closed-loop pole nearest the peak of
        :meth:`dominant_mode_hz`: what a ZV feed shaper cancels (``PassSimulator``'s
        ``feed_zv_period_s``, ``feed_zv_damping``; traditional drive, mid-path: 0.0743 s, 0.057)."""
        f = self.dominant_mode_hz()
        poles = self.closed_loop_poles()
        osc = poles[poles.imag > 0]
        p = osc[int(np.argmin(np.abs(osc.imag - 2.0 * np.pi * f)))]
        return float(2.0 * np.pi / abs(p)), float(-p.real / abs(p))

    def stiffness_y(self, omega: float) -> float:
        """Dynamic stiffness |F_Y / delta_Y| along Y, N/m."""
        c = abs(self.compliance_y(omega))
        return np.inf if c == 0 else 1.0 / c

    # ------------------------------------------------------------------ stability
    def state_matrix(self, current_loop_hz: float | None = None) -> tuple[np.ndarray, list[str]]:
        """Closed-loop state matrix ``A`` of the coupled 4-joint system (backlash off).

        States per joint (link-side units): link angle and rate, primary motor angle and rate,
        velocity-PI integral; dual adds the integral link loop and the loader's angle and rate;
        a first-order current loop adds the actual torque(s).  ``current_loop_hz`` defaults to
        ``params.effects.current_loop_hz`` (0 = ideal torque).
        """
        fc = self.params.effects.current_loop_hz if current_loop_hz is None else current_loop_hz
        dual = self.drive == "dual"
        names = ["q", "qd", "th", "w", "iv"] + (["u", "thl", "wl"] if dual else [])
        if fc > 0:
            names += ["tau"] + (["taul"] if dual else [])
        n1 = len(names)
        n = 4 * n1

        def ix(j: int, name: str) -> int:
            return j * n1 + names.index(name)

        A = np.zeros((n, n))
        dp = self.dp
        Minv = np.linalg.inv(self.M)
        Kstat = self.C_M - self.L
        link_torque: dict[int, np.ndarray] = {}    # gear torques on each link, as state rows
        for j in range(4):
            N = dp[j, K.D_N]
            C, chi = dp[j, K.D_C], dp[j, K.D_CHI]
            Jp, bp = dp[j, K.D_JM] * N**2, dp[j, K.D_BM] * N**2
            Kv, Tiv, Kpp = dp[j, K.D_KV] * N**2, dp[j, K.D_TIV], dp[j, K.D_KPP]
            A[ix(j, "q"), ix(j, "qd")] = 1.0
            A[ix(j, "th"), ix(j, "w")] = 1.0
            # link torques from the gears, as rows over the state
            tg = np.zeros(n)
            tg[ix(j, "th")] += C
            tg[ix(j, "q")] -= C
            tg[ix(j, "w")] += chi
            tg[ix(j, "qd")] -= chi
            tgl = np.zeros(n)
            if dual:
                tgl[ix(j, "thl")] += C
                tgl[ix(j, "q")] -= C
                tgl[ix(j, "wl")] += chi
                tgl[ix(j, "qd")] -= chi
            # velocity error (link units) and torque command (x N)
            e = np.zeros(n)
            e[ix(j, "th")] -= Kpp
            e[ix(j, "w")] -= 1.0
            if dual:
                e[ix(j, "u")] += Kpp
                e[ix(j, "qd")] -= dp[j, K.D_KIMP]
            cmd = Kv * e
            cmd[ix(j, "iv")] += Kv / Tiv
            A[ix(j, "iv")] = e

            def motor(cmd_row: np.ndarray, tau: str, w: str, gear_row: np.ndarray) -> None:
                """Rotor equation J' dw = tau - tau_gear - b' w, tau behind the current loop."""
                if fc > 0:
                    wc = 2 * np.pi * fc
                    A[ix(j, tau)] = wc * cmd_row
                    A[ix(j, tau), ix(j, tau)] -= wc
                    torque = np.zeros(n)
                    torque[ix(j, tau)] = 1.0
                else:
                    torque = cmd_row
                row = torque - gear_row
                row[ix(j, w)] -= bp
                A[ix(j, w)] = row / Jp

            motor(cmd, "tau", "w", tg)
            if dual:
                A[ix(j, "u"), ix(j, "q")] = -1.0 / dp[j, K.D_TPC]
                A[ix(j, "thl"), ix(j, "wl")] = 1.0
                KdL = dp[j, K.D_KDL] * N**2
                cmd_l = np.zeros(n)
                cmd_l[ix(j, "wl")] -= KdL
                cmd_l[ix(j, "qd")] += KdL
                motor(cmd_l, "taul", "wl", tgl)
            link_torque[j] = tg + tgl
        # manipulator: qdd = M^-1 (tau_gears - B_M qd - (C_M - L) q)
        for i in range(4):
            row = np.zeros(n)
            for j in range(4):
                row += Minv[i, j] * link_torque[j]
                for k in range(4):
                    row[ix(k, "qd")] -= Minv[i, j] * self.B_M[j, k]
                    row[ix(k, "q")] -= Minv[i, j] * Kstat[j, k]
            A[ix(i, "qd")] = row
        return A, [f"{JOINT_NAMES[j]}.{nm}" for j in range(4) for nm in names]

    def closed_loop_poles(self, current_loop_hz: float | None = None) -> np.ndarray:
        """Eigenvalues of :meth:`state_matrix` (1/s); all real parts < 0 means stable."""
        return np.linalg.eigvals(self.state_matrix(current_loop_hz)[0])
