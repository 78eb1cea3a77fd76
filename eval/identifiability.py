"""Identifiability of the plant from the default sensors: a filter bank over the gear stiffness
and the material's specific force, and how fast its posterior finds the truth.

``python -m eval.identifiability [--drives traditional dual] [--seeds 0 1 2] [--duration-s 20]
[--out out/identifiability] [--md PATH]``

A *truth* plant, the realistic preset with one of :data:`CASES` (the mismatches of the robust-twin
issue: ``gear_stiffness_scale`` and ``k_f_scale`` of 0.85 and 1.15, and both at once), mills a
random workpiece of the drive's realistic task under a feed schedule of the kind a feed
controller makes: holds of 0.25-1 s at feeds drawn in [S_min, 2 S_min] (the range the sensor-only
policies work in near the constraint).  A bank of twins, one per point of the grid
:data:`GRID` x :data:`GRID` of (``gear_stiffness_scale``, ``k_f_scale``), runs the same schedule
from its own static equilibrium, noise-free.  Every 50 ms control interval each sensor group of
:data:`SENSORS` gives its interval means (what the env's observation shows), and the posterior
over the grid (a uniform prior) is

    p(theta | y_1..n) ~ exp(-1/2 sum_i sum_c (y_ic - yhat_ic(theta))^2 / v_c)

with ``v_c`` the channel's measured noise variance (half the mean square difference of two truth
runs with independent sensor noise) plus a model-error floor (:data:`MODEL_ERROR_FLOORS`) of the
channel's rms: without it a noise-free channel (the spindle power) would claim certainty after
one interval.  The intervals are treated as independent, which they are not quite (the readings
are interval means of a slow structure), so the posterior's width is optimistic; its *mean*
error against the truth is what the table reports, at :data:`TIMES_S` into the pass, per case,
parameter and sensor group, over the seeds (mean and worst).

Most cases lie on the grid and the twins are otherwise the truth's model: the favourable case for a
filter bank.  Two cases say what that hides: a truth between grid points (``gear 0.87``), and a
nuisance the bank does not model (1.5x the backlash), which it may explain with a wrong stiffness.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import sys
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from millenv import params as P
from millenv.envs import realistic_task
from millenv.envs.milling_feed import plant_params
from millenv.io import atomic_write_json, atomic_write_text
from millenv.sim.simulate import IntervalStats, PassSimulator
from millenv.sim.workpiece import random_profile
from millenv.validation import check_choice, check_int, check_number

__all__ = ["PARAMETERS", "GRID", "CASES", "SENSORS", "TIMES_S", "MODEL_ERROR_FLOORS", "feed_schedule",
           "readings", "BankResult", "run_bank", "study", "markdown", "main"]

#: the identified parameters (keys of :func:`millenv.envs.milling_feed.plant_params`)
PARAMETERS = ("gear_stiffness_scale", "k_f_scale")
#: each parameter's grid of the bank: 0.80-1.20 in steps of 0.05 (the +-15 % cases and a margin)
GRID = tuple(round(0.80 + 0.05 * i, 2) for i in range(9))
#: the truths (the robust-twin issue's mismatch cases)
CASES: dict[str, dict[str, float]] = {
    "gear 0.85": {"gear_stiffness_scale": 0.85},
    "gear 1.15": {"gear_stiffness_scale": 1.15},
    "k_f 0.85": {"k_f_scale": 0.85},
    "k_f 1.15": {"k_f_scale": 1.15},
    "gear 0.85 + k_f 1.15": {"gear_stiffness_scale": 0.85, "k_f_scale": 1.15},
    # a nominal gear and material, but 1.5x the backlash, which the bank does not model: what a
    # nuisance the twin gets wrong does to the estimates
    "backlash 1.5 (not in the bank)": {"backlash_scale": 1.5},
    # between two grid points: the bank's best is a neighbour, 0.02 off
    "gear 0.87 (off the grid)": {"gear_stiffness_scale": 0.87},
}
#: sensor group -> (drives that have it, its channels from an interval's readings)
SENSORS: dict[str, tuple[tuple[str, ...], Callable[[IntervalStats], np.ndarray]]] = {
    "spindle_power": (("traditional", "dual"), lambda iv: np.array([iv.spindle_power_w])),
    "motor_current": (("traditional", "dual"), lambda iv: np.asarray(iv.motor_torque_ratio)),
    "motor_encoder": (("traditional", "dual"), lambda iv: np.asarray(iv.motor_error_rad)),
    "link_encoder": (("dual",), lambda iv: np.asarray(iv.link_error_rad)),
}
#: the group of every sensor a drive has
ALL = "all"
#: the times into the pass (s) the table reports
TIMES_S = (1.0, 5.0, 20.0)
#: the model-error floors of a channel's variance, as fractions of its rms (assumed): the first
#: is the main table's, the others show how the estimates degrade with a worse model
MODEL_ERROR_FLOORS = (0.01, 0.05)
#: the control interval (s) of the envs
INTERVAL_S = 0.05
#: a hold of the feed schedule lasts this long (s), uniformly
HOLD_S = (0.25, 1.0)


def groups(drive: str) -> list[str]:
    """The sensor groups ``drive`` has, then :data:`ALL`."""
    return [g for g, (drives, _) in SENSORS.items() if drive in drives] + [ALL]


def feed_schedule(rng: np.random.Generator, n_intervals: int, feed_min: float) -> np.ndarray:
    """``n_intervals`` commanded feeds (mm/s): holds of :data:`HOLD_S` at feeds uniform in
    [feed_min, 2 feed_min]."""
    out = np.empty(n_intervals)
    i = 0
    while i < n_intervals:
        n = int(round(rng.uniform(*HOLD_S) / INTERVAL_S))
        out[i:i + n] = rng.uniform(feed_min, 2.0 * feed_min)
        i += n
    return out


def readings(sim: PassSimulator, feeds: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Run ``feeds`` (one per control interval) on ``sim`` from the static equilibrium at the first
    one; each sensor group's interval means, ``(n_intervals, channels)`` (NaN rows where an
    interval was not recorded whole)."""
    sim.reset(float(feeds[0]), seed=seed)
    n = int(round(INTERVAL_S / sim.dt))
    rows: dict[str, list[np.ndarray]] = {g: [] for g, (drives, _) in SENSORS.items() if sim.drive in drives}
    for f in feeds:
        iv = sim.run_interval(n, float(f))
        for g in rows:
            rows[g].append(SENSORS[g][1](iv) if iv.recorded else np.full(4 if g != "spindle_power" else 1, np.nan))
        if iv.finished or iv.diverged:
            break
    out = {g: np.vstack(r) for g, r in rows.items()}
    pad = len(feeds) - len(next(iter(out.values())))
    return {g: np.vstack([a, np.full((pad, a.shape[1]), np.nan)]) for g, a in out.items()}


