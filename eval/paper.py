"""The paper's reported figures (section "The Results of Computing Experiments").

Low corner: S = 2 mm/s, h0 = 0.5 mm; high corner: S = 7 mm/s, h0 = 1.5 mm.  Ranges in the text
are read as (low-corner value, high-corner value); the paper lists the dual-drive stiffness high
to low, i.e. 2.16e9 N/m at the low corner.
"""

from __future__ import annotations

FEEDS_MM_S = (2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
DEPTHS_MM = (0.5, 1.0, 1.5)
LOW = (2.0, 0.5)
HIGH = (7.0, 1.5)
ADMISSIBLE_UM = 180.0
GAIN = 10.5

# quantity -> drive -> (low corner, high corner)
TARGETS = {
    "d_um": {"traditional": (156.0, 425.0), "dual": (0.0052, 0.168)},
    "dd_max_um": {"traditional": (23.0, 100.0), "dual": (0.01, 0.048)},
    "force_y_mean_n": {"traditional": (16.0, 151.0), "dual": (11.0, 114.0)},
    "stiffness_n_per_m": {"traditional": (1.0e5, 3.56e5), "dual": (2.16e9, 6.8e8)},
}
# the paper's peak at the traditional low corner: d + dd_max
PEAK_TRAD_LOW_UM = 156.0 + 23.0
TOLERANCE = {"d_um": 0.10, "dd_max_um": 0.20, "force_y_mean_n": 0.10, "stiffness_n_per_m": 0.10}
