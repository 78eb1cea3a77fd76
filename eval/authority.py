"""Feed authority: how much the feed moves the deviation, per drive and radial depth.

``python -m eval.authority [--preset realistic] [--drive traditional] [--depths 1 2 3]
[--feeds 2.333 33.333] [--length-mm 60]`` simulates a steady pass for every (depth, feed) and
prints the peak |delta_T| (um), the mean normal force F_Y (N) and the peak spindle power (kW).
A task is only worth a feed controller where the peak changes with the feed: at finishing depths
of the realistic preset the edge forces dominate and it barely does.
"""

from __future__ import annotations

import argparse
import sys

from millenv import params as P
from millenv.sim.simulate import simulate_pass


def grid(drive: str, depths: list[float], feeds: list[float], *, preset: str = "realistic",
         length_mm: float = 60.0) -> list[dict]:
    """One steady pass per (depth, feed): ``depth_mm, feed_mm_s, peak_um, force_y_n, power_kw``."""
    p = P.preset(preset)
    rows = []
    for h in depths:
        for s in feeds:
            r = simulate_pass(drive, s, h, length_mm=length_mm, params=p, record=False)
            rows.append({"depth_mm": h, "feed_mm_s": s, "peak_um": r.peak_deviation_um,
                         "force_y_n": r.force_y_mean_n, "power_kw": r.spindle_power_max_w / 1e3})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.authority", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="realistic", choices=P.PRESETS)
    ap.add_argument("--drive", default="traditional", choices=("traditional", "dual"))
    ap.add_argument("--depths", type=float, nargs="+", default=[1.0, 2.0, 3.0], help="radial depths (mm)")
    ap.add_argument("--feeds", type=float, nargs="+", default=[2.333, 33.333], help="feeds (mm/s)")
    ap.add_argument("--length-mm", type=float, default=60.0)
    a = ap.parse_args(argv)
    try:
        rows = grid(a.drive, a.depths, a.feeds, preset=a.preset, length_mm=a.length_mm)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{a.preset} preset, {a.drive} drive, {a.length_mm:g} mm steady passes")
    print("| depth (mm) | feed (mm/s) | peak abs(delta_T) (um) | mean F_Y (N) | peak spindle power (kW) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['depth_mm']:g} | {r['feed_mm_s']:g} | {r['peak_um']:.1f} | {r['force_y_n']:.1f} | "
              f"{r['power_kw']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
