"""The task catalogue: every registered id, what it is for, and which to use.

:data:`TASKS` maps each registered id (current ones first, then the retired ones) to a
:class:`Task`.  ``python -m millenv.tasks`` prints it as the Markdown table of the README::

    >>> import millenv
    >>> [t.id for t in millenv.TASKS.values() if t.learning]      # doctest: +NORMALIZE_WHITESPACE
    ['millenv/RoboticMilling-Traditional-MRR-v2', 'millenv/RoboticMilling-Traditional-Realistic-v2',
     'millenv/RoboticMilling-DualMotor-Realistic-v1']

A *learning task* is an id whose registered kwargs are the whole interface its shipped policy was
trained and evaluated on; ``agents.load_policy(task_id)`` loads that policy.  The physical
numbers of a record (delta_ADM, the feed range) are the env's own, read from the same defaults
the env applies.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

from .envs import ENV_IDS, LEARNING_TASKS, RETIRED_IDS
from .envs.config import INTERFACE_CONFIGS, config_from
from .envs.milling_feed import PRESET_DEFAULTS

__all__ = ["Task", "TASKS", "current_ids", "learning_ids", "check_task_id", "markdown_table", "main"]

#: the shipped policy of each learning task: a file stem in ``agents/policies/``
SHIPPED_POLICIES = {
    "millenv/RoboticMilling-Traditional-MRR-v2": "Traditional-MRR-v2",
    "millenv/RoboticMilling-Traditional-Realistic-v2": "Traditional-Realistic-v2",
    "millenv/RoboticMilling-DualMotor-Realistic-v1": "DualMotor-Realistic-v1",
}

#: one line of what each current id is for
PURPOSES = {
    "millenv/RoboticMilling-v0": "the generic entry point: pass `drive=` and any env kwarg",
    "millenv/RoboticMilling-Traditional-v0": "the paper's traditional manipulator: the fixed-feed reproduction",
    "millenv/RoboticMilling-DualMotor-v0": (
        "the paper's dual-motor manipulator; not a learning task: the best fixed feed (mostly S_max) removes "
        "0.987 of the Oracle's MRR and more than it on 5 of 6 scenarios (flat 1.5 mm: 540 against 515 "
        "mm^3/s; docs/results/dualmotor-v0-fixed-feed.md)"),
    "millenv/RoboticMilling-Traditional-MRR-v2": (
        "learn the feed on the paper's plant, with the full deviation and force observed"),
    "millenv/RoboticMilling-Traditional-Realistic-v2": (
        "sensor-only feed control on a realistic traditional cell (resolvers, currents, spindle power)"),
    "millenv/RoboticMilling-DualMotor-Realistic-v1": (
        "sensor-only feed control on a realistic dual-motor cell (link encoders, currents, spindle power)"),
}


@dataclass(frozen=True)
class Task:
    """One registered id.

    Attributes
    ----------
    id : str
        The Gymnasium id.
    status : {"current", "retired"}
    replacement : str or None
        A retired id's replacement (making the retired id raises ``DeprecatedEnv`` naming it).
    drive : {"traditional", "dual"} or None
        None where ``drive`` is a kwarg (the generic id).
    physics : {"paper", "realistic"} or None
    observation : str or None
        The observation mode (``"privileged"``: delta_T and the force observed; ``"sensors"``:
        what a cell measures).
    admissible_deviation_um : float or None
        delta_ADM (um).
    depth_range_mm : tuple of float or None
        The radial depths of the task's work (mm): the random stock's range (learning tasks),
        or the paper's grid of nominal depths.
    feed_range_mm_s : tuple of float or None
        S_min, S_max (mm/s).
    kwargs : mapping
        The registered kwargs, with the interface configs (``action``, ``observation``: what
        the policy observes and how it acts) filled in at the env's defaults.
    max_episode_steps : int or None
    policy : str or None
        The shipped policy's file stem in ``agents/policies/`` (``agents.load_policy(id)``).
    purpose : str
        One line of what the id is for (why it was retired, for a retired one).
    """

    id: str
    status: str
    replacement: str | None
    drive: str | None
    physics: str | None
    observation: str | None
    admissible_deviation_um: float | None
    depth_range_mm: tuple[float, float] | None
    feed_range_mm_s: tuple[float, float] | None
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None
    policy: str | None = None
    purpose: str = ""

    @property
    def learning(self) -> bool:
        """A current id whose kwargs are a shipped policy's interface."""
        return self.status == "current" and self.id in LEARNING_TASKS


