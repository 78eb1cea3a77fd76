"""The benchmark's runs: discovering trained runs, and evaluating them on each task's suite
(:mod:`eval.benchmark` is the job and its CLI; :mod:`eval.benchmark_report` the tables)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Sequence


from millenv.validation import shown

from .config import CaseConfig, RunConfig
from .score import FIXED, ORACLE

if TYPE_CHECKING:
    from agents.safety_filter import FilterConfig

#: the evaluation workpieces' seeds (disjoint from the seeds runs are trained with)
SUITE_SEEDS = (100, 101, 102)
#: the baselines every task is evaluated with, in table order
REFERENCES = (FIXED, "AdaptiveFeedPI", "GreedyTwin", ORACLE)
#: how the table names python -m train's algorithms (another run.json algo is shown as it is)
ALGO_LABELS = {"ppo": "PPO", "sac": "SAC", "ppo_lag": "PPO-Lag"}
#: the bootstrap of every interval: replicates, confidence, resampling seed (fixed: same bytes)
BOOTSTRAP_REPS, CONFIDENCE, BOOTSTRAP_SEED = 2000, 0.95, 0
#: recipe settings that do not shape the final model (evaluation during training), and the
#: budget (checked on its own): a cell's runs may differ in these only
_NOT_RECIPE = ("n_timesteps", "eval_episodes", "eval_env_kwargs", "eval_env_wrapper")
#: the shipped Oracle plans and rows (the main job's cache)
ORACLE_CACHE = Path(__file__).with_name("data") / "oracle_cache"
#: the performance profiles' canvas (fixed: the same bytes on a rerun)
_FIG_SIZE_IN, _FIG_DPI = (6.4, 4.0), 100


# ---------------------------------------------------------------------------------- discovery
@dataclass(frozen=True)
class TrainedRun:
    """One finished ``python -m train`` run (a training seed of a method).

    Attributes
    ----------
    run_dir : Path
        The run folder (``{f}/{algo}/{env_slug}_{exp_id}``), as found under the given folder.
    algo : str
        ``run.json``'s algorithm (``ppo``, ``sac``, ``ppo_lag``, or a submission's own name).
    task : str
        The env id the run trained on: a learning task of :data:`millenv.TASKS`.
    seed : int
        The training seed.
    n_timesteps : int
        The budget (``run.json``'s ``n_timesteps``).
    num_timesteps : int
        The steps the run made (a multiple of the rollout, e.g. 2002944 for 2e6).
    wall_time_s : float or None
        Training wall time (``run.json``'s ``wall_time_s_total``: the sum of its segments).
    model : Path
        The final model, ``{run_dir}/{env_slug}.zip``.
    recipe : mapping
        ``config.yml`` without the settings that do not shape the final model.
    """

    run_dir: Path
    algo: str
    task: str
    seed: int
    n_timesteps: int
    num_timesteps: int
    wall_time_s: float | None
    model: Path
    recipe: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def label(self) -> str:
        """The method's name in the table (``PPO``)."""
        return ALGO_LABELS.get(self.algo, self.algo)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _run_from(meta_path: Path) -> tuple[TrainedRun | None, str | None]:
    """The run of a ``run.json``, or why it is skipped."""
    import yaml

    from train.common import env_slug
    meta = _read_json(meta_path)
    run_dir = meta_path.parent
    if not isinstance(meta, dict):
        return None, "run.json is unreadable"
    if meta.get("status") != "finished":
        return None, f"not finished (status {meta.get('status')!r})"
    env, algo, seed, n = meta.get("env"), meta.get("algo"), meta.get("seed"), meta.get("n_timesteps")
    if not isinstance(env, str) or not isinstance(algo, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", algo) \
            or isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 \
            or isinstance(n, bool) or not isinstance(n, (int, float)) or n < 1:
        return None, ("run.json lacks a valid env, algo ([A-Za-z0-9_.-]+), seed (>= 0) or n_timesteps (>= 1): "
                      f"{shown({k: meta.get(k) for k in ('env', 'algo', 'seed', 'n_timesteps')})}")
    model = run_dir / f"{env_slug(env)}.zip"
    if not model.is_file():
        return None, f"no final model {model.name}"
    recipe: dict = {}
    if (run_dir / "config.yml").is_file():
        try:
            recipe = yaml.safe_load((run_dir / "config.yml").read_text(encoding="utf-8")) or {}
        except (OSError, yaml.YAMLError):
            return None, "config.yml is unreadable"
    wall = meta.get("wall_time_s_total")
    return TrainedRun(run_dir=run_dir, algo=algo, task=env, seed=int(seed), n_timesteps=int(n),
                      num_timesteps=int(meta.get("num_timesteps") or 0),
                      wall_time_s=float(wall) if isinstance(wall, (int, float)) else None, model=model,
                      recipe={k: v for k, v in recipe.items() if k not in _NOT_RECIPE}), None


def discover_runs(folders: Sequence[str | os.PathLike]) -> tuple[list[TrainedRun], list[dict]]:
    """The finished runs under ``folders``, and the skipped ones.

    Parameters
    ----------
    folders : sequence of path
        Run folders, ``python -m train -f`` log folders or :mod:`train.sweep` roots: every
        ``run.json`` below them is a run.

    Returns
    -------
    runs : list of TrainedRun
        Sorted by task (catalogue order), algorithm, seed and folder; a run found twice is kept once.
    skipped : list of dict
        ``{"run_dir", "reason"}`` of the runs that are not evaluated (unfinished, no final model,
        unreadable metadata, an unfinished sweep trial).

    Raises
    ------
    ValueError
        For a folder that does not exist or holds no run, or runs of an id that is no learning
        task of :data:`millenv.TASKS` (unknown, retired, or current but not a learning task): the
        message names every such run and lists the learning tasks.
    """
    from millenv.tasks import TASKS, learning_ids
    found: dict[Path, TrainedRun] = {}
    skipped: dict[Path, str] = {}
    for f in folders:
        root = Path(f)
        if not root.is_dir():
            raise ValueError(f"RUN_DIR {str(root)!r}: not a directory")
        metas = sorted(root.rglob("run.json"))
        sweeps = sorted(root.rglob("sweep.json"))
        if not metas and not sweeps:
            raise ValueError(f"RUN_DIR {str(root)!r}: no python -m train run in it (no run.json below it)")
        for m in metas:
            key = m.parent.resolve()
            run, why = _run_from(m)
            if run is not None:
                found.setdefault(key, run)
            else:
                skipped.setdefault(key, why)
        for s in sweeps:                       # a planned trial that never wrote its run folder
            for t in (_read_json(s) or {}).get("trials") or []:
                if isinstance(t, dict) and t.get("status") != "finished":
                    d = Path(t.get("run_dir") or s.parent / str(t.get("name")))
                    skipped.setdefault(d.resolve(), f"sweep trial {t.get('name')!r}: {t.get('status')}")
    for k in found:                            # a trial folder holds its run folder: found is not skipped
        for d in [d for d in skipped if d == k or d in k.parents]:
            skipped.pop(d)
    learning = learning_ids()
    bad = [r for r in found.values() if r.task not in learning]
    if bad:
        def why(r: TrainedRun) -> str:
            t = TASKS.get(r.task)
            if t is None:
                return "unknown id"
            return f"retired: use {t.replacement!r}" if t.status == "retired" else "not a learning task"
        names = "; ".join(f"{r.run_dir} ({r.task}: {why(r)})" for r in sorted(bad, key=lambda r: str(r.run_dir)))
        raise ValueError(f"runs of ids that are no learning task: {names}; the benchmark's tasks are {learning}")
    changed = {r.run_dir: interface_changes(r) for r in found.values()}
    changed = {d: c for d, c in changed.items() if c}
    if changed:
        raise ValueError("runs trained with another interface than their task's (the task id is the whole "
                         "interface: leave the action and observation env kwargs at the task's): " + "; ".join(
                             f"{d} ({', '.join(c)})" for d, c in sorted(changed.items(), key=lambda kv: str(kv[0]))))
    runs = sorted(found.values(), key=lambda r: (learning.index(r.task), r.algo, r.seed, str(r.run_dir)))
    return runs, [{"run_dir": str(k), "reason": v} for k, v in sorted(skipped.items(), key=lambda kv: str(kv[0]))]


def interface_changes(run: TrainedRun) -> list[str]:
    """The interface settings a run's recipe (``config.yml``'s ``env_kwargs``) changes from its
    task's registered ones, as ``"name: task value -> run value"`` (empty: the task's interface)."""
    from .models import _trained_interface
    task = _trained_interface({"env": run.task})
    ran = _trained_interface({"env": run.task, "env_kwargs": run.recipe.get("env_kwargs") or {}})
    return [f"{k}: {task.get(k)!r} -> {ran.get(k)!r}" for k in sorted({*task, *ran}) if task.get(k) != ran.get(k)]


def check_cells(runs: Iterable[TrainedRun]) -> dict[tuple[str, str], list[TrainedRun]]:
    """Group the runs into cells, ``(algo, task) -> runs`` sorted by seed, one recipe each.

    Raises
    ------
    ValueError
        For a cell whose runs have different budgets (``n_timesteps``) or recipes (``config.yml``
        besides the budget and the evaluation settings), or the same seed twice: the message
        names the cell and the runs.
    """
    cells: dict[tuple[str, str], list[TrainedRun]] = {}
    for r in runs:
        cells.setdefault((r.algo, r.task), []).append(r)
    for (algo, task), rs in cells.items():
        rs.sort(key=lambda r: (r.seed, str(r.run_dir)))
        cell = f"cell {ALGO_LABELS.get(algo, algo)} x {task}"
        if rs[0].label in REFERENCES:
            raise ValueError(f"{cell}: the algorithm's name {algo!r} is a baseline's "
                             f"({', '.join(str(r.run_dir) for r in rs)}); name it otherwise in run.json")
        budgets: dict[int, list[str]] = {}
        for r in rs:
            budgets.setdefault(r.n_timesteps, []).append(str(r.run_dir))
        if len(budgets) > 1:
            raise ValueError(f"{cell}: mixed training budgets (" + "; ".join(
                f"n_timesteps {n}: {', '.join(d)}" for n, d in sorted(budgets.items()))
                + "); a cell is one budget: pass the runs of one budget")
        for r in rs[1:]:
            if r.recipe != rs[0].recipe:
                keys = sorted(k for k in {*r.recipe, *rs[0].recipe} if r.recipe.get(k) != rs[0].recipe.get(k))
                raise ValueError(f"{cell}: mixed recipes: {rs[0].run_dir} and {r.run_dir} differ in {keys} "
                                 f"(config.yml); a cell is one recipe's seeds")
        seeds: dict[int, list[str]] = {}
        for r in rs:
            seeds.setdefault(r.seed, []).append(str(r.run_dir))
        dup = {s: d for s, d in seeds.items() if len(d) > 1}
        if dup:
            raise ValueError(f"{cell}: seed {min(dup)} twice ({', '.join(dup[min(dup)])}); a cell is one run per "
                             f"seed of one recipe")
    return cells


# ---------------------------------------------------------------------------------- protocol
def task_cases(task_id: str, suite_seeds: Sequence[int] = SUITE_SEEDS, length_mm: float = 200.0,
               mismatch: Mapping[str, float] | Sequence[str] | None = None,
               baselines: Sequence[str] = ()) -> tuple[CaseConfig, FilterConfig | None]:
    """A learning task's suite (its drive; the realistic suite on a realistic task, the standard
    one on the paper preset, as the main job) and the filter its shipped policy runs behind.

    Returns
    -------
    cases : CaseConfig
    safety_filter : FilterConfig or None
        The shipped policy's ``filter`` block (:func:`agents.sb3.policy_metadata`), None if it
        runs alone.
    """
    from agents import POLICIES_DIR
    from agents.safety_filter import FilterConfig
    from agents.sb3 import policy_metadata
    from millenv.tasks import TASKS, check_task_id
    check_task_id(task_id, learning=True)
    t = TASKS[task_id]
    spec = policy_metadata(POLICIES_DIR / f"{t.policy}.zip")["raw"].get("filter")
    cases = CaseConfig(drives=(t.drive,), suite="realistic" if t.physics == "realistic" else "standard",
                       seeds=tuple(suite_seeds), length_mm=length_mm, baselines=tuple(baselines),
                       mismatch=mismatch or {})
    return cases, (FilterConfig.from_dict(spec) if spec else None)


@dataclass(frozen=True)
class _Evaluation:
    """One ``eval.compare`` folder of the benchmark: a task's baselines, or one run's model."""

    folder: Path
    models: tuple[str, ...]
    cases: CaseConfig
    safety_filter: FilterConfig | None


def _suite_folder(out: Path, task_id: str, cases: CaseConfig) -> Path:
    """``out/evals/<task>/<suite>-<digest of the suite's settings>``: another length, seed set or
    mismatch gets its own folders, so neither evaluates the other away."""
    key = json.dumps({"suite": cases.suite, "scenarios": list(cases.scenarios), "seeds": list(cases.seeds),
                      "length_mm": cases.length_mm, "mismatch": cases.mismatch_text, "drives": list(cases.drives)},
                     sort_keys=True)
    return out / "evals" / task_id.split("/")[-1] / f"{cases.suite}-{hashlib.sha1(key.encode()).hexdigest()[:10]}"


def _file_digest(path: Path) -> str:
    from millenv.io import file_digest
    return file_digest(path)[:12]


def _model_name(run: TrainedRun) -> str:
    """The run's policy name in its compare rows (``PPO-s0``; ``+filter`` behind the filter)."""
    return f"{run.label}-s{run.seed}"


_CHECKPOINT = re.compile(r"rl_model_(\d+)_steps\.zip")


def checkpoints(run: TrainedRun) -> list[tuple[int, Path]]:
    """The run's intermediate models, ``[(steps, path)]`` sorted by steps: ``python -m train``'s
    ``rl_model_<steps>_steps.zip`` in the run folder, before its budget (the final model, at
    ``num_timesteps``, is the curve's last point)."""
    found = []
    for p in run.run_dir.glob("rl_model_*_steps.zip"):
        m = _CHECKPOINT.fullmatch(p.name)
        if m and 0 < int(m.group(1)) < min(run.n_timesteps, run.num_timesteps):
            found.append((int(m.group(1)), p))
    return sorted(found)


def curve_model_name(run: TrainedRun, steps: int) -> str:
    """A checkpoint's policy name in its compare rows (``PPO-s0-50000``)."""
    return f"{_model_name(run)}-{steps}"


def _plan(cells: Mapping[tuple[str, str], list[TrainedRun]], out: Path, suite_seeds: Sequence[int],
          length_mm: float, mismatch: Mapping[str, float], curves: bool = False) -> tuple[list[_Evaluation], dict]:
    """The evaluations of every task with runs (baselines first: the longest; with ``curves``,
    every run's checkpoints alone last) and, per task, ``{"baselines": folder, "runs": {(algo,
    seed): folder}, "curves": {(algo, seed): {steps: folder}}, "filter": FilterConfig | None}``."""
    from millenv.tasks import TASKS
    evals, where, later = [], {}, []
    for task in dict.fromkeys(t for _, t in cells):
        cases, flt = task_cases(task, suite_seeds, length_mm, mismatch, baselines=REFERENCES)
        base = _suite_folder(out, task, cases)
        evals.append(_Evaluation(base / "baselines", (), cases, None))
        where[task] = {"baselines": base / "baselines", "runs": {}, "curves": {}, "filter": flt}
        model_cases = task_cases(task, suite_seeds, length_mm, mismatch)[0]
        for (algo, t), rs in cells.items():
            if t != task:
                continue
            for r in rs:
                folder = base / f"{algo}_seed{r.seed}_{_file_digest(r.model)}"
                spec = f"{_model_name(r)}={r.model.resolve()}@{TASKS[task].drive}"
                evals.append(_Evaluation(folder, (spec,), model_cases, flt))
                where[task]["runs"][(algo, r.seed)] = folder
                if not curves:
                    continue
                points = where[task]["curves"].setdefault((algo, r.seed), {})
                for steps, ck in checkpoints(r):
                    folder = base / "curves" / f"{algo}_seed{r.seed}_{steps}_{_file_digest(ck)}"
                    spec = f"{curve_model_name(r, steps)}={ck.resolve()}@{TASKS[task].drive}"
                    later.append(_Evaluation(folder, (spec,), model_cases, None))
                    points[steps] = folder
    return evals + later, where


def _evaluate(ev: _Evaluation, oracle_cache: str, command: str | None) -> str:
    """Run (or resume) one evaluation folder; returns the folder (a picklable worker task)."""
    from .runner import run_compare
    run_compare(ev.folder, list(ev.models), cases=ev.cases, safety_filter=ev.safety_filter,
                run=RunConfig(workers=1, resume=True, oracle_cache=oracle_cache, plots=False, progress=False,
                              command=command))
    return str(ev.folder)


def _run_evaluations(evals: list[_Evaluation], oracle_cache: Path, workers: int, command: str | None) -> None:
    """Every evaluation, serially or in ``workers`` processes (one folder each at a time)."""
    t0 = time.time()
    n = len(evals)

    def done(i: int, folder: str) -> None:
        print(f"[{i}/{n}] {folder} ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    if workers == 1 or n <= 1:
        for i, ev in enumerate(evals, 1):
            done(i, _evaluate(ev, str(oracle_cache), command))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    # spawn: torch and numba threads do not survive a fork (as eval.workers' process pool)
    with ProcessPoolExecutor(max_workers=min(workers, n), mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(_evaluate, ev, str(oracle_cache), command) for ev in evals]
        for i, fut in enumerate(as_completed(futures), 1):
            done(i, fut.result())


