"""Fit the parameters the paper does not give to the figures it reports.

``python -m eval.calibrate [--max-nfev N]`` runs the four corner passes (S, h0) = (2, 0.5) and
(7, 1.5) for both drives with the time-domain simulator, and minimises (scipy least_squares)
the log-errors against the paper's d, dd_max, F_Y, stiffness (``eval.paper.TARGETS``, each
scaled by its tolerance) and the traditional low-corner peak d + dd_max = 179 um.  The fitted
values go to ``millenv/data/calibration_paper.json`` (atomically), from which
``millenv.params.preset("paper")`` loads them, tagged ``calibrated:eval.calibrate``.

Bounds are physical: the mid-path reach of a 2 x 0.68 m arm at a 45 deg elbow angle, the
paper's "about 1 arcmin" play, force-law exponents of the usual empirical range, and integral
times / impedance gains a drive engineer would commission.
"""

from __future__ import annotations

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from millenv import params as P
from millenv.sim.simulate import simulate_pass

from . import paper
from millenv.io import atomic_write_json

# name: (replace paths, lower, upper, log-scaled, why the bounds)
FREE = {
    "reach_mid_m": (["cell.reach_mid_m"], 0.6, 1.2, False,
                    "reach of a 2 x 0.68 m arm at a 45 deg elbow angle, shoulder offset 0.15 m"),
    "backlash_arcmin": (["joints.*.gear.backlash_rad"], 0.8, 1.2, False,
                        "paper: play 'about 1 arcmin'"),
    "k_f": (["process.empirical.k_f"], 0.01, 50.0, True, "eq. (2) coefficient, N mm^-(n1+n2) (mm/s)^-n3"),
    "n2": (["process.empirical.n2"], 0.5, 1.5, False, "depth exponent of empirical milling-force laws"),
    "n3": (["process.empirical.n3"], 0.3, 1.2, False, "feed exponent of empirical milling-force laws"),
    "integral_time_s": (["joints.0.dual.integral_time_s"], 0.01, 1.0, True,
                        "T of the integral link-position controller, eq. (9)"),
    "impedance_gain": (["joints.0.dual.impedance_gain"], 0.05, 3.0, False,
                       "corrective link-velocity loop gain"),
}
CORNERS = (paper.LOW, paper.HIGH)
QUANTITIES = ("d_um", "dd_max_um", "force_y_mean_n", "stiffness_n_per_m")


def overrides(values: dict[str, float]) -> dict[str, float]:
    out = {}
    for name, v in values.items():
        paths = FREE[name][0]
        for path in paths:
            out[path] = v * P.ARCMIN if name == "backlash_arcmin" else v
    return out


def make_params(values: dict[str, float]) -> P.MillingParams:
    return P.replace(P.preset("paper"), overrides(values))


def _run(args):
    drive, feed, depth, values = args
    r = simulate_pass(drive, feed, depth, params=make_params(values), record=False)
    return {q: getattr(r, q) for q in QUANTITIES + ("peak_deviation_um",)}


def corner_results(values: dict[str, float], pool=None) -> dict:
    jobs = [(drive, s, h, values) for drive in ("traditional", "dual") for (s, h) in CORNERS]
    res = list(pool.map(_run, jobs)) if pool is not None else [_run(j) for j in jobs]
    return {(j[0], j[1], j[2]): r for j, r in zip(jobs, res)}


def residuals(values: dict[str, float], results: dict) -> dict[str, float]:
    out = {}
    for q in QUANTITIES:
        for drive in ("traditional", "dual"):
            for i, (s, h) in enumerate(CORNERS):
                ours = results[(drive, s, h)][q]
                target = paper.TARGETS[q][drive][i]
                out[f"{q}:{drive}:{s:g},{h:g}"] = math.log(max(ours, 1e-300) / target) / paper.TOLERANCE[q]
    peak = results[("traditional",) + paper.LOW]["peak_deviation_um"]
    out["peak:traditional:2,0.5"] = math.log(peak / paper.PEAK_TRAD_LOW_UM) / 0.05
    return out


