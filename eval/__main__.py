"""The main job: ``python -m eval --out DIR``.

Runs the paper reproduction (``eval.reproduce``) and, when the agents layer is installed, the
policy comparison (``eval.compare``) with the shipped policies behind and without the predictive
safety filter, on the training families and on the held-out ones, and the sensor-only request
policies on the realistic tasks behind the filters their JSON files name (one seed), so a new
user sees the whole story in one command.  Results land in ``DIR/reproduction``,
``DIR/compare``, ``DIR/compare_heldout`` and ``DIR/compare_realistic`` (merged from
``DIR/compare_realistic_<drive>``); the comparisons use both cores (``--workers 2``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

from . import reproduce


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out", help="output directory (default: ./out)")
    ap.add_argument("--quick", action="store_true", help="small comparison suite")
    a = ap.parse_args(argv)
    out = Path(a.out)
    print("== 1/4 reproduction of the paper's fixed-feed results ==")
    reproduce.main(["--out", str(out / "reproduction")])
    print(f"   report: {out / 'reproduction' / 'report.md'}")
    if importlib.util.find_spec("eval.compare") is not None:
        from agents import POLICIES_DIR

        from . import compare

        def shipped(*entries: tuple[str, str, str]) -> list[str]:
            """``--model NAME=PATH@DRIVE`` for each shipped policy file that exists."""
            return [a for name, file, drive in entries if (POLICIES_DIR / file).exists()
                    for a in ("--model", f"{name}={POLICIES_DIR / file}@{drive}")]
        models = shipped(("PPOLag", "ppo_lag_traditional.zip", "traditional"),
                         ("PPO", "ppo_traditional.zip", "traditional"))
        common = ["--filter", "0.98", "--workers", "2", "--oracle-cache", str(out / "oracle_cache")] + models
        print("== 2/4 policies on the training families: shipped policies vs fixed feed, adaptive control, "
              "GreedyTwin, oracle ==")
        compare.main(["--out", str(out / "compare")] + (["--quick"] if a.quick else []) + common)
        print(f"   report: {out / 'compare' / 'compare.md'}")
        print("== 3/4 the same on held-out workpiece families (never drawn in training) ==")
        compare.main(["--out", str(out / "compare_heldout"), "--suite", "heldout", "--drives", "traditional",
                      "--seeds", "0"] + common)
        print(f"   report: {out / 'compare_heldout' / 'compare.md'}")
        print("== 4/4 the realistic tasks: sensor-only policies behind their own filters vs fixed feed, "
              "spindle-power adaptive control, oracle ==")
        parts = []
        for name, file, drive in (("PPO-request", "ppo_realistic_request_traditional.zip", "traditional"),
                                  ("PPO-request-dual", "ppo_realistic_request_dual.zip", "dual")):
            path = POLICIES_DIR / file
            if not path.exists():
                continue
            spec = json.loads(path.with_suffix(".json").read_text())["filter"]
            part = out / f"compare_realistic_{drive}"
            compare.main(["--out", str(part), "--suite", "realistic", "--drives", drive, "--seeds", "0",
                          "--workers", "2", "--oracle-cache", str(out / "oracle_cache"), "--no-plots",
                          "--model", f"{name}={path}@{drive}"] + compare.filter_cli_args(spec))
            parts.append(str(part))
        if parts:
            compare.main(["--out", str(out / "compare_realistic"), "--merge"] + parts)
        print(f"   report: {out / 'compare_realistic' / 'compare.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
