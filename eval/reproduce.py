"""Reproduce the paper's fixed-feed computing experiment (Figs. 3-4 and its text).

``python -m eval.reproduce --out DIR [--workers N] [--length-mm L]`` simulates S in
{2,...,7} mm/s x h0 in {0.5, 1.0, 1.5} mm x drive in {traditional, dual}: full 200 mm passes in
the time domain, spread over the cores, with a progress bar.  It writes, each atomically:

``fixed_feed.csv``          a row per pass (d, dd_max, peak, F_Y, stiffness, Q, ...)
``fig3_traditional.png``    d against S per h0 (paper Fig. 3) with the paper's range as a band
``fig4_dual.png``           the same for the dual-motor drive (paper Fig. 4)
``fig_deviation_x.png``     delta_T(x) along the pass at the two corners of each drive
``fig_gain.png``            performance gain against the admissible deviation (150-250 um)
``report.md``               paper vs ours with relative errors, calibrated parameters and their
                            bounds, admissible sets and the performance gain
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from importlib import resources

import numpy as np

from . import paper
from millenv.io import atomic_write, atomic_write_text, prepare_out_dir

COLUMNS = ["drive", "feed_mm_s", "depth_mm", "d_um", "dd_max_um", "peak_deviation_um",
           "force_y_mean_n", "stiffness_n_per_m", "mrr_mm3_s", "duration_s", "mean_deviation_signed_um",
           "max_torque_ratio", "wall_s"]
CORNER_TRACE_POINTS = 4000


# effect groups of the "realistic" preset, each switched on alone on top of "paper"
EFFECTS = {
    "sensors": {"effects.resolver_counts": 2047, "effects.encoder_counts": 250000,
                "effects.sensor_noise_counts": 0.1, "effects.observer_hz": 150.0,
                "effects.link_observer_hz": 20.0},
    "current loop": {"effects.current_loop_hz": 1600.0},
    "saturation": {"effects.torque_saturation": True, "effects.speed_saturation": True},
    "cutter compliance": {"effects.cutter_compliance": True},
    "mechanistic forces": {"process.force_model": "mechanistic"},
}


def _config_params(config: str):
    from millenv import params as P
    if config == "paper":
        return P.preset("paper")
    if config == "realistic":
        return P.preset("realistic")
    return P.replace(P.preset("paper"), EFFECTS[config])


def _run_one(job: tuple) -> dict:
    drive, feed, depth, length, trace = job[:5]
    config = job[5] if len(job) > 5 else "paper"
    import millenv  # noqa: F401  (workers import here: numba cache makes it fast)
    from millenv.sim.simulate import simulate_pass

    t0 = time.perf_counter()
    r = simulate_pass(drive, feed, depth, length_mm=length, record=trace, params=_config_params(config))
    row = {c: getattr(r, c) for c in COLUMNS if hasattr(r, c)}
    row.update(drive=drive, feed_mm_s=feed, depth_mm=depth, wall_s=time.perf_counter() - t0, config=config,
               cutter_deflection_mean_um=r.cutter_deflection_mean_um)
    if trace:
        step = max(1, len(r.x_mm) // CORNER_TRACE_POINTS)
        row["trace"] = {"x_mm": r.x_mm[::step].tolist(), "mean": r.deviation_um[::step].tolist(),
                        "min": r.deviation_min_um[::step].tolist(), "max": r.deviation_max_um[::step].tolist()}
    return row


def _run_jobs(jobs: list[tuple], workers: int | None, desc: str, progress: bool) -> list[dict]:
    """Run passes longest first (load balance) over ``workers`` processes, with a progress bar."""
    jobs = sorted(jobs, key=lambda j: -j[3] / j[1])
    workers = workers or os.cpu_count() or 1
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), desc=desc, unit="pass")
    rows = []
    if workers == 1:
        for j in jobs:
            rows.append(_run_one(j))
            if bar:
                bar.update()
    else:
        with ProcessPoolExecutor(workers) as pool:
            for f in as_completed([pool.submit(_run_one, j) for j in jobs]):
                rows.append(f.result())
                if bar:
                    bar.update()
    if bar:
        bar.close()
    return rows


def run_grid(feeds, depths, drives, length_mm: float = 200.0, workers: int | None = None,
             progress: bool = True) -> list[dict]:
    """Simulate the grid; rows sorted by drive, depth, feed.  Corner passes carry a trace."""
    corners = {paper.LOW, paper.HIGH}
    jobs = [(d, s, h, length_mm, (s, h) in corners) for d in drives for h in depths for s in feeds]
    rows = _run_jobs(jobs, workers, "passes", progress)
    order = {d: i for i, d in enumerate(drives)}
    rows.sort(key=lambda r: (order[r["drive"]], r["depth_mm"], r["feed_mm_s"]))
    return rows


def run_realistic(length_mm: float = 200.0, workers: int | None = None, progress: bool = True) -> list[dict]:
    """The paper's corners under the realistic preset and with each of its effects alone."""
    configs = ["paper", "realistic", *EFFECTS]
    jobs = [(d, s, h, length_mm, False, c) for c in configs for d in ("traditional", "dual")
            for (s, h) in (paper.LOW, paper.HIGH)]
    rows = _run_jobs(jobs, workers, "realistic-preset passes", progress)
    order = {c: i for i, c in enumerate(configs)}
    rows.sort(key=lambda r: (r["drive"], order[r["config"]], r["feed_mm_s"]))
    return rows


