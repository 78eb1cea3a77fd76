"""The steady deviation map behind the "mrr" mode's iso-deviation feed-forward
(:class:`millenv.sim.steady.SteadyDeviationMap`): its rows are the simulator's steady probes, its
physics, its inverse, and its lookups (and :func:`millenv.sim.interp.interp1`) equal numpy's bit
for bit."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from millenv.params import preset
from millenv.sim.feasibility import probe_peak_um
from millenv.sim.simulate import PassSimulator
from millenv.sim.steady import DEPTH_STEP_MM, SteadyDeviationMap
from millenv.sim.workpiece import Workpiece

LO, HI = 0.5, 8.0


@pytest.fixture(scope="module")
def dmap() -> SteadyDeviationMap:
    return SteadyDeviationMap("traditional", preset("paper"), (LO, HI), 200.0)


def test_map_rows_are_the_simulators_steady_probes(dmap):
    k = 10                                               # 0.5 mm
    sim = PassSimulator("traditional", Workpiece.flat(k * DEPTH_STEP_MM, 200.0), preset("paper"), length_mm=200.0)
    direct = [probe_peak_um(sim, 100.0, float(s), 1.0, 1.5) for s in dmap.feeds]
    np.testing.assert_array_equal(dmap.row(k), np.maximum.accumulate(direct))
    assert dmap.deviation_um(0.5, float(dmap.feeds[4])) == dmap.row(k)[4]


def test_map_physics_deeper_and_faster_deviate_more(dmap):
    # compliance x force: at a fixed feed a deeper cut deviates more, at a fixed depth a faster one
    for s in (0.5, 2.0, 6.0):
        d = [dmap.deviation_um(h, s) for h in (0.3, 0.6, 1.0, 1.5)]
        assert all(b > a for a, b in zip(d, d[1:])), (s, d)
    assert np.all(np.diff(dmap.row(20)) > 0)
    # the backlash offset: a shallow cut's deviation depends weakly on the feed (d ~ S^n with
    # n < 0.2 at 0.3 mm), a deep one's more (the compliance x force part grows with the depth)
    n = {h: math.log(dmap.deviation_um(h, 8.0) / dmap.deviation_um(h, 0.5)) / math.log(16.0) for h in (0.3, 1.5)}
    assert 0.0 < n[0.3] < 0.2 < n[1.5], n


def test_map_inverse_round_trip_and_saturation(dmap):
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, s = float(rng.uniform(0.2, 1.5)), float(rng.uniform(0.5, 8.0))
        assert dmap.feed_mm_s(h, dmap.deviation_um(h, s)) == pytest.approx(s, rel=1e-9)
    assert dmap.feed_mm_s(1.0, 0.0) == dmap.feeds[0]
    assert dmap.feed_mm_s(1.0, 1e9) == dmap.feeds[-1]
    assert dmap.feed_mm_s(1.0, math.nan) == dmap.feeds[0]          # no number: the slowest feed
    m2 = pickle.loads(pickle.dumps(dmap))
    assert m2.deviation_um(0.7, 3.0) == dmap.deviation_um(0.7, 3.0)


def _numpy_lookups(m: SteadyDeviationMap, h: float, s: float, d: float) -> tuple[float, float]:
    """The map's two lookups written with numpy (its first implementation): the reference the
    per-step Python lookups must equal bit for bit."""
    g = max(0.0, h) / DEPTH_STEP_MM
    k = int(math.floor(g))
    w = g - k
    lf = np.log(m.feeds)
    ls = math.log(max(s, 1e-9))
    dev = float(np.interp(ls, lf, m.row(k)))
    if w != 0.0:
        dev = (1.0 - w) * dev + w * float(np.interp(ls, lf, m.row(k + 1)))
    row = m.row(k) if w == 0.0 else (1.0 - w) * m.row(k) + w * m.row(k + 1)
    if not d > row[0]:
        feed = float(m.feeds[0])
    elif not d < row[-1] or not math.isfinite(d):
        feed = float(m.feeds[-1])
    else:
        j = int(np.searchsorted(row, d, side="right"))
        d0, d1 = row[j - 1], row[j]
        feed = (float(m.feeds[j - 1]) if not math.isfinite(d1) or d1 <= d0 else
                float(math.exp(lf[j - 1] + (d - d0) / (d1 - d0) * (lf[j] - lf[j - 1]))))
    return dev, feed


def test_map_lookups_equal_numpys_bit_for_bit(dmap):
    rng = np.random.default_rng(3)
    grid_h = [k * DEPTH_STEP_MM for k in range(2, 31)]
    cases = [(float(h), float(s), float(d)) for h, s, d in zip(
        rng.uniform(0.0, 1.6, 300), np.exp(rng.uniform(math.log(0.2), math.log(20.0), 300)),
        rng.uniform(0.0, 400.0, 300))]
    # on the grids (no blend, a feed node exactly), beyond the feed span, at the row values, NaN
    cases += [(h, float(dmap.feeds[j]), float(dmap.row(round(h / DEPTH_STEP_MM))[j]))
              for h in grid_h[::5] for j in (0, 6, 12)]
    cases += [(0.7, 1e-12, 50.0), (0.7, 1e3, math.inf), (0.0, 3.0, 0.0), (1.2, math.nan, math.nan)]
    for h, s, d in cases:
        dev, feed = _numpy_lookups(dmap, h, s, d)
        got_dev, got_feed = dmap.deviation_um(h, s), dmap.feed_mm_s(h, d)
        assert (got_dev == dev or (math.isnan(dev) and math.isnan(got_dev))) and got_feed == feed, (h, s, d)


def test_map_bad_feed_range():
    with pytest.raises(ValueError, match="feed_range_mm_s"):
        SteadyDeviationMap("traditional", preset("paper"), (2.0, 1.0))


def test_interp1_equals_numpy_interp_bit_for_bit():
    from millenv.sim.interp import interp1
    rng = np.random.default_rng(7)
    xp = np.sort(rng.uniform(0.0, 200.0, 40))
    xp[10] = xp[9]                                   # a vertical step (duplicate node)
    fp = rng.uniform(0.1, 1.6, 40)
    fp_inf = fp.copy()
    fp_inf[20:23] = np.inf
    queries = np.concatenate([rng.uniform(-5.0, 205.0, 500), xp, [xp[0] - 1, xp[-1] + 1, math.nan]])
    for f in (fp, fp_inf):
        xl, fl = xp.tolist(), f.tolist()
        for x in queries:
            ref, got = float(np.interp(x, xp, f)), interp1(float(x), xl, fl)
            assert got == ref or (math.isnan(ref) and math.isnan(got)), (x, ref, got)
