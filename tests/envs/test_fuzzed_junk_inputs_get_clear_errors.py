"""Hypothesis campaign over the user-facing inputs: env kwargs, actions, workpiece arrays and
``params.replace`` paths, each drawn from valid values, edge values and junk (None, text,
complex numbers, integers beyond a float's range, arrays, objects).

Every example either runs (a short pass: construction, reset and a few steps, or a 1 mm
``simulate_pass``) or fails with a ``ValueError`` whose message names the offending argument;
the documented outcomes of a valid but hopeless plant (a start without a stable static
equilibrium, an infeasible workpiece with ``require_feasible``, a ``SimulationDivergedError``
of ``simulate_pass``) count apart.  No example may take longer than ``MAX_EXAMPLE_S`` (wall
clock).  The outcomes are collected in :data:`COUNTS` and printed (``pytest -s``); the default
suite runs ``DEFAULT_EXAMPLES`` examples, ``-m slow`` ``SLOW_EXAMPLES``.
"""

from __future__ import annotations

import collections
import inspect
import math
import time
import warnings
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from millenv import SimulationDivergedError, params as P, simulate_pass
from millenv.envs.milling_feed import (ACTION_MODES, DR_DEFAULT_RANGES, DR_LIMITS, OBSERVATION_MODES,
                                       WORKPIECE_KINDS, MillingFeedEnv)
from millenv.envs.config import CONFIGS, OLD_NAMES, nest
from millenv.sim.workpiece import Workpiece
from millenv.validation import shown

MAX_EXAMPLE_S = 10.0
DEFAULT_EXAMPLES = 100
SLOW_EXAMPLES = 2000
#: outcomes of the last campaign run: "examples", "ok", "clear", "documented", "other", "hang"
#: and per family "<family>:<outcome>"
COUNTS: collections.Counter = collections.Counter()
#: the examples whose outcome was "other" or "hang": (family, case, what happened)
FAILURES: list = []
#: the slowest example of the last run: [seconds, family, case]
SLOWEST: list = [0.0, None, None]

#: the env's settings by name (each placed in its config by millenv.envs.config.nest) and its
#: other kwargs
ENV_KWARGS = tuple(OLD_NAMES) + tuple(k for k in inspect.signature(MillingFeedEnv.__init__).parameters
                                      if k not in ("self", "flat", *CONFIGS))
LEAVES = tuple((row[0], row[1]) for row in P.describe(P.preset("paper")))
DOCUMENTED = ("no stable static equilibrium", "infeasible")

# ------------------------------------------------------------------------------- strategies
JUNK = st.one_of(
    st.none(), st.booleans(), st.text(max_size=4),
    st.sampled_from(["", "1.5", "nan", "-inf", "1e400", "paper", "fast"]),
    st.complex_numbers(max_magnitude=1e3),
    st.sampled_from([10**400, -10**400, 10**5000, 2**63, -2**63 - 1, 0, -1]),
    st.builds(object),
    st.sampled_from([np.array([1.0, 2.0]), np.array([0.5]), np.array([True, False]), np.array(1 + 1j),
                     np.array([]), np.array([[0.5]]), np.float32(np.nan), np.int64(-1), np.complex128(1 + 1j),
                     np.bool_(True), Fraction(1, 3), Decimal("1.5"), float("nan"), float("inf"), -0.0]),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.lists(st.floats(), max_size=3),
    st.floats(),
)


def _pos(hi: float) -> st.SearchStrategy:
    return st.floats(0.0, hi, exclude_min=True, allow_nan=False)


def _pair(lo: float, hi: float) -> st.SearchStrategy:
    return st.lists(st.floats(lo, hi), min_size=2, max_size=2).map(lambda v: tuple(sorted(v)))