def realistic_md(rows: list[dict]) -> str:
    f = io.StringIO()
    w = f.write
    w("\n## Under the \"realistic\" preset: how far from the paper, and which effect moves it\n\n")
    w("Corners of the paper's grid with `preset(\"realistic\")` and with each of its effect groups "
      "switched on alone on top of `\"paper\"` (sensors: resolver 2047 and link encoder 250 000 "
      "counts/rev, 0.1-count noise, tracking speed observers; current loop 1.6 kHz; torque and speed "
      "saturation; the cutter as a carbide cantilever, 6.8e6 N/m; the mechanistic Altintas model with "
      "published edge coefficients). d in um (ratio to the paper's figure); F_Y in N.\n\n")
    w("| drive | configuration | d at (2, 0.5) | d at (7, 1.5) | peak at (2, 0.5) | peak at (7, 1.5) | "
      "F_Y at (2, 0.5) | F_Y at (7, 1.5) |\n|---|---|---|---|---|---|---|---|\n")
    for drive in ("traditional", "dual"):
        lo_t, hi_t = paper.TARGETS["d_um"][drive]
        configs = list(dict.fromkeys(r["config"] for r in rows if r["drive"] == drive))
        for c in configs:
            lo = next(r for r in rows if r["drive"] == drive and r["config"] == c and r["feed_mm_s"] == paper.LOW[0])
            hi = next(r for r in rows if r["drive"] == drive and r["config"] == c and r["feed_mm_s"] == paper.HIGH[0])
            w(f"| {drive} | {c} | {lo['d_um']:.4g} ({lo['d_um'] / lo_t:.3g}x) | {hi['d_um']:.4g} "
              f"({hi['d_um'] / hi_t:.3g}x) | {lo['peak_deviation_um']:.4g} | {hi['peak_deviation_um']:.4g} | "
              f"{lo['force_y_mean_n']:.4g} | {hi['force_y_mean_n']:.4g} |\n")
    w("\nReading: for the traditional drive the mechanistic forces dominate the change (edge forces "
      "push the tool out of the wall at the paper's tiny chip loads, 0.002-0.008 mm/tooth, and the "
      "force barely grows with S); for the dual drive the link-encoder count (one count = 25 urad = "
      "22 um at the tool; the integral loop rests anywhere within +-half a count) and the cutter's own "
      "bending (F_Y / 6.8e6 N/m) set the deviation, two to three orders of magnitude above the paper's "
      "idealised figures.\n")
    return f.getvalue()


