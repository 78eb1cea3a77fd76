"""Benchmark of ``train.sweep`` against the same runs one after the other, side by side in one run.

Run ``python -m eval.bench_sweep [--seeds 0 1] [-n STEPS] [--pairs K] [--env ID] [-conf YAML]``.
Each pair times, in a temporary folder,

* **serial**: one ``python -m train`` per seed, one after the other, each with exactly the
  arguments a sweep trial gets (:func:`train.sweep.trial_argv`: ``--n-threads 1``, TensorBoard,
  the same evaluation and checkpoint frequencies), and
* **sweep**: one ``python -m train.sweep`` of the same seeds and step count (Ray Tune on this
  machine, one CPU per trial),

both as wall time from process start to exit, so the sweep's Ray start-up counts against it.
The order alternates from pair to pair (serial first, then sweep first), so that a machine
whose speed drifts during the benchmark does not favour one side.  Each row also gives the
runs' ``model.learn`` times (``wall_time_s_total`` of their ``run.json``) on each side, their
sums' ratio (what running side by side costs each run) and the sweep's wall time beyond its
slowest trial's learning (Ray's and Tune's start-up and shutdown, the trial's imports and env
construction).

The default is the shipped recipe (``train/hyperparams/ppo_iso_zv_t9875.yml`` on
``millenv/RoboticMilling-Traditional-MRR-v2``) shortened to 200 000 steps, with the CLI's
default evaluation and checkpoint frequencies.  (The figures in the README's Speed table were
measured with the recipe shipped before it, ``ppo_iso_hold.yml``: the same network and steps,
without the feed shaper, whose per-step cost is one branch of the kernel.)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from train.cli import env_slug
from train.sweep import plan_trials, trial_argv

__all__ = ["main", "run_pair", "DEFAULT_ENV", "DEFAULT_YAML"]

DEFAULT_ENV = "millenv/RoboticMilling-Traditional-MRR-v2"
DEFAULT_YAML = "train/hyperparams/ppo_iso_zv_t9875.yml"


def _run(cmd: list[str]) -> float:
    """Wall time of ``cmd`` (start to exit); raises with its stderr's tail if it fails."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
    return wall


def _learned(root: Path, name: str, algo: str, env_id: str) -> tuple[int, float]:
    """A trial folder's run: its timesteps and its ``model.learn`` wall time."""
    meta = json.loads((root / name / algo / f"{env_slug(env_id)}_1" / "run.json").read_text())
    if meta.get("status") != "finished":
        raise RuntimeError(f"{root / name}: run {meta.get('status')!r}, not finished")
    return int(meta["num_timesteps"]), float(meta["wall_time_s_total"])


def run_pair(seeds: list[int], steps: int, env_id: str, yaml_file: str | None, extra: dict[str, int | None],
             tmp: Path, sweep_first: bool = False) -> dict:
    """One serial set of runs and one sweep of the same seeds; their timings and step counts."""
    algo = "ppo"
    base = {"algo": algo, "env": env_id, "n_timesteps": steps, "cpus_per_trial": 1, "params": {},
            "yaml_file": yaml_file, **extra}
    plan = plan_trials(seeds, {})                 # the sweep's own trial names and seeds
    names = [t["name"] for t in plan]

    def serial() -> float:
        root = tmp / "serial"
        return sum(_run([sys.executable, "-m", "train",
                         *trial_argv({**base, **t, "log_root": str(root)}, resume=False)]) for t in plan)

    def sweep() -> float:
        cmd = [sys.executable, "-m", "train.sweep", "--algo", algo, "--env", env_id, "--seeds", *map(str, seeds),
               "-n", str(steps), "-f", str(tmp / "sweep")]
        if yaml_file:
            cmd += ["-conf", yaml_file]
        for opt, key in (("--eval-freq", "eval_freq"), ("--save-freq", "save_freq")):
            if extra.get(key) is not None:
                cmd += [opt, str(extra[key])]
        return _run(cmd)

    walls = {}
    for tag in (("sweep", "serial") if sweep_first else ("serial", "sweep")):
        walls[tag] = serial() if tag == "serial" else sweep()
    learned = {tag: [_learned(tmp / tag, n, algo, env_id) for n in names] for tag in ("serial", "sweep")}
    steps_of = {tag: [t for t, _ in v] for tag, v in learned.items()}
    learn_s = {tag: sum(w for _, w in v) for tag, v in learned.items()}
    return {"serial_s": walls["serial"], "sweep_s": walls["sweep"], "ratio": walls["sweep"] / walls["serial"],
            "learn_x": learn_s["sweep"] / learn_s["serial"],
            "learn_s": {tag: [w for _, w in v] for tag, v in learned.items()},
            "sweep_beyond_s": walls["sweep"] - max(w for _, w in learned["sweep"]),
            "steps": steps_of["serial"],
            "same_steps": steps_of["serial"] == steps_of["sweep"], "first": "sweep" if sweep_first else "serial"}