@dataclasses.dataclass(frozen=True)
class BankResult:
    """One (drive, seed, case, floor): the posterior mean's absolute error of each parameter, per
    sensor group, at each of :data:`TIMES_S`; the posterior's standard deviation there; and how
    far the case moves each group's readings from the nominal twin's, against their noise."""

    drive: str
    seed: int
    case: str
    floor: float
    error: dict[str, dict[str, list[float]]]     # group -> parameter -> one per TIMES_S
    sd: dict[str, dict[str, list[float]]]
    signal: dict[str, float]      # group -> largest channel rms change from the nominal plant / rms
    noise: dict[str, float]       # group -> largest channel noise sd / rms(truth)


def _posterior_stats(sse: np.ndarray, thetas: np.ndarray, at: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean and sd of each parameter at interval counts ``at``; ``sse`` is
    ``(n_thetas, n_intervals)`` of the normalised squared residuals."""
    cum = np.cumsum(sse, axis=1)
    means, sds = [], []
    for k in at:
        ll = -0.5 * cum[:, k - 1]
        w = np.exp(ll - ll.max())
        w /= w.sum()
        m = w @ thetas
        means.append(m)
        sds.append(np.sqrt(np.maximum(w @ (thetas - m) ** 2, 0.0)))
    return np.asarray(means), np.asarray(sds)


def run_bank(drive: str, seed: int, *, duration_s: float = 20.0, length_mm: float = 200.0,
             cases: Mapping[str, Mapping[str, float]] | None = None,
             grid: Sequence[float] = GRID, floors: Sequence[float] = MODEL_ERROR_FLOORS) -> list[BankResult]:
    """The study of one drive and workpiece/schedule seed over ``cases`` (default :data:`CASES`)
    and model-error ``floors``."""
    drive = check_choice("drive", drive, ("traditional", "dual"))
    seed = check_int("seed", seed, 0, 2**31 - 1)
    duration_s = check_number("duration_s", duration_s, max(TIMES_S), 600.0)
    cases = dict(CASES if cases is None else cases)
    floors = [check_number("floors", f, 0.0, 1.0, lo_open=True) for f in floors]
    grid = [check_number("grid", g, 0.5, 2.0) for g in grid]
    if not any(math.isclose(g, 1.0) for g in grid):
        raise ValueError(f"grid = {grid} must hold the nominal plant, 1.0 (its readings are the reference)")
    task = realistic_task(drive)
    base = P.preset(task["physics"])
    twin_base = P.replace(base, {"effects.sensor_noise_counts": 0.0})
    rng = np.random.default_rng([seed, 17])
    depths = task["task"]["depth_range_mm"]
    wp = random_profile(rng, length_mm, depths, clip_mm=depths)
    n_iv = int(round(duration_s / INTERVAL_S))
    feeds = feed_schedule(rng, n_iv, task["action"]["feed_min_mm_s"])
    adm = task["task"]["admissible_deviation_um"]

    def sim(params: P.MillingParams) -> PassSimulator:
        return PassSimulator(drive, wp, params, length_mm=length_mm, admissible_deviation_um=adm)

    thetas = np.array(list(itertools.product(grid, grid)))
    bank = [readings(sim(plant_params(twin_base, dict(zip(PARAMETERS, th)))), feeds, seed=0) for th in thetas]
    at = [int(round(t / INTERVAL_S)) for t in TIMES_S]
    out = []
    for ci, (name, truth) in enumerate(cases.items()):
        truth_p = plant_params(base, truth)
        y1 = readings(sim(truth_p), feeds, seed=1000 * seed + 2 * ci + 1)
        y2 = readings(sim(truth_p), feeds, seed=1000 * seed + 2 * ci + 2)
        true = np.array([truth.get(k, 1.0) for k in PARAMETERS])     # a key not in the bank is nominal there
        nominal = bank[[i for i, th in enumerate(thetas) if np.allclose(th, 1.0)][0]]
        rel = {}
        for g in y1:
            rms = np.sqrt(np.nanmean(y1[g] ** 2, axis=0)) + 1e-300
            noise = 0.5 * np.nanmean((y1[g] - y2[g]) ** 2, axis=0)
            # the noise-free twin's mean square residual less the truth's noise: the case's own change
            change = np.maximum(np.nanmean((y1[g] - nominal[g]) ** 2, axis=0) - noise, 0.0)
            rel[g] = (float(np.max(np.sqrt(change) / rms)), float(np.max(np.sqrt(noise) / rms)))
        for fl in floors:
            err: dict[str, dict[str, list[float]]] = {}
            sd: dict[str, dict[str, list[float]]] = {}
            per_group = {}
            for g in y1:
                noise = 0.5 * np.nanmean((y1[g] - y2[g]) ** 2, axis=0)
                floor = (fl * np.sqrt(np.nanmean(y1[g] ** 2, axis=0))) ** 2
                v = noise + floor + 1e-300
                # (thetas, intervals): each interval's squared residuals over the channel variances
                per_group[g] = np.stack([np.nansum((y1[g] - b[g]) ** 2 / v, axis=1) for b in bank])
            per_group[ALL] = sum(per_group.values())
            for g, r in per_group.items():
                m, s = _posterior_stats(r, thetas, at)
                err[g] = {k: [float(abs(m[t, j] - true[j])) for t in range(len(at))]
                          for j, k in enumerate(PARAMETERS)}
                sd[g] = {k: [float(s[t, j]) for t in range(len(at))] for j, k in enumerate(PARAMETERS)}
            out.append(BankResult(drive, seed, name, float(fl), err, sd, {g: v[0] for g, v in rel.items()},
                                  {g: v[1] for g, v in rel.items()}))
    return out


def study(drives: Sequence[str], seeds: Sequence[int], *, duration_s: float = 20.0,
          progress: Callable[[str], None] | None = None) -> list[BankResult]:
    """:func:`run_bank` over ``drives`` x ``seeds``."""
    res = []
    for d in drives:
        for s in seeds:
            if progress:
                progress(f"{d} seed {s}")
            res += run_bank(d, s, duration_s=duration_s)
    return res


def _cells(results: Sequence[BankResult], drive: str, case: str, floor: float, group: str, k: str) -> str:
    e = np.array([r.error[group][k] for r in results if (r.drive, r.case, r.floor) == (drive, case, floor)])
    return " | ".join(f"{e[:, t].mean():.3f} ({e[:, t].max():.3f})" for t in range(len(TIMES_S)))


def markdown(results: Sequence[BankResult], command: str) -> str:
    """The tables: the readings' sensitivity to each case; the error of the posterior mean at each
    of :data:`TIMES_S` per drive, case, parameter and sensor group at the first floor (mean over
    seeds, worst in brackets); and with every sensor at each floor."""
    seeds = sorted({r.seed for r in results})
    floors = sorted({r.floor for r in results})
    keys = list(dict.fromkeys((r.drive, r.case) for r in results))
    head = " | ".join(f"err at {t:g} s" for t in TIMES_S)
    rule = "|---|---|---|---|" + "---|" * len(TIMES_S)
    lines = [f"<!-- {command} -->",
             "# Identifiability of the plant from the default sensors",
             "",
             f"A filter bank of twins over `gear_stiffness_scale` x `k_f_scale` (each "
             f"{GRID[0]:g}-{GRID[-1]:g} in steps of {GRID[1] - GRID[0]:.2f}, a uniform prior) follows a truth "
             f"plant on the drive's realistic task under a feed schedule of holds in [S_min, 2 S_min], "
             f"from the sensors' 50 ms interval means; method and assumptions: `eval/identifiability.py`.  "
             f"Seeds {', '.join(map(str, seeds))} (workpiece, schedule and noise).",
             "",
             "## How far each case moves the readings",
             "",
             "The largest channel's rms change from the nominal plant's readings, and its noise, both "
             "as a fraction of the channel's rms (mean over the seeds).",
             "",
             "| drive | case | " + " | ".join(f"{g} change / noise" for g in SENSORS) + " |",
             "|---|---|" + "---|" * len(SENSORS)]
    for drive, case in keys:
        rs = [r for r in results if (r.drive, r.case, r.floor) == (drive, case, floors[0])]
        cells = []
        for g in SENSORS:
            if g in rs[0].signal:
                cells.append(f"{np.mean([r.signal[g] for r in rs]):.4f} / {np.mean([r.noise[g] for r in rs]):.4f}")
            else:
                cells.append("(none)")
        lines.append(f"| {drive} | {case} | " + " | ".join(cells) + " |")
    lines += ["", f"## Estimate error by sensor group (model-error floor {floors[0]:g})", "",
              "The absolute error of the posterior mean (the prior's mean, 1.0, is 0.15 off on a 15 % "
              "case); the mean over the seeds, the worst seed in brackets.", "",
              f"| drive | case | parameter | sensors | {head} |", rule]
    for drive, case in keys:
        for k in PARAMETERS:
            for g in groups(drive):
                lines.append(f"| {drive} | {case} | `{k}` | {g} | {_cells(results, drive, case, floors[0], g, k)} |")
    lines += ["", "## Every sensor, by model-error floor", "",
              "A worse model (a larger floor) leaves less of the readings to identify from.", "",
              f"| drive | case | parameter | floor | {head} |", rule]
    for drive, case in keys:
        for k in PARAMETERS:
            for fl in floors:
                lines.append(f"| {drive} | {case} | `{k}` | {fl:g} | {_cells(results, drive, case, fl, ALL, k)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.identifiability", description=__doc__.split("\n\n")[0])
    ap.add_argument("--drives", nargs="+", default=["traditional", "dual"], choices=["traditional", "dual"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--duration-s", type=float, default=20.0, help="the schedule's length (s), >= 20")
    ap.add_argument("--out", default="out/identifiability", help="folder of identifiability.json")
    ap.add_argument("--md", default=None, help="the Markdown table (default OUT/identifiability.md)")
    a = ap.parse_args(argv)
    try:
        for s in a.seeds:
            check_int("seeds", s, 0, 2**31 - 1)
        check_number("duration_s", a.duration_s, max(TIMES_S), 600.0)
    except ValueError as e:
        ap.error(str(e))
    cmd = "python -m eval.identifiability " + " ".join(sys.argv[1:] if argv is None else argv)
    res = study(a.drives, a.seeds, duration_s=a.duration_s, progress=lambda m: print(m, flush=True))
    out = Path(a.out)
    atomic_write_json(out / "identifiability.json",
                      {"command": cmd.strip(), "grid": list(GRID), "times_s": list(TIMES_S),
                       "model_error_floors": list(MODEL_ERROR_FLOORS), "cases": CASES,
                       "results": [dataclasses.asdict(r) for r in res]})
    md = Path(a.md) if a.md else out / "identifiability.md"
    atomic_write_text(md, markdown(res, cmd.strip()))
    print(f"-> {md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
