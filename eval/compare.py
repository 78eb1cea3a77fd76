"""Compare feed-control policies on a scenario suite: learned policies against every baseline.

``python -m eval.compare --out DIR [--model PATH ...] [--quick]``

For each drive (traditional, dual) and scenario (flat at h0 = 0.5, 1.0, 1.5 mm; step h0 -> 2 h0
at L/2; ramp h0 -> 3 h0; random profiles x ``--seeds``), every policy mills one pass through
``gymnasium.make(env_id)`` (privileged observation, absolute action, the env's defaults):

* ``Oracle``: offline S(x) refined by simulation with full knowledge (:class:`agents.Oracle`);
* ``FixedFeed``: the largest admissible constant feed for that workpiece, started in
  equilibrium at that feed (the paper's experiment; ``--fixed-start env`` starts it from the
  env's S_min like the other policies, where the start transient limits it);
* ``AdaptiveFeedPI``: CNC-style adaptive control of the cutting force, reference from a
  calibration cut (:func:`agents.force_reference`);
* ``GreedyTwin``: model-predictive feed control with the nominal twin in the env's interface;
  optional rows (``--baselines``): ``FeedMin`` (S_min throughout), ``TwinMPC`` (the Oracle's
  GreedyTwin without its foresight of the sensor noise) and its sensor-only variants
  ``ModelMPC`` and ``MeasuredMPC`` (see ``EXTRA_BASELINES``);
* every ``--model`` (a PPO/SAC zip, with its VecNormalize statistics found beside it), in the
  env interface it was trained with (action mode, observation mode...: ``eval_env_kwargs`` of
  ``<model>.json`` or ``env_kwargs`` of the run's ``config.yml``; the physics, workpiece and
  metrics are the same for all policies).

Outputs (atomic writes): ``DIR/compare.csv`` (one row per pass: ``policy, drive, scenario,
seed, mrr_mm3_s, cycle_time_s, peak_deviation_um, violation_time_s, is_success`` and more),
``DIR/compare.md`` (aggregated per policy and drive with the ratio to the Oracle, per-scenario
MRR, and the issue's targets checked for every learned policy), and ``DIR/plots/`` (S(x) and
delta_T(x) of each policy on each scenario, with the admissible band).
"""

from __future__ import annotations

import argparse
import csv
import json
import io
import math
import os
import re
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from millenv.envs import realistic_task
from millenv.envs.milling_feed import DR_DEFAULT_RANGES
from millenv.sim.workpiece import HELDOUT_KINDS, heldout_profile

from millenv.io import atomic_write, atomic_write_json, atomic_write_text, check_out_dir, prepare_out_dir
from millenv.validation import check_choice, check_int, check_number

__all__ = ["main", "run_compare", "SCENARIOS", "CSV_COLUMNS", "scenario_workpiece"]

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
#: the task kwargs that define the plant and the problem (the rest of a task is its interface)
TASK_KEYS = ("physics", "depth_mm", "admissible_deviation_um", "feed_min_mm_s", "feed_max_mm_s")
CSV_COLUMNS = ["policy", "drive", "scenario", "seed", "mrr_mm3_s", "cycle_time_s", "peak_deviation_um",
               "violation_time_s", "is_success", "violation_fraction", "d_um", "mrr_ratio_oracle",
               "finished", "diverged", "error", "mean_feed_mm_s", "wall_time_s", "intervention_fraction",
               "mismatch", "filter"]
BASELINES = ("Oracle", "FixedFeed", "AdaptiveFeedPI", "GreedyTwin")
#: optional reference rows: "FeedMin" mills the whole pass at S_min (the slowest the action range
#: allows: its violation is what no feed override can avoid on that plant); "TwinMPC" is the
#: Oracle's GreedyTwin without its hindsight: the same exact nominal twin, plant state and interface
#: (GREEDY_INTERFACES[0], GREEDY_HORIZON_S), but its own draw of the sensor noise to come, at
#: TWIN_MPC_MARGIN.  It is a causal controller with full state: what the Oracle's foresight of the
#: noise is worth on the noisy presets (on a noiseless plant it plans like the Oracle's GreedyTwin).
#: "ModelMPC" is TwinMPC without the plant state: its twin starts from its own state, propagated
#: from the pass's equilibrium start with the commanded feeds (``state_source="model"``), and
#: adapts the material from the spindle power: a controller a cell can run.  "MeasuredMPC" is
#: ModelMPC with what the CNC knows of the plant written into that state before every prediction
#: (its controller states and the resolvers' estimates of the motors: ``state_source="measured"``).
EXTRA_BASELINES = ("FeedMin", "TwinMPC", "ModelMPC", "MeasuredMPC")
#: the MPC baselines -> the state their predictions start from (PredictiveSafetyFilter's state_source)
MPC_STATE_SOURCES = {"TwinMPC": "plant", "ModelMPC": "model", "MeasuredMPC": "measured"}
#: TwinMPC's margin (fraction of delta_ADM; assumed: the --filter margin the tables use)
TWIN_MPC_MARGIN = 0.98


@dataclass
class ModelSpec:
    """A learned policy to evaluate: display name, path, drives it applies to."""

    name: str
    path: Path
    drives: tuple[str, ...]
    env_overrides: dict = field(default_factory=dict)


def _trained_interface(meta: dict) -> dict:
    """The interface env kwargs a model was trained with, from its :func:`agents.sb3.policy_metadata`.

    Parameters
    ----------
    meta : dict
        The model's metadata (``env``, ``env_kwargs``).

    Returns
    -------
    dict
        The interface kwargs its env id registers (an interface or realistic-task id), updated
        by its recorded ``env_kwargs``: the passes run on the drive's plain id
        (:data:`ENV_IDS`), so the trained id's registered interface must be carried over.
    """
    from agents.sb3 import registered_interface
    from millenv.envs.milling_feed import INTERFACE_KWARGS
    kw = {**registered_interface(meta.get("env")), **(meta.get("env_kwargs") or {})}
    return {k: v for k, v in kw.items() if k in INTERFACE_KWARGS}


def _infer_drives(path: Path, meta: dict) -> tuple[str, ...]:
    """Drive of a model from its metadata (:func:`agents.sb3.policy_metadata`) or its name;
    both drives if unknown."""
    drive = (meta.get("env_kwargs") or {}).get("drive") or (meta.get("raw") or {}).get("drive")
    env_id = str(meta.get("env") or "")
    if drive in DRIVES:
        return (drive,)
    if "DualMotor" in env_id:
        return ("dual",)
    if "Traditional" in env_id:
        return ("traditional",)
    text = str(path).lower()
    if "dual" in text:
        return ("dual",)
    if "trad" in text:
        return ("traditional",)
    return DRIVES


def parse_model(arg: str) -> ModelSpec:
    """``[NAME=]PATH[@DRIVE[,DRIVE]]`` -> :class:`ModelSpec` (``ValueError`` if malformed)."""
    name = None
    m = re.fullmatch(r"(?:([^=@]+)=)?([^@]+)(?:@([a-z,]+))?", arg)
    if not m:
        raise ValueError(f"--model must be [NAME=]PATH[@DRIVE], got {arg!r}")
    name, path_s, drives_s = m.groups()
    path = Path(path_s)
    if not path.is_file():
        raise ValueError(f"--model: file not found: {path}")
    if path.suffix != ".zip":
        raise ValueError(f"--model: expected a stable-baselines3 .zip, got {path}")
    if drives_s:
        drives = tuple(drives_s.split(","))
        bad = [d for d in drives if d not in DRIVES]
        if bad:
            raise ValueError(f"--model {arg!r}: unknown drive(s) {bad}; allowed: {list(DRIVES)}")
    from agents.sb3 import policy_metadata
    # the one metadata lookup (shipped JSON, python -m train's or RL Zoo's run files), shared
    # with load_policy, so the passes run in the interface the model was trained with
    meta = policy_metadata(path)
    if not drives_s:
        drives = _infer_drives(path, meta)
    if name is None:
        stem = path.stem if path.stem not in ("best_model",) else path.parent.name
        algo = "SAC" if "sac" in str(path).lower() else "PPO"
        name = stem if stem.lower().startswith(("ppo", "sac")) else f"{algo}:{stem}"
    return ModelSpec(name, path, drives, _trained_interface(meta))


