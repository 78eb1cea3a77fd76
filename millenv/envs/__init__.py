"""Gymnasium environments (thin adapters over millenv.sim).

``import millenv`` registers the ids below.  :data:`millenv.TASKS` (:mod:`millenv.tasks`) is the
catalogue that says what each is for, and ``python -m millenv.tasks`` prints it.

Current ids:

* ``millenv/RoboticMilling-v0``: :class:`~millenv.envs.milling_feed.MillingFeedEnv` on the paper
  preset, ``drive="traditional" | "dual"`` as a kwarg (default traditional): the generic entry;
* ``millenv/RoboticMilling-Traditional-v0`` and ``millenv/RoboticMilling-DualMotor-v0``: the
  paper's two manipulators (the fixed-feed reproduction's envs);
* the learning tasks (:data:`LEARNING_TASKS`), each id carrying the whole interface its shipped
  policy was trained and evaluated on (action mapping, observation, feed range, reward
  weights), so that a bare ``gymnasium.make(id)`` is that env:

  - ``millenv/RoboticMilling-Traditional-MRR-v2``: paper preset, traditional drive, the
    removal-rate action with the iso-deviation depth feed-forward, a hold on feed-forward
    changes and a ZV input shaper;
  - ``millenv/RoboticMilling-Traditional-Realistic-v2`` and
    ``millenv/RoboticMilling-DualMotor-Realistic-v1``: the realistic preset with what a cell
    measures (``observation_mode="sensors"``), the cutter's feed range, random stock in a depth
    range where the feed governs delta_T and S_min holds every cost component at 0.

Retired ids (:data:`RETIRED_IDS`) stay registered so that making one raises a
``gymnasium.error.DeprecatedEnv`` naming its replacement (Gymnasium's rule: a change of
dynamics, observation or interface is a new version).

``max_episode_steps`` lets the default 200 mm pass finish at the slowest feed of the default
range with 25 % margin (traditional: 0.5 mm/s, 400 s = 8000 steps of 50 ms; dual: 1 mm/s).

The ids resolve without ``import millenv`` in the calling process as ``"millenv:<id>"``
(Gymnasium imports the module before the lookup), e.g. in spawn or forkserver workers::

    gymnasium.make("millenv:millenv/RoboticMilling-Traditional-v0")

The entry point, :func:`make_milling_env`, accepts ``params`` as a preset name or a dict of
overrides as well as a :class:`~millenv.params.MillingParams`, so that ``env.spec`` survives
``EnvSpec.to_json`` / ``from_json`` (see :func:`resolve_params`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from .config import interface_of, merge, nest
from .milling_feed import MillingFeedEnv

__all__ = ["ENV_IDS", "INTERFACE_IDS", "LEARNING_TASKS", "RETIRED_IDS", "RETIRED_KWARGS", "MRR_TASK", "SHIPPED_REWARD", "REALISTIC_TASKS", "REALISTIC_TASK_IDS",
           "realistic_task", "ENTRY_POINT", "RETIRED_ENTRY_POINT", "IdEntryPoint", "register_envs", "make_milling_env",
           "make_retired_env", "resolve_params", "interface_env_id", "spawn_safe_id"]

ENTRY_POINT = "millenv.envs:make_milling_env"
RETIRED_ENTRY_POINT = "millenv.envs:make_retired_env"

#: the reward weights of the shipped recipes (dimensionless): one fully violating interval weighs
#: as much as 40 intervals of full removal, and 1 % above delta_ADM costs 0.05 per interval (on the
#: realistic tasks the policy asks for removal and the safety filter trims the request)
SHIPPED_REWARD = {"w_mrr": 40.0, "w_violation": 1.0, "w_excess": 5.0}


def _realistic_feed_range() -> tuple[float, float]:
    from ..params import preset
    from ..sim.cutting import feed_range_mm_s
    lo, hi = feed_range_mm_s(preset("realistic"))
    return round(lo, 3), round(hi, 3)


_S_MIN, _S_MAX = _realistic_feed_range()
#: kwargs shared by the realistic tasks: the realistic preset (quantised noisy sensors, current
#: loop, saturation, cutter compliance, Altintas' mechanistic forces), the feeds at which the
#: cutter forms a chip (minimum chip thickness 0.35 x 8 um edge radius = 2.8 um/tooth:
#: 2.333 mm/s) up to its chip-load limit (0.04 mm/tooth: 33.333 mm/s), what a cell measures
#: (``observation_mode="sensors"``, no wrist force sensor: set ``force_sensor=True`` for that
#: option), the removal-rate interface over the CAM stock model's depth preview, random stock in
#: the task's depth range, feasible by construction of the range and checked at every reset
REALISTIC_COMMON = {"physics": "realistic",
                    "action": {"mode": "mrr", "feed_min_mm_s": _S_MIN, "feed_max_mm_s": _S_MAX,
                               "max_feed_change": 0.1},
                    "observation": {"mode": "sensors", "force_sensor": False, "preview_points": 10},
                    "reward": dict(SHIPPED_REWARD),
                    "task": {"workpiece": "random", "check_feasibility": True}}
#: realistic task ids -> kwargs.  Radial depths where the feed governs delta_T: in up-milling the
#: tangential chip force's normal component grows with f_z and, past about a third of the
#: cutter's diameter, outweighs the radial edge force (traditional drive, 60 mm passes,
#: ``python -m eval.authority``: h = 3 mm, S = 2.3 -> 33 mm/s: peak 319 -> 1472 um; at h = 1 mm
#: only 413 -> 380 um).  The traditional task's depths keep the mean F_Y of one sign at every
#: feed (from 3 mm F_Y > 49 N), so the column, a vertical axis that gravity does not preload,
#: stays on one flank of its backlash (docs/tasks.md).  At 3.4 mm the deviation at S_min is
#: 471 um, and at 3.0 mm 500 um is reached near 9.5 mm/s.
REALISTIC_TASKS = {
    "millenv/RoboticMilling-Traditional-Realistic-v2": merge(REALISTIC_COMMON, {
        "drive": "traditional",
        "task": {"depth_mm": 3.2, "depth_range_mm": (3.0, 3.4), "admissible_deviation_um": 500.0}}),
    "millenv/RoboticMilling-DualMotor-Realistic-v1": merge(REALISTIC_COMMON, {
        "drive": "dual",
        "task": {"depth_mm": 3.5, "depth_range_mm": (3.0, 4.0), "admissible_deviation_um": 50.0}}),
}
#: drive -> its current realistic task id (the suites of eval.compare and eval.predictability)
REALISTIC_TASK_IDS = {"traditional": "millenv/RoboticMilling-Traditional-Realistic-v2",
                      "dual": "millenv/RoboticMilling-DualMotor-Realistic-v1"}

#: the paper-preset learning task: the removal-rate action (the feed follows the nominal depth
#: ahead; the policy scales it, at most 4 % per 50 ms interval, over 10 mm of depth preview), the
#: depth feed-forward that holds the nominal steady deviation, a rise of at most 25 % per interval
#: and the feed set for the deepest cut over the next interval's reach plus 0.1 mm (assumed: from
#: traces of earlier policies), the action held for one interval after a feed-forward change of
#: over 5 %, and a zero-vibration shaper on the structure's first mode (74.3 ms, damping 0.057:
#: the feed no longer rings it), on the depths of the training families
MRR_TASK = {"drive": "traditional",
            "action": {"mode": "mrr", "max_feed_change": 0.04, "mrr_feedforward": "iso_deviation",
                       "mrr_max_feed_rise": 1.25, "mrr_lookahead_mm": 0.1, "mrr_hold_on_change": 0.05,
                       "mrr_hold_settle_intervals": 1, "feed_zv_period_s": 0.0743, "feed_zv_damping": 0.057},
            "observation": {"preview_points": 10},
            "reward": dict(SHIPPED_REWARD),
            "task": {"depth_range_mm": (0.15, 1.6)}}

#: learning task ids -> kwargs (each the complete interface of the task's shipped policy)
LEARNING_TASKS = {"millenv/RoboticMilling-Traditional-MRR-v2": MRR_TASK, **REALISTIC_TASKS}
#: interface ids -> their kwargs: the ids whose registered kwargs are a policy's interface, so that
#: tools which cannot carry env kwargs everywhere (RL Zoo builds its evaluation env without the
#: YAML's ``env_kwargs``) get the right spaces from the id alone (train/zoo.py)
INTERFACE_IDS = dict(LEARNING_TASKS)

#: retired id -> (its replacement, what changed).  Making a retired id raises DeprecatedEnv.
RETIRED_IDS = {
    "millenv/RoboticMilling-Traditional-MRR-v0": (
        "millenv/RoboticMilling-Traditional-MRR-v2",
        "v2 adds the iso-deviation feed-forward, the rise limit, the hold and the ZV shaper"),
    "millenv/RoboticMilling-Traditional-MRR-v1": (
        "millenv/RoboticMilling-Traditional-MRR-v2",
        "v2 adds the hold on feed-forward changes and the ZV shaper its shipped policy uses"),
    "millenv/RoboticMilling-DualMotor-Relative-v0": (
        "millenv/RoboticMilling-DualMotor-v0",
        "the paper-preset dual drive is no learning task; pass action={'mode': 'relative', "
        "'max_feed_change': 0.05} for the old interface"),
    "millenv/RoboticMilling-Traditional-Realistic-v0": (
        "millenv/RoboticMilling-Traditional-Realistic-v2",
        "v1 moved the depths to 3-3.4 mm (the column's load keeps its sign); v2 the cutter's "
        "overload limit to its fatigue strength and the feasibility probe to every cost"),
    "millenv/RoboticMilling-Traditional-Realistic-v1": (
        "millenv/RoboticMilling-Traditional-Realistic-v2",
        "v2: the cutter's overload limit at its fatigue strength (700 N instead of 571 N, which "
        "the force at S_min exceeded) and the feasibility probe over every cost component"),
    "millenv/RoboticMilling-DualMotor-Realistic-v0": (
        "millenv/RoboticMilling-DualMotor-Realistic-v1",
        "v1: the cutter's overload limit at its fatigue strength (700 N instead of 571 N, which "
        "the force at S_min exceeded) and the feasibility probe over every cost component"),
}


_REALISTIC_V0 = {"physics": "realistic", "observation_mode": "sensors", "force_sensor": False,
                 "feed_min_mm_s": _S_MIN, "feed_max_mm_s": _S_MAX, "action_mode": "mrr", "max_feed_change": 0.1,
                 "preview_points": 10, "workpiece": "random", "check_feasibility": True}
#: retired id -> the kwargs it registered (millenv 0.2's flat form, converted by
#: :func:`~millenv.envs.config.nest`): ``gymnasium.make("millenv/RoboticMilling-v0", **kwargs)``
#: rebuilds its env on today's physics (the realistic ones with today's cutter limit), to
#: reproduce an old result or to study why a task moved (docs/tasks.md)
RETIRED_KWARGS = {k: nest(v) for k, v in {
    "millenv/RoboticMilling-Traditional-MRR-v0": {"drive": "traditional", "action_mode": "mrr",
                                                  "max_feed_change": 0.04, "preview_points": 10},
    "millenv/RoboticMilling-Traditional-MRR-v1": {"drive": "traditional", "action_mode": "mrr",
                                                  "max_feed_change": 0.04, "preview_points": 10,
                                                  "mrr_feedforward": "iso_deviation", "mrr_max_feed_rise": 1.25,
                                                  "mrr_lookahead_mm": 0.1},
    "millenv/RoboticMilling-DualMotor-Relative-v0": {"drive": "dual", "action_mode": "relative",
                                                     "max_feed_change": 0.05},
    "millenv/RoboticMilling-Traditional-Realistic-v0": {
        **_REALISTIC_V0, "drive": "traditional", "depth_mm": 2.5, "depth_range_mm": (2.0, 3.0),
        "admissible_deviation_um": 400.0},
    "millenv/RoboticMilling-Traditional-Realistic-v1": {
        **_REALISTIC_V0, "drive": "traditional", "depth_mm": 3.2, "depth_range_mm": (3.0, 3.4),
        "admissible_deviation_um": 500.0},
    "millenv/RoboticMilling-DualMotor-Realistic-v0": {
        **_REALISTIC_V0, "drive": "dual", "depth_mm": 3.5, "depth_range_mm": (3.0, 4.0),
        "admissible_deviation_um": 50.0},
}.items()}
assert set(RETIRED_KWARGS) == set(RETIRED_IDS)


def realistic_task(drive: str, task_id: str | None = None) -> dict:
    """The kwargs of the realistic task ``task_id`` of ``drive`` (default: the drive's current
    one, :data:`REALISTIC_TASK_IDS`); a ValueError for an unknown drive or id, or an id of the
    other drive."""
    from millenv.validation import check_choice
    check_choice("drive", drive, tuple(REALISTIC_TASK_IDS))
    if task_id is None:
        return REALISTIC_TASKS[REALISTIC_TASK_IDS[drive]]
    if task_id in RETIRED_IDS:
        raise ValueError(f"task_id {task_id!r} is retired: use {RETIRED_IDS[task_id][0]!r}")
    task = REALISTIC_TASKS[check_choice("task_id", task_id, tuple(REALISTIC_TASKS))]
    if task["drive"] != drive:
        raise ValueError(f"task_id {task_id!r} is a {task['drive']} drive task, not {drive!r}")
    return task

#: id -> (registered kwargs, max_episode_steps) of the current ids
ENV_IDS = {
    "millenv/RoboticMilling-v0": ({}, 10_000),
    "millenv/RoboticMilling-Traditional-v0": ({"drive": "traditional"}, 10_000),
    "millenv/RoboticMilling-DualMotor-v0": ({"drive": "dual"}, 5_000),
    "millenv/RoboticMilling-Traditional-MRR-v2": (MRR_TASK, 10_000),
    # a 200 mm pass at S_min (85.7 s, 1714 steps of 50 ms) with 25 % margin
    **{k: (v, 2_200) for k, v in REALISTIC_TASKS.items()},
}


def make_retired_env(*, retired_id: str, **_: Any) -> None:
    """Entry point of a retired id: raises ``gymnasium.error.DeprecatedEnv`` naming its
    replacement (:data:`RETIRED_IDS`)."""
    from gymnasium.error import DeprecatedEnv
    replacement, why = RETIRED_IDS[retired_id]
    raise DeprecatedEnv(f"{retired_id} is retired: use {replacement} ({why}).  "
                        f"`python -m millenv.tasks` lists the current ids; "
                        f"millenv.envs.RETIRED_KWARGS[{retired_id!r}] rebuilds the old env through "
                        f"millenv/RoboticMilling-v0.")


def _rebuild(template: Any, tree: Mapping, path: str) -> Any:
    """``template`` (a frozen parameter dataclass) with the values of ``tree``, a nested mapping as
    ``dataclasses.asdict`` writes it (and JSON gives it back: tuples as lists).  The template
    supplies the node classes (``asdict`` drops them, e.g. the column's ``ColumnDualParams``)
    and any value the tree leaves out."""
    names = [f.name for f in dataclasses.fields(template) if f.init]
    unknown = sorted(set(tree) - set(names))
    if unknown:
        raise ValueError(f"params: unknown field(s) {unknown} at {path or 'the top level'} of "
                         f"{type(template).__name__} (fields: {names})")
    kw = {}
    for name, v in tree.items():
        t, sub = getattr(template, name), f"{path}{name}"
        if dataclasses.is_dataclass(t) and isinstance(v, Mapping):
            kw[name] = _rebuild(t, v, sub + ".")
        elif isinstance(t, tuple) and isinstance(v, (list, tuple)):
            if len(v) != len(t):
                raise ValueError(f"params: {sub} must have {len(t)} items, got {len(v)}")
            kw[name] = tuple(_rebuild(ti, vi, f"{sub}.{i}.") if dataclasses.is_dataclass(ti) and isinstance(vi, Mapping)
                             else vi for i, (ti, vi) in enumerate(zip(t, v)))
        else:
            kw[name] = v
    return dataclasses.replace(template, **kw)


def resolve_params(params: Any, physics: str = "paper"):
    """The :class:`~millenv.params.MillingParams` that ``params`` describes.

    Parameters
    ----------
    params : None, str, mapping or MillingParams
        ``None``: none (the env uses ``preset(physics)``); a preset name (``"paper"``,
        ``"realistic"``); a mapping of dotted-path overrides applied to a preset, the preset
        given by the optional key ``"preset"`` (default ``physics``), e.g.
        ``{"preset": "realistic", "joints.*.gear.backlash_rad": 0.0}``; the full tree of a
        MillingParams as ``dataclasses.asdict`` writes it (what ``EnvSpec.to_json`` stores for
        a MillingParams object); or a MillingParams itself.
    physics : str
        The preset that overrides apply to when the mapping has no ``"preset"``.

    Returns
    -------
    MillingParams or None

    Raises
    ------
    ValueError
        For any other type, an unknown preset, path or field, or a value outside its bounds.
    """
    from .. import params as P
    from ..validation import is_choice
    if params is None or isinstance(params, P.MillingParams):
        return params
    if isinstance(params, str):
        return P.preset(_preset_name("params", params))
    if isinstance(params, Mapping):
        top = {f.name for f in dataclasses.fields(P.MillingParams)}
        if set(params) == top:                       # a whole tree (EnvSpec.to_json of an object)
            name = params["name"] if is_choice(params["name"], P.PRESETS) else physics
            return P.validate(_rebuild(P.preset(name), params, ""))
        changes = dict(params)
        base = _preset_name("params['preset']", changes.pop("preset")) if "preset" in changes else physics
        try:
            return P.replace(P.preset(base), changes) if changes else P.preset(base)
        except ValueError as e:                      # name the argument the paths came in
            raise ValueError(f"params: {e}") from None
    raise ValueError(f"params must be None, a preset name {list(P.PRESETS)}, a mapping of dotted-path overrides "
                     f"or a millenv.params.MillingParams, got {type(params).__name__}")


def _preset_name(where: str, name: Any) -> str:
    """``name`` if it is a preset's name, else a ValueError saying that ``where`` is not one and
    listing the presets (and the other forms ``params`` may take)."""
    from .. import params as P
    from ..validation import check_choice, shown
    try:
        return check_choice(where, name, P.PRESETS)
    except ValueError:
        raise ValueError(f"{where} {shown(name)} is not a preset: the presets are {list(P.PRESETS)} (params may "
                         f"also be a mapping of dotted-path overrides or a millenv.params.MillingParams)") from None


def make_milling_env(**kwargs: Any) -> MillingFeedEnv:
    """Gymnasium entry point of the millenv ids: :class:`MillingFeedEnv` with ``params`` given as
    anything :func:`resolve_params` accepts (so the kwargs, and ``env.spec``, can be plain JSON).

    A preset name in ``params`` (directly or as ``"preset"``) also sets ``physics``, unless
    ``physics`` is given and differs (``ValueError``).
    """
    from ..params import MillingParams
    from ..validation import is_choice, shown
    params = kwargs.get("params")
    if params is not None and not isinstance(params, MillingParams):
        # the preset params names, if any: checked first (a name that is no preset is the error,
        # not the physics that differs from it)
        name = (_preset_name("params", params) if isinstance(params, str) else
                _preset_name("params['preset']", params["preset"])
                if isinstance(params, Mapping) and "preset" in params else None)
        if name is not None:
            if "physics" in kwargs and not is_choice(kwargs["physics"], (name,)):
                raise ValueError(f"physics must be {name!r} (the preset params names) or left out, "
                                 f"got {shown(kwargs['physics'])}")
            kwargs["physics"] = name
        kwargs["params"] = resolve_params(params, kwargs.get("physics", "paper"))
    return MillingFeedEnv(**kwargs)


# gymnasium.make reads the creator's metadata for its render-mode checks
make_milling_env.metadata = MillingFeedEnv.metadata  # type: ignore[attr-defined]
make_retired_env.metadata = MillingFeedEnv.metadata  # type: ignore[attr-defined]


class IdEntryPoint:
    """The entry point of one current id: ``gymnasium.make``'s kwargs merged config by config
    over the id's registered ones (:func:`~millenv.envs.config.merge`), then
    :func:`make_milling_env`.  ``gymnasium.make`` replaces a registered kwarg whole, so without
    this ``task={"workpiece": "flat"}`` given to a realistic task would silently drop its depth
    range and delta_ADM."""

    metadata = MillingFeedEnv.metadata

    def __init__(self, env_id: str):
        self.env_id = env_id

    def __call__(self, **kwargs: Any) -> MillingFeedEnv:
        return make_milling_env(**merge(ENV_IDS[self.env_id][0], kwargs))

    def __repr__(self) -> str:
        return f"IdEntryPoint({self.env_id!r})"


def _entry_name(env_id: str) -> str:
    """The module attribute that holds ``env_id``'s entry point (a string entry point keeps
    ``EnvSpec.to_json`` working)."""
    return "make_" + env_id.split("/", 1)[1].replace("-", "_")


for _id in ENV_IDS:
    globals()[_entry_name(_id)] = IdEntryPoint(_id)


def interface_env_id(kwargs: Mapping) -> str | None:
    """The registered interface id whose kwargs give the same interface as ``kwargs``
    (:func:`~millenv.envs.config.interface_of`: drive, action and observation, defaults filled
    in), or None.

    >>> from millenv.envs import MRR_TASK
    >>> interface_env_id({**MRR_TASK, "reward": {"w_mrr": 1.0}})
    'millenv/RoboticMilling-Traditional-MRR-v2'
    """
    want = interface_of(kwargs)
    for env_id, kw in INTERFACE_IDS.items():
        if interface_of(kw) == want:
            return env_id
    return None


def spawn_safe_id(env_id: str) -> str:
    """``"millenv:" + env_id`` for a millenv id (resolvable in a process that never imported
    millenv); other ids unchanged."""
    return f"millenv:{env_id}" if env_id.startswith("millenv/") else env_id


def register_envs() -> None:
    """Register millenv's environments with Gymnasium (idempotent)."""
    import gymnasium

    for env_id, (kwargs, max_steps) in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"millenv.envs:{_entry_name(env_id)}", kwargs=dict(kwargs),
                               max_episode_steps=max_steps)
    for env_id in RETIRED_IDS:
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=RETIRED_ENTRY_POINT, kwargs={"retired_id": env_id})
