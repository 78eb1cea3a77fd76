"""Dynamic stiffness of the robot along Y, |F_Y / delta_Y|(f), for both drives.

``python -m eval.stiffness --out DIR [--x-mm X] [--no-time-domain]`` evaluates the paper's
linearised model (C_Eq of eq. 5, ``millenv.sim.linear``) from 0.1 Hz to 2 kHz at path position
X (default mid-path) and overlays time-domain points: a sinusoidal Y force on the simulated
robot held at that pose, amplitude by lock-in over whole periods (backlash off, so the two are
the same system).  Writes ``DIR/stiffness.csv`` and ``DIR/stiffness.png`` (atomically); the
tooth-passing frequency (10 000 rpm x 5 teeth = 833 Hz) is marked.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np

from millenv import params as P
from millenv.sim.linear import LinearModel
from millenv.sim.simulate import simulate_fixed_pose

from millenv.io import atomic_write

TD_FREQS_HZ = (0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 833.33, 2000.0)


def time_domain_stiffness(drive: str, freq_hz: float, x_mm: float, p: P.MillingParams,
                          amp_n: float = 2.0, mean_n: float = 20.0) -> float:
    """|F_Y / delta_Y| at one frequency from the simulator (lock-in over whole periods)."""
    w = 2 * math.pi * freq_hz
    dur = max(3.0, 12.0 / freq_hz)
    q = P.replace(p, {"sim.record_dt_s": p.sim.dt_s})
    r = simulate_fixed_pose(drive, (0.0, mean_n, 0.0), amplitude_n=amp_n, frequency_hz=freq_hz,
                            duration_s=dur, x_mm=x_mm, params=q)
    t, y = r.time_s, r.deviation_um * 1e-6
    periods = max(1, int(math.floor(0.5 * t[-1] * freq_hz)))
    m = t >= t[-1] - periods / freq_hz
    yy = y[m] - y[m].mean()
    amp = 2 * math.hypot(np.mean(yy * np.sin(w * t[m])), np.mean(yy * np.cos(w * t[m])))
    return amp_n / amp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Y dynamic stiffness of both drives (linear model + time domain).")
    ap.add_argument("--out", required=True)
    ap.add_argument("--x-mm", type=float, default=100.0, help="path position, [0, 200] mm")
    ap.add_argument("--no-time-domain", action="store_true", help="linear model only")
    a = ap.parse_args(argv)
    if not 0 <= a.x_mm <= 200:
        ap.error("--x-mm must lie in [0, 200]")
    p = P.replace(P.preset("paper"), {"effects.backlash": False})
    freqs = np.logspace(-1, math.log10(2000.0), 300)
    rows = []
    lin = {}
    for drive in ("traditional", "dual"):
        lm = LinearModel(drive, p, x_mm=a.x_mm)
        lin[drive] = np.array([lm.stiffness_y(2 * math.pi * f) for f in freqs])
        rows += [{"drive": drive, "source": "linear", "frequency_hz": f, "stiffness_n_per_m": k}
                 for f, k in zip(freqs, lin[drive])]
        if not a.no_time_domain:
            for f in TD_FREQS_HZ:
                k = time_domain_stiffness(drive, f, a.x_mm, p)
                k_lin = lm.stiffness_y(2 * math.pi * f)
                rows.append({"drive": drive, "source": "time_domain", "frequency_hz": f, "stiffness_n_per_m": k})
                print(f"{drive:11s} {f:8.2f} Hz  time domain {k:.4g} N/m  linear {k_lin:.4g} N/m  "
                      f"({(k / k_lin - 1) * 100:+.2f} %)")
    out = Path(a.out)

    def write_csv(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=["drive", "source", "frequency_hz", "stiffness_n_per_m"])
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write(out / "stiffness.csv", write_csv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, drive in enumerate(("traditional", "dual")):
        ax.loglog(freqs, lin[drive], color=f"C{i}", label=f"{drive}: linear model (eq. 5)")
        td = [r for r in rows if r["drive"] == drive and r["source"] == "time_domain"]
        if td:
            ax.loglog([r["frequency_hz"] for r in td], [r["stiffness_n_per_m"] for r in td], "o",
                      color=f"C{i}", mfc="none", label=f"{drive}: time domain")
    f_tooth = P.preset().cutter.spindle_rpm / 60 * P.preset().cutter.teeth
    ax.axvline(f_tooth, color="k", ls=":", lw=1)
    ax.text(f_tooth, ax.get_ylim()[0] * 2, " tooth passing\n 833 Hz", fontsize=8)
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("|F_Y / delta_Y|, N/m")
    ax.set_title(f"Dynamic stiffness along Y at x = {a.x_mm:g} mm (reach {LinearModel('dual', p, x_mm=a.x_mm).reach_m:.3f} m)",
                 fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(out / "stiffness.png", lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    print(f"wrote {out / 'stiffness.csv'} and {out / 'stiffness.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