def scenario_workpiece(scenario: str, drive: str, seed: int, length_mm: float) -> tuple[dict, dict]:
    """Env kwargs and the workpiece (a dict of arrays) of one scenario.

    A ``random`` workpiece is the environment's own random profile drawn at ``reset(seed)``,
    so every policy (and the Oracle) mills the same one; a held-out one is
    :func:`millenv.sim.workpiece.heldout_profile` of its family drawn from ``(seed, family)``.
    """
    from agents import workpiece_dict
    from millenv.envs.milling_feed import MillingFeedEnv
    if scenario in REALISTIC_SCENARIOS:
        task = realistic_task(drive)
        kw = {"drive": drive, "length_mm": float(length_mm), **{k: task[k] for k in TASK_KEYS}}
        kind = REALISTIC_SCENARIOS[scenario][1]
        for k in range(SUITE_DRAWS):         # the task's work is feasible: redraw what S_min cannot cut
            if kind == "random":
                env = MillingFeedEnv(**kw, workpiece="random", depth_range_mm=task["depth_range_mm"])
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
        kw = {"drive": drive, "length_mm": float(length_mm), "depth_mm": 0.5}
        return kw, workpiece_dict(wp)
    kind, h0 = SCENARIOS[scenario]
    kw = {"drive": drive, "length_mm": float(length_mm), "depth_mm": h0}
    env = MillingFeedEnv(**kw, workpiece=kind)
    env.reset(seed=int(seed))
    wp = env.unwrapped.workpiece     # the drawn (or built) profile
    env.close()
    return kw, workpiece_dict(wp)


def feedmin_admissible(kw: dict, wp: dict, seed: int) -> bool:
    """Whether a whole pass at S_min (the seed's noise included) stays within delta_ADM: the exact
    feasibility test (the env's reset probe is a cheaper steady-cut bound that misses the
    transients of sudden depth changes, measured on the dual drive's realistic task)."""
    from agents import ConstantAction, model_env, run_episode
    env = model_env({**kw, "action_mode": "absolute"}, wp)
    r = run_episode(env, ConstantAction(-1.0), seed=int(seed), on_diverge="stop")
    env.close()
    return bool(r.finished and r.violation_time_s == 0.0)


#: PredictiveSafetyFilter keyword -> this CLI's option (a shipped policy's JSON "filter" block)
FILTER_OPTIONS = {"margin": "--filter", "horizon_s": "--filter-horizon", "state_source": "--filter-state",
                  "max_feed_rise": "--filter-max-rise", "ensemble": "--filter-ensemble",
                  "link_gain": "--filter-link-gain"}


def filter_cli_args(spec: dict) -> list[str]:
    """The options that put every model behind the filter a shipped policy's JSON names
    (``{"class": "agents.PredictiveSafetyFilter", "margin": 0.98, ...}``)."""
    kw = {k: v for k, v in dict(spec).items() if k != "class"}
    if spec.get("class", "agents.PredictiveSafetyFilter") != "agents.PredictiveSafetyFilter" or "margin" not in kw:
        raise ValueError(f"filter spec must name agents.PredictiveSafetyFilter and its margin, got {spec!r}")
    bad = sorted(set(kw) - set(FILTER_OPTIONS))
    if bad:
        raise ValueError(f"filter spec keys {bad} have no eval.compare option; allowed: {sorted(FILTER_OPTIONS)}")
    return [a for k, v in kw.items() for a in (FILTER_OPTIONS[k], str(v))]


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


def plant_kwargs(mismatch: dict) -> dict:
    """Env kwargs that make the plant's truth ``mismatch`` and everything else nominal (pinned
    domain randomisation; the env validates the values against its limits)."""
    if not mismatch:
        return {}
    nominal = {k: ((0.0, 0.0) if k == "reach_offset_m" else (1.0, 1.0)) for k in DR_DEFAULT_RANGES}
    nominal.update({k: (v, v) for k, v in mismatch.items()})
    return {"domain_randomization": nominal}


def _validate(out: Any, drives: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int],
              length_mm: float) -> None:
    if not out:
        raise ValueError("--out is required (an output directory)")
    check_out_dir(out)
    bad = [d for d in drives if d not in DRIVES]
    if not drives or bad:
        raise ValueError(f"drives must be a non-empty subset of {list(DRIVES)}, got {list(drives)}")
    known = [*SCENARIOS, *HELDOUT_SCENARIOS, *REALISTIC_SCENARIOS]
    bad = [s for s in scenarios if s not in known]
    if not scenarios or bad:
        raise ValueError(f"scenarios must be a non-empty subset of {known}, got {list(scenarios)}")
    if not seeds or any((not isinstance(s, (int, np.integer))) or s < 0 for s in seeds):
        raise ValueError(f"seeds must be non-negative integers, got {list(seeds)}")
    if not (isinstance(length_mm, (int, float)) and math.isfinite(length_mm) and 0 < length_mm <= 300):
        raise ValueError(f"length_mm must lie in (0, 300], got {length_mm!r}")


def adaptive_feed_pi(drive: str, kw: dict, wp: dict, env: Any, ref_scale: float = 1.0) -> tuple[Any, dict]:
    """The case's AdaptiveFeedPI and the env overrides it acts in.

    Under the realistic preset its load signal is the spindle power, a real AFC's, with the
    reference of calibration cuts at the workpiece's largest depth; otherwise the force, with
    the default reference.  ``ref_scale`` scales the reference (:mod:`eval.afc_match`)."""
    from agents import AdaptiveFeedPI, model_env
    ref_scale = check_number("ref_scale", ref_scale, 0.05, 20.0)
    if kw.get("physics") == "realistic":
        sensors = {"observation_mode": "sensors", "force_sensor": False}
        spec_env = model_env({**kw, **sensors}, "flat")
        make = lambda ref: AdaptiveFeedPI(spec_env, ref, env_kwargs={**kw, **sensors},     # noqa: E731
                                          signal="spindle_power", ref_depth_mm=float(np.max(wp["depth_mm"])))
        overrides = sensors
    else:
        spec_env = None
        make = lambda ref: AdaptiveFeedPI(env, ref, env_kwargs={"drive": drive, "length_mm": kw["length_mm"]})  # noqa: E731
        overrides = {}
    afc = make(None)
    if ref_scale != 1.0:
        afc = make(afc.force_ref_configured * ref_scale)
    if spec_env is not None:
        spec_env.close()
    return afc, overrides


def _make_baselines(drive: str, kw: dict, wp: dict, which: Sequence[str], fixed_start: str,
                    cache_dir: Path | None, env: Any, seed: int = 0) -> list[tuple[str, Any, dict]]:
    """The baselines of one case.  The Oracle and the best fixed feed are planned for the pass as
    it will run, its seed included (which draws the realistic preset's sensor noise): upper
    references in hindsight."""
    from agents import FixedFeed, Oracle, best_fixed_feed
    out = []
    for b in which:
        if b == "Oracle":
            o = Oracle(kw, wp, cache_dir=cache_dir, seed=seed)
            out.append(("Oracle", o, o.env_overrides))
        elif b == "FixedFeed":
            steady = fixed_start == "steady"
            s = best_fixed_feed(kw, wp, steady_start=steady, seed=seed)
            p = FixedFeed(env, s, steady_start=steady)
            out.append(("FixedFeed", p, p.env_overrides))
        elif b == "AdaptiveFeedPI":
            out.append(("AdaptiveFeedPI", *adaptive_feed_pi(drive, kw, wp, env)))
        elif b == "GreedyTwin":
            from agents import GreedyTwin
            out.append(("GreedyTwin", _PerEnv(GreedyTwin), {}))
        elif b in MPC_STATE_SOURCES:            # the same controller, on the plant's state or its own
            from agents import GreedyTwin
            from agents.oracle import GREEDY_HORIZON_S, GREEDY_INTERFACES
            src = MPC_STATE_SOURCES[b]
            out.append((b, _PerEnv(lambda e, _b=b, _src=src: GreedyTwin(
                e, margin=TWIN_MPC_MARGIN, horizon_s=GREEDY_HORIZON_S, twin_noise="own", state_source=_src,
                name=_b)), dict(GREEDY_INTERFACES[0])))
        elif b == "FeedMin":
            from agents import ConstantAction
            out.append(("FeedMin", ConstantAction(-1.0), {"action_mode": "absolute"}))
    return out