#: a valid (or nearly valid) value per env kwarg: short passes and intervals keep examples cheap
VALID = {
    "drive": st.sampled_from(["traditional", "dual"]),
    "feed_min_mm_s": st.floats(0.1, 100.0), "feed_max_mm_s": st.floats(0.1, 100.0),
    "action_mode": st.sampled_from(ACTION_MODES), "max_feed_change": _pos(1.0),
    "mrr_depth_exponent": st.floats(0.0, 3.0), "mrr_feedforward": st.sampled_from(["removal_rate", "iso_deviation"]),
    "mrr_max_feed_rise": st.one_of(st.none(), st.floats(1.0, 100.0, exclude_min=True)),
    "mrr_lookahead_mm": st.floats(0.0, 50.0), "mrr_hold_on_change": st.one_of(st.none(), _pos(10.0)),
    "mrr_hold_settle_intervals": st.integers(0, 100), "feed_ramp_s": st.floats(0.0, 1.0),
    "feed_zv_period_s": st.floats(0.0, 1.0), "feed_zv_damping": st.floats(0.0, 0.99),
    "initial_feed_mm_s": st.one_of(st.none(), st.floats(0.1, 100.0)),
    "observation_mode": st.sampled_from(OBSERVATION_MODES), "force_sensor": st.booleans(),
    "preview_points": st.integers(0, 20), "preview_spacing_mm": _pos(50.0),
    "control_interval_s": st.floats(1e-3, 0.2), "length_mm": st.floats(1e-3, 3.0), "depth_mm": _pos(6.0),
    "workpiece": st.sampled_from(WORKPIECE_KINDS), "depth_range_mm": st.one_of(st.none(), _pair(0.01, 6.0)),
    "admissible_deviation_um": st.one_of(st.none(), st.floats(1e-3, 1e4)),
    "check_feasibility": st.booleans(), "require_feasible": st.booleans(),
    "w_mrr": st.floats(0.0, 1e6), "w_time": st.floats(0.0, 1e6), "w_violation": st.floats(0.0, 1e6),
    "w_excess": st.floats(0.0, 1e6), "w_overload": st.floats(0.0, 1e6),
    "terminate_on_overload": st.booleans(), "overload_factor": st.floats(1.0, 1000.0),
    "domain_randomization": st.one_of(st.booleans(), st.fixed_dictionaries(
        {}, optional={k: st.one_of(_pair(*DR_LIMITS[k]), _pair(-20.0, 20.0)) for k in DR_DEFAULT_RANGES})),
    "fidelity": st.sampled_from([None, "fast", "reference"]),
    "physics": st.sampled_from(["paper", "realistic"]),
    "params": st.one_of(st.none(), st.sampled_from(["paper", "realistic"]),
                        st.sampled_from([{"preset": "realistic", "joints.*.gear.backlash_rad": 0.0},
                                         {"sim.dt_s": 1e-4}, {"sim.dt_s": 2e-4}, {"cutter.teeth": 4}])),
    "render_mode": st.sampled_from([None, "rgb_array"]),
}
assert set(VALID) == set(ENV_KWARGS), set(ENV_KWARGS) ^ set(VALID)


@st.composite
def env_case(draw) -> tuple:
    kw = {"length_mm": draw(st.floats(0.05, 2.0)), "control_interval_s": 0.05}
    # sorted: a set's order follows the (randomised) string hashes, and the draws that follow it
    # would differ from run to run
    for name in sorted(draw(st.sets(st.sampled_from(ENV_KWARGS), min_size=1, max_size=4))):
        # hypothesis favours its simplest draws (0, False, the first item): junk is the rarest branch
        kw[name] = draw(JUNK) if draw(st.integers(0, 4)) == 4 else draw(VALID[name])
    actions = draw(st.lists(st.floats(-1.5, 1.5), min_size=1, max_size=3))
    return "env", kw, actions


ARRAYS = st.one_of(
    st.lists(st.floats(-1.0, 10.0), min_size=0, max_size=6),
    st.lists(st.floats(), min_size=2, max_size=4),
    st.lists(st.one_of(st.floats(0.0, 5.0), JUNK), min_size=2, max_size=4),
    st.integers(2, 6).flatmap(lambda n: st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n).map(np.array)),
    st.just(np.array([[0.0, 1.0], [2.0, 3.0]])), st.just(np.array([0.5 + 1j, 0.5])), st.just(np.array([True, True])),
    st.just([10**400, 10**401]), JUNK,
)


@st.composite
def workpiece_case(draw) -> tuple:
    kind, L = draw(st.integers(0, 9)), draw(st.floats(0.05, 2.0))
    if kind < 8:                                  # a profile over [0, >= L] with drawn depths
        n = draw(st.integers(2, 6))
        x = np.linspace(0.0, L * draw(st.sampled_from([1.0, 1.5, 0.5])), n)
        h = draw(st.lists(st.floats(0.0, 6.0) if kind < 6 else st.floats(-0.5, 7.0), min_size=n, max_size=n))
    else:
        x, h = draw(ARRAYS), draw(ARRAYS)
    spec = ["dict", "Workpiece", "reset option"][draw(st.integers(0, 2))]
    if draw(st.integers(0, 9)) == 9:
        spec = "extra key"
    return "workpiece", (spec, x, h, L), None


