"""Workpiece: the radial depth of cut the program expects along the pass.

The depth at path position x is ``h0(x) + dh0(x)`` (rated allowance plus surface deviation);
the tool's own deviation adds to it inside the simulation (the "technological spring").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validation import as_float_array, check_number, check_pair

#: the longest profile (mm): any pass (at most 300 mm) with room to spare
MAX_PROFILE_MM = 1e5


@dataclass(frozen=True)
class Workpiece:
    """Depth profile sampled over the path.

    Parameters
    ----------
    x_mm : array
        Strictly increasing path positions, starting at 0 (mm).
    depth_mm : array
        Radial depth of cut at those positions, h0 + dh0 (mm), each in [0, 6].

    Both are stored as read-only float copies: a caller's later change of its own arrays does
    not reach a profile (and a simulator built on it) behind its back.
    """

    x_mm: np.ndarray
    depth_mm: np.ndarray

    def __post_init__(self) -> None:
        x = as_float_array("x_mm", self.x_mm, ndim=None, finite=False)        # new arrays: copies
        h = as_float_array("depth_mm", self.depth_mm, ndim=None, finite=False)
        if x.ndim != 1 or h.shape != x.shape or x.size < 2:
            raise ValueError(f"depth_mm must be a 1-D array matching x_mm (>= 2 points); "
                             f"got shapes {h.shape} and {x.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h))):
            raise ValueError("depth_mm and x_mm must be finite")
        if np.any(np.diff(x) <= 0) or x[0] != 0.0:
            raise ValueError("x_mm must start at 0 and increase strictly")
        if np.any(h < 0) or np.any(h > 6.0):
            raise ValueError(f"depth_mm must lie in [0, 6] mm (cutter diameter); got "
                             f"[{h.min():.3g}, {h.max():.3g}]")
        if x[-1] > MAX_PROFILE_MM:
            raise ValueError(f"x_mm must end by {MAX_PROFILE_MM:g} mm, got {x[-1]:g}")
        x.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "x_mm", x)
        object.__setattr__(self, "depth_mm", h)

    @classmethod
    def flat(cls, depth_mm: float, length_mm: float = 200.0) -> "Workpiece":
        """A constant depth ``depth_mm`` in [0, 6] mm over (0, ``MAX_PROFILE_MM``] mm."""
        h = check_number("depth_mm", depth_mm, 0.0, 6.0)
        return cls(np.array([0.0, check_number("length_mm", length_mm, 0.0, MAX_PROFILE_MM, lo_open=True)]),
                   np.array([h, h]))

    def table(self, ds_m: float, length_m: float) -> np.ndarray:
        """Depth (m) on a uniform grid of spacing ``ds_m`` from 0 to ``length_m`` (held past the end)."""
        s_mm = np.arange(int(np.ceil(length_m / ds_m)) + 2) * ds_m * 1e3
        return np.interp(s_mm, self.x_mm, self.depth_mm) * 1e-3

    def mean_depth_mm(self, length_mm: float) -> float:
        xs = np.linspace(0.0, length_mm, 2001)
        return float(np.mean(np.interp(xs, self.x_mm, self.depth_mm)))


#: held-out profile families: evaluation only (``eval.compare --suite heldout``).  The training
#: mixture (``train.wrappers.WorkpieceMixture``) draws flat, step, ramp and piecewise-linear
#: random stock; none of these shapes is among them.
HELDOUT_KINDS = ("sine", "pocket", "staircase", "sawtooth", "bumps")
#: depth range of the held-out profiles (mm)
HELDOUT_DEPTH_RANGE_MM = (0.3, 1.5)


def heldout_profile(kind: str, rng: np.random.Generator, length_mm: float = 200.0,
                    depth_range_mm: tuple[float, float] = HELDOUT_DEPTH_RANGE_MM) -> Workpiece:
    """Draw a depth profile of a held-out family.

    Parameters
    ----------
    kind : {"sine", "pocket", "staircase", "sawtooth", "bumps"}
        ``sine``: one long-wave sinusoid (wavelength 40-120 mm) over the whole range;
        ``pocket``: a base depth with a raised band 10-30 % of the pass long (a rise *and* a fall, 0.2 mm
        ramps); ``staircase``: 3-5 equal steps up or down (0.2 mm ramps); ``sawtooth``: 2-4 linear
        rises each ending in a sudden drop; ``bumps``: 2-4 Gaussian deep spots (sigma 2-8 mm) on
        a shallow base.
    rng : numpy.random.Generator
    length_mm : float
    depth_range_mm : (float, float)
        Every depth of the profile lies in this range (mm).
    """
    lo, hi = check_pair("depth_range_mm", depth_range_mm, 0.0, 6.0, lo_open=True, what="in mm")
    if not lo < hi:
        raise ValueError(f"depth_range_mm must satisfy 0 < low < high <= 6, got {depth_range_mm!r}")
    L = check_number("length_mm", length_mm, 0.0, MAX_PROFILE_MM, lo_open=True)
    xs = np.linspace(0.0, L, 2001)
    span = hi - lo
    if kind == "sine":
        wl = rng.uniform(40.0, 120.0)
        ph = rng.uniform(0.0, 2 * np.pi)
        h = lo + span * 0.5 * (1.0 + np.sin(2 * np.pi * xs / wl + ph))
    elif kind == "pocket":
        base, top = np.sort(rng.uniform(lo, hi, 2))
        top = max(top, base + 0.3 * span)
        top = min(top, hi)
        w = rng.uniform(0.1, 0.3) * L
        a = rng.uniform(0.15 * L, 0.85 * L - w)
        h = np.interp(xs, [0.0, a, a + 0.2, a + w, a + w + 0.2, L], [base, base, top, top, base, base])
    elif kind == "staircase":
        n = int(rng.integers(3, 6))
        levels = np.linspace(lo, hi, n)
        if rng.uniform() < 0.5:
            levels = levels[::-1]
        edges = np.linspace(0.0, L, n + 1)[1:-1]
        kx, kh = [0.0], [levels[0]]
        for i, e in enumerate(edges):
            kx += [e, e + 0.2]
            kh += [levels[i], levels[i + 1]]
        kx.append(L)
        kh.append(levels[-1])
        h = np.interp(xs, kx, kh)
    elif kind == "sawtooth":
        n = int(rng.integers(2, 5))
        period = L / n
        u = np.mod(xs, period) / period
        h = np.where(u < 0.98, lo + span * u / 0.98, lo + span * (1.0 - u) / 0.02)
    elif kind == "bumps":
        h = np.full_like(xs, lo + 0.1 * span)
        for _ in range(int(rng.integers(2, 5))):
            c = rng.uniform(0.1 * L, 0.9 * L)
            sig = rng.uniform(2.0, 8.0)
            h = np.maximum(h, lo + rng.uniform(0.5, 1.0) * span * np.exp(-0.5 * ((xs - c) / sig) ** 2))
    else:
        raise ValueError(f"kind must be one of {list(HELDOUT_KINDS)}, got {kind!r}")
    return Workpiece(xs, np.clip(h, lo, hi))


def random_profile(rng: np.random.Generator, length_mm: float, depth_range_mm: tuple[float, float], *,
                   clip_mm: tuple[float, float] = (0.05, 6.0)) -> Workpiece:
    """Draw a random stock profile: the one recipe of the env's ``"random"`` workpiece and of the
    training mixture's ``random`` family.

    Piecewise linear over 2-6 equally spaced knots with depths uniform in ``depth_range_mm``,
    plus smooth surface deviations dh0 (four sinusoids, wavelengths 2-40 mm, amplitudes up to
    0.05 mm each), clipped to ``clip_mm``.

    Parameters
    ----------
    rng : numpy.random.Generator
    length_mm : float
        Pass length (mm).
    depth_range_mm : (float, float)
        Knot depths are drawn uniformly in this range (mm), ``0 <= low <= high <= 6``.
    clip_mm : (float, float)
        The profile is clipped to this range (mm); a task whose feasibility depends on its depth
        range passes the same range here.
    """
    lo, hi = check_pair("depth_range_mm", depth_range_mm, 0.0, 6.0, what="in mm")
    clip_mm = check_pair("clip_mm", clip_mm, 0.0, 6.0, what="in mm")
    L = check_number("length_mm", length_mm, 0.0, MAX_PROFILE_MM, lo_open=True)
    n_knots = int(rng.integers(2, 7))
    xk = np.linspace(0.0, L, n_knots)
    hk = rng.uniform(lo, hi, n_knots)
    xs = np.linspace(0.0, L, 401)
    h = np.interp(xs, xk, hk)
    n_modes = 4
    amp = rng.uniform(0.0, 0.1, n_modes) / np.sqrt(n_modes)
    wl = rng.uniform(2.0, 40.0, n_modes)       # wavelengths (mm)
    ph = rng.uniform(0.0, 2 * np.pi, n_modes)
    dh = np.sum(amp[:, None] * np.sin(2 * np.pi * xs[None, :] / wl[:, None] + ph[:, None]), axis=0)
    return Workpiece(xs, np.clip(h + dh, *clip_mm))
