"""Gymnasium environments (thin adapters over millenv.sim).

Registered ids (``import millenv`` registers them):

* ``millenv/RoboticMilling-v0``: :class:`~millenv.envs.milling_feed.MillingFeedEnv`, pass
  ``drive="traditional" | "dual"`` (default traditional);
* ``millenv/RoboticMilling-Traditional-v0``: the traditional single-motor drives;
* ``millenv/RoboticMilling-DualMotor-v0``: the precision dual-motor drives;
* interface ids, whose defaults *are* a trained policy's interface (what it observes and how
  it acts, :data:`~millenv.envs.milling_feed.INTERFACE_KWARGS`), so that tools which cannot
  carry env kwargs everywhere (RL Zoo builds its evaluation env without the YAML's
  ``env_kwargs``), and plain SB3 code, get the right spaces from the id alone:

  - ``millenv/RoboticMilling-Traditional-MRR-v0``: traditional drive, ``action_mode="mrr"``,
    ``max_feed_change=0.04``, ``preview_points=10`` (the shipped ``ppo_traditional`` policy);
  - ``millenv/RoboticMilling-Traditional-MRR-v1``: MRR-v0 with the depth feed-forward that
    holds the nominal steady deviation (``mrr_feedforward="iso_deviation"``), a feed-forward
    rise of at most 25 % per interval (``mrr_max_feed_rise=1.25``) and the feed set for the
    deepest cut over the next interval's reachable travel plus 0.1 mm
    (``mrr_lookahead_mm=0.1``) instead of 0.9 mm ahead;
  - ``millenv/RoboticMilling-DualMotor-Relative-v0``: dual drive, ``action_mode="relative"``,
    ``max_feed_change=0.05`` (the dual-drive recipe of ``train/hyperparams``).

* realistic tasks (:data:`REALISTIC_TASKS`): ``physics="realistic"`` with
  ``observation_mode="sensors"`` (no delta_T, no force), the feed range of the cutter (minimum
  chip thickness to chip-load limit), and a depth range and delta_ADM per drive where the feed
  governs the deviation, every random workpiece feasible at S_min:

  - ``millenv/RoboticMilling-Traditional-Realistic-v1``: radial depths 3-3.4 mm, delta_ADM 500 um
    (v0, still registered: 2-3 mm, 400 um, where the column's load reverses inside the feed
    range, see :data:`REALISTIC_TASKS`);
  - ``millenv/RoboticMilling-DualMotor-Realistic-v0``: radial depths 3-4 mm, delta_ADM 50 um.

  On each task's realistic suite (``python -m eval.compare --suite realistic --seeds 0 1 2
  --baselines Oracle FixedFeed``; 18 passes traditional, 15 dual) the Oracle never exceeds
  delta_ADM, and the best fixed feed removes 0.515 (traditional v1), 0.379 (dual) and 0.404
  (traditional v0) of its mean MRR.

  :data:`REALISTIC_TASK_IDS` names the current realistic task of each drive.

``max_episode_steps`` lets the default 200 mm pass finish at the slowest feed of the default
range with 25 % margin (traditional: 0.5 mm/s, 400 s = 8000 steps of 50 ms; dual: 1 mm/s).

The ids resolve without ``import millenv`` in the calling process as ``"millenv:<id>"``
(Gymnasium imports the module before the lookup), e.g. in spawn or forkserver workers::

    gymnasium.make("millenv:millenv/RoboticMilling-Traditional-v0")

(Gymnasium >= 1.0 no longer loads ``gymnasium.envs`` entry points, so a bare id needs the
import; an ``EnvSpec``, e.g. ``gymnasium.spec(id)`` pickled to a worker, also works, since its
entry point imports millenv.)

The entry point, :func:`make_milling_env`, accepts ``params`` as a preset name or a dict of
overrides as well as a :class:`~millenv.params.MillingParams`, so that ``env.spec`` survives
``EnvSpec.to_json`` / ``from_json`` (see :func:`resolve_params`).
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Mapping

from .milling_feed import INTERFACE_KWARGS, MillingFeedEnv

__all__ = ["ENV_IDS", "INTERFACE_IDS", "REALISTIC_TASKS", "REALISTIC_TASK_IDS", "realistic_task", "ENTRY_POINT", "register_envs", "make_milling_env", "resolve_params",
           "interface_env_id", "spawn_safe_id"]

ENTRY_POINT = "millenv.envs:make_milling_env"

#: interface ids -> their kwargs (see the module docstring)
INTERFACE_IDS = {
    "millenv/RoboticMilling-Traditional-MRR-v0": {"drive": "traditional", "action_mode": "mrr",
                                                  "max_feed_change": 0.04, "preview_points": 10},
    "millenv/RoboticMilling-DualMotor-Relative-v0": {"drive": "dual", "action_mode": "relative",
                                                     "max_feed_change": 0.05},
    # v1's feed-forward settings are assumed: picked by hand, not swept, from traces of the v0
    # policy on held-out passes (agents/policies/README.md): a rise of at most 25 % per interval
    # (dimensionless factor) and 0.1 mm beyond the next interval's reachable travel
    "millenv/RoboticMilling-Traditional-MRR-v1": {"drive": "traditional", "action_mode": "mrr",
                                                  "max_feed_change": 0.04, "preview_points": 10,
                                                  "mrr_feedforward": "iso_deviation", "mrr_max_feed_rise": 1.25,
                                                  "mrr_lookahead_mm": 0.1},
}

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
REALISTIC_COMMON = {"physics": "realistic", "observation_mode": "sensors", "force_sensor": False,
                    "feed_min_mm_s": _S_MIN, "feed_max_mm_s": _S_MAX, "action_mode": "mrr",
                    "max_feed_change": 0.1, "preview_points": 10, "workpiece": "random",
                    "check_feasibility": True}
#: realistic task ids -> kwargs.  Radial depths where the feed governs delta_T: in up-milling the
#: tangential chip force's normal component grows with f_z and, past about a third of the
#: cutter's diameter, outweighs the radial edge force (measured, traditional drive, 60 mm
#: passes, `python -m eval.authority`: h = 3 mm, S = 2.3 -> 33 mm/s: peak 319 -> 1472 um; at h = 1 mm only
#: 413 -> 380 um).
#:
#: Traditional v1 moves v0's depths (2-3 mm, delta_ADM 400 um) to where the mean F_Y keeps its
#: sign at every feed of the range.  The column is a vertical axis: gravity does not preload its
#: gear, only F_Y does, and in v0's range F_Y reverses inside the feed range (2.5 mm: -37 N at
#: S_min, +26 N at 8 mm/s), so that the column crosses its backlash gap (2 x 0.49 arcmin, 250 um
#: of tool travel at 0.885 m reach) and floats in it.  No motor-side sensor sees the link state
#: there: the nominal twin's next-interval peak |delta_T| is off by 35.7 % rms where
#: |F_Y| < 10 N against 3.5 % where F_Y > 60 N (v0, with every drive-side state).  From 3 mm
#: F_Y > 49 N at every feed, and the model-propagated twin's error is 4.4 % rms against 13.1 %
#: on v0 (``python -m eval.predictability --task-id ... --by-force``).  A process engineer
#: preloads a backlash axis the same way, by the choice of the cut.  At 3.4 mm the deviation at
#: S_min is 471 um and at 3.0 mm 500 um is reached near 9.5 mm/s, where the spindle draws 1.95
#: of its 2 kW.
REALISTIC_TASKS = {
    "millenv/RoboticMilling-Traditional-Realistic-v0": {
        **REALISTIC_COMMON, "drive": "traditional", "depth_mm": 2.5, "depth_range_mm": (2.0, 3.0),
        "admissible_deviation_um": 400.0},
    "millenv/RoboticMilling-Traditional-Realistic-v1": {
        **REALISTIC_COMMON, "drive": "traditional", "depth_mm": 3.2, "depth_range_mm": (3.0, 3.4),
        "admissible_deviation_um": 500.0},
    "millenv/RoboticMilling-DualMotor-Realistic-v0": {
        **REALISTIC_COMMON, "drive": "dual", "depth_mm": 3.5, "depth_range_mm": (3.0, 4.0),
        "admissible_deviation_um": 50.0},
}
#: drive -> its current realistic task id (the suites of eval.compare and eval.predictability)
REALISTIC_TASK_IDS = {"traditional": "millenv/RoboticMilling-Traditional-Realistic-v1",
                      "dual": "millenv/RoboticMilling-DualMotor-Realistic-v0"}


def realistic_task(drive: str, task_id: str | None = None) -> dict:
    """The kwargs of the realistic task ``task_id`` of ``drive`` (default: the drive's current
    one, :data:`REALISTIC_TASK_IDS`); a ValueError for an unknown drive or id, or an id of the
    other drive."""
    from millenv.validation import check_choice
    check_choice("drive", drive, tuple(REALISTIC_TASK_IDS))
    if task_id is None:
        return REALISTIC_TASKS[REALISTIC_TASK_IDS[drive]]
    task = REALISTIC_TASKS[check_choice("task_id", task_id, tuple(REALISTIC_TASKS))]
    if task["drive"] != drive:
        raise ValueError(f"task_id {task_id!r} is a {task['drive']} drive task, not {drive!r}")
    return task

#: id -> (registered kwargs, max_episode_steps)
ENV_IDS = {
    "millenv/RoboticMilling-v0": ({}, 10_000),
    "millenv/RoboticMilling-Traditional-v0": ({"drive": "traditional"}, 10_000),
    "millenv/RoboticMilling-DualMotor-v0": ({"drive": "dual"}, 5_000),
    "millenv/RoboticMilling-Traditional-MRR-v0": (INTERFACE_IDS["millenv/RoboticMilling-Traditional-MRR-v0"],
                                                  10_000),
    "millenv/RoboticMilling-DualMotor-Relative-v0": (INTERFACE_IDS["millenv/RoboticMilling-DualMotor-Relative-v0"],
                                                     5_000),
    "millenv/RoboticMilling-Traditional-MRR-v1": (INTERFACE_IDS["millenv/RoboticMilling-Traditional-MRR-v1"],
                                                  10_000),
    # a 200 mm pass at S_min (85.7 s, 1714 steps of 50 ms) with 25 % margin
    **{k: (v, 2_200) for k, v in REALISTIC_TASKS.items()},
}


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
    if params is None or isinstance(params, P.MillingParams):
        return params
    if isinstance(params, str):
        return P.preset(params)
    if isinstance(params, Mapping):
        top = {f.name for f in dataclasses.fields(P.MillingParams)}
        if set(params) == top:                       # a whole tree (EnvSpec.to_json of an object)
            name = params["name"] if params["name"] in P.PRESETS else physics
            return P.validate(_rebuild(P.preset(name), params, ""))
        changes = dict(params)
        base = changes.pop("preset", physics)
        return P.replace(P.preset(base), changes) if changes else P.preset(base)
    raise ValueError(f"params must be None, a preset name {list(P.PRESETS)}, a mapping of dotted-path overrides "
                     f"or a millenv.params.MillingParams, got {type(params).__name__}")


def make_milling_env(**kwargs: Any) -> MillingFeedEnv:
    """Gymnasium entry point of the millenv ids: :class:`MillingFeedEnv` with ``params`` given as
    anything :func:`resolve_params` accepts (so the kwargs, and ``env.spec``, can be plain JSON).

    A preset name in ``params`` (directly or as ``"preset"``) also sets ``physics``, unless
    ``physics`` is given and differs (``ValueError``).
    """
    from ..params import MillingParams
    params = kwargs.get("params")
    if params is not None and not isinstance(params, MillingParams):
        name = params if isinstance(params, str) else (params.get("preset") if isinstance(params, Mapping) else None)
        if name is not None:
            if "physics" in kwargs and kwargs["physics"] != name:
                raise ValueError(f"physics must be {name!r} (the preset params names) or left out, "
                                 f"got {kwargs['physics']!r}")
            kwargs["physics"] = name
        kwargs["params"] = resolve_params(params, kwargs.get("physics", "paper"))
    return MillingFeedEnv(**kwargs)


# gymnasium.make reads the creator's metadata for its render-mode checks
make_milling_env.metadata = MillingFeedEnv.metadata  # type: ignore[attr-defined]


def _filled(kwargs: Mapping) -> dict:
    """``kwargs``' drive and interface kwargs with the env's defaults filled in."""
    sig = inspect.signature(MillingFeedEnv.__init__).parameters
    keys = ("drive", *INTERFACE_KWARGS)
    return {k: kwargs.get(k, sig[k].default) for k in keys}


def interface_env_id(kwargs: Mapping) -> str | None:
    """The registered interface id whose defaults equal ``kwargs``' drive and interface kwargs
    (unspecified ones at the env's defaults), or None.

    >>> interface_env_id({"drive": "traditional", "action_mode": "mrr", "max_feed_change": 0.04,
    ...                   "preview_points": 10, "w_mrr": 40.0})
    'millenv/RoboticMilling-Traditional-MRR-v0'
    """
    want = _filled(kwargs)
    for env_id, kw in INTERFACE_IDS.items():
        if _filled(kw) == want:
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
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs=dict(kwargs),
                           max_episode_steps=max_steps)
