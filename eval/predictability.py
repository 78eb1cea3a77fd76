"""Predictability of the deviation: how well a digital twin predicts the next control interval's
peak |delta_T| from the state it knows.

``python -m eval.predictability [--drive traditional dual] [--task-id ID ...] [--seeds 0 1 2]
[--length-mm 200] [--by-force] [--link-gain 0.4] [--load-observer-hz HZ] [--link-encoders
[--link-window-ms 30] [--fit-link-gain 0.6] [--link-speed-gain 0.6]]``

A plant and its nominal twin (the same parameters, each with its own draw of the sensor noise)
mill a random workpiece of the drive's current realistic task
(``millenv.envs.REALISTIC_TASK_IDS``, or the task ``--task-id`` names) under a random walk of
the feed (log-normal steps of ``FEED_WALK_SIGMA`` per interval, within the task's feed range).
Before every interval the twin's state is its own, model-propagated one (what a sensor-only
controller has, ``agents.PredictiveSafetyFilter(state_source="model")``), overwritten in part
with the plant's:

* ``model``: nothing (the open-loop model state);
* ``measured``: what the CNC knows of its drives (``PassSimulator.write_measured``: its
  controller's states and the resolver observers' estimates of the motors;
  ``state_source="measured"``);
* ``observed``: ``measured``, and the link angles moved toward the CNC's load-torque observers'
  estimate by ``link_gain`` (``write_measured(link_gain=...)``; traditional drive, where the
  preset runs the observers);
* ``encoder`` (``--link-encoders``): ``measured``, and the link angles moved toward the link
  encoders' reading by ``link_gain`` (``write_measured(link_source="encoder")``; the traditional
  drive gets its optional ``effects.secondary_link_encoders``, the dual drive has them);
* ``encoder-fit`` (``--link-encoders``): ``measured``, and a line fitted to the link encoders'
  log over the last ``--link-window-ms`` of the interval less the twin's own link angles: the
  angles move ``--fit-link-gain`` of its end value, the speeds ``--link-speed-gain`` of its slope
  (``write_measured(link_window_ms=...)``; the twin's trajectory carries the links' ringing, so
  that the fit follows the slow drift between model and plant);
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

``--by-force`` splits the errors by the interval's mean normal force F_Y: on a traditional
drive the column's gear carries no gravity load, so where F_Y is near zero the column floats in
its backlash gap, whose link state no motor-side sensor sees.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

import numpy as np

from millenv import params as P
from millenv.envs import REALISTIC_TASK_IDS, REALISTIC_TASKS, realistic_task
from millenv.sim import kernel as K
from millenv.sim.simulate import LINK_LOG_ROWS, MAX_LINK_WINDOW_MS, PassSimulator, check_link_fit
from millenv.sim.workpiece import random_profile
from millenv.validation import check_choice, check_number

from .suites import ENCODER_FIT as FIT_SETTINGS

__all__ = ["STATE_SETS", "FORCE_BINS_N", "prediction_errors", "main"]

#: per-interval log-normal step of the feed walk
FEED_WALK_SIGMA = 0.1
#: intervals left out at the start (the twin and plant start in the same equilibrium)
WARMUP_INTERVALS = 20
#: the control interval (s) of the envs
INTERVAL_S = 0.05
#: edges (N) of the mean-F_Y bins of ``--by-force``
FORCE_BINS_N = (-30.0, -10.0, 10.0, 30.0, 60.0)


def _joint(*fields: int) -> list[int]:
    return [K.S_JOINT0 + j * K.S_JSTRIDE + f for j in range(K.N_JOINTS) for f in fields]


_DRIVE = _joint(K.J_THP, K.J_OMP, K.J_IV, K.J_U, K.J_THL, K.J_OML, K.J_THE, K.J_OME, K.J_QE, K.J_QDE,
                K.J_TQ, K.J_TQL)
#: state set name -> the state-vector indices copied from the plant before each prediction
STATE_SETS = {"model": [], "measured": [], "observed": [], "encoder": [], "encoder-fit": [], "drive": _DRIVE,
              "drive+link": _DRIVE + _joint(K.J_Q, K.J_QD), "plant": list(range(K.STATE_SIZE))}
#: the state set that takes the CNC's view (``PassSimulator.write_measured``) instead of indices
MEASURED = "measured"
#: ... and the CNC's view with its load observers' link estimate (where the plant runs them)
OBSERVED = "observed"
#: ... and the CNC's view with its link encoders' reading (``link_encoders``)
ENCODER = "encoder"
#: ... and the CNC's view with a line fitted to its link encoders' log over the interval's end
ENCODER_FIT = "encoder-fit"
#: the default link gain of ``observed`` and ``encoder``: the shipped traditional filter's
LINK_GAIN = 0.4
#: the defaults of ``encoder-fit``: its window (ms), its angle and its speed gain
LINK_WINDOW_MS, FIT_LINK_GAIN, LINK_SPEED_GAIN = (FIT_SETTINGS[k] for k in ("link_window_ms", "link_gain",
                                                                          "link_speed_gain"))


def prediction_errors(drive: str, seed: int, length_mm: float = 200.0, *, task_id: str | None = None,
                      force_out: list | None = None, link_gain: float = LINK_GAIN,
                      load_observer_hz: float | None = None, task: dict | None = None,
                      link_encoders: bool = False, fit: tuple[int, float, float] = (
                          LINK_WINDOW_MS, FIT_LINK_GAIN, LINK_SPEED_GAIN)) -> dict[str, np.ndarray]:
    """Relative errors ``pred / true - 1`` of the twin's next-interval peak |delta_T|, per state set
    (``observed`` only where the plant runs load observers; ``encoder`` only with
    ``link_encoders``, which gives the traditional drive its optional link encoders; so does
    ``encoder-fit``, which fits a line to their log, ``fit = (window_ms, angle_gain,
    speed_gain)``, ``PassSimulator.write_measured``'s ``link_window_ms``, ``link_gain`` and
    ``link_speed_gain``).

    ``task_id`` names a realistic task of ``drive`` (default: its current one), or ``task`` gives
    a task's kwargs instead (e.g. a retired one's, ``millenv.envs.RETIRED_KWARGS``); ``force_out``,
    if given, receives each counted interval's mean F_Y (N) of the plant; ``link_gain`` is the
    ``observed`` and ``encoder`` sets', in [0, 1]; ``load_observer_hz`` overrides the preset's
    ``effects.load_observer_hz``.
    """
    check_number("length_mm", length_mm, 10.0, 1000.0)
    link_gain = check_number("link_gain", link_gain, 0.0, 1.0)
    fit_gain = check_number("fit link_gain", fit[1], 0.0, 1.0, lo_open=True)
    window, speed_gain = check_link_fit(fit[0], fit[2], fit_gain, "encoder")
    if window == 0:
        raise ValueError(f"link_window_ms must be an integer in [1, {MAX_LINK_WINDOW_MS}] for the encoder-fit set, "
                         "got 0")
    task = realistic_task(drive, task_id) if task is None else dict(task)
    params = P.preset(task["physics"])
    if load_observer_hz is not None:
        params = P.replace(params, {"effects.load_observer_hz": float(load_observer_hz)})
    if link_encoders and drive == "traditional":
        params = P.replace(params, {"effects.secondary_link_encoders": True})
    rng = np.random.default_rng(seed)
    depths = task["task"]["depth_range_mm"]
    wp = random_profile(rng, length_mm, depths, clip_mm=depths)
    lo, hi = task["action"]["feed_min_mm_s"], task["action"]["feed_max_mm_s"]

    def sim() -> PassSimulator:
        return PassSimulator(drive, wp, params, length_mm=length_mm,
                             admissible_deviation_um=task["task"]["admissible_deviation_um"])

    plant, twin = sim(), sim()
    sets = [n for n in STATE_SETS if (n != OBSERVED or plant.load_observer_on)
            and (n not in (ENCODER, ENCODER_FIT) or link_encoders)]
    feed = float(np.sqrt(lo * hi) / 2)
    plant.reset(feed, seed=2 * seed + 1)
    twin.reset(feed, seed=2 * seed + 2)
    n = int(round(INTERVAL_S / plant.dt))
    own = {name: twin.snapshot() for name in sets}
    # encoder-fit's twin link angles over the end of its last interval (the fit's model)
    fit_log = np.full((LINK_LOG_ROWS, K.N_JOINTS), np.nan)
    tab = np.zeros(1)
    errs: dict[str, list[float]] = {name: [] for name in sets}
    k = 0
    while plant.s_mm < length_mm - 1.0:
        feed = float(np.clip(feed * np.exp(rng.normal(0.0, FEED_WALK_SIGMA)), lo, hi))
        tab[0] = feed * 1e-3
        preds = {}
        for name in sets:
            snap = own[name]
            snap.state[STATE_SETS[name]] = plant.state[STATE_SETS[name]]
            if name == ENCODER_FIT:
                plant.write_measured(snap.state, link_gain=fit_gain, model=twin, link_source="encoder",
                                     link_window_ms=window, link_speed_gain=speed_gain, model_log=fit_log)
            elif name in (MEASURED, OBSERVED, ENCODER):
                plant.write_measured(snap.state, link_gain=0.0 if name == MEASURED else link_gain, model=twin,
                                     link_source="encoder" if name == ENCODER else "observer")
            twin.restore(snap)
            twin.rng[0] = np.uint64(0x9E3779B97F4A7C15 + 7919 * k)    # the twin's own noise to come
            st = twin.new_stats()
            if name == ENCODER_FIT:
                fit_log.fill(np.nan)
            twin.advance(n, tab, stats=st, link_log=fit_log if name == ENCODER_FIT else None)
            preds[name] = st[K.ST_MAX_ABS]
            own[name] = twin.snapshot()
        iv = plant.run_interval(n, feed)          # as an env runs it: the CNC logs the link encoders
        if k >= WARMUP_INTERVALS and iv.peak_abs_deviation_m > 0:
            for name in sets:
                errs[name].append(preds[name] / iv.peak_abs_deviation_m - 1.0)
            if force_out is not None:
                force_out.append(iv.mean_force_y_n)
        k += 1
    return {name: np.asarray(v) for name, v in errs.items()}


def _stats(e: np.ndarray) -> dict:
    return {"n": int(e.size), "bias": float(e.mean()) if e.size else float("nan"),
            "rms": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
            "p99": float(np.percentile(np.abs(e), 99)) if e.size else float("nan")}


def _bin_label(lo: float, hi: float) -> str:
    return f"[{lo:g}, {hi:g})" if np.isfinite(lo) and np.isfinite(hi) else (f"< {hi:g}" if np.isfinite(hi) else f">= {lo:g}")


def summary(task_ids: Sequence[str], seeds: Sequence[int], length_mm: float = 200.0, *,
            by_force: bool = False, link_gain: float = LINK_GAIN,
            load_observer_hz: float | None = None, link_encoders: bool = False,
            fit: tuple[int, float, float] = (LINK_WINDOW_MS, FIT_LINK_GAIN, LINK_SPEED_GAIN)) -> list[dict]:
    """One row per (task, state set), and with ``by_force`` per mean-F_Y bin (N,
    :data:`FORCE_BINS_N`) too: ``task, state, force_bin, n, bias, rms, p99`` of the relative error
    (``link_gain``, ``load_observer_hz``, ``link_encoders``, ``fit``: as :func:`prediction_errors`)."""
    if not seeds or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds):
        raise ValueError(f"seeds must be non-negative integers, got {list(seeds)}")
    rows = []
    edges = (-np.inf, *FORCE_BINS_N, np.inf)
    for tid in task_ids:
        drive = REALISTIC_TASKS[check_choice("task_id", tid, tuple(REALISTIC_TASKS))]["drive"]
        forces: list[float] = []
        per = [prediction_errors(drive, s, length_mm, task_id=tid, force_out=forces, link_gain=link_gain,
                                 load_observer_hz=load_observer_hz, link_encoders=link_encoders, fit=fit)
               for s in seeds]
        fy = np.asarray(forces)
        for name in per[0]:
            e = np.concatenate([p[name] for p in per])
            rows.append({"task": tid, "state": name, "force_bin": "all", **_stats(e)})
            if by_force:
                for lo, hi in zip(edges[:-1], edges[1:]):
                    m = (fy >= lo) & (fy < hi)
                    if m.any():
                        rows.append({"task": tid, "state": name, "force_bin": _bin_label(lo, hi), **_stats(e[m])})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.predictability", description=__doc__.split("\n\n")[0])
    ap.add_argument("--drive", nargs="+", default=["traditional", "dual"], choices=("traditional", "dual"),
                    help="each drive's current realistic task (millenv.envs.REALISTIC_TASK_IDS)")
    ap.add_argument("--task-id", nargs="+", choices=tuple(REALISTIC_TASKS), help="these tasks instead of --drive's")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--length-mm", type=float, default=200.0)
    ap.add_argument("--by-force", action="store_true", help="also split the errors by the interval's mean F_Y")
    ap.add_argument("--link-gain", type=float, default=LINK_GAIN,
                    help=f"the observed and encoder sets' link gain, [0, 1] (default {LINK_GAIN}, the shipped filter's)")
    ap.add_argument("--load-observer-hz", type=float, default=None, metavar="HZ",
                    help="the plant's load-observer bandwidth instead of the preset's (0: none)")
    ap.add_argument("--link-encoders", action="store_true",
                    help="also the 'encoder' state: the links moved toward the link encoders' reading by --link-gain "
                         "(the traditional drive with its optional effects.secondary_link_encoders), and the "
                         "'encoder-fit' state: a line fitted to their log less the twin's links")
    ap.add_argument("--link-window-ms", type=int, default=LINK_WINDOW_MS, metavar="MS",
                    help=f"encoder-fit's window, [1, 50] ms (default {LINK_WINDOW_MS})")
    ap.add_argument("--fit-link-gain", type=float, default=FIT_LINK_GAIN, metavar="GAIN",
                    help=f"encoder-fit's angle gain, (0, 1] (default {FIT_LINK_GAIN})")
    ap.add_argument("--link-speed-gain", type=float, default=LINK_SPEED_GAIN, metavar="GAIN",
                    help=f"encoder-fit's speed gain on the fit's slope, [0, 1] (default {LINK_SPEED_GAIN})")
    a = ap.parse_args(argv)
    tasks = a.task_id or [REALISTIC_TASK_IDS[d] for d in a.drive]
    try:
        rows = summary(tasks, a.seeds, a.length_mm, by_force=a.by_force, link_gain=a.link_gain,
                       load_observer_hz=a.load_observer_hz, link_encoders=a.link_encoders,
                       fit=(a.link_window_ms, a.fit_link_gain, a.link_speed_gain))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"next-interval peak |delta_T|, twin prediction / plant - 1 (seeds {a.seeds}, {a.length_mm:g} mm passes)")
    print("| task | twin state before each interval | mean F_Y (N) | intervals | bias % | rms % | p99 of abs % |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['state']} | {r['force_bin']} | {r['n']} | {100 * r['bias']:.2f} | "
              f"{100 * r['rms']:.2f} | {100 * r['p99']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
