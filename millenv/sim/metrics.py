"""Accuracy and performance indicators of a pass (paper eqs. 1, 10, 11)."""

from __future__ import annotations

import numpy as np

from . import kernel as K


def pass_metrics(stats: np.ndarray, *, width_mm: float, nominal_depth_mm: float,
                 length_mm: float) -> dict:
    """Metrics from the kernel's full-rate statistics.

    ``d`` (eq. 10) is the time mean of |delta_T|; ``dd_max`` (eq. 11) is ``max|delta_T| - d``;
    the apparent stiffness is ``|mean F_Y| / d`` (how the paper's stiffness figures relate its
    forces to its deviations), NaN when ``d = 0`` (no deviation to relate a force to, e.g. a
    zero depth of cut: the ratio is undefined, and "infinitely stiff" would be false);
    ``Q = B h S`` (eq. 1) with the programmed depth and the pass's mean path velocity ``L / T``.
    """
    T = stats[K.ST_TIME]
    if T <= 0:
        raise ValueError("no simulated time: nothing to measure")
    d = stats[K.ST_INT_ABS] / T
    peak = stats[K.ST_MAX_ABS]
    fy = stats[K.ST_INT_FY] / T
    s_mean = stats[K.ST_INT_S] / T
    return dict(
        d_um=float(d * 1e6),
        dd_max_um=float((peak - d) * 1e6),
        peak_deviation_um=float(peak * 1e6),
        force_y_mean_n=float(fy),
        stiffness_n_per_m=float(abs(fy) / d) if d > 0 else float("nan"),
        mrr_mm3_s=float(width_mm * nominal_depth_mm * s_mean * 1e3),
        duration_s=float(T),
        mean_deviation_signed_um=float(stats[K.ST_INT_DY] / T * 1e6),
        max_torque_ratio=float(stats[K.ST_MAX_TORQ]),
        violation_time_s=float(stats[K.ST_TIME_OVER]),
        cutter_deflection_mean_um=float(stats[K.ST_INT_CUT] / T * 1e6),
        # process limits (constraint costs)
        chip_load_violation_time_s=float(stats[K.ST_TIME_CHIP]),
        spindle_power_max_w=float(stats[K.ST_MAX_POWER]),
        spindle_power_violation_time_s=float(stats[K.ST_TIME_POWER]),
        torque_saturation_time_s=float(stats[K.ST_TIME_SAT]),
        force_max_n=float(stats[K.ST_MAX_FORCE]),
        overload_time_s=float(stats[K.ST_TIME_FORCE]),
    )


def d_indicator(deviation_um: np.ndarray, time_s: np.ndarray) -> tuple[float, float]:
    """eqs. (10)-(11) from a sampled record: ``(d, dd_max)`` in the input's units."""
    a = np.abs(np.asarray(deviation_um, dtype=float))
    t = np.asarray(time_s, dtype=float)
    d = float(np.trapezoid(a, t) / (t[-1] - t[0]))
    return d, float(a.max() - d)
