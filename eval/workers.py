"""What the workers of :mod:`eval.compare` run: a comparison's settings (:class:`_Job`, sent to
every worker once), a case's setup, one policy's pass, the Oracle's kept pass rows, a case's
rows; and the workers themselves (:class:`_Workers`: Ray, or a process pool without it).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from millenv.envs.config import override
from millenv.io import atomic_write_json

from .config import CaseConfig
from .models import FILTER_BASELINES, TRUE_PLANT_SUFFIX, _make_baselines, _PerEnv, _policy
from .report import _plot_case
from .suites import ENV_IDS, LINK_ENCODER_PARAMS, plant_kwargs, scenario_workpiece, true_plant_kwargs

if TYPE_CHECKING:
    from agents.safety_filter import FilterConfig


@dataclass(frozen=True)
class _Job:
    """The settings of one comparison (picklable: sent to every worker once)."""

    cases: CaseConfig
    safety_filter: FilterConfig | None      # the "+filter" passes' filter (None: no such pass)
    cache: Path                              # the Oracle's plans and pass rows
    out: Path
    plots: bool
    models: tuple          # (name, path, drives, env_overrides)

    def filter_text(self, name: str) -> str:
        """The filter settings of pass ``name`` (its CSV ``filter`` column; empty without a filter)."""
        if not (name.endswith("+filter") or name in FILTER_BASELINES) or self.safety_filter is None:
            return ""
        def text(v):
            return f"{v:g}" if isinstance(v, float) else ",".join(map(text, v)) if isinstance(v, list) else f"{v}"
        return " ".join(f"{k}={text(v)}" for k, v in self.safety_filter.to_dict().items()
                        if v is not None and k != "class")

    def pass_specs(self, drive: str) -> list[tuple[str, tuple | None, str | None]]:
        """The drive's passes in row order: ``(name, model, wrapper)``, ``model`` None for a
        baseline, ``wrapper`` None, ``"shield"`` or ``"filter"``."""
        out = [(b, None, None) for b in (*self.cases.baselines, *self.cases.true_plant_references)]
        for m in self.models:
            if drive in m[2]:
                out.append((m[0], m, None))
                if self.cases.shield:
                    out.append((f"{m[0]}+shield", m, "shield"))
                if self.safety_filter is not None:
                    out.append((f"{m[0]}+filter", m, "filter"))
        return out

    def policy_names(self, drive: str) -> list[str]:
        return [name for name, _, _ in self.pass_specs(drive)]


class _Workers:
    """``workers`` processes for the tasks of a comparison: Ray workers, or a process pool where
    Ray is not installed.  They start at construction and warm up (imports, model loads) in the
    background.

    Ray: a private local instance unless ``address`` (or ``RAY_ADDRESS``) names a cluster, as in
    :mod:`train.sweep`; each task takes one CPU.
    """

    def __init__(self, workers: int, address: str | None, job: _Job):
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


def _run_task(fn: Any, job: _Job, *args: Any) -> Any:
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


#: scheduling order of a case's passes, costly first (an unlisted kind ranks with the models)
_COST_RANK = {"Oracle": 0, "GreedyTwin": 1, "TwinMPC": 1, "FixedFeed": 3}


def _pass_cost_rank(name: str) -> int:
    name = name.removesuffix(TRUE_PLANT_SUFFIX)
    return _COST_RANK.get(name, 2 if name.endswith(("+filter", "+shield")) else 4)


def _without_drive(kw: dict) -> dict:
    """A case's env kwargs without ``drive``: the drive's env id (:data:`eval.suites.ENV_IDS`) sets it."""
    return {k: v for k, v in kw.items() if k != "drive"}


def _case_setup(job: _Job, case: tuple) -> tuple[dict, dict, float]:
    """The env kwargs, workpiece (see :func:`scenario_workpiece`) and delta_ADM (um) of one
    (drive, scenario, seed)."""
    import gymnasium as gym
    _worker_setup()
    drive, sc, seed = case
    kw, wp = scenario_workpiece(sc, drive, seed, job.cases.length_mm)
    if job.cases.link_encoders:           # a sensor: the same plant, which the CNC reads more of
        kw = {**kw, "params": dict(LINK_ENCODER_PARAMS)}
    probe = gym.make(ENV_IDS[drive], **override(_without_drive(kw), workpiece=wp))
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
    plant = plant_kwargs(job.cases.mismatch)
    kw, wp, _ = setup
    env_id = ENV_IDS[drive]
    base = _without_drive(kw)                                  # plant and task (length, depth, physics...)
    _, model, wrapper = next(spec for spec in job.pass_specs(drive) if spec[0] == name)
    if model is None:                                          # a baseline
        probe = gym.make(env_id, **override(base, workpiece=wp))
        # <name>@true: the same baseline, planned with the plant's truth instead of the model
        true_plant = name.endswith(TRUE_PLANT_SUFFIX)
        plan_kw = true_plant_kwargs(kw, job.cases.mismatch) if true_plant else kw
        (_, pol, overrides), = _make_baselines(drive, plan_kw, wp, [name.removesuffix(TRUE_PLANT_SUFFIX)],
                                               job.cases.fixed_start, job.cache, probe, seed, job.safety_filter)
        probe.close()
    else:
        mname, path, _, overrides = model
        pol = _policy((mname, path))
        if wrapper == "shield":
            from agents import DeviationShield
            senv = gym.make(env_id, **override(base, **overrides))
            pol = DeviationShield(pol, senv, threshold=job.cases.shield)
            senv.close()
        elif wrapper == "filter":
            from agents import PredictiveSafetyFilter
            pol = _PerEnv(lambda e, _p=pol: PredictiveSafetyFilter(_p, e, job.safety_filter))
    row_path = _oracle_row_path(job, case, kw, wp, overrides, pol) if name == "Oracle" else None
    cached = _read_oracle_row(row_path) if row_path is not None else None
    if cached is not None:
        return cached, None
    env = gym.make(env_id, **override(base, **{"workpiece": wp, **overrides, **plant}))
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
           "wall_time_s": round(time.perf_counter() - t0, 3), "mismatch": job.cases.mismatch_text,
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
    if job.cases.mismatch or job.plots:
        return None
    plan = json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in pol.schedule.items()},
                      sort_keys=True, default=str)
    key = repr((hashlib.sha1(plan.encode()).hexdigest(), kwargs_key(override(kw, **overrides)), workpiece_key(wp),
                int(case[2]), job.cases.length_mm))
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
    if job.cases.true_plant_references:        # the ratio to the Oracle planned on the plant's truth
        ot = next((rw for rw in rows if rw["policy"] == "Oracle" + TRUE_PLANT_SUFFIX and rw.get("mrr_mm3_s")
                   and not rw["error"].startswith("infeasible")), None)
        for rw in rows:
            rw["mrr_ratio_oracle_true"] = (rw["mrr_mm3_s"] / ot["mrr_mm3_s"]) if ot and "mrr_mm3_s" in rw \
                else float("nan")
    if job.plots:
        _, wp, adm = setup
        traces = {(drive, sc, seed, row["policy"]): t for row, t in results if t is not None}
        _plot_case(job.out / "plots" / f"{drive}_{sc}_seed{seed}.png", drive, sc, seed, traces,
                   [row["policy"] for row in rows], wp, admissible_um=adm)
    return rows
