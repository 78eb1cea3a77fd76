"""The suites of :mod:`eval.compare`: their scenarios, the workpiece of each case, the plant's mismatch.

A case is ``(drive, scenario, seed)``: :func:`scenario_workpiece` gives its env kwargs and the
workpiece every policy mills, the same for all of them (a ``random`` one is the env's own draw at
``reset(seed)``, a held-out one :func:`millenv.sim.workpiece.heldout_profile`, a realistic one is
redrawn until a pass at S_min is admissible).  :func:`parse_mismatch` and :func:`plant_kwargs`
make the plant's truth differ from the nominal model the baselines plan with.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from millenv.envs import realistic_task
from millenv.envs.config import flatten, override
from millenv.envs.milling_feed import DR_DEFAULT_RANGES
from millenv.sim.workpiece import HELDOUT_KINDS, heldout_profile

__all__ = ["DRIVES", "ENV_IDS", "SCENARIOS", "HELDOUT_SCENARIOS", "REALISTIC_SCENARIOS", "SUITES", "SEEDED",
           "DEPTH_VARYING", "SUITE_DRAWS", "SKIPPED_CASES", "TASK_KEYS", "scenario_workpiece",
           "feedmin_admissible", "parse_mismatch", "plant_kwargs", "true_plant_kwargs", "LINK_ENCODER_PARAMS",
           "ENCODER_LINK_GAIN", "ENCODER_FIT"]

DRIVES = ("traditional", "dual")
ENV_IDS = {"traditional": "millenv/RoboticMilling-Traditional-v0", "dual": "millenv/RoboticMilling-DualMotor-v0"}
#: scenario name -> (workpiece kind, h0 in mm)
SCENARIOS = {"flat_h0.5": ("flat", 0.5), "flat_h1.0": ("flat", 1.0), "flat_h1.5": ("flat", 1.5),
             "step": ("step", 0.5), "ramp": ("ramp", 0.5), "random": ("random", 0.5)}
#: held-out suite: families the training mixture never draws (millenv.sim.workpiece.HELDOUT_KINDS),
#: depths 0.3-1.5 mm, one profile per family and seed
HELDOUT_SCENARIOS = {f"heldout_{k}": ("heldout", k) for k in HELDOUT_KINDS}
#: realistic suite (``physics="realistic"``): each drive's task of ``millenv.envs.REALISTIC_TASKS``,
#: its own random stock and the held-out families, all in the task's depth range, and all feasible
#: (a workpiece whose pass at S_min violates is redrawn, :func:`feedmin_admissible`)
REALISTIC_SCENARIOS = {"realistic_random": ("realistic", "random"),
                       **{f"realistic_{k}": ("realistic", k) for k in HELDOUT_KINDS}}
SUITES = {"standard": tuple(SCENARIOS), "heldout": tuple(HELDOUT_SCENARIOS), "realistic": tuple(REALISTIC_SCENARIOS)}
#: scenarios drawn per seed (the others are deterministic and use seed 0)
SEEDED = ("random", *HELDOUT_SCENARIOS, *REALISTIC_SCENARIOS)
DEPTH_VARYING = ("step", "ramp", "random", *HELDOUT_SCENARIOS, *REALISTIC_SCENARIOS)
#: a realistic scenario redraws an infeasible workpiece up to this many times
SUITE_DRAWS = 20
#: (drive, scenario) cases left out, with the measured reason
SKIPPED_CASES = {("dual", "realistic_pocket"):
                 "the dual drive's deviation transient on a pocket's sudden 0.3-1 mm depth step exceeds "
                 "delta_ADM = 50 um even at S_min in most draws (seed 0: 8 of 9 draws, seeds 1-2: 20 of "
                 "20): infeasible work, which no feed controller can cut admissibly"}
#: the settings of a realistic task (by name, :func:`millenv.envs.config.flatten`) that define the
#: plant and the problem (the rest of a task is its interface)
TASK_KEYS = ("physics", "depth_mm", "admissible_deviation_um", "feed_min_mm_s", "feed_max_mm_s")


def scenario_workpiece(scenario: str, drive: str, seed: int, length_mm: float) -> tuple[dict, dict]:
    """Env kwargs (``drive``, ``physics`` and the configs, e.g. ``task={"length_mm": ...}``) and
    the workpiece (a dict of arrays) of one scenario.

    A ``random`` workpiece is the environment's own random profile drawn at ``reset(seed)``,
    so every policy (and the Oracle) mills the same one; a held-out one is
    :func:`millenv.sim.workpiece.heldout_profile` of its family drawn from ``(seed, family)``.
    """
    from agents import workpiece_dict
    from millenv.envs.milling_feed import MillingFeedEnv
    if scenario in REALISTIC_SCENARIOS:
        task = flatten(realistic_task(drive))
        kw = override({"drive": drive}, length_mm=float(length_mm), **{k: task[k] for k in TASK_KEYS})
        kind = REALISTIC_SCENARIOS[scenario][1]
        for k in range(SUITE_DRAWS):         # the task's work is feasible: redraw what S_min cannot cut
            if kind == "random":
                env = MillingFeedEnv(**override(kw, workpiece="random", depth_range_mm=task["depth_range_mm"]))
                env.reset(seed=int(seed) + 1000 * k)
                wp = env.unwrapped.workpiece
                env.close()
            else:
                key = [int(seed), HELDOUT_KINDS.index(kind), 11] + ([k] if k else [])
                wp = heldout_profile(kind, np.random.default_rng(key), length_mm, task["depth_range_mm"])
            wpd = workpiece_dict(wp)
            if feedmin_admissible(kw, wpd, seed):
                return kw, wpd
        raise ValueError(f"{scenario} seed {seed}: no feasible workpiece in {SUITE_DRAWS} draws")
    if scenario in HELDOUT_SCENARIOS:
        kind = HELDOUT_SCENARIOS[scenario][1]
        wp = heldout_profile(kind, np.random.default_rng([int(seed), HELDOUT_KINDS.index(kind)]), length_mm)
        kw = override({"drive": drive}, length_mm=float(length_mm), depth_mm=0.5)
        return kw, workpiece_dict(wp)
    kind, h0 = SCENARIOS[scenario]
    kw = override({"drive": drive}, length_mm=float(length_mm), depth_mm=h0)
    env = MillingFeedEnv(**override(kw, workpiece=kind))
    env.reset(seed=int(seed))
    wp = env.unwrapped.workpiece     # the drawn (or built) profile
    env.close()
    return kw, workpiece_dict(wp)


def feedmin_admissible(kw: dict, wp: dict, seed: int) -> bool:
    """Whether a whole pass at S_min (the seed's noise included) stays within delta_ADM: the exact
    feasibility test (the env's reset probe is a cheaper steady-cut bound that misses the
    transients of sudden depth changes, measured on the dual drive's realistic task)."""
    from agents import ConstantAction, model_env, run_episode
    env = model_env(override(kw, action_mode="absolute"), wp)
    r = run_episode(env, ConstantAction(-1.0), seed=int(seed), on_diverge="stop")
    env.close()
    return bool(r.finished and r.violation_time_s == 0.0)


def parse_mismatch(items: Sequence[str] | dict | None) -> dict:
    """``["k_f_scale=1.15", ...]`` -> ``{"k_f_scale": 1.15}``: the plant's truth, a value for
    each domain-randomisation key named (``millenv.envs.milling_feed.DR_DEFAULT_RANGES``)."""
    if not items:
        return {}
    if isinstance(items, dict):
        pairs = list(items.items())
    else:
        pairs = []
        for it in items:
            if "=" not in str(it):
                raise ValueError(f"--mismatch must be KEY=VALUE with KEY in {sorted(DR_DEFAULT_RANGES)}, got {it!r}")
            k, v = str(it).split("=", 1)
            pairs.append((k.strip(), v))
    out = {}
    for k, v in pairs:
        if k not in DR_DEFAULT_RANGES:
            raise ValueError(f"--mismatch: unknown key {k!r}; allowed: {sorted(DR_DEFAULT_RANGES)}")
        if k in out:
            raise ValueError(f"--mismatch: {k} is given twice ({out[k]!r} and {v!r}); give each key once")
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"--mismatch {k}: expected a number, got {v!r}") from None
        if not math.isfinite(out[k]):
            raise ValueError(f"--mismatch {k}: expected a finite number, got {v!r}")
    # the env's own limits, checked here so that a bad value fails before any plan is made
    from millenv.envs.milling_feed import MillingFeedEnv
    try:
        MillingFeedEnv._check_dr(plant_kwargs(out)["domain_randomization"])
    except ValueError as e:
        raise ValueError(f"--mismatch: {e}".replace("domain_randomization", "mismatch")) from None
    return out


#: the env's ``params`` overrides of a plant with the optional link-side encoders
#: (``eval.compare --link-encoders``)
LINK_ENCODER_PARAMS = {"effects.secondary_link_encoders": True}
#: the traditional realistic filter's ``link_gain`` with ``link_source="encoder"`` (docs/safe-control.md)
ENCODER_LINK_GAIN = 0.4
#: ... and its settings when it fits the encoders' log (``FilterConfig.link_window_ms``), chosen on
#: ``eval.predictability``'s walks (docs/safe-control.md, "State sources")
ENCODER_FIT = {"link_gain": 0.6, "link_window_ms": 30, "link_speed_gain": 0.6}


def true_plant_kwargs(kw: dict, mismatch: dict) -> dict:
    """A case's env kwargs with the plant's truth ``mismatch`` as its nominal parameters: the
    model that ``eval.compare --oracle-plant true``'s Oracle and best fixed feed plan with (the
    pass itself runs on :func:`plant_kwargs`'s pinned randomisation, the same plant)."""
    from millenv.envs import resolve_params
    from millenv.envs.config import flatten
    from millenv.envs.milling_feed import plant_params
    if not mismatch:
        raise ValueError("true_plant_kwargs needs a mismatch: on the nominal plant the truth is the model")
    flat = flatten(kw)
    physics = flat.get("physics") or "paper"
    # the case's own parameters (e.g. LINK_ENCODER_PARAMS' overrides) or its preset
    base = resolve_params(flat.get("params") or physics, physics)
    return {**kw, "params": plant_params(base, mismatch)}


def plant_kwargs(mismatch: dict) -> dict:
    """Env kwargs that make the plant's truth ``mismatch`` and everything else nominal (pinned
    domain randomisation; the env validates the values against its limits)."""
    if not mismatch:
        return {}
    nominal = {k: ((0.0, 0.0) if k == "reach_offset_m" else (1.0, 1.0)) for k in DR_DEFAULT_RANGES}
    nominal.update({k: (v, v) for k, v in mismatch.items()})
    return {"domain_randomization": nominal}
