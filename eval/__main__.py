"""The main job: ``python -m eval --out DIR``.

Runs the paper reproduction (``eval.reproduce``) and, when the agents layer is installed, the
policy comparison (``eval.compare``) with the shipped PPO policy, so a new user sees the whole
story in one command.  Results land in ``DIR/reproduction`` and ``DIR/compare``.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from . import reproduce


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out", help="output directory (default: ./out)")
    ap.add_argument("--quick", action="store_true", help="small comparison suite")
    a = ap.parse_args(argv)
    out = Path(a.out)
    print("== 1/2 reproduction of the paper's fixed-feed results ==")
    reproduce.main(["--out", str(out / "reproduction")])
    print(f"   report: {out / 'reproduction' / 'report.md'}")
    if importlib.util.find_spec("eval.compare") is not None:
        from agents import POLICIES_DIR

        from . import compare
        print("== 2/2 policies: shipped PPO vs fixed feed, adaptive control, oracle ==")
        args = ["--out", str(out / "compare")] + (["--quick"] if a.quick else [])
        shipped = POLICIES_DIR / "ppo_traditional.zip"
        if shipped.exists():
            args += ["--model", f"PPO={shipped}@traditional"]
        compare.main(args)
        print(f"   report: {out / 'compare' / 'compare.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
