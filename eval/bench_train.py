"""Benchmark of PPO training throughput on this machine's cores, side by side in one run.

Run ``python -m eval.bench_train`` (``--steps`` per run, ``--env``, ``--case`` repeatable).  Each
case is one or more ``python -m train --algo ppo`` runs of the env's recipe
(``train/hyperparams/ppo.yml``), shortened to ``--steps``, in a temporary log folder, with no
evaluation or checkpoint inside the timed part.  A run's figure is its own
``num_timesteps / wall_time_s`` from ``run.json`` (``model.learn`` only: no imports, no env
construction); the cases run one after the other, so each has the machine to itself.

A case is ``VEC:THREADS[:RUNS]``: SB3's ``dummy`` (in-process) or ``subproc`` (one process per
env) vector env, torch threads per run, and how many runs go at once (different seeds; the
figure is their summed throughput).  Default cases:

* ``dummy:1``: the recipe as shipped, one core (the 1-core figure);
* ``subproc:1``: the envs in worker processes;
* ``dummy:2``: two torch threads for the policy and its updates;
* ``dummy:1:2``: two seeds at once, one core each (what ``train.sweep`` does).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from train.cli import VEC_ENVS, env_slug

DEFAULT_CASES = ("dummy:1", "subproc:1", "dummy:2", "dummy:1:2")


def parse_case(text: str) -> tuple[str, int, int]:
    """``"VEC:THREADS[:RUNS]"`` -> (vec env, torch threads per run, concurrent runs), validated."""
    parts = text.split(":")
    if len(parts) == 2:
        parts.append("1")
    if len(parts) != 3 or parts[0] not in VEC_ENVS or not parts[1].isdigit() or not parts[2].isdigit() \
            or not 1 <= int(parts[1]) <= 64 or not 1 <= int(parts[2]) <= 64:
        raise ValueError(f"--case must be VEC:THREADS[:RUNS] with VEC in {list(VEC_ENVS)}, THREADS and RUNS "
                         f"in [1, 64], got {text!r}")
    return parts[0], int(parts[1]), int(parts[2])


def run_case(env_id: str, vec: str, threads: int, runs: int, steps: int) -> dict:
    """``runs`` concurrent shortened training runs (seeds 0, 1, ...); their summed throughput."""
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        procs = []
        for k in range(runs):
            cmd = [sys.executable, "-m", "train", "--algo", "ppo", "--env", env_id, "--seed", str(k),
                   "--exp-id", str(k + 1), "-n", str(steps), "--vec-env", vec, "--n-threads", str(threads),
                   "--eval-freq", str(10 * steps), "--save-freq", str(10 * steps), "-f", tmp, "--no-progress"]
            procs.append((cmd, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)))
        per_run = []
        for k, (cmd, proc) in enumerate(procs):
            _, err = proc.communicate()
            if proc.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
            meta = json.loads((Path(tmp) / "ppo" / f"{env_slug(env_id)}_{k + 1}" / "run.json").read_text())
            per_run.append(int(meta["num_timesteps"]) / float(meta["wall_time_s_total"]))
    return {"vec_env": vec, "torch_threads": threads, "runs": runs, "steps_per_s_each": per_run,
            "steps_per_s": float(sum(per_run))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.bench_train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="millenv/RoboticMilling-Traditional-v0")
    ap.add_argument("--steps", type=int, default=100_000, help="timesteps per run")
    ap.add_argument("--case", action="append", default=None, metavar="VEC:THREADS[:RUNS]",
                    help=f"a set-up to time (repeatable; default {' '.join(DEFAULT_CASES)})")
    args = ap.parse_args(argv)
    try:
        if args.steps < 1000:
            raise ValueError(f"--steps must be >= 1000, got {args.steps}")
        cases = [parse_case(c) for c in (args.case or DEFAULT_CASES)]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = []
    print(f"PPO training throughput, {args.env}, {args.steps} steps per run")
    print(f"{'vec env':>8} {'threads':>7} {'runs':>4} {'steps/s':>8} {'x first':>7}  per run")
    for vec, threads, runs in cases:
        r = run_case(args.env, vec, threads, runs, args.steps)
        rows.append(r)
        each = " ".join(f"{v:.0f}" for v in r["steps_per_s_each"])
        print(f"{vec:>8} {threads:>7} {runs:>4} {r['steps_per_s']:8.0f} "
              f"{r['steps_per_s'] / rows[0]['steps_per_s']:7.2f}  {each}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