@dataclass
class _PerEnv:
    """A policy that is built for the env it acts in (the predictive filters read its plant)."""

    factory: Any

    def __call__(self, env: Any) -> Any:
        return self.factory(env)


def run_compare(out: str | os.PathLike, models: Sequence[str] = (), *, drives: Sequence[str] = DRIVES,
                scenarios: Sequence[str] = tuple(SCENARIOS), seeds: Sequence[int] = (0, 1, 2),
                length_mm: float = 200.0, baselines: Sequence[str] = BASELINES,
                fixed_start: str = "steady", shield: float | None = None,
                safety_filter: float | None = None, filter_horizon_s: float | None = None,
                filter_state: str = "plant", filter_max_rise: float | None = None, filter_ensemble: int = 1,
                filter_link_gain: float = 0.0, mismatch: Sequence[str] | dict | None = None, workers: int = 1, resume: bool = False, oracle_cache: str | os.PathLike | None = None,
                plots: bool = True, progress: bool = True, address: str | None = None,
                command: str | None = None) -> list[dict]:
    """Evaluate the policies on the suite and write the CSV, the Markdown table and the plots.

    Parameters
    ----------
    out : path
        Output directory (created).
    models : sequence of str
        ``[NAME=]PATH[@DRIVE]`` model specs (see :func:`parse_model`).
    drives, scenarios, seeds
        The suite; ``seeds`` applies to the ``random`` scenario (the others are deterministic
        and use seed 0).
    length_mm : float
        Pass length (the learned policies were trained on 200 mm).
    baselines : sequence of str
        Subset of ``("Oracle", "FixedFeed", "AdaptiveFeedPI")``.
    fixed_start : {"steady", "env"}
    shield : float, optional
        Also evaluate every model behind :class:`agents.DeviationShield` at this threshold
        (fraction of delta_ADM), as a separate policy ``<name>+shield``.
    safety_filter : float, optional
        Also evaluate every model behind :class:`agents.PredictiveSafetyFilter` with this margin
        (fraction of delta_ADM), as a separate policy ``<name>+filter``.
    filter_horizon_s : float, optional
        The filter's prediction horizon (s), in (0, 10] (default: the filter's): it must cover the fallback's braking
        (at 4 % per interval, from 1.2 mm/s to the 0.7 mm/s a deep pocket holds takes 0.7 s).
    filter_state : {"plant", "model", "measured"}
        The filter's ``state_source``: its predictions start from the plant's full state, or
        from its twin's own model-propagated state (sensor-only), or from that state with what
        the CNC measures and holds written in (sensor-only).
    filter_max_rise : float, optional
        The filter's ``max_feed_rise``: the feed rises by at most this fraction per interval
        (default: no limit).
    filter_ensemble : int
        The filter's ``ensemble``: members of its twin state (default 1).
    filter_link_gain : float
        The filter's ``link_gain`` (with ``filter_state="measured"``): how far the twin's links
        move toward the CNC's load-observer estimate at each interval, in [0, 1] (default 0).
    mismatch : list of "KEY=VALUE" or dict, optional
        The plant's truth (domain-randomisation keys, pinned); the baselines, the Oracle and the
        filters plan with the nominal model.
    workers : int
        Passes run in parallel on this many Ray workers (one CPU each; a process pool where Ray
        is not installed), one task per policy and case, a case's costly passes first; the rows
        are identical to the serial run's, in the same order, and ``compare.csv`` grows as cases
        complete.
    address : str, optional
        A Ray cluster for ``workers > 1`` (``HOST:PORT``, ``auto``; else ``RAY_ADDRESS``, else a
        private local instance), as in :mod:`train.sweep`.
    resume : bool
        Keep the cases already complete in ``out/compare.csv`` (same policies, mismatch and
        filter settings, the ``filter`` column) and
        run only the rest.  Without it a previous ``compare.csv``/``compare.md`` is removed first.
    oracle_cache : path, optional
        Folder of the Oracle's plans (default ``out/.oracle_cache``): share it between the
        suites and mismatch runs of one workpiece set.
    plots, progress : bool
    command : str, optional
        The command line the report names in its first line (``python -m eval.compare`` passes
        its own).

    Returns
    -------
    list of dict
        The CSV rows.
    """
    drives, scenarios = list(drives), list(scenarios)
    mism = parse_mismatch(mismatch)
    if safety_filter is not None:
        safety_filter = check_number("safety_filter", safety_filter, 0.0, 1.0, lo_open=True)
    if filter_horizon_s is not None:
        filter_horizon_s = check_number("filter_horizon_s", filter_horizon_s, 0.0, 10.0, lo_open=True)
    from agents.safety_filter import PredictiveSafetyFilter
    filter_state = check_choice("filter_state", filter_state, PredictiveSafetyFilter.STATE_SOURCES)
    if filter_max_rise is not None:
        filter_max_rise = check_number("filter_max_rise", filter_max_rise, 0.0, 10.0, lo_open=True)
    filter_ensemble = check_int("filter_ensemble", filter_ensemble, 1, PredictiveSafetyFilter.MAX_ENSEMBLE)
    filter_link_gain = check_number("filter_link_gain", filter_link_gain, 0.0, 1.0)
    if filter_link_gain > 0.0 and filter_state != "measured":
        raise ValueError(f"filter_link_gain = {filter_link_gain:g} needs filter_state='measured', "
                         f"got {filter_state!r}")
    seeds = [int(s) if isinstance(s, (int, np.integer)) else s for s in seeds]
    _validate(out, drives, scenarios, seeds, length_mm)
    bad = [b for b in baselines if b not in BASELINES + EXTRA_BASELINES]
    if bad:
        raise ValueError(f"unknown baseline(s) {bad}; allowed: {list(BASELINES + EXTRA_BASELINES)}")
    if fixed_start not in ("steady", "env"):
        raise ValueError(f"fixed_start must be 'steady' or 'env', got {fixed_start!r}")
    if shield is not None:
        shield = check_number("shield", shield, 0.0, 1.5, lo_open=True)
    workers = check_int("workers", workers, 1, 256)
    specs = [parse_model(m) for m in models]
    names = [s.name for s in specs]
    if len(set(names)) != len(names) or set(names) & set(BASELINES + EXTRA_BASELINES):
        raise ValueError(f"model names must be unique and differ from the baselines: {names}")
    cases = [(d, sc, sd) for d in drives for sc in scenarios for sd in (seeds if sc in SEEDED else [0])
             if (d, sc) not in SKIPPED_CASES]
    # absolute paths: a Ray worker need not start in this directory
    models_abs = tuple((s.name, str(Path(s.path).resolve()), s.drives, dict(s.env_overrides)) for s in specs)
    out_abs = Path(out).resolve()
    job = _Job(tuple(baselines), fixed_start, shield, safety_filter, mism, float(length_mm),
               (Path(oracle_cache) if oracle_cache else out_abs / ".oracle_cache").resolve(), out_abs, plots,
               models_abs, filter_horizon_s, filter_state, filter_max_rise, filter_ensemble, filter_link_gain)
    # the workers start (Ray, imports, model loads) while this process checks the models: a
    # parallel run's fixed cost overlaps the check instead of following it
    with ThreadPoolExecutor(max_workers=1) as ex:      # leaving it waits for the check
        # fail early on a model that does not load (in a thread: Ray starts in this one)
        check = ex.submit(lambda: [_policy(s) for s in specs])
        pool = _Workers(int(workers), address, job) if workers > 1 else None
    lock = None
    try:
        check.result()
        out = prepare_out_dir(out)
        prepare_out_dir(job.cache, "--oracle-cache")        # writable before the first plan is made
        lock = _lock_out_dir(out)
    except BaseException:
        if pool is not None:
            pool.close()
        raise
    try:
        return _run_locked(job, out, specs, cases, drives, scenarios, resume, pool, progress, length_mm,
                           fixed_start, command)
    finally:
        Path(lock.name).unlink(missing_ok=True)             # while still held: no other run is inside
        lock.close()                                        # releases the flock


