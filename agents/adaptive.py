"""Classical adaptive feed control (AFC) of the kind CNCs ship: Heidenhain AFC, Siemens
adaptive control, Caron TMAC.

The controller regulates a measured load to a reference by a feed override, within override
limits FMIN/FMAX of the programmed feed.  The load (``signal``) is the cutting force F_Y
(interval mean: the privileged ``force_y`` or a wrist force sensor in the sensors mode) or,
as shipped CNC adaptive controls measure it, the spindle power (the spindle drive's load
reading, ``spindle_power`` in the sensors mode): F below stands for either.

Choice of the reference (why the deviation stays admissible)
-------------------------------------------------------------
The tool deviation of the robot is, to a good approximation, affine in the cutting force at a
given pose: ``|delta_T| ~ delta_0(x) + c(x) F`` (delta_0: gravity and play; c: the compliance
at the tool), whatever depth and feed produce that force.  The compliance and ``delta_0`` are
largest where the reach is largest, at the start of the pass.  :func:`force_reference`
therefore makes short calibration cuts at the start of a flat reference workpiece, bisecting
their feed until the peak deviation is ``delta_ADM (1 - margin)``, and takes their mean force
as F_ref: regulating F to F_ref keeps the deviation admissible everywhere along the pass
(conservatively past the start, where the reach and the compliance are smaller), for any depth.  ``teach_in=True``
instead sets F_ref from the first ``teach_in_mm`` of the actual part cut at the programmed feed
(the CNC's teach-in cut), scaled by ``teach_in_factor``: it is admissible when the programmed
feed is (e.g. the best fixed feed of the part).

Control law
-----------
In logarithms the load is linear in the feed, ``ln F = n3 ln S + ln(k B h^n2)`` (paper eq. 2,
n3 ~ 0.8), so an incremental PI on ``u = ln S`` with ``e = ln(F_ref / F)`` has a loop gain
independent of depth: ``u <- u + kp (e - e_prev) + ki e``, clipped to the override limits (which
is also the anti-windup).  Feed increases are rate-limited (``max_rise_per_step``), decreases
are not.  Overload reaction: if F > ``overload_ratio * F_ref`` the override drops at once
(``overload_action="fmin"``: to FMIN; ``"hold"``: to the env's S_min, the nearest the env has to
a feed hold) for ``hold_s`` seconds, then the PI resumes from there.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from millenv.envs.config import merge, override
from millenv.envs.milling_feed import FORCE_SCALE_N
from millenv.validation import check_choice

from ._sim import kwargs_key, model_env
from .base import FeedEnvSpec, FeedPolicy, run_episode
from .fixed import FixedFeed

__all__ = ["AdaptiveFeedPI", "force_reference"]

_FREF_CACHE: dict[tuple, dict] = {}
#: load signals: observation name, the info key of the same load (its scale: :func:`_signal_scale`)
SIGNALS = {"force": ("force_y", "force_y_n"), "spindle_power": ("spindle_power", "spindle_power_w")}


def _signal_scale(signal: str, spec: FeedEnvSpec) -> float:
    """Observation -> load units (N or W) of ``signal``."""
    return FORCE_SCALE_N if signal == "force" else spec.spindle_power_w


#: the sensor-noise seed of the calibration cuts (:func:`force_reference`)
CALIBRATION_SEED = 0


def force_reference(env_kwargs: Mapping | None = None, *, depth_mm: float = 0.5, margin: float = 0.02,
                    calib_mm: float = 5.0, tol_mm_s: float = 0.01, signal: str = "force",
                    full_output: bool = False) -> float | dict:
    """Force reference F_ref (N) that keeps |delta_T| <= delta_ADM (1 - margin) at the pass's
    largest reach (its start), found with calibration cuts (see the module docstring).

    Calibration: cuts of ``calib_mm`` at the start of a flat workpiece of ``depth_mm``, each
    at a constant feed from a steady start (no feed-change transient); the feed is bisected
    until the cut's peak |delta_T| meets the target, and F_ref is that cut's mean force.  If
    even S_max stays below the target (dual drive), F_ref is extrapolated from the cuts at
    S_min and S_max with the affine law ``delta_0 + c F``.

    Parameters
    ----------
    env_kwargs : dict, optional
        Env kwargs (drive, ...); the workpiece is replaced by a flat one of ``depth_mm``.
    depth_mm : float
        Depth of the flat calibration workpiece (mm).
    margin : float
        Relative margin on delta_ADM, [0, 1).
    calib_mm : float
        Length of each calibration cut (mm), from the start of the pass.
    tol_mm_s : float
        Bisection tolerance on the calibration feed.
    signal : {"force", "spindle_power"}
        The load the reference is for: mean |F_Y| (N) or mean spindle power (W) of the cut.
    full_output : bool
        Return ``{"force_ref_n", "feed_mm_s", "target_um", "cuts"}``.
    """
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
    if not calib_mm > 0:
        raise ValueError(f"calib_mm must be > 0, got {calib_mm!r}")
    info_key = SIGNALS[check_choice("signal", signal, tuple(SIGNALS))][1]
    kw = override(env_kwargs or {}, depth_mm=float(depth_mm))
    if "initial_feed_mm_s" in (kw.get("action") or {}):      # the cuts set their own
        kw["action"] = {k: v for k, v in dict(kw["action"]).items() if k != "initial_feed_mm_s"}
    key = (kwargs_key(kw), float(margin), float(calib_mm), float(tol_mm_s), signal)
    if key not in _FREF_CACHE:
        cuts: dict[float, tuple[float, float]] = {}

        def cut(s: float) -> tuple[float, float]:
            """(mean |F_Y|, peak |delta_T|) of a calibration cut at feed s."""
            if s not in cuts:
                env = model_env(override(kw, initial_feed_mm_s=s), "flat")
                forces: list[float] = []

                def stop(info: dict) -> bool:
                    forces.append(abs(float(info[info_key])))
                    return float(info["x_mm"]) >= calib_mm

                # a fixed noise seed: under noisy sensors an unseeded cut gave another reference
                # in every process (and AdaptiveFeedPI's rows of eval.compare wandered with it)
                r = run_episode(env, FixedFeed(FeedEnvSpec.from_env(env), s), stop=stop, seed=CALIBRATION_SEED)
                env.close()
                cuts[s] = (float(np.mean(forces)), float(np.max(r.deviation_um)))
            return cuts[s]

        probe = model_env(kw, "flat")
        spec = FeedEnvSpec.from_env(probe)
        probe.close()
        target = spec.admissible_um * (1.0 - margin)
        lo, hi = spec.feed_min_mm_s, spec.feed_max_mm_s
        f_hi, d_hi = cut(hi)
        if d_hi <= target:
            f_lo, d_lo = cut(lo)
            c = (d_hi - d_lo) / (f_hi - f_lo) if f_hi > f_lo else 0.0
            fref, s_ref = (f_hi + (target - d_hi) / c if c > 0 else math.inf), hi
        elif cut(lo)[1] > target:
            fref, s_ref = cut(lo)[0], lo      # nothing admissible: hold the lowest load
        else:
            while hi - lo > tol_mm_s:
                mid = 0.5 * (lo + hi)
                if cut(mid)[1] <= target:
                    lo = mid
                else:
                    hi = mid
            fref, s_ref = cut(lo)[0], lo
        _FREF_CACHE[key] = {"force_ref_n": float(fref), "feed_mm_s": float(s_ref), "target_um": target,
                            "cuts": {float(k): v for k, v in sorted(cuts.items())}}
    out = _FREF_CACHE[key]
    return dict(out) if full_output else out["force_ref_n"]


class AdaptiveFeedPI(FeedPolicy):
    """CNC-style adaptive feed control: PI on the feed override regulating the cutting force.

    Parameters
    ----------
    spec : FeedEnvSpec or gymnasium.Env
    force_ref_n : float, optional
        Load reference F_ref (N).  Default: :func:`force_reference` of ``env_kwargs``.
    env_kwargs : dict, optional
        Used to compute the default reference (drive, feed range, admissible deviation).
    programmed_feed_mm_s : float, optional
        The NC program's feed (override 100 %, the teach-in feed); default: the geometric mean
        of the env's action range.  Without teach-in the controller starts from the env's
        current feed and ramps (at most ``max_rise_per_step``) toward the load reference.
    fmin, fmax : float, optional
        Override limits as fractions of the programmed feed; default: the env's action range.
    kp, ki : float
        PI gains on ``ln S`` per control interval (loop gain n3 ~ 0.8: ki = 0.5 settles in a
        few intervals).
    max_rise_per_step : float
        Largest relative feed increase per interval (e.g. 0.05 = +5 %).
    overload_ratio : float
        Overload threshold F / F_ref (> 1).
    overload_action : {"fmin", "hold"}
    hold_s : float
        Duration of the overload reaction (s).
    teach_in : bool
        Set F_ref from the first ``teach_in_mm`` of the part cut at the programmed feed.
    teach_in_mm : float
    teach_in_factor : float
        F_ref = factor * mean teach-in force.
    ref_margin : float
        Margin for the default reference (see :func:`force_reference`).
    ref_depth_mm : float
        Depth of the default reference's calibration cuts (mm): the deepest cut the part holds
        keeps the reference admissible on every depth where the deviation grows with the load.
    signal : {"force", "spindle_power"}
        The regulated load: the cutting force F_Y (privileged, or a wrist force sensor) or the
        spindle power (sensors mode), which is what shipped CNC adaptive controls measure.
    """

    name = "AdaptiveFeedPI"

    def __init__(self, spec: FeedEnvSpec | Any, force_ref_n: float | None = None, *,
                 env_kwargs: Mapping | None = None, programmed_feed_mm_s: float | None = None,
                 fmin: float | None = None, fmax: float | None = None, kp: float = 0.3,
                 ki: float = 0.5, max_rise_per_step: float = 0.05, overload_ratio: float = 1.3,
                 overload_action: str = "fmin", hold_s: float = 0.25, teach_in: bool = False,
                 teach_in_mm: float = 3.0, teach_in_factor: float = 1.0, ref_margin: float = 0.02,
                 ref_depth_mm: float = 0.5, signal: str = "force"):
        super().__init__(spec)
        sp = self.spec
        self.signal = check_choice("signal", signal, tuple(SIGNALS))
        try:
            self._i_force = sp.index(SIGNALS[signal][0])
        except ValueError:
            raise ValueError("AdaptiveFeedPI needs a force measurement: use observation={'mode': 'privileged'} or "
                             "'sensors' with force_sensor=True" if signal == "force" else
                             "AdaptiveFeedPI(signal='spindle_power') needs observation={'mode': 'sensors'}") from None
        self._load_scale = _signal_scale(signal, sp)
        self._i_feed = sp.index("feed_cmd")
        lo, hi = sp.feed_min_mm_s, sp.feed_max_mm_s
        self.programmed = float(programmed_feed_mm_s) if programmed_feed_mm_s else math.sqrt(lo * hi)
        if not self.programmed > 0:
            raise ValueError(f"programmed_feed_mm_s must be > 0, got {programmed_feed_mm_s!r}")
        self.s_lo = max(lo, self.programmed * fmin) if fmin is not None else lo
        self.s_hi = min(hi, self.programmed * fmax) if fmax is not None else hi
        if not self.s_lo < self.s_hi:
            raise ValueError(f"override limits give an empty feed range [{self.s_lo}, {self.s_hi}] mm/s")
        if overload_action not in ("fmin", "hold"):
            raise ValueError(f"overload_action must be 'fmin' or 'hold', got {overload_action!r}")
        if not overload_ratio > 1.0:
            raise ValueError(f"overload_ratio must be > 1, got {overload_ratio!r}")
        for nm, v in (("kp", kp), ("ki", ki), ("max_rise_per_step", max_rise_per_step),
                      ("hold_s", hold_s), ("teach_in_mm", teach_in_mm), ("teach_in_factor", teach_in_factor)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{nm} must be a finite number >= 0, got {v!r}")
        self.kp, self.ki = float(kp), float(ki)
        self.max_rise = float(max_rise_per_step)
        self.overload_ratio = float(overload_ratio)
        self.overload_action = overload_action
        self.hold_steps = int(round(hold_s / sp.control_interval_s))
        self.teach_in = bool(teach_in)
        self.teach_in_mm = float(teach_in_mm)
        self.teach_in_factor = float(teach_in_factor)
        if force_ref_n is None and not teach_in:
            # the spec's values where env_kwargs leaves them out
            kw = merge(override({"drive": sp.drive}, admissible_deviation_um=sp.admissible_um, feed_min_mm_s=lo,
                                feed_max_mm_s=hi, control_interval_s=sp.control_interval_s), env_kwargs or {})
            force_ref_n = force_reference(kw, margin=ref_margin, depth_mm=ref_depth_mm, signal=signal)
        self.force_ref_configured = None if force_ref_n is None else float(force_ref_n)
        if self.force_ref_configured is not None and not self.force_ref_configured > 0:
            raise ValueError(f"force_ref_n must be > 0, got {force_ref_n!r}")
        self._st: dict[int, dict] = {}

    def reset(self, row: int | None = None) -> None:
        if row is None:
            self._st.clear()
        else:
            self._st.pop(row, None)

    def _state(self, row: int) -> dict:
        if row not in self._st:
            self._st[row] = {"u": math.log(self.programmed), "e": 0.0, "hold": 0, "fref": self.force_ref_configured,
                             "teach": [], "started": False}
        return self._st[row]

    @property
    def force_ref_n(self) -> float | None:
        """The reference in use (of env row 0 after a teach-in)."""
        st = self._st.get(0)
        return st["fref"] if st is not None else self.force_ref_configured

    def feed(self, obs: np.ndarray, row: int = 0) -> float:
        st = self._state(row)
        x = float(obs[self._i_progress]) * self.spec.length_mm
        force = abs(float(obs[self._i_force])) * self._load_scale
        if not st["started"]:            # first call: no interval measured yet
            st["started"] = True
            if self.teach_in and st["fref"] is None:     # teach-in cut at the programmed feed
                st["u"] = math.log(min(self.s_hi, max(self.s_lo, self.programmed)))
            else:                        # start from the current feed, the PI ramps it up
                s0 = float(obs[self._i_feed]) * self.spec.feed_max_mm_s
                st["u"] = math.log(min(self.s_hi, max(self.s_lo, s0)))
            return math.exp(st["u"])
        if st["fref"] is None:           # teach-in cut at the programmed feed
            st["teach"].append(force)
            if x < self.teach_in_mm:
                return math.exp(st["u"])
            n = len(st["teach"])
            st["fref"] = self.teach_in_factor * float(np.mean(st["teach"][n // 2:]))
        fref = st["fref"]
        if not math.isfinite(fref):
            return self.s_hi
        lo_u, hi_u = math.log(self.s_lo), math.log(self.s_hi)
        if force > self.overload_ratio * fref:
            st["hold"] = self.hold_steps
            target = self.s_lo if self.overload_action == "fmin" else self.spec.feed_min_mm_s
            st["u"] = min(st["u"], math.log(max(target, self.spec.feed_min_mm_s)))
            st["e"] = 0.0
            return math.exp(st["u"])
        if st["hold"] > 0:
            st["hold"] -= 1
            return math.exp(st["u"])
        e = math.log(fref / max(force, 1e-6))
        du = self.kp * (e - st["e"]) + self.ki * e
        du = min(du, math.log1p(self.max_rise))
        st["e"] = e
        st["u"] = min(hi_u, max(lo_u, st["u"] + du))
        return math.exp(st["u"])

    def __repr__(self) -> str:
        ref = self.force_ref_configured
        unit = "N" if self.signal == "force" else "W"
        return f"AdaptiveFeedPI(ref={'teach-in' if ref is None else f'{ref:.1f} {unit}'}, signal={self.signal})"