ACTIONS = st.one_of(st.floats(), st.floats(-2.0, 2.0).map(lambda a: np.array([a], np.float32)),
                    st.lists(st.floats(-2.0, 2.0), min_size=0, max_size=3), ARRAYS, JUNK)


@st.composite
def action_case(draw) -> tuple:
    env_key = (draw(st.sampled_from(["traditional", "dual"])), draw(st.sampled_from(ACTION_MODES)))
    return "action", env_key, draw(st.lists(ACTIONS, min_size=1, max_size=3))


def _leaf_values(value) -> st.SearchStrategy:
    """Values for a leaf whose preset value is ``value``: scaled, edge, and junk."""
    if isinstance(value, bool):
        valid = st.booleans()
    elif isinstance(value, int):
        valid = st.one_of(st.integers(-2, 30), st.integers(0, 10**6), st.just(value * 1000))
    elif isinstance(value, float):
        scale = abs(value) if value != 0.0 else 1e-3
        valid = st.one_of(st.floats(-8.0, 8.0).map(lambda e: math.copysign(scale * 10**e, value or 1.0)),
                          st.floats(0.1, 10.0).map(lambda f: value * f),
                          st.sampled_from([0.0, -value, 1e-300, 1e300, 5e-324]), st.floats())
    else:
        valid = st.one_of(st.text(max_size=8), st.sampled_from(["empirical", "mechanistic"]))
    return st.integers(0, 4).flatmap(lambda i: JUNK if i == 4 else valid)


@st.composite
def params_case(draw) -> tuple:
    preset = draw(st.sampled_from(["paper", "paper", "realistic"]))
    changes = {}
    for _ in range(draw(st.integers(1, 2))):
        if draw(st.integers(0, 9)) == 9:          # a path that does not exist
            path = draw(st.sampled_from(["joints.9.gear.ratio", "joints.x.motor.name", "robot.nope",
                                         "cutter.teeth.x", "", "joints", "cutter"])) \
                if draw(st.booleans()) else draw(st.text(max_size=12))
            value = draw(JUNK)
        else:
            path, v0 = draw(st.sampled_from(LEAVES))
            if path.startswith("joints.") and draw(st.booleans()):
                path = "joints.*." + path.split(".", 2)[2]
            value = draw(_leaf_values(v0))
        changes[path] = value
    sim = {"drive": draw(st.sampled_from(["traditional", "dual"])), "feed": draw(st.floats(2.0, 8.0)),
           "depth": draw(st.floats(0.1, 2.0)), "length": draw(st.floats(0.05, 1.0))}
    return "params", (preset, changes), sim


#: one family per example, evenly (``one_of`` would favour its first branches)
CASES = st.sampled_from([env_case, action_case, workpiece_case, params_case]).flatmap(lambda family: family())


# ------------------------------------------------------------------------------- running
_ACTION_ENVS: dict = {}


def _names(family: str, case, extra) -> tuple[str, ...]:
    """What a clear error of the case may name (any of these)."""
    if family == "env":
        return ENV_KWARGS + tuple(CONFIGS)
    if family == "action":
        return ("action",)
    if family == "workpiece":
        return ("workpiece", "x_mm", "depth_mm")
    preset, changes = case
    return tuple(p.split(".")[-1] for p in changes) + ("unknown parameter path", "parameter paths")


def _run_steps(env: MillingFeedEnv, actions) -> None:
    env.reset(seed=0)
    for a in actions:
        _, _, term, trunc, _ = env.step(np.array([a], np.float32) if isinstance(a, float) else a)
        if term or trunc:
            break