def _lock_out_dir(out: Path) -> Any:
    """An exclusive lock on ``out`` for this run (``out/.compare.lock``): two runs writing one
    folder would overwrite each other's rows."""
    import fcntl
    f = open(out / ".compare.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise ValueError(f"--out {out}: another eval.compare run is writing to this folder; wait for it "
                         f"or choose another --out") from None
    return f


#: the sidecar of compare.csv: the settings that shaped its rows (``--resume`` keeps rows only
#: where they all match)
SETTINGS_FILE = "compare.settings.json"


def _file_digest(path: str) -> str:
    import hashlib
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def run_settings(job: "_Job", drives: Sequence[str]) -> dict:
    """Every setting that shapes a row of this run, except which cases it has: the pass length,
    the FixedFeed start, the shield, the plant's mismatch, each policy's filter, each model's
    file (by content) and interface, the simulator's parameter sets, the Oracle's version."""
    import millenv
    from agents.oracle import ORACLE_VERSION
    from millenv import params as P
    models = {name: {"sha1": _file_digest(path), "overrides": json.loads(json.dumps(ov, default=str))}
              for name, path, _, ov in job.models}
    policies = sorted({n for d in drives for n in job.policy_names(d)})
    return {"length_mm": job.length_mm, "fixed_start": job.fixed_start, "shield": job.shield,
            "mismatch": job.mismatch_text, "filters": {n: job.filter_text(n) for n in policies},
            "models": models, "oracle_version": ORACLE_VERSION, "millenv": millenv.__version__,
            "params": {k: __import__("hashlib").sha1(repr(P.preset(k)).encode()).hexdigest()[:16]
                       for k in P.PRESETS}}


def _run_locked(job: "_Job", out: Path, specs: list, cases: list, drives: Sequence[str],
                scenarios: Sequence[str], resume: bool, pool: Any, progress: bool, length_mm: float,
                fixed_start: str, command: str | None) -> list[dict]:
    """:func:`run_compare` once ``out`` is locked: resume, run the cases, write the report."""
    from tqdm.auto import tqdm

    for (d, sc), why in SKIPPED_CASES.items():
        if d in drives and sc in scenarios:
            print(f"skipped: {d} {sc}: {why}", file=sys.stderr)
    done: dict[tuple, list[dict]] = {}
    csv_path = out / "compare.csv"
    settings = run_settings(job, drives)
    if resume and csv_path.is_file():
        try:
            before = json.loads((out / SETTINGS_FILE).read_text())
        except (OSError, ValueError):
            before = None
        if before != settings:
            changed = sorted(k for k in settings if not isinstance(before, dict) or before.get(k) != settings[k])
            print(f"--resume: {csv_path} was made with other settings ({', '.join(changed)}): every case "
                  f"runs again", file=sys.stderr)
            resume = False
    if resume and csv_path.is_file():
        for r in read_csv(csv_path):
            done.setdefault((r["drive"], r["scenario"], int(r["seed"])), []).append(r)
        done = {c: rs for c, rs in done.items() if c in cases and {r["policy"] for r in rs} == set(job.policy_names(c[0]))
                and all(r.get("mismatch", "") == job.mismatch_text and r.get("filter", "") == job.filter_text(r["policy"])
                        for r in rs)}
    else:
        for stale in (csv_path, out / "compare.md"):     # never leave a previous run's table beside new plots
            if stale.is_file():
                stale.unlink()
    atomic_write_json(out / SETTINGS_FILE, settings)      # before the first row: the CSV always matches it
    todo = [c for c in cases if c not in done]
    bar = tqdm(total=len(cases), initial=len(cases) - len(todo), disable=not progress, unit="case",
               dynamic_ncols=True)
    passes = {c: job.policy_names(c[0]) for c in todo}
    got: dict[tuple, dict[str, tuple]] = {c: {} for c in todo}

    def finished(case: tuple, name: str, setup: tuple, result: tuple) -> None:
        got[case][name] = result
        if len(got[case]) < len(passes[case]):
            return
        res = got.pop(case)
        done[case] = _case_rows(job, case, [res[n] for n in passes[case]], setup)
        write_csv(csv_path, [r for c in cases if c in done for r in done[c]])     # grows as cases finish
        bar.update(1)

    try:
        for c, n, setup, result in _schedule(job, todo, passes, pool, bar):
            finished(c, n, setup, result)
    finally:
        if pool is not None:
            pool.close()
    bar.close()
    rows = [r for c in cases for r in done[c]]
    header = f"<!-- {command} -->\n" if command else ""
    atomic_write_text(out / "compare.md", header + markdown_report(rows, specs, length_mm=length_mm,
                                                                   fixed_start=fixed_start))
    return rows


def _schedule(job: "_Job", todo: list[tuple], passes: dict[tuple, list[str]], pool: "_Workers | None",
              bar: Any):
    """Run the cases' passes, yielding ``(case, name, setup, result)`` as each finishes.

    A case is first set up (its workpiece: a realistic one is drawn until a pass at S_min is
    admissible), then each of its passes is a task, the costly ones first (the Oracle plans, the
    twins simulate ahead), so the last tasks are short and no worker idles long at the end.  At
    most ``pool.workers`` tasks run at once; the next case is set up when a worker would
    otherwise wait.
    """
    queue: list[tuple] = []                  # (case, name, setup) ready to run, in order
    cases = list(todo)
    if pool is None:
        for c in cases:
            setup = _case_setup(job, c)
            for n in sorted(passes[c], key=_pass_cost_rank):
                bar.set_description(f"{c[0]} {c[1]} seed {c[2]}: {n}")
                yield c, n, setup, _run_pass(job, c, n, setup)
        return
    running: dict[Any, tuple] = {}
    while cases or queue or running:
        while len(running) < pool.workers and (queue or cases):
            if queue:
                c, n, setup = queue.pop(0)
                running[pool.submit(_run_pass, c, n, setup)] = ("pass", c, n, setup)
            else:
                c = cases.pop(0)
                running[pool.submit(_case_setup, c)] = ("setup", c, None, None)
        handle, result = pool.wait_one(list(running))
        kind, c, n, setup = running.pop(handle)
        if kind == "setup":
            queue += [(c, name, result) for name in sorted(passes[c], key=_pass_cost_rank)]
        else:
            yield c, n, setup, result