HINGE_AT = 0.85     # fraction of a tolerance band where the band penalty starts
HINGE_WEIGHT = 3.0


# The dual drive's dd_max is the tooth-passing ripple seen through the link inertia plus the
# lag's variation with reach; no free parameter sets it, and fitting it would only bend the
# others.  It is left out of the objective and reported as a prediction.
PREDICTED_ONLY = ("dd_max_um:dual:",)


def _objective(res: dict[str, float]) -> np.ndarray:
    """Least-squares residual vector: every fitted target in tolerance units (weight 0.3),
    plus a hinge that grows once a target leaves 85 % of its band, so the fit spreads an
    unavoidable error over several targets instead of letting one drift far out."""
    r = np.array([v for k, v in res.items() if not k.startswith(PREDICTED_ONLY)])
    hinge = np.sign(r) * np.maximum(np.abs(r) - HINGE_AT, 0.0) * HINGE_WEIGHT
    return np.concatenate([0.3 * r, hinge])


def _to_x(values):
    return np.array([math.log(values[n]) if FREE[n][3] else values[n] for n in FREE])


def _from_x(x):
    return {n: (math.exp(v) if FREE[n][3] else float(v)) for n, v in zip(FREE, x)}


def calibrate(x0: dict[str, float], max_nfev: int = 60, workers: int = 2, verbose: bool = True):
    lo = np.array([math.log(FREE[n][1]) if FREE[n][3] else FREE[n][1] for n in FREE])
    hi = np.array([math.log(FREE[n][2]) if FREE[n][3] else FREE[n][2] for n in FREE])
    t0 = time.time()
    count = [0]
    with ProcessPoolExecutor(workers) as pool:
        def fun(x):
            values = _from_x(x)
            r = residuals(values, corner_results(values, pool))
            count[0] += 1
            if verbose:
                cost = 0.5 * float(np.sum(_objective(r) ** 2))
                print(f"[{count[0]:3d}] {time.time() - t0:6.0f}s cost={cost:9.4f} "
                      + " ".join(f"{k}={v:.4g}" for k, v in values.items()), flush=True)
            return _objective(r)
        sol = least_squares(fun, np.clip(_to_x(x0), lo, hi), bounds=(lo, hi), diff_step=1e-3,
                            max_nfev=max_nfev, x_scale="jac")
        values = _from_x(sol.x)
        final = corner_results(values, pool)
    return values, residuals(values, final), final, sol


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-nfev", type=int, default=60, help="function evaluations (each: 4 full passes)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(resources.files("millenv").joinpath("data/calibration_paper.json")))
    a = ap.parse_args(argv)
    if a.max_nfev < 1 or a.workers < 1:
        raise SystemExit("--max-nfev and --workers must be >= 1")
    p = P.preset("paper")
    x0 = {"reach_mid_m": p.cell.reach_mid_m, "backlash_arcmin": p.joints[0].gear.backlash_rad / P.ARCMIN,
          "k_f": p.process.empirical.k_f, "n2": p.process.empirical.n2, "n3": p.process.empirical.n3,
          "integral_time_s": p.joints[0].dual.integral_time_s, "impedance_gain": p.joints[0].dual.impedance_gain}
    values, res, final, sol = calibrate(x0, a.max_nfev, a.workers)
    doc = {
        "script": "eval.calibrate",
        "values": values,
        "bounds": {n: [FREE[n][1], FREE[n][2]] for n in FREE},
        "why": {n: FREE[n][4] for n in FREE},
        "residuals_over_tolerance": res,
        "cost": float(0.5 * np.sum(_objective(res) ** 2)),
        "nfev": int(sol.nfev),
        "corners": {f"{d}:{s:g},{h:g}": r for (d, s, h), r in final.items()},
    }
    atomic_write_json(Path(a.out), doc)
    print(f"wrote {a.out}")
    for k, v in res.items():
        print(f"  {k:40s} {v:+.3f} x tol")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
