"""AdaptiveFeedPI at a matched violation level: how much would classical adaptive control remove
if it were allowed the same violation time as a learned policy?

``python -m eval.afc_match --compare DIR --policy NAME [--drive traditional]``

AdaptiveFeedPI's force reference is set by calibration cuts at the pass's largest reach with a
2 % margin (:func:`agents.force_reference`), so as shipped it almost never violates, and a
learned policy that rides the limit cannot match its violation time.  The comparison at equal
violation time therefore scales the reference, ``F_ref <- k F_ref``, and bisects ``k`` (on the
same suite as ``DIR/compare.csv``) until AdaptiveFeedPI's violation time, as a share of its
cycle time, reaches the learned policy's.  The report gives both MRR ratios to the Oracle (from
the CSV) at that level.  Written to ``DIR/afc_match_<policy>_<drive>.md`` (atomic).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from millenv.io import atomic_write_text

__all__ = ["afc_suite", "match_violation", "main"]


def afc_suite(scale: float, drive: str, cases: Sequence[tuple[str, int]], length_mm: float = 200.0) -> dict:
    """Run AdaptiveFeedPI with ``scale`` x its reference in :mod:`eval.compare` over ``cases``
    ((scenario, seed) pairs of a compare suite; under the realistic preset its load signal is
    the spindle power, as in the comparison).

    Returns
    -------
    dict
        ``mrr`` per case (mm^3/s), ``violation_pct`` (total violation time over total cycle
        time, %), ``violation_s`` and ``cycle_s`` totals.
    """
    from agents import run_episode
    from millenv.envs.config import override
    from millenv.envs.milling_feed import MillingFeedEnv

    from .compare import adaptive_feed_pi, scenario_workpiece
    if not (np.isfinite(scale) and 0.1 <= scale <= 10.0):
        raise ValueError(f"scale must lie in [0.1, 10], got {scale!r}")
    mrr, vt, ct = {}, 0.0, 0.0
    for sc, seed in cases:
        kw, wp = scenario_workpiece(sc, drive, seed, length_mm)
        env = MillingFeedEnv(**override(kw, workpiece=wp))
        afc, overrides = adaptive_feed_pi(drive, kw, wp, env, ref_scale=scale)
        if overrides:
            env.close()
            env = MillingFeedEnv(**override(kw, **overrides, workpiece=wp))
        m = run_episode(env, afc, seed=seed).metrics()
        env.close()
        mrr[(sc, seed)] = m["mrr_mm3_s"]
        vt += m["violation_time_s"]
        ct += m["cycle_time_s"]
    return {"mrr": mrr, "violation_s": vt, "cycle_s": ct, "violation_pct": 100.0 * vt / ct if ct > 0 else 0.0}


def match_violation(target_pct: float, drive: str, cases: Sequence[tuple[str, int]], *,
                    length_mm: float = 200.0, scale_max: float = 2.0, scale_min: float = 0.25,
                    iterations: int = 8, base: dict | None = None, progress: bool = False) -> tuple[float, dict]:
    """Largest reference scale in [``scale_min``, ``scale_max``] whose suite violation share stays
    at or below ``target_pct`` (bisection, ``iterations`` suite runs): above 1 when the shipped
    reference violates less than the target, below when it violates more.  ``base``: the suite
    at scale 1 if the caller already ran it.  Returns ``(scale, suite)``; ``scale_min`` itself if
    even it violates more."""
    if not (np.isfinite(target_pct) and 0.0 <= target_pct <= 100.0):
        raise ValueError(f"target_pct must lie in [0, 100], got {target_pct!r}")
    if not (np.isfinite(scale_max) and scale_max > 1.0) or int(iterations) < 1:
        raise ValueError(f"scale_max must be > 1 and iterations >= 1, got {scale_max!r}, {iterations!r}")
    if not (np.isfinite(scale_min) and 0.1 <= scale_min <= 1.0):
        raise ValueError(f"scale_min must lie in [0.1, 1], got {scale_min!r}")
    best = base if base is not None else afc_suite(1.0, drive, cases, length_mm)
    if best["violation_pct"] > target_pct:        # the shipped reference violates more: scale it down
        if scale_min >= 1.0:
            return 1.0, best
        low = afc_suite(scale_min, drive, cases, length_mm)
        if low["violation_pct"] > target_pct:
            return float(scale_min), low
        lo, hi, best = float(scale_min), 1.0, low
    else:
        lo, hi = 1.0, float(scale_max)
        top = afc_suite(hi, drive, cases, length_mm)
        if top["violation_pct"] <= target_pct:
            return hi, top
    for it in range(int(iterations)):
        mid = 0.5 * (lo + hi)
        r = afc_suite(mid, drive, cases, length_mm)
        if progress:
            print(f"  scale {mid:.4f}: violation {r['violation_pct']:.4f} % (target {target_pct:.4f} %)",
                  file=sys.stderr, flush=True)
        if r["violation_pct"] <= target_pct:
            lo, best = mid, r
        else:
            hi = mid
    return lo, best


def _rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.afc_match", description=__doc__.split("\n\n")[0])
    ap.add_argument("--compare", required=True, help="an eval.compare output directory (its compare.csv)")
    ap.add_argument("--policy", required=True, help="the learned policy's name in compare.csv")
    ap.add_argument("--drive", default="traditional", choices=("traditional", "dual"))
    ap.add_argument("--length-mm", type=float, default=200.0)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--scale-min", type=float, default=0.25,
                    help="smallest reference scale tried when the shipped one violates more, [0.1, 1]")
    a = ap.parse_args(argv)
    path = Path(a.compare) / "compare.csv"
    if not path.is_file():
        print(f"error: {path} not found (run eval.compare first)", file=sys.stderr)
        return 2
    rows = [r for r in _rows(path) if r["drive"] == a.drive]
    pol = [r for r in rows if r["policy"] == a.policy]
    orc = {(r["scenario"], int(r["seed"])): float(r["mrr_mm3_s"]) for r in rows if r["policy"] == "Oracle"}
    if not pol or not orc:
        names = sorted({r["policy"] for r in rows})
        print(f"error: compare.csv has no rows of {a.policy!r} and the Oracle on the {a.drive} drive "
              f"(policies: {names})", file=sys.stderr)
        return 2
    cases = [(r["scenario"], int(r["seed"])) for r in pol]
    vt = sum(float(r["violation_time_s"]) for r in pol)
    ct = sum(float(r["cycle_time_s"]) for r in pol)
    target = 100.0 * vt / ct
    pol_ratio = float(np.mean([float(r["mrr_mm3_s"]) / orc[(r["scenario"], int(r["seed"]))] for r in pol]))
    try:
        base = afc_suite(1.0, a.drive, cases, a.length_mm)
        scale, res = match_violation(target, a.drive, cases, length_mm=a.length_mm, iterations=a.iterations,
                                     scale_min=a.scale_min, base=base, progress=True)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    afc_ratio = float(np.mean([res["mrr"][c] / orc[c] for c in cases]))
    base_ratio = float(np.mean([base["mrr"][c] / orc[c] for c in cases]))
    md = "\n".join([
        f"# AdaptiveFeedPI at {a.policy}'s violation level ({a.drive} drive, {len(cases)} passes)", "",
        "| policy | F_ref scale | MRR / Oracle | violation % of cycle |", "|---|---|---|---|",
        f"| {a.policy} | - | {pol_ratio:.3f} | {target:.3f} |",
        f"| AdaptiveFeedPI (as shipped) | 1.000 | {base_ratio:.3f} | {base['violation_pct']:.3f} |",
        f"| AdaptiveFeedPI (matched) | {scale:.3f} | {afc_ratio:.3f} | {res['violation_pct']:.3f} |", "",
        (f"At equal or less violation time {a.policy} removes {pol_ratio / afc_ratio:.2f}x AdaptiveFeedPI's MRR "
         f"(ratio of the mean MRR / Oracle)." if res["violation_pct"] <= target else
         f"Even at reference scale {scale:.3f} AdaptiveFeedPI violates more than {a.policy}: no matched "
         f"level within --scale-min."), ""])
    out = Path(a.compare) / f"afc_match_{a.policy}_{a.drive}.md"
    atomic_write_text(out, md)
    print(md)
    print(f"-> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