class _Workers:
    """``workers`` processes for the tasks of a comparison: Ray workers, or a process pool where
    Ray is not installed.  They start at construction and warm up (imports, model loads) in the
    background.

    Ray: a private local instance unless ``address`` (or ``RAY_ADDRESS``) names a cluster, as in
    :mod:`train.sweep`; each task takes one CPU.
    """

    def __init__(self, workers: int, address: str | None, job: "_Job"):
        self.workers, models = workers, job.models
        try:
            import ray
        except ImportError:
            ray = None
        self._ray, self._pool, self._started, self._job = ray, None, False, job
        if ray is not None and address is None and not ray.is_initialized():
            from train.sweep import init_ray, resolve_address
            if resolve_address(None) is None:
                try:
                    init_ray(None)
                except Exception as e:  # noqa: BLE001 - Ray's start-up errors are plain Exceptions
                    # a private local instance that does not come up (a loaded machine: "the node
                    # timed out during startup") must not end the run: the same passes run in a
                    # process pool, and the rows do not depend on where they ran
                    print(f"Ray did not start ({e}); running the passes in a process pool instead",
                          file=sys.stderr)
                    try:
                        ray.shutdown()
                    except Exception:  # noqa: BLE001 - nothing to shut down
                        pass
                    ray = self._ray = None
                else:
                    self._started = True
        if ray is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor
            # spawn: torch and numba threads do not survive a fork; each worker loads the models once
            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
            self._warm = [self._pool.submit(_warm_worker, models) for _ in range(workers)]
            return
        from train.sweep import init_ray, resolve_address
        address = resolve_address(address)
        if not ray.is_initialized():
            init_ray(address)
            self._started = True
        self._task = ray.remote(num_cpus=1, max_retries=0)(_run_task)
        # not waited for: a warm-up that fails (a bad model) fails its task the same way
        self._warm = [ray.remote(num_cpus=1, max_retries=0)(_warm_worker).remote(models) for _ in range(workers)]
        self._job = ray.put(job)             # sent once, not with every task

    def submit(self, fn: Any, *args: Any) -> Any:
        """Start ``fn(job, *args)`` on a worker; return its handle."""
        if self._pool is not None:
            return self._pool.submit(fn, self._job, *args)
        return self._task.remote(fn, self._job, *args)

    def wait_one(self, handles: list) -> tuple[Any, Any]:
        """Wait for one of ``handles``: ``(handle, result)`` (a task's exception is raised)."""
        if self._pool is not None:
            from concurrent.futures import FIRST_COMPLETED, wait
            h = next(iter(wait(handles, return_when=FIRST_COMPLETED)[0]))
            return h, h.result()
        ready, _ = self._ray.wait(handles, num_returns=1)
        return ready[0], self._ray.get(ready[0])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        elif self._started:
            self._ray.shutdown()
        self._pool, self._started = None, False


def _run_task(fn: Any, job: "_Job", *args: Any) -> Any:
    """A Ray task: ``fn(job, *args)`` (one remote function serves every kind of task)."""
    return fn(job, *args)


def _worker_setup() -> None:
    """What every process that runs cases needs: the env ids, one torch thread."""
    import torch

    import millenv  # noqa: F401
    torch.set_num_threads(1)


def _warm_worker(models: tuple) -> int:
    """Set this worker process up and load the models into its cache, before its first case."""
    _worker_setup()
    for m in models:
        _policy(m)
    return os.getpid()


@dataclass(frozen=True)
class _Job:
    """The settings of one comparison (picklable: passed to worker processes)."""

    baselines: tuple
    fixed_start: str
    shield: float | None
    safety_filter: float | None
    mismatch: dict
    length_mm: float
    cache: Path
    out: Path
    plots: bool
    models: tuple          # (name, path, drives, env_overrides)
    filter_horizon_s: float | None = None     # None: PredictiveSafetyFilter's default
    filter_state: str = "plant"               # the filter's state_source
    filter_max_rise: float | None = None      # the filter's max_feed_rise
    filter_ensemble: int = 1                  # the filter's ensemble
    filter_link_gain: float = 0.0             # the filter's link_gain

    @property
    def mismatch_text(self) -> str:
        return ",".join(f"{k}={v:g}" for k, v in self.mismatch.items())

    @property
    def filter_kwargs(self) -> dict:
        """The :class:`agents.PredictiveSafetyFilter` keywords of the ``+filter`` passes."""
        return {"margin": float(self.safety_filter), "horizon_s": self.filter_horizon_s,
                "state_source": self.filter_state, "max_feed_rise": self.filter_max_rise,
                "ensemble": self.filter_ensemble, "link_gain": self.filter_link_gain}

    def filter_text(self, name: str) -> str:
        """The filter settings of pass ``name`` (its CSV ``filter`` column; empty without a filter)."""
        if not name.endswith("+filter") or self.safety_filter is None:
            return ""
        return " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in self.filter_kwargs.items() if v is not None)

    def pass_specs(self, drive: str) -> list[tuple[str, tuple | None, str | None]]:
        """The drive's passes in row order: ``(name, model, wrapper)``, ``model`` None for a
        baseline, ``wrapper`` None, ``"shield"`` or ``"filter"``."""
        out = [(b, None, None) for b in self.baselines]
        for m in self.models:
            if drive in m[2]:
                out.append((m[0], m, None))
                if self.shield:
                    out.append((f"{m[0]}+shield", m, "shield"))
                if self.safety_filter is not None:
                    out.append((f"{m[0]}+filter", m, "filter"))
        return out

    def policy_names(self, drive: str) -> list[str]:
        return [name for name, _, _ in self.pass_specs(drive)]


_POLICIES: dict[str, Any] = {}


def _policy(spec: Any) -> Any:
    """The loaded policy of a model spec (once per process)."""
    from agents import load_policy
    name, path = (spec.name, str(spec.path)) if isinstance(spec, ModelSpec) else (spec[0], spec[1])
    if path not in _POLICIES:
        _POLICIES[path] = load_policy(path, name=name)
    return _POLICIES[path]


#: scheduling order of a case's passes, costly first (an unlisted kind ranks with the models)
_COST_RANK = {"Oracle": 0, "GreedyTwin": 1, "TwinMPC": 1, "FixedFeed": 3}


def _pass_cost_rank(name: str) -> int:
    return _COST_RANK.get(name, 2 if name.endswith(("+filter", "+shield")) else 4)


def _case_setup(job: _Job, case: tuple) -> tuple[dict, dict, float]:
    """The env kwargs, workpiece (see :func:`scenario_workpiece`) and delta_ADM (um) of one
    (drive, scenario, seed)."""
    import gymnasium as gym
    _worker_setup()
    drive, sc, seed = case
    kw, wp = scenario_workpiece(sc, drive, seed, job.length_mm)
    probe = gym.make(ENV_IDS[drive], **{k: v for k, v in kw.items() if k != "drive"}, workpiece=wp)
    adm = float(probe.unwrapped.admissible_um)
    probe.close()
    return kw, wp, adm


def _run_pass(job: _Job, case: tuple, name: str, setup: tuple[dict, dict, float]) -> tuple[dict, dict | None]:
    """One policy's pass on one (drive, scenario, seed) with its :func:`_case_setup`:
    ``(row, trace)`` (the Oracle's ratio column is filled in by :func:`_case_rows`)."""
    import gymnasium as gym

    from agents import run_episode
    _worker_setup()
    drive, sc, seed = case
    plant = plant_kwargs(job.mismatch)
    kw, wp, _ = setup
    env_id = ENV_IDS[drive]
    base = {k: v for k, v in kw.items() if k != "drive"}       # plant and task (length, depth, physics...)
    _, model, wrapper = next(spec for spec in job.pass_specs(drive) if spec[0] == name)
    if model is None:                                          # a baseline
        probe = gym.make(env_id, **base, workpiece=wp)
        (_, pol, overrides), = _make_baselines(drive, kw, wp, [name], job.fixed_start, job.cache, probe, seed)
        probe.close()
    else:
        mname, path, _, overrides = model
        pol = _policy((mname, path))
        if wrapper == "shield":
            from agents import DeviationShield
            senv = gym.make(env_id, **{**base, **overrides})
            pol = DeviationShield(pol, senv, threshold=job.shield)
            senv.close()
        elif wrapper == "filter":
            from agents import PredictiveSafetyFilter
            pol = _PerEnv(lambda e, _p=pol: PredictiveSafetyFilter(_p, e, **job.filter_kwargs))
    row_path = _oracle_row_path(job, case, kw, wp, overrides, pol) if name == "Oracle" else None
    cached = _read_oracle_row(row_path) if row_path is not None else None
    if cached is not None:
        return cached, None
    env = gym.make(env_id, **{**base, "workpiece": wp, **overrides, **plant})
    if isinstance(pol, _PerEnv):
        pol = pol(env)
    if hasattr(pol, "check_env"):
        pol.check_env(env)
    t0 = time.perf_counter()
    err = ""
    if getattr(pol, "feasible", True) is False:     # the Oracle found nothing admissible
        err = f"infeasible: {pol.schedule['infeasible_reason']}"
    try:
        r = run_episode(env, pol, seed=seed, on_diverge="stop")
        if r.diverged:
            err = "simulation diverged"
        elif not r.finished:
            err = "time limit"
    except Exception as e:  # noqa: BLE001 - one failed pass must not lose the suite
        err = f"{type(e).__name__}: {e}"
        r = None
    env.close()
    row = {"policy": name, "drive": drive, "scenario": sc, "seed": seed, "error": err,
           "wall_time_s": round(time.perf_counter() - t0, 3), "mismatch": job.mismatch_text,
           "filter": job.filter_text(name)}
    if hasattr(pol, "interventions") and getattr(pol, "steps", 0):
        row["intervention_fraction"] = pol.interventions / pol.steps
    trace = None
    if r is not None:
        m = r.metrics()
        row.update({k: m[k] for k in ("mrr_mm3_s", "cycle_time_s", "peak_deviation_um",
                                      "violation_time_s", "is_success", "violation_fraction",
                                      "d_um", "finished", "diverged")})
        row["mean_feed_mm_s"] = float(np.mean(r.feed_mm_s)) if len(r.feed_mm_s) else float("nan")
        if job.plots:
            trace = {"x": r.x_mm, "S": r.feed_mm_s, "dev": r.deviation_um, "h": r.depth_mm}
    if row_path is not None and not err:
        atomic_write_json(row_path, row)
    return row, trace


