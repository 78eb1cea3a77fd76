"""Simulator speed: real-time factor per drive at the converged step.

``python -m eval.bench [--seconds S]`` runs full 200 mm passes at the paper's high corner
(S = 7 mm/s, h0 = 1.5 mm) on one core after compilation and prints, for each drive and force
model (and the realistic preset with and without its cutter runout and its load observers), the real-time factor (machine seconds simulated per wall second), ns per step and the
wall time of the paper's 36-pass sweep estimated from it.  ``--against CHECKOUT [--repeats N]``
compares this checkout with another one (e.g. ``git worktree add /tmp/old COMMIT``) in
interleaved single-core runs, best of N.  ``--concurrent N`` measures the machine's parallel
efficiency: the simulator's speed in one process alone and in N processes at once (one per
core), interleaved, best of ``--repeats``; N processes can finish at most N x efficiency times
the work of one in the same time, which bounds any parallel run (``eval.compare --workers``,
``train.sweep``).  Goal >= 300x; the issue's floor is 100x.
"""

from __future__ import annotations

import argparse
import os
import time

from millenv import params, simulate_pass

from . import paper


def rtf(drive: str, force_model: str | None = None, min_seconds: float = 2.0,
        preset: str = "paper", changes: dict | None = None) -> tuple[float, float]:
    p = params.replace(params.preset(preset), changes) if changes else params.preset(preset)
    simulate_pass(drive, 7.0, 1.5, length_mm=2.0, record=False, force_model=force_model, params=p)  # compile
    sim_t = wall = 0.0
    steps = 0
    while wall < min_seconds:
        t0 = time.perf_counter()
        r = simulate_pass(drive, 7.0, 1.5, record=False, force_model=force_model, params=p)
        wall += time.perf_counter() - t0
        sim_t += r.duration_s
        steps += r.steps
    return sim_t / wall, wall / steps * 1e9


_AB_CODE = r"""
import json, os, sys
try:
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
except (AttributeError, OSError):
    pass
from eval.bench import rtf
print(json.dumps({f"{p}/{d}": rtf(d, None, float(sys.argv[1]), p)[0]
                  for p in ("paper", "realistic") for d in ("traditional", "dual")}))
"""


def pin_to_core(k: int = 0) -> None:
    """Pin this process to the ``k``-th core it may run on (where the OS allows it)."""
    try:
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[k % len(cores)]})
    except (AttributeError, OSError):
        pass


# (_AB_CODE above pins itself: it runs in another checkout, which may not have pin_to_core)
_CONC_CODE = r"""
import json, sys
from eval.bench import pin_to_core, rtf
pin_to_core(int(sys.argv[2]))
print(json.dumps(rtf("traditional", None, float(sys.argv[1]), "paper")[0]))
"""


