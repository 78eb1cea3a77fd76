"""Internal helpers: build the "model" env the baselines plan with, and hash workpieces."""

from __future__ import annotations

import hashlib
import json
from typing import Any, Mapping

import numpy as np

__all__ = ["model_env", "workpiece_key", "kwargs_key", "workpiece_dict"]

#: env kwargs that only shape the reward or rendering: irrelevant to the physics a baseline plans with
_REWARD_ONLY = ("w_mrr", "w_time", "w_violation", "w_excess", "w_overload", "render_mode")


def workpiece_dict(workpiece: Any) -> Any:
    """A workpiece spec as the env takes it (strings unchanged; Workpiece -> dict of lists)."""
    if isinstance(workpiece, str) or workpiece is None:
        return workpiece
    if isinstance(workpiece, Mapping):
        return {"x_mm": np.asarray(workpiece["x_mm"], float), "depth_mm": np.asarray(workpiece["depth_mm"], float)}
    if hasattr(workpiece, "x_mm") and hasattr(workpiece, "depth_mm"):
        return {"x_mm": np.asarray(workpiece.x_mm, float), "depth_mm": np.asarray(workpiece.depth_mm, float)}
    raise ValueError(f"workpiece must be a name, a dict with x_mm/depth_mm or a Workpiece, got {workpiece!r}")


def workpiece_key(workpiece: Any) -> str:
    """Stable hash of a workpiece spec."""
    wp = workpiece_dict(workpiece)
    if wp is None or isinstance(wp, str):
        return str(wp)
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(wp["x_mm"], np.float64).tobytes())
    h.update(np.ascontiguousarray(wp["depth_mm"], np.float64).tobytes())
    return h.hexdigest()


def kwargs_key(env_kwargs: Mapping) -> str:
    """Stable key of env kwargs (without the workpiece and the reward-only settings): the JSON
    of their flat view (:func:`millenv.envs.config.flatten`), so a key does not depend on how
    the settings were grouped."""
    from millenv.envs.config import flatten
    kw = {k: v for k, v in flatten(env_kwargs).items() if k not in ("workpiece", *_REWARD_ONLY)}
    return json.dumps(kw, sort_keys=True, default=repr)


def model_env(env_kwargs: Mapping | None, workpiece: Any = None):
    """A bare :class:`~millenv.envs.milling_feed.MillingFeedEnv` (no wrappers, no time limit)
    with ``env_kwargs`` and, if given, ``workpiece``: the model the baselines plan with."""
    from millenv.envs.config import override
    from millenv.envs.milling_feed import MillingFeedEnv
    kw = {k: v for k, v in dict(env_kwargs or {}).items() if k != "render_mode"}
    if "domain_randomization" in kw and kw["domain_randomization"]:
        raise ValueError("the baselines plan with the nominal model: domain_randomization must be off")
    if workpiece is not None:
        kw = override(kw, workpiece=workpiece_dict(workpiece))
    return MillingFeedEnv(**kw)