def _current(env_id: str, kwargs: Mapping[str, Any], max_steps: int) -> Task:
    drive, physics = kwargs.get("drive"), kwargs.get("physics", "paper")
    a, o, t = (config_from(k, kwargs.get(k)) for k in ("action", "observation", "task"))
    preset = PRESET_DEFAULTS.get((physics, drive)) if drive else None
    feeds = None
    if drive:
        feeds = (float(a.feed_min_mm_s if a.feed_min_mm_s is not None else preset["feed"][0]),
                 float(a.feed_max_mm_s if a.feed_max_mm_s is not None else preset["feed"][1]))
    adm = t.admissible_deviation_um if t.admissible_deviation_um is not None else (
        preset["admissible_um"] if preset else None)
    # the paper's grid of nominal depths (0.5-1.5 mm) where a task draws no random stock of its own
    depths = tuple(float(v) for v in t.depth_range_mm) if t.depth_range_mm is not None else (0.5, 1.5)
    full = {**kwargs, **{k: config_from(k, kwargs.get(k)).to_dict() for k in INTERFACE_CONFIGS}}
    return Task(id=env_id, status="current", replacement=None, drive=drive, physics=physics,
                observation=o.mode, admissible_deviation_um=None if adm is None else float(adm),
                depth_range_mm=depths, feed_range_mm_s=feeds, kwargs=MappingProxyType(full),
                max_episode_steps=max_steps, policy=SHIPPED_POLICIES.get(env_id),
                purpose=PURPOSES[env_id])


def _build() -> Mapping[str, Task]:
    tasks = {k: _current(k, kw, n) for k, (kw, n) in ENV_IDS.items()}
    for k, (repl, why) in RETIRED_IDS.items():
        tasks[k] = Task(id=k, status="retired", replacement=repl, drive=None, physics=None, observation=None,
                        admissible_deviation_um=None, depth_range_mm=None, feed_range_mm_s=None,
                        purpose=why)
    return MappingProxyType(tasks)


#: registered id -> :class:`Task`, current ids first (in registration order), then the retired ones
TASKS: Mapping[str, Task] = _build()


def current_ids() -> list[str]:
    """The current ids, in catalogue order."""
    return [k for k, t in TASKS.items() if t.status == "current"]


def learning_ids() -> list[str]:
    """The learning tasks' ids, in catalogue order."""
    return [k for k, t in TASKS.items() if t.learning]


def check_task_id(task_id: Any, *, learning: bool = False) -> Task:
    """The :class:`Task` of a current id; a ValueError that lists the current ids (or the learning
    ones, with ``learning=True``) for an unknown or retired one."""
    allowed = learning_ids() if learning else current_ids()
    kind = "learning task" if learning else "task"
    if isinstance(task_id, str) and task_id in TASKS and TASKS[task_id].status == "retired":
        raise ValueError(f"task_id {task_id!r} is retired: use {TASKS[task_id].replacement!r} "
                         f"(current {kind}s: {allowed})")
    if not isinstance(task_id, str) or task_id not in allowed:
        raise ValueError(f"task_id must be a current {kind} id, one of {allowed}; got {task_id!r}")
    return TASKS[task_id]


def _range(r: tuple[float, float] | None, fmt: str = "{:g}") -> str:
    return "" if r is None else f"{fmt.format(r[0])}–{fmt.format(r[1])}"


def markdown_table() -> str:
    """The catalogue as a Markdown table (what ``python -m millenv.tasks`` prints)."""
    rows = ["| id | status | drive | physics | observation | δ_ADM (µm) | depths (mm) | feeds (mm/s) "
            "| shipped policy | what it is for |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for t in TASKS.values():
        if t.status == "retired":
            rows.append(f"| `{t.id}` | retired: use `{t.replacement}` | | | | | | | | {t.purpose} |")
            continue
        rows.append(f"| `{t.id}` | {'learning task' if t.learning else 'current'} | {t.drive or '`drive=`'} "
                    f"| {t.physics} | {t.observation} "
                    f"| {'' if t.admissible_deviation_um is None else f'{t.admissible_deviation_um:g}'} "
                    f"| {_range(t.depth_range_mm)} | {_range(t.feed_range_mm_s, '{:.4g}')} "
                    f"| {'`' + t.policy + '`' if t.policy else ''} | {t.purpose} |")
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m millenv.tasks``: print the catalogue (``--ids``: the current ids only)."""
    ap = argparse.ArgumentParser(prog="python -m millenv.tasks", description="Print millenv's task catalogue.")
    ap.add_argument("--ids", action="store_true", help="print the current ids, one per line")
    a = ap.parse_args(argv)
    print("\n".join(current_ids()) if a.ids else markdown_table(), end="\n" if a.ids else "")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