def _execute(family: str, case, extra) -> None:
    """Run one case; raises what the code under test raises."""
    if family == "env":
        env = MillingFeedEnv(**nest(case))
        _run_steps(env, extra)
        env.close()
    elif family == "action":
        env = _ACTION_ENVS.get(case)
        if env is None:
            env = _ACTION_ENVS[case] = MillingFeedEnv(case[0], action={"mode": case[1]},
                                                      task={"length_mm": 0.5, "check_feasibility": False})
        env.reset(seed=0)
        for a in extra:
            _, _, term, _, _ = env.step(a)
            if term:
                env.reset(seed=0)
    elif family == "workpiece":
        spec, x, h, L = case
        if spec == "Workpiece":
            wp = Workpiece(x, h)
            env = MillingFeedEnv(task={"workpiece": wp, "length_mm": L, "check_feasibility": False})
        elif spec == "reset option":
            env = MillingFeedEnv(task={"length_mm": L, "check_feasibility": False})
            env.reset(seed=0, options={"workpiece": {"x_mm": x, "depth_mm": h}})
        else:
            wp = {"x_mm": x, "depth_mm": h, **({"z_mm": 1} if spec == "extra key" else {})}
            env = MillingFeedEnv(task={"workpiece": wp, "length_mm": L, "check_feasibility": False})
        _run_steps(env, [0.0])
    else:
        preset, changes = case
        q = P.replace(P.preset(preset), changes)
        simulate_pass(extra["drive"], extra["feed"], extra["depth"], length_mm=extra["length"], params=q)


def _classify(family: str, case, extra) -> str:
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")       # e.g. gymnasium's warnings on odd spaces
            _execute(family, case, extra)
        outcome, what = "ok", ""
    except ValueError as e:
        msg = str(e)
        if any(d in msg for d in DOCUMENTED):
            outcome = "documented"
        elif any(n in msg for n in _names(family, case, extra)):
            outcome = "clear"
        else:
            outcome = "other"
        what = f"ValueError: {msg[:300]}"
    except SimulationDivergedError as e:          # simulate_pass's documented blow-up
        outcome, what = ("documented" if family == "params" else "other"), f"diverged: {str(e)[:200]}"
    except Exception as e:                        # noqa: BLE001 - the campaign's point
        outcome, what = "other", f"{type(e).__name__}: {str(e)[:300]}"
    dt = time.perf_counter() - t0
    if dt > SLOWEST[0]:
        SLOWEST[:] = [dt, family, case]
    if dt > MAX_EXAMPLE_S:
        outcome, what = "hang", f"{dt:.1f} s ({outcome}: {what})"
    return outcome, what


def _campaign(n: int, derandomize: bool = True) -> collections.Counter:
    """Run ``n`` examples of :data:`CASES` (the same ones every run unless ``derandomize`` is
    False), fill :data:`COUNTS` and :data:`FAILURES`, print them and return the counts."""
    COUNTS.clear()
    FAILURES.clear()
    SLOWEST[:] = [0.0, None, None]

    @settings(max_examples=n, derandomize=derandomize, database=None, deadline=None, print_blob=False,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(case=CASES)
    def run(case):
        family, c, extra = case
        outcome, what = _classify(family, c, extra)
        COUNTS["examples"] += 1
        COUNTS[outcome] += 1
        COUNTS[f"{family}:{outcome}"] += 1
        if outcome in ("other", "hang"):
            FAILURES.append((family, c, extra, what))

    run()
    print(f"\nhypothesis campaign, {n} examples requested: "
          + ", ".join(f"{k} {COUNTS[k]}" for k in ("examples", "ok", "clear", "documented", "other", "hang")))
    for fam in ("env", "action", "workpiece", "params"):
        print(f"  {fam:9s} " + ", ".join(f"{k} {COUNTS[f'{fam}:{k}']}"
                                         for k in ("ok", "clear", "documented", "other", "hang")))
    print(f"  slowest example {SLOWEST[0]:.2f} s ({SLOWEST[1]}: {shown(SLOWEST[2])})")
    for f in FAILURES[:20]:
        print("  FAILURE", f[0], repr(f[1])[:300], "->", f[3])
    return COUNTS


def test_every_fuzzed_input_runs_or_fails_with_a_clear_value_error():
    t0 = time.perf_counter()
    counts = _campaign(DEFAULT_EXAMPLES)
    assert counts["examples"] >= DEFAULT_EXAMPLES * 0.9
    assert counts["other"] == 0 and counts["hang"] == 0, FAILURES[:5]
    # every family was exercised, and both sides of each
    for fam in ("env", "action", "workpiece", "params"):
        assert counts[f"{fam}:ok"] + counts[f"{fam}:clear"] + counts[f"{fam}:documented"] > 0, fam
    assert time.perf_counter() - t0 < 20.0      # the default suite's budget


@pytest.mark.slow
def test_every_fuzzed_input_runs_or_fails_with_a_clear_value_error_long():
    counts = _campaign(SLOW_EXAMPLES)
    assert counts["other"] == 0 and counts["hang"] == 0, FAILURES[:5]