#: the Oracle's pass row beside its plan (``oracle_row_<key>.json`` in the Oracle's cache folder):
#: its plan is mostly the GreedyTwin controller, whose pass costs as much as a filtered one, and
#: the pass is the same whenever the plan, the env and the noise seed are
ORACLE_ROW_FIELDS = ("mrr_mm3_s", "cycle_time_s", "peak_deviation_um", "violation_time_s", "violation_fraction",
                     "d_um", "mean_feed_mm_s")


def _oracle_row_path(job: _Job, case: tuple, kw: dict, wp: dict, overrides: dict, pol: Any) -> Path | None:
    """Where the Oracle's row of ``case`` is kept, or None where it is not kept (a mismatched
    plant, the plots wanting its trace): the key covers the plan's content, the env kwargs and
    overrides, the workpiece and the seed."""
    import hashlib

    from agents._sim import kwargs_key, workpiece_key
    if job.mismatch or job.plots:
        return None
    plan = json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in pol.schedule.items()},
                      sort_keys=True, default=str)
    key = repr((hashlib.sha1(plan.encode()).hexdigest(), kwargs_key({**kw, **overrides}), workpiece_key(wp),
                int(case[2]), job.length_mm))
    return job.cache / f"oracle_row_{hashlib.sha1(key.encode()).hexdigest()[:16]}.json"


def _read_oracle_row(path: Path) -> dict | None:
    """A kept Oracle row, or None if there is none or it is not a complete, finite row (then the
    pass runs again and overwrites it)."""
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    ok = isinstance(row, dict) and row.get("policy") == "Oracle" and all(
        isinstance(row.get(k), (int, float)) and not isinstance(row.get(k), bool) and math.isfinite(row[k])
        for k in ORACLE_ROW_FIELDS)
    return row if ok else None


def _case_rows(job: _Job, case: tuple, results: list[tuple], setup: tuple[dict, dict, float]) -> list[dict]:
    """A case's rows from its passes' results (in the job's policy order): the ratio to the
    Oracle's MRR filled in, and the case's plot drawn."""
    drive, sc, seed = case
    rows = [row for row, _ in results]
    o = next((rw for rw in rows if rw["policy"] == "Oracle" and rw.get("mrr_mm3_s")
              and not rw["error"].startswith("infeasible")), None)
    for rw in rows:
        rw["mrr_ratio_oracle"] = (rw["mrr_mm3_s"] / o["mrr_mm3_s"]) if o and "mrr_mm3_s" in rw else float("nan")
    if job.plots:
        _, wp, adm = setup
        traces = {(drive, sc, seed, row["policy"]): t for row, t in results if t is not None}
        _plot_case(job.out / "plots" / f"{drive}_{sc}_seed{seed}.png", drive, sc, seed, traces,
                   [row["policy"] for row in rows], wp, admissible_um=adm)
    return rows


_BOOL_COLS = ("is_success", "finished", "diverged")
_TEXT_COLS = ("policy", "drive", "scenario", "error", "mismatch", "filter")


def read_csv(path: Path) -> list[dict]:
    """Rows of a ``compare.csv`` with their types back (empty cells are absent keys)."""
    out = []
    with open(path, newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            row: dict = {}
            for k, v in r.items():
                if k in _TEXT_COLS:
                    row[k] = v
                elif v == "":
                    continue
                elif k in _BOOL_COLS:
                    row[k] = v == "True"
                elif k == "seed":
                    row[k] = int(v)
                else:
                    row[k] = float(v)
            row.setdefault("mrr_ratio_oracle", float("nan"))
            out.append(row)
    return out


def merge_results(csvs: Sequence[str | os.PathLike], out: str | os.PathLike, command: str | None = None) -> list[dict]:
    """Merge the ``compare.csv`` of several runs on the same suite (e.g. the seeds of a recipe
    evaluated at different times) into ``out/compare.csv`` and ``out/compare.md``.

    Rows are keyed by (policy, drive, scenario, seed, mismatch); the first occurrence wins, and
    every ratio is recomputed against the merged Oracle rows.
    """
    if not csvs:
        raise ValueError("merge needs at least one compare.csv")
    rows, seen = [], set()
    for c in csvs:
        path = Path(c)
        path = path / "compare.csv" if path.is_dir() else path
        if not path.is_file():
            raise ValueError(f"merge: {path} not found")
        for r in read_csv(path):
            key = (r["policy"], r["drive"], r["scenario"], r["seed"], r.get("mismatch", ""))
            if key not in seen:
                seen.add(key)
                rows.append(r)
    oracle = {(r["drive"], r["scenario"], r["seed"], r.get("mismatch", "")): r for r in rows
              if r["policy"] == "Oracle" and "mrr_mm3_s" in r}
    for r in rows:
        o = oracle.get((r["drive"], r["scenario"], r["seed"], r.get("mismatch", "")))
        r["mrr_ratio_oracle"] = r["mrr_mm3_s"] / o["mrr_mm3_s"] if o and "mrr_mm3_s" in r else float("nan")
    out = Path(out)
    write_csv(out / "compare.csv", rows)
    atomic_write_text(out / "compare.md", (f"<!-- {command} -->\n" if command else "") + markdown_report(rows))
    return rows


def _fmt(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else f"{float(v):.6g}"
    return v


def write_csv(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k, "")) for k in CSV_COLUMNS})
    atomic_write_text(path, buf.getvalue())


def _agg(rows: list[dict]) -> dict:
    ok = [r for r in rows if "mrr_mm3_s" in r]
    if not ok:
        return {"n": len(rows), "failed": len(rows)}
    T = sum(r["cycle_time_s"] for r in ok)
    V = sum(r["violation_time_s"] for r in ok)
    ratios = [r["mrr_ratio_oracle"] for r in ok if not math.isnan(r.get("mrr_ratio_oracle", float("nan")))]
    return {"n": len(rows), "failed": sum(1 for r in rows if r.get("error")),
            "mrr": float(np.mean([r["mrr_mm3_s"] for r in ok])),
            "ratio": float(np.mean(ratios)) if ratios else float("nan"),
            "cycle": float(np.mean([r["cycle_time_s"] for r in ok])),
            "viol_s": V / len(ok), "viol_pct": 100.0 * V / T if T > 0 else 0.0,
            "peak": float(np.max([r["peak_deviation_um"] for r in ok])),
            "success": float(np.mean([bool(r["is_success"]) for r in ok]))}


