"""Predictability of the deviation: how well a digital twin predicts the next control interval's
peak |delta_T| from the state it knows.

``python -m eval.predictability [--drive traditional dual] [--seeds 0 1 2] [--length-mm 200]``

A plant and its nominal twin (the same parameters, each with its own draw of the sensor noise)
mill a random workpiece of the drive's realistic task (``millenv.envs.REALISTIC_TASKS``) under a
random walk of the feed (log-normal steps of ``FEED_WALK_SIGMA`` per interval, within the task's
feed range).  Before every interval the twin's state is its own, model-propagated one (what a
sensor-only controller has, ``agents.PredictiveSafetyFilter(state_source="model")``), overwritten
in part with the plant's:

* ``model``: nothing (the open-loop model state);
* ``drive``: every drive-side state the controller measures or holds itself (motor angles and
  speeds, the velocity observers, the speed-loop and link-loop integrators, the current-loop
  torques, the loader motor);
* ``drive+link``: also the link angles and speeds, which only a link encoder (the dual drive)
  or a joint-side sensor measures;
* ``plant``: the plant's whole state (``state_source="plant"``, a simulation's luxury).

The twin then predicts the interval at the commanded feed; the report is the relative error of
its peak |delta_T| against the plant's (bias, rms and 99th percentile of abs, intervals after the
first ``WARMUP_INTERVALS``).  A controller that must keep delta_T within delta_ADM from its
prediction needs a margin of about the error's upper tail.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

import numpy as np

from millenv import params as P
from millenv.envs import REALISTIC_TASKS
from millenv.sim import kernel as K
from millenv.sim.simulate import PassSimulator
from millenv.sim.workpiece import random_profile
from millenv.validation import check_choice, check_number

__all__ = ["STATE_SETS", "prediction_errors", "main"]

#: per-interval log-normal step of the feed walk
FEED_WALK_SIGMA = 0.1
#: intervals left out at the start (the twin and plant start in the same equilibrium)
WARMUP_INTERVALS = 20
#: the control interval (s) of the envs
INTERVAL_S = 0.05


def _joint(*fields: int) -> list[int]:
    return [K.S_JOINT0 + j * K.S_JSTRIDE + f for j in range(K.N_JOINTS) for f in fields]


_DRIVE = _joint(K.J_THP, K.J_OMP, K.J_IV, K.J_U, K.J_THL, K.J_OML, K.J_THE, K.J_OME, K.J_QE, K.J_QDE,
                K.J_TQ, K.J_TQL)
#: state set name -> the state-vector indices copied from the plant before each prediction
STATE_SETS = {"model": [], "drive": _DRIVE, "drive+link": _DRIVE + _joint(K.J_Q, K.J_QD),
              "plant": list(range(K.STATE_SIZE))}


def _task(drive: str) -> dict:
    return next(v for v in REALISTIC_TASKS.values() if v["drive"] == drive)


def prediction_errors(drive: str, seed: int, length_mm: float = 200.0) -> dict[str, np.ndarray]:
    """Relative errors ``pred / true - 1`` of the twin's next-interval peak |delta_T|, per state set."""
    check_number("length_mm", length_mm, 10.0, 1000.0)
    check_choice("drive", drive, ("traditional", "dual"))
    task = _task(drive)
    params = P.preset(task["physics"])
    rng = np.random.default_rng(seed)
    wp = random_profile(rng, length_mm, task["depth_range_mm"], clip_mm=task["depth_range_mm"])
    lo, hi = task["feed_min_mm_s"], task["feed_max_mm_s"]

    def sim() -> PassSimulator:
        return PassSimulator(drive, wp, params, length_mm=length_mm,
                             admissible_deviation_um=task["admissible_deviation_um"])

    plant, twin = sim(), sim()
    feed = float(np.sqrt(lo * hi) / 2)
    plant.reset(feed, seed=2 * seed + 1)
    twin.reset(feed, seed=2 * seed + 2)
    n = int(round(INTERVAL_S / plant.dt))
    own = {name: twin.snapshot() for name in STATE_SETS}
    tab = np.zeros(1)
    errs: dict[str, list[float]] = {name: [] for name in STATE_SETS}
    k = 0
    while plant.s_mm < length_mm - 1.0:
        feed = float(np.clip(feed * np.exp(rng.normal(0.0, FEED_WALK_SIGMA)), lo, hi))
        tab[0] = feed * 1e-3
        preds = {}
        for name, idx in STATE_SETS.items():
            snap = own[name]
            snap.state[idx] = plant.state[idx]
            twin.restore(snap)
            twin.rng[0] = np.uint64(0x9E3779B97F4A7C15 + 7919 * k)    # the twin's own noise to come
            st = twin.new_stats()
            twin.advance(n, tab, stats=st)
            preds[name] = st[K.ST_MAX_ABS]
            own[name] = twin.snapshot()
        sp = plant.new_stats()
        plant.advance(n, tab, stats=sp)
        if k >= WARMUP_INTERVALS and sp[K.ST_MAX_ABS] > 0:
            for name in STATE_SETS:
                errs[name].append(preds[name] / sp[K.ST_MAX_ABS] - 1.0)
        k += 1
    return {name: np.asarray(v) for name, v in errs.items()}


def summary(drives: Sequence[str], seeds: Sequence[int], length_mm: float = 200.0) -> list[dict]:
    """One row per (drive, state set): ``n, bias, rms, p99`` of the relative error."""
    if not seeds or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds):
        raise ValueError(f"seeds must be non-negative integers, got {list(seeds)}")
    rows = []
    for d in drives:
        per = [prediction_errors(d, s, length_mm) for s in seeds]
        for name in STATE_SETS:
            e = np.concatenate([p[name] for p in per])
            rows.append({"drive": d, "state": name, "n": int(e.size), "bias": float(e.mean()),
                         "rms": float(np.sqrt(np.mean(e ** 2))), "p99": float(np.percentile(np.abs(e), 99))})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.predictability", description=__doc__.split("\n\n")[0])
    ap.add_argument("--drive", nargs="+", default=["traditional", "dual"], choices=("traditional", "dual"))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--length-mm", type=float, default=200.0)
    a = ap.parse_args(argv)
    try:
        rows = summary(a.drive, a.seeds, a.length_mm)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"next-interval peak |delta_T|, twin prediction / plant - 1 (seeds {a.seeds}, {a.length_mm:g} mm passes)")
    print("| drive | twin state before each interval | intervals | bias % | rms % | p99 of abs % |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['drive']} | {r['state']} | {r['n']} | {100 * r['bias']:.2f} | {100 * r['rms']:.2f} | "
              f"{100 * r['p99']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
