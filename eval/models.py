"""The policies of :mod:`eval.compare`: the learned models (:class:`ModelSpec`, :func:`parse_model`)
and the baselines each case is run with (:func:`_make_baselines`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from millenv.envs.config import flatten, override
from millenv.validation import check_number

from .suites import DRIVES

__all__ = ["BASELINES", "EXTRA_BASELINES", "FILTER_BASELINES", "learning_interface", "MPC_STATE_SOURCES", "TWIN_MPC_MARGIN", "ModelSpec", "parse_model",
           "adaptive_feed_pi"]

BASELINES = ("Oracle", "FixedFeed", "AdaptiveFeedPI", "GreedyTwin")
#: the baselines that ``oracle_plant="true"`` also plans on the plant's truth, as
#: ``<name>@true`` rows (:attr:`eval.config.CaseConfig.true_plant_references`)
TRUE_PLANT_REFERENCES, TRUE_PLANT_SUFFIX = ("Oracle", "FixedFeed"), "@true"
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
#: "FilterMPC" is the run's own ``--filter`` settings (sensor-only states, gear sets and link encoders
#: included) around a constant request for the largest action, in the interface of the drive's
#: learning task of the case's physics (:func:`learning_interface`): the twin as the controller, with
#: nothing learnt, beside the models behind the same filter.
EXTRA_BASELINES = ("FeedMin", "TwinMPC", "ModelMPC", "MeasuredMPC", "FilterMPC")
#: the baselines that need the run's filter settings
FILTER_BASELINES = ("FilterMPC",)
#: the MPC baselines -> the state their predictions start from (PredictiveSafetyFilter's state_source)
MPC_STATE_SOURCES = {"TwinMPC": "plant", "ModelMPC": "model", "MeasuredMPC": "measured"}
#: TwinMPC's margin (fraction of delta_ADM; assumed: the --filter margin the tables use)
TWIN_MPC_MARGIN = 0.98


@dataclass
class ModelSpec:
    """A learned policy to evaluate: display name, path, the drives it applies to, and the
    interface it was trained with (``env_overrides``: settings by name, :func:`_trained_interface`)."""

    name: str
    path: Path
    drives: tuple[str, ...]
    env_overrides: dict = field(default_factory=dict)


def _trained_interface(meta: dict) -> dict:
    """The interface settings a model was trained with, from its :func:`agents.sb3.policy_metadata`.

    Parameters
    ----------
    meta : dict
        The model's metadata (``env``, ``env_kwargs``).

    Returns
    -------
    dict
        ``{setting: value}`` by name (``action_mode``, ``preview_points``...: env overrides for
        :func:`millenv.envs.config.override`): the action and observation configs its env id
        registers (an interface or realistic-task id), updated by its recorded ``env_kwargs``.
        The passes run on the drive's plain id (:data:`eval.suites.ENV_IDS`), so the trained
        id's registered interface must be carried over.
    """
    from agents.sb3 import registered_interface
    from millenv.envs.config import INTERFACE_CONFIGS, NOT_INTERFACE, flatten, merge
    kw = merge(registered_interface(meta.get("env")), meta.get("env_kwargs") or {})
    interface = flatten({k: kw[k] for k in INTERFACE_CONFIGS if k in kw})
    return {k: v for k, v in interface.items() if k not in NOT_INTERFACE}


def learning_interface(drive: str, physics: str | None) -> dict:
    """The interface settings (by name) of the current learning task of ``drive`` on the
    ``physics`` preset (default "paper"), or ``{}`` (the env's default interface) where there is
    none: the interface ``FilterMPC`` runs in, the one the models of that task are filtered in."""
    from millenv.tasks import TASKS, learning_ids
    physics = physics or "paper"
    for tid in learning_ids():
        t = TASKS[tid]
        if t.drive == drive and t.physics == physics:
            return _trained_interface({"env": tid})
    return {}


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


def adaptive_feed_pi(drive: str, kw: dict, wp: dict, env: Any, ref_scale: float = 1.0) -> tuple[Any, dict]:
    """The case's AdaptiveFeedPI and the env overrides it acts in (settings by name, for
    :func:`millenv.envs.config.override`).

    Under the realistic preset its load signal is the spindle power, a real AFC's, with the
    reference of calibration cuts at the workpiece's largest depth; otherwise the force, with
    the default reference.  ``ref_scale`` scales the reference (:mod:`eval.afc_match`)."""
    from agents import AdaptiveFeedPI, model_env
    ref_scale = check_number("ref_scale", ref_scale, 0.05, 20.0)
    if kw.get("physics") == "realistic":
        sensors = {"observation_mode": "sensors", "force_sensor": False}
        spec_env = model_env(override(kw, **sensors), "flat")
        make = lambda ref: AdaptiveFeedPI(spec_env, ref, env_kwargs=override(kw, **sensors),     # noqa: E731
                                          signal="spindle_power", ref_depth_mm=float(np.max(wp["depth_mm"])))
        overrides = sensors
    else:
        spec_env = None
        length = flatten(kw)["length_mm"]
        make = lambda ref: AdaptiveFeedPI(env, ref, env_kwargs=override({"drive": drive}, length_mm=length))  # noqa: E731
        overrides = {}
    afc = make(None)
    if ref_scale != 1.0:
        afc = make(afc.force_ref_configured * ref_scale)
    if spec_env is not None:
        spec_env.close()
    return afc, overrides


def _make_baselines(drive: str, kw: dict, wp: dict, which: Sequence[str], fixed_start: str,
                    cache_dir: Path | None, env: Any, seed: int = 0,
                    safety_filter: Any = None) -> list[tuple[str, Any, dict]]:
    """The baselines of one case, ``(name, policy, env overrides)`` (the overrides are settings by
    name, for :func:`millenv.envs.config.override`).  The Oracle and the best fixed feed are
    planned for the pass as it will run, its seed included (which draws the realistic preset's
    sensor noise): upper references in hindsight.  ``safety_filter`` (a FilterConfig) is the
    run's filter, which :data:`FILTER_BASELINES` need (:func:`eval.runner.run_compare` refuses a
    run that names them without one)."""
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
        elif b == "FilterMPC":
            from agents import GreedyTwin
            out.append(("FilterMPC", _PerEnv(lambda e, _c=safety_filter: GreedyTwin(e, _c, name="FilterMPC")),
                        learning_interface(drive, kw.get("physics"))))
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


_POLICIES: dict[str, Any] = {}


def _policy(spec: Any) -> Any:
    """The loaded policy of a model spec (once per process)."""
    from agents import load_policy
    name, path = (spec.name, str(spec.path)) if isinstance(spec, ModelSpec) else (spec[0], spec[1])
    if path not in _POLICIES:
        _POLICIES[path] = load_policy(path, name=name)
    return _POLICIES[path]