def markdown_report(rows: list[dict], specs: Sequence[ModelSpec] = (), *, length_mm: float = 200.0,
                    fixed_start: str = "steady") -> str:
    """The Markdown summary of :func:`run_compare`'s rows (``specs`` is accepted for
    compatibility; the learned policies are the rows that are not baselines)."""
    from millenv.envs.milling_feed import PRESET_DEFAULTS

    realistic = any(r["scenario"] in REALISTIC_SCENARIOS for r in rows)

    def adm_of(drive: str) -> float:
        if realistic:                    # the realistic suite's delta_ADM is its task's
            return float(realistic_task(drive)["admissible_deviation_um"])
        return float(PRESET_DEFAULTS[("paper", drive)]["admissible_um"])
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    drives = list(dict.fromkeys(r["drive"] for r in rows))
    scen = list(dict.fromkeys(r["scenario"] for r in rows))
    L = [f"# eval.compare: feed-control policies ({length_mm:g} mm passes)", "",
         "MRR: removed volume / cycle time.  Ratio: mean over passes of MRR / Oracle's MRR on the "
         "same workpiece.  Violation %: total time with |delta_T| > delta_ADM over total cycle "
         "time.  " + ("FixedFeed starts in equilibrium at its feed (the paper's experiment); the "
                      "others start at the env's S_min." if fixed_start == "steady" else
                      "All policies start at the env's S_min."), ""]
    mism = sorted({r.get("mismatch", "") for r in rows} - {""})
    if mism:
        L += [f"**Plant mismatch: {', '.join(mism)}.**  The plant's truth differs from the nominal model that "
              "the baselines, the Oracle and the filters plan with (the Oracle's plan is executed on the "
              "mismatched plant; its ratio is still the reference).", ""]
    for d in drives:
        L += [f"## {d} drive", "",
              "| policy | passes | mean MRR (mm³/s) | MRR / Oracle | mean cycle time (s) | "
              "violation (s/pass) | violation % of cycle | max peak δ (µm) | success | failed |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for p in policies:
            sel = [r for r in rows if r["drive"] == d and r["policy"] == p]
            if not sel:
                continue
            a = _agg(sel)
            if "mrr" not in a:
                L.append(f"| {p} | {a['n']} | – | – | – | – | – | – | – | {a['failed']} |")
                continue
            L.append(f"| {p} | {a['n']} | {a['mrr']:.2f} | {a['ratio']:.3f} | {a['cycle']:.1f} | "
                     f"{a['viol_s']:.3f} | {a['viol_pct']:.3f} | {a['peak']:.1f} | {a['success']:.0%} | {a['failed']} |")
        L += ["", f"MRR (mm³/s) per scenario ({d}; random: mean over seeds):", "",
              "| policy | " + " | ".join(scen) + " |", "|---" * (len(scen) + 1) + "|"]
        for p in policies:
            cells = []
            for s in scen:
                sel = [r for r in rows if r["drive"] == d and r["policy"] == p and r["scenario"] == s and "mrr_mm3_s" in r]
                if not sel:
                    cells.append("–")
                    continue
                mrr = np.mean([r["mrr_mm3_s"] for r in sel])
                v = sum(r["violation_time_s"] for r in sel)
                cells.append(f"{mrr:.2f}" + (f" (viol {v:.2f} s)" if v > 0 else ""))
            if any(c != "–" for c in cells):
                L.append(f"| {p} | " + " | ".join(cells) + " |")
        L.append("")
        L += _allowed_passes(rows, d, policies)
    L += _seed_statistics(rows, drives)
    learned = [p for p in policies if p not in BASELINES + EXTRA_BASELINES]
    if learned:
        L += ["## Learned policies against the baselines", ""]
        for d in drives:
            base = {b: [r for r in rows if r["drive"] == d and r["policy"] == b] for b in BASELINES}
            for name in learned:
                mine = [r for r in rows if r["drive"] == d and r["policy"] == name]
                a = _agg(mine) if mine else {}
                if "mrr" not in a:
                    continue
                L += [f"**{name}, {d} drive**", "",
                      f"- MRR / Oracle = {a['ratio']:.3f}, violation {a['viol_pct']:.3f} % of cycle time, "
                      f"max peak {a['peak']:.1f} µm ({a['peak'] / adm_of(d):.3f} δ_ADM)"]
                fx = {(r['scenario'], r['seed']): r for r in base["FixedFeed"] if "mrr_mm3_s" in r}
                ratios = [r["mrr_mm3_s"] / fx[(r["scenario"], r["seed"])]["mrr_mm3_s"] for r in mine
                          if r["scenario"] in DEPTH_VARYING and "mrr_mm3_s" in r and (r["scenario"], r["seed"]) in fx]
                if ratios:
                    L.append(f"- depth-varying workpieces: MRR / best admissible FixedFeed = {np.mean(ratios):.2f} "
                             f"(min {np.min(ratios):.2f})")
                afc = _agg(base["AdaptiveFeedPI"]) if base["AdaptiveFeedPI"] else {}
                if "mrr" in afc:
                    L.append(f"- vs AdaptiveFeedPI: MRR {a['mrr']:.2f} vs {afc['mrr']:.2f} mm³/s "
                             f"({a['mrr'] / afc['mrr']:.2f}x), violation {a['viol_pct']:.3f} % vs {afc['viol_pct']:.3f} %")
                L.append("")
    return "\n".join(L) + "\n"


def _allowed_passes(rows: list[dict], drive: str, policies: Sequence[str]) -> list[str]:
    """Where ``FeedMin`` (S_min throughout) violates on some passes, no feed override can be
    admissible there: the violation split into the passes the plant allows and the others (the
    figure that shows the controller, e.g. under ``--mismatch k_f_scale=1.15``)."""
    fm = {(r["scenario"], r["seed"]): r for r in rows if r["drive"] == drive and r["policy"] == "FeedMin"
          and "violation_time_s" in r}
    ok = {k for k, r in fm.items() if r["violation_time_s"] <= 0.0}
    if not fm or len(ok) == len(fm):
        return []
    L = [f"On the passes the plant allows ({drive}; FeedMin admissible: {len(ok)} of {len(fm)}):", "",
         "| policy | violation % (allowed passes) | violation s/pass (allowed) | violation s/pass (the others) |",
         "|---|---|---|---|"]
    for p in policies:
        sel = [r for r in rows if r["drive"] == drive and r["policy"] == p and "violation_time_s" in r
               and (r["scenario"], r["seed"]) in fm]
        a = [r for r in sel if (r["scenario"], r["seed"]) in ok]
        b = [r for r in sel if (r["scenario"], r["seed"]) not in ok]
        if not a:
            continue
        pct = 100.0 * sum(r["violation_time_s"] for r in a) / max(sum(r["cycle_time_s"] for r in a), 1e-12)
        L.append(f"| {p} | {pct:.3f} | {np.mean([r['violation_time_s'] for r in a]):.3f} | "
                 + (f"{np.mean([r['violation_time_s'] for r in b]):.2f}" if b else "–") + " |")
    return L + [""]


#: models named NAME-s<seed> (optionally +shield / +filter) are seeds of one recipe
_SEED_NAME = re.compile(r"^(?P<base>.+)-s(?P<seed>\d+)(?P<tail>\+\w+)?$")


def seed_groups(policies: Sequence[str]) -> dict[str, dict[int, str]]:
    """``{"PPOLag+filter": {0: "PPOLag-s0+filter", ...}}`` for policies named ``NAME-s<seed>``."""
    out: dict[str, dict[int, str]] = {}
    for p in policies:
        m = _SEED_NAME.match(p)
        if m:
            out.setdefault(m["base"] + (m["tail"] or ""), {})[int(m["seed"])] = p
    return out


def _seed_statistics(rows: list[dict], drives: Sequence[str]) -> list[str]:
    """The over-seeds table: IQM with 95 % stratified-bootstrap CIs (eval.stats), mean and worst
    seed, of MRR / Oracle and of the violation share, per pass (a task) and training seed (a run)."""
    from .stats import aggregate
    groups = {g: m for g, m in seed_groups(list(dict.fromkeys(r["policy"] for r in rows))).items() if len(m) >= 2}
    if not groups:
        return []
    L = ["## Over training seeds", "",
         "Per pass (task) and training seed (run): MRR / Oracle and the share of the cycle in violation.  "
         "IQM with its 95 % stratified-bootstrap CI (Agarwal et al. 2021; 2000 replicates, seeds resampled "
         "within each pass); mean over all; the worst and best seed's mean.", "",
         "| drive | policy | seeds | passes | MRR/Oracle IQM [95 % CI] | mean | worst seed | best seed | "
         "violation % IQM [95 % CI] | mean | worst seed | max peak δ (µm) |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in drives:
        for g, members in groups.items():
            by = {}
            for seed, name in sorted(members.items()):
                by[seed] = {(r["scenario"], r["seed"]): r for r in rows
                            if r["drive"] == d and r["policy"] == name and "mrr_mm3_s" in r}
            if not all(by.values()):
                continue
            tasks = sorted(set.intersection(*(set(v) for v in by.values())))
            if not tasks:
                continue
            ratio = np.array([[by[s][t]["mrr_ratio_oracle"] for t in tasks] for s in by])
            viol = 100.0 * np.array([[by[s][t]["violation_fraction"] for t in tasks] for s in by])
            if not np.all(np.isfinite(ratio)):
                continue
            a, v = aggregate(ratio), aggregate(viol)
            peak = max(by[s][t]["peak_deviation_um"] for s in by for t in tasks)
            L.append(f"| {d} | {g} | {len(by)} | {len(tasks)} | {a['iqm']:.3f} [{a['ci_low']:.3f}, {a['ci_high']:.3f}] | "
                     f"{a['mean']:.3f} | {a['run_min']:.3f} | {a['run_max']:.3f} | "
                     f"{v['iqm']:.3f} [{v['ci_low']:.3f}, {v['ci_high']:.3f}] | {v['mean']:.3f} | {v['run_max']:.3f} | "
                     f"{peak:.1f} |")
    return L + [""]


def _plot_case(path: Path, drive: str, sc: str, seed: int, traces: dict, names: list[str], wp: dict, *,
               admissible_um: float) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    adm = float(admissible_um)
    fig = Figure(figsize=(8, 6.5), dpi=90)
    FigureCanvasAgg(fig)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.2]})
    for i, n in enumerate(names):
        t = traces.get((drive, sc, seed, n))
        if t is None or len(t["x"]) == 0:
            continue
        ax1.plot(t["x"], t["S"], lw=1.0, color=f"C{i}", label=n)
        ax2.plot(t["x"], t["dev"], lw=0.8, color=f"C{i}", label=n)
    ax2.axhspan(0, adm, color="C2", alpha=0.12, label=f"admissible (≤ {adm:g} µm)")
    ax2.axhline(adm, color="C2", lw=1.0)
    ax1.set_ylabel("S (mm/s)")
    ax2.set_ylabel("peak |δ_T| per interval (µm)")
    ax1.legend(fontsize=7, loc="upper left")
    ax2.legend(fontsize=7, loc="upper right")
    ax3.plot(wp["x_mm"], wp["depth_mm"], color="k", lw=1.0)
    ax3.set_ylabel("h (mm)")
    ax3.set_xlabel("x (mm)")
    ax1.set_title(f"{drive} drive, {sc}" + (f", seed {seed}" if sc in SEEDED else ""))
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m eval.compare", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--model", action="append", default=[], metavar="[NAME=]PATH[@DRIVE]",
                   help="a PPO/SAC model zip (repeatable); drive inferred from metadata or name")
    p.add_argument("--quick", action="store_true",
                   help="one random seed (passes stay 200 mm: the learned policies observe the progress s/L)")
    p.add_argument("--drives", nargs="+", default=list(DRIVES), choices=DRIVES)
    p.add_argument("--suite", choices=tuple(SUITES), default="standard",
                   help="standard: flat/step/ramp/random (the training families); heldout: "
                        f"{', '.join(HELDOUT_KINDS)} (never drawn in training), depths 0.3-1.5 mm")
    p.add_argument("--scenarios", nargs="+", default=None, help="subset of the suite's scenarios")
    p.add_argument("--mismatch", nargs="+", default=[], metavar="KEY=VALUE",
                   help=f"plant truth differing from the nominal model, keys {sorted(DR_DEFAULT_RANGES)} "
                        "(e.g. k_f_scale=1.15)")
    p.add_argument("--filter", type=float, default=None, metavar="MARGIN", dest="safety_filter",
                   help="also evaluate every model behind agents.PredictiveSafetyFilter (e.g. 0.98)")
    p.add_argument("--filter-horizon", type=float, default=None, metavar="S", dest="filter_horizon_s",
                   help="the filter's prediction horizon (s; default the filter's, 0.5); it must cover the "
                        "fallback's braking")
    p.add_argument("--filter-state", choices=("plant", "model", "measured"), default="plant",
                   help="where the filter's predictions start: the plant's full state (a simulation's "
                        "luxury), its twin's own model-propagated state, or that state with the CNC's "
                        "measurements and controller states written in (the last two: what a cell can run)")
    p.add_argument("--filter-max-rise", type=float, default=None, metavar="FRACTION",
                   help="the filter lets the feed rise by at most this fraction per interval (e.g. 0.05)")
    p.add_argument("--filter-ensemble", type=int, default=1, metavar="K",
                   help="members of the filter's twin state; each prediction is the largest over them (default 1)")
    p.add_argument("--filter-link-gain", type=float, default=0.0, metavar="GAIN",
                   help="with --filter-state measured: move the twin's links this fraction toward the CNC's "
                        "load-observer estimate every interval (traditional drive, realistic preset; default 0)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                   help="seeds of the random and held-out scenarios")
    p.add_argument("--length-mm", type=float, default=200.0, help="pass length (mm)")
    p.add_argument("--baselines", nargs="*", default=list(BASELINES),
                   help=f"subset of {list(BASELINES + EXTRA_BASELINES)}")
    p.add_argument("--fixed-start", choices=("steady", "env"), default="steady")
    p.add_argument("--shield", type=float, default=None, metavar="THRESHOLD",
                   help="also evaluate every model behind a deviation shield (e.g. 0.97), reported separately")
    p.add_argument("--workers", type=int, default=1,
                   help="cases run in parallel on this many Ray workers (a process pool without Ray)")
    p.add_argument("--address", default=None,
                   help="Ray cluster for --workers > 1 (HOST:PORT or auto; default RAY_ADDRESS, else local)")
    p.add_argument("--resume", action="store_true",
                   help="keep the cases already complete in OUT/compare.csv and run the rest")
    p.add_argument("--oracle-cache", default=None, metavar="DIR",
                   help="folder of the Oracle's plans (default OUT/.oracle_cache)")
    p.add_argument("--merge", nargs="+", default=None, metavar="CSV",
                   help="only merge these compare.csv files (or their folders) into OUT and rewrite the report")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from millenv.io import command_line
    args = build_parser().parse_args(argv)
    import torch
    torch.set_num_threads(1)
    seeds = args.seeds[:1] if args.quick else args.seeds
    length = args.length_mm
    try:
        t0 = time.time()
        if args.merge:
            rows = merge_results(args.merge, args.out, command=command_line("eval.compare", argv))
            print(Path(args.out, "compare.md").read_text())
            print(f"{len(rows)} rows merged -> {args.out}/compare.csv, compare.md")
            return 0
        scenarios = args.scenarios or list(SUITES[args.suite])
        rows = run_compare(args.out, args.model, drives=args.drives, scenarios=scenarios, seeds=seeds,
                           length_mm=length, baselines=args.baselines, fixed_start=args.fixed_start,
                           shield=args.shield, safety_filter=args.safety_filter,
                           filter_horizon_s=args.filter_horizon_s, filter_state=args.filter_state,
                           filter_max_rise=args.filter_max_rise, filter_ensemble=args.filter_ensemble,
                           filter_link_gain=args.filter_link_gain, mismatch=args.mismatch,
                           workers=args.workers, resume=args.resume, oracle_cache=args.oracle_cache,
                           plots=not args.no_plots, progress=not args.no_progress, address=args.address,
                           command=command_line("eval.compare", argv))
    except (ValueError, ConnectionError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(Path(args.out, "compare.md").read_text())
    print(f"{len(rows)} passes in {time.time() - t0:.0f} s -> {args.out}/compare.csv, compare.md, plots/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