def _check(args: argparse.Namespace) -> None:
    if len(args.seeds) < 2 or len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        raise ValueError(f"--seeds must be >= 2 distinct integers >= 0, got {args.seeds}")
    if args.n_timesteps < 1000:
        raise ValueError(f"-n must be >= 1000, got {args.n_timesteps}")
    if not 1 <= args.pairs <= 20:
        raise ValueError(f"--pairs must be in [1, 20], got {args.pairs}")
    for opt in ("eval_freq", "save_freq"):
        v = getattr(args, opt)
        if v is not None and v < 1:
            raise ValueError(f"--{opt.replace('_', '-')} must be >= 1, got {v}")
    if args.yaml_file and not Path(args.yaml_file).is_file():
        raise ValueError(f"-conf {args.yaml_file!r}: no such file")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.bench_sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], metavar="S", help="seeds (>= 2; default 0 1)")
    ap.add_argument("-n", "--n-timesteps", type=int, default=200_000, help="timesteps per run (default 200000)")
    ap.add_argument("--pairs", type=int, default=1, help="serial/sweep pairs to time, [1, 20]")
    ap.add_argument("--env", default=DEFAULT_ENV, help=f"env id (default {DEFAULT_ENV})")
    ap.add_argument("-conf", "--conf-file", dest="yaml_file", default=DEFAULT_YAML,
                    help=f"hyperparameter YAML (default {DEFAULT_YAML})")
    ap.add_argument("--eval-freq", type=int, default=None, help="as python -m train (default: its own)")
    ap.add_argument("--save-freq", type=int, default=None, help="as python -m train (default: its own)")
    args = ap.parse_args(argv)
    try:
        _check(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    yaml_file = str(Path(args.yaml_file).resolve()) if args.yaml_file else None
    extra = {"eval_freq": args.eval_freq, "save_freq": args.save_freq}
    print(f"train.sweep vs one run after the other: {args.env}, {Path(args.yaml_file).name if args.yaml_file else 'default YAML'}, "
          f"seeds {' '.join(map(str, args.seeds))}, {args.n_timesteps} steps each")
    print(f"{'pair':>4} {'first':>6} {'serial s':>9} {'sweep s':>8} {'ratio':>6} {'learn x':>7} "
          f"{'learn s serial':>15} {'learn s sweep':>14} {'sweep beyond':>12}  steps")
    for k in range(args.pairs):
        with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
            try:
                r = run_pair(args.seeds, args.n_timesteps, args.env, yaml_file, extra, Path(tmp),
                             sweep_first=bool(k % 2))
            except RuntimeError as e:
                print(f"error: {e}", file=sys.stderr)
                return 1
        ls = {t: "/".join(f"{w:.1f}" for w in v) for t, v in r["learn_s"].items()}
        print(f"{k + 1:>4} {r['first']:>6} {r['serial_s']:9.1f} {r['sweep_s']:8.1f} {r['ratio']:6.3f} "
              f"{r['learn_x']:7.2f} {ls['serial']:>15} {ls['sweep']:>14} {r['sweep_beyond_s']:12.1f}  "
              f"{'/'.join(map(str, r['steps']))}{'' if r['same_steps'] else ' (sweep differs)'}",
              flush=True)
        if not r["same_steps"]:
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