def admissible_gain(rows: list[dict], adm_um: float) -> dict:
    """Admissible (S, h0) per drive (peak |delta_T| <= adm, eq. 3) and the gain in Q = B h S."""
    out = {}
    for drive in ("traditional", "dual"):
        ok = [r for r in rows if r["drive"] == drive and r["peak_deviation_um"] <= adm_um]
        best = max(ok, key=lambda r: r["mrr_mm3_s"]) if ok else None
        out[drive] = {"admissible": [(r["feed_mm_s"], r["depth_mm"]) for r in ok], "best": best}
    bt, bd = out["traditional"]["best"], out["dual"]["best"]
    out["gain"] = (bd["mrr_mm3_s"] / bt["mrr_mm3_s"]) if (bt and bd) else float("nan")
    return out


# --------------------------------------------------------------------------- figures
def _save(fig, path) -> None:
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)


def _fig_d(rows, drive, path, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = paper.TARGETS["d_um"][drive]
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.axhspan(lo, hi, color="0.85", label=f"paper's range {lo:g} ... {hi:g} um")
    for i, h in enumerate(sorted({r["depth_mm"] for r in rows})):
        rr = [r for r in rows if r["drive"] == drive and r["depth_mm"] == h]
        ax.plot([r["feed_mm_s"] for r in rr], [r["d_um"] for r in rr], "o-", label=f"({i + 1}) h0 = {h:g} mm")
    ax.plot([paper.LOW[0], paper.HIGH[0]], [lo, hi], "k*", ms=12, label="paper's corner values")
    ax.set_xlabel("path velocity S, mm/s")
    ax.set_ylabel("d, um")
    if drive == "dual":
        ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _fig_traces(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5))
    for ax, drive in zip(axes, ("traditional", "dual")):
        for (s, h) in (paper.LOW, paper.HIGH):
            r = next(r for r in rows if r["drive"] == drive and r["feed_mm_s"] == s and r["depth_mm"] == h)
            tr = r["trace"]
            line, = ax.plot(tr["x_mm"], tr["mean"], lw=0.8, label=f"S = {s:g} mm/s, h0 = {h:g} mm")
            ax.fill_between(tr["x_mm"], tr["min"], tr["max"], color=line.get_color(), alpha=0.3, lw=0)
        if drive == "traditional":
            ax.axhline(paper.ADMISSIBLE_UM, color="r", ls="--", lw=0.8, label="delta_ADM = 180 um")
        ax.set_title(f"{drive}: tool deviation delta_T along Y (band: min/max per 2 ms)", fontsize=10)
        ax.set_xlabel("x along the pass, mm (tool moves toward the base)")
        ax.set_ylabel("delta_T, um (+ into the wall)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _fig_gain(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    adms = np.arange(150.0, 250.0 + 1e-9, 2.5)
    gains = [admissible_gain(rows, a)["gain"] for a in adms]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.step(adms, gains, where="post", label="ours (grid of the paper)")
    ax.axhline(paper.GAIN, color="k", ls=":", label="paper: 10.5 at 180 um")
    ax.axvline(paper.ADMISSIBLE_UM, color="r", ls="--", lw=0.8)
    ax.set_xlabel("admissible deviation delta_ADM, um")
    ax.set_ylabel("gain in Q = B h S (dual / traditional)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    return list(zip(adms.tolist(), gains))


# --------------------------------------------------------------------------- report
def _cell(rows, drive, s, h):
    return next(r for r in rows if r["drive"] == drive and r["feed_mm_s"] == s and r["depth_mm"] == h)


def comparison(rows) -> list[dict]:
    """Every figure of the paper's text next to ours."""
    out = []
    for q, per_drive in paper.TARGETS.items():
        for drive, (lo, hi) in per_drive.items():
            for corner, target in ((paper.LOW, lo), (paper.HIGH, hi)):
                if (corner[0] not in {r["feed_mm_s"] for r in rows}
                        or corner[1] not in {r["depth_mm"] for r in rows}):
                    continue
                ours = _cell(rows, drive, *corner)[q]
                err = ours / target - 1.0
                out.append(dict(quantity=q, drive=drive, corner=corner, paper=target, ours=ours,
                                rel_err=err, tol=paper.TOLERANCE[q], ok=abs(err) <= paper.TOLERANCE[q]))
    return out


def monotone(rows, drive) -> tuple[bool, bool]:
    feeds = sorted({r["feed_mm_s"] for r in rows})
    depths = sorted({r["depth_mm"] for r in rows})
    d = {(r["feed_mm_s"], r["depth_mm"]): r["d_um"] for r in rows if r["drive"] == drive}
    in_s = all(d[(a, h)] < d[(b, h)] for h in depths for a, b in zip(feeds, feeds[1:]))
    in_h = all(d[(s, a)] < d[(s, b)] for s in feeds for a, b in zip(depths, depths[1:]))
    return in_s, in_h


def report_md(rows, wall_s: float, gain_curve, realistic_rows=None) -> str:
    from millenv import params as P

    f = io.StringIO()
    w = f.write
    w("# Reproduction of the paper's fixed-feed results\n\n")
    w("Generated by `python -m eval.reproduce`. Every figure below comes from time-domain simulation "
      "of full passes (millenv.simulate_pass, preset \"paper\"); nothing is read back from the paper.\n\n")
    w(f"Sweep: {len(rows)} passes, {sum(r['duration_s'] for r in rows):.0f} machine-seconds, "
      f"wall time {wall_s:.1f} s on {os.cpu_count()} cores.\n\n")
    w("## The paper's figures next to ours\n\n")
    w("Low corner: S = 2 mm/s, h0 = 0.5 mm; high corner: S = 7 mm/s, h0 = 1.5 mm. "
      "Tolerance: +/-10 % (dd_max +/-20 %).\n\n")
    w("| quantity | drive | corner (S, h0) | paper | ours | rel. error | within tolerance |\n|---|---|---|---|---|---|---|\n")
    for c in comparison(rows):
        w(f"| {c['quantity']} | {c['drive']} | {c['corner'][0]:g}, {c['corner'][1]:g} | {c['paper']:.4g} | "
          f"{c['ours']:.4g} | {c['rel_err'] * 100:+.1f} % | {'yes' if c['ok'] else '**no**'} |\n")
    if paper.LOW[0] in {r["feed_mm_s"] for r in rows}:
        pk = _cell(rows, "traditional", *paper.LOW)["peak_deviation_um"]
        w(f"\nTraditional peak |delta_T| at the low corner: {pk:.1f} um (paper: d + dd_max = "
          f"{paper.PEAK_TRAD_LOW_UM:g} um, {(pk / paper.PEAK_TRAD_LOW_UM - 1) * 100:+.1f} %).\n")
    for drive in ("traditional", "dual"):
        ms, mh = monotone(rows, drive)
        w(f"\n{drive}: d increasing in S at every h0: **{ms}**; increasing in h0 at every S: **{mh}**.")
    w("\n\n### Where we do not meet the paper, and why\n\n")
    misses = [c for c in comparison(rows) if not c["ok"]]
    if not misses:
        w("Every figure is within its tolerance.\n")
    for c in misses:
        w(f"- {c['quantity']} ({c['drive']}, S = {c['corner'][0]:g}, h0 = {c['corner'][1]:g}): "
          f"{c['ours']:.3g} vs {c['paper']:.3g} ({c['rel_err'] * 100:+.0f} %).\n")
    if any(c["quantity"] == "dd_max_um" and c["drive"] == "dual" for c in misses):
        w("\nThe dual drive's dd_max is the tooth-passing ripple (833 Hz) seen through the column's "
          "inertia (about 50 kg m^2, i.e. ~60 kg at the tool, 1.7e9 N/m at 833 Hz) plus the change of the "
          "ramp lag with reach. The ripple follows from the cutter geometry (5 flutes, 20 deg helix, "
          "12 mm: the helix lag of 83 deg exceeds the 72 deg pitch, so the chip area varies by only "
          "+/-16 % at h0 = 0.5 mm and +/-9 % at 1.5 mm). No free parameter of the model sets it, so it "
          "is left out of the calibration and reported as a prediction. Matching the paper would need "
          "a tool-point mass of ~14 kg or a ripple several times the geometric one.\n\n"
          "Cutter runout (`cutter.radial_runout_m`, a once-per-revolution chip-thickness modulation) "
          "was tried as that ripple. Full 200 mm passes, dual drive (low corner / high corner): TIR "
          "0.05 um gives dd_max 0.0085 / 0.0378 um (-15 % / -21 %) with d at the low corner +9 %; "
          "0.07 um gives 0.0100 / 0.0420 um (0 % / -12 %) but d +35 %; 0.1 um gives 0.0120 / 0.0484 um "
          "(+20 % / +1 %) and d +79 %. No runout meets all three tolerances at once, and every value "
          "that comes close is at least 10 times below what real tool holders achieve (precision "
          "chucks ~1 um, shrink-fit <= 3 um, collets 5-10 um TIR): a realistic runout of 2 um would raise the low corner's dd_max to 0.14 "
          "um (14x the paper's) and d to 0.17 um (33x). The paper's computing experiment evidently had "
          "no runout, so the paper preset keeps 0 (the realistic preset has 5 um).\n")
    w("\n## Calibrated parameters\n\n")
    cal = json.loads(resources.files("millenv").joinpath("data/calibration_paper.json").read_text())
    w("Fitted once by `python -m eval.calibrate` (scipy least_squares on the four corner passes) and "
      "stored in `millenv/data/calibration_paper.json`, tagged `calibrated:eval.calibrate`.\n\n")
    w("| parameter | value | lower bound | upper bound | why these bounds |\n|---|---|---|---|---|\n")
    for k, v in cal["values"].items():
        lo, hi = cal.get("bounds", {}).get(k, ["", ""])
        note = cal.get("why", {}).get(k, "")
        at = " (at bound)" if lo != "" and (abs(v - lo) < 1e-3 * abs(hi - lo) or abs(v - hi) < 1e-3 * abs(hi - lo)) else ""
        w(f"| {k} | {v:.4g}{at} | {lo} | {hi} | {note} |\n")
    w("\nAll other parameters, with units and sources: `millenv.params.describe(millenv.params.preset())`.\n")
    p = P.preset("paper")
    w(f"\nForce model of the \"paper\" preset: eq. (2), F_Y = k_F B^n1 h^n2 S^n3 with the sign that pulls "
      f"the tool into the wall (k_F = {p.process.empirical.k_f:.4g}, n2 = {p.process.empirical.n2:.3g}, "
      f"n3 = {p.process.empirical.n3:.3g}), with the geometric tooth-passing shape of the helical cutter. "
      "The mechanistic Altintas model (selectable, `force_model=\"mechanistic\"`) with published "
      "edge coefficients pushes the tool out of the wall at these tiny feeds per tooth (0.002-0.008 mm) "
      "and makes the force nearly independent of S, which contradicts the paper's data "
      "(traditional-drive forces exceed dual-drive forces at equal S, h0, so the depth grows with delta_T).\n")
    w("\n## Performance gain (eq. 3 on the peak |delta_T|)\n\n")
    g = admissible_gain(rows, paper.ADMISSIBLE_UM)
    for drive in ("traditional", "dual"):
        adm = g[drive]["admissible"]
        best = g[drive]["best"]
        w(f"- {drive}: admissible at delta_ADM = {paper.ADMISSIBLE_UM:g} um: "
          f"{', '.join(f'({s:g}, {h:g})' for s, h in adm) if adm else 'none'}"
          + (f"; best Q = {best['mrr_mm3_s']:.1f} mm^3/s at S = {best['feed_mm_s']:g}, h0 = {best['depth_mm']:g}"
             f" (peak {best['peak_deviation_um']:.4g} um)\n" if best else "\n"))
    w(f"\nGain in Q = B h S: **{g['gain']:.2f}** (paper: not less than {paper.GAIN:g}).\n")
    if g["dual"]["best"]:
        m = paper.ADMISSIBLE_UM / g["dual"]["best"]["peak_deviation_um"]
        w(f"The dual drive at its best point uses 1/{m:.0f} of the admissible deviation.\n")
    w("\nGain against the admissible deviation (fig_gain.png):\n\n| delta_ADM (um) | gain |\n|---|---|\n")
    for a, gg in gain_curve[::4]:
        w(f"| {a:g} | {gg:.2f} |\n" if np.isfinite(gg) else f"| {a:g} | - (no admissible traditional point) |\n")
    if realistic_rows:
        w(realistic_md(realistic_rows))
    w("\n## Figures\n\n![Fig. 3](fig3_traditional.png)\n![Fig. 4](fig4_dual.png)\n"
      "![deviation along the pass](fig_deviation_x.png)\n![gain](fig_gain.png)\n")
    return f.getvalue()


def write_csv(path, rows, columns=COLUMNS):
    def w(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
            wr.writeheader()
            for r in rows:
                wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items() if k in columns})
    atomic_write(path, w)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Reproduce the paper's fixed-feed results (Figs. 3-4).")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--length-mm", type=float, default=200.0, help="pass length (paper: 200)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--no-realistic", action="store_true", help="skip the realistic-preset section")
    a = ap.parse_args(argv)
    if a.workers is not None and a.workers < 1:
        ap.error("--workers must be >= 1")
    if not 0 < a.length_mm <= 200:
        ap.error("--length-mm must lie in (0, 200]")
    try:
        out = prepare_out_dir(a.out)          # before the grid: a bad --out fails at once
    except ValueError as e:
        ap.error(str(e))
    t0 = time.perf_counter()
    rows = run_grid(paper.FEEDS_MM_S, paper.DEPTHS_MM, ("traditional", "dual"), a.length_mm, a.workers,
                    progress=not a.no_progress)
    wall = time.perf_counter() - t0
    write_csv(out / "fixed_feed.csv", rows)
    _fig_d(rows, "traditional", out / "fig3_traditional.png",
           "Fig. 3 (reproduced): d vs S, traditional geared drives")
    _fig_d(rows, "dual", out / "fig4_dual.png", "Fig. 4 (reproduced): d vs S, dual-motor precision drives")
    _fig_traces(rows, out / "fig_deviation_x.png")
    curve = _fig_gain(rows, out / "fig_gain.png")
    real = None
    if not a.no_realistic:
        real = run_realistic(a.length_mm, a.workers, progress=not a.no_progress)
        write_csv(out / "realistic.csv", real, COLUMNS + ["config", "cutter_deflection_mean_um"])
    from millenv.io import command_header
    atomic_write_text(out / "report.md", command_header("eval.reproduce", argv) + report_md(rows, wall, curve, real))
    print(f"{len(rows)} passes in {wall:.1f} s wall; wrote {out}/fixed_feed.csv, figures and report.md")
    g = admissible_gain(rows, paper.ADMISSIBLE_UM)
    print(f"gain at {paper.ADMISSIBLE_UM:g} um: {g['gain']:.2f} (paper {paper.GAIN:g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