def parallel_efficiency(n: int, repeats: int, seconds: float) -> dict[str, float]:
    """The simulator's real-time factor in one process alone and in ``n`` at once (fresh
    processes, one per core, ``repeats`` interleaved rounds; best round of each).  Returns
    ``alone``, ``concurrent`` (the mean of the ``n`` processes) and ``efficiency`` (their ratio)."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    here = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": here}

    def launch(k: int) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-c", _CONC_CODE, str(seconds), str(k)], cwd=here, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result(p: subprocess.Popen) -> float:
        out, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"benchmark process failed: {err[-500:]}")
        return float(json.loads(out.strip().splitlines()[-1]))
    alone, conc = [], []
    for k in range(repeats):
        alone.append(result(launch(0)))
        procs = [launch(i) for i in range(n)]
        conc.append(sum(result(p) for p in procs) / n)
        print(f"  round {k + 1}/{repeats}: alone {alone[-1]:.0f}x, {n} at once {conc[-1]:.0f}x each", flush=True)
    a, c = max(alone), max(conc)
    return {"alone": a, "concurrent": c, "efficiency": c / a}


def compare_against(other: str, repeats: int, seconds: float) -> None:
    """Interleave ``repeats`` runs of this checkout and of ``other`` (another checkout of the
    project, e.g. ``git worktree add /tmp/old COMMIT``), each in a fresh process pinned to one
    core, and print the best real-time factor of each and their ratio: on a machine whose
    timings drift, the best of interleaved runs is the least disturbed comparison."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    here = str(Path(__file__).resolve().parents[1])
    other = str(Path(other).resolve())
    if not (Path(other) / "eval" / "bench.py").is_file():
        raise SystemExit(f"--against: {other} is not a checkout of this project (no eval/bench.py)")
    runs: dict[str, list[dict]] = {"against": [], "this": []}
    for k in range(repeats):
        for tag, root in (("against", other), ("this", here)):
            r = subprocess.run([sys.executable, "-c", _AB_CODE, str(seconds)], cwd=root, capture_output=True,
                               text=True, env={**os.environ, "PYTHONPATH": root})
            if r.returncode != 0:
                raise SystemExit(f"benchmark in {root} failed: {r.stderr[-500:]}")
            runs[tag].append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(f"  run {k + 1}/{repeats} {tag}: " + ", ".join(f"{c} {v:.0f}x" for c, v in runs[tag][-1].items()),
                  flush=True)
    for case in runs["this"][0]:
        a, b = max(x[case] for x in runs["against"]), max(x[case] for x in runs["this"])
        print(f"  {case:24s} best of {repeats}: against {a:6.0f}x, this {b:6.0f}x, this / against {b / a:.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="minimum wall time per case")
    ap.add_argument("--against", default=None, metavar="CHECKOUT",
                    help="compare with another checkout (interleaved runs, best of --repeats)")
    ap.add_argument("--repeats", type=int, default=4, help="interleaved runs per checkout (--against, --concurrent)")
    ap.add_argument("--concurrent", type=int, default=None, metavar="N",
                    help="the machine's parallel efficiency: one process alone against N at once")
    a = ap.parse_args(argv)
    if not a.seconds > 0:
        ap.error(f"--seconds must be > 0, got {a.seconds}")
    if a.concurrent is not None:
        if not 2 <= a.concurrent <= 256 or a.repeats < 1:
            ap.error(f"--concurrent must be in [2, 256] and --repeats >= 1, got {a.concurrent}, {a.repeats}")
        r = parallel_efficiency(a.concurrent, a.repeats, a.seconds)
        print(f"traditional drive, paper preset: alone {r['alone']:.0f}x, {a.concurrent} at once {r['concurrent']:.0f}x "
              f"each (best of {a.repeats}): parallel efficiency {r['efficiency']:.3f}; {a.concurrent} processes do at "
              f"most {a.concurrent * r['efficiency']:.2f}x one's work, a parallel run takes at least "
              f"{1 / (a.concurrent * r['efficiency']):.3f}x the serial time")
        return 0
    if a.against is not None:
        if a.repeats < 1:
            ap.error("--repeats must be >= 1")
        compare_against(a.against, a.repeats, a.seconds)
        return 0
    pin_to_core(0)
    dt = params.preset().sim.dt_s
    sweep_machine_s = sum(200.0 / s for s in paper.FEEDS_MM_S) * len(paper.DEPTHS_MM) * 2
    print(f"one core, dt = {dt:g} s (converged step), full 200 mm pass at S = 7 mm/s, h0 = 1.5 mm")
    base = {}
    # the realistic preset with its runout, and with its load observers, switched off: the cost of
    # the runout table and of the observers, side by side
    cases = (("paper", None, None, ""), ("paper", "mechanistic", None, ""), ("realistic", None, None, ""),
             ("realistic", None, {"cutter.radial_runout_m": 0.0}, "-no-runout"),
             ("realistic", None, {"effects.load_observer_hz": 0.0}, "-no-observer"))
    for preset, model, changes, tag in cases:
        for drive in ("traditional", "dual"):
            f, ns = rtf(drive, model, a.seconds, preset, changes)
            label = preset + tag + (f"+{model}" if model else "")
            if label == "paper":
                base[drive] = f
            verdict = "meets the 300x goal" if f >= 300 else ("above the 100x floor" if f >= 100 else "BELOW the 100x floor")
            rel = f" = paper / {base[drive] / f:.2f}" if label != "paper" else ""
            print(f"  {label:21s} {drive:11s} real-time factor {f:7.0f}x{rel} ({ns:5.0f} ns/step; {verdict}); "
                  f"36-pass sweep ({sweep_machine_s:.0f} machine-s) ~ {sweep_machine_s / f:5.1f} s on one core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
