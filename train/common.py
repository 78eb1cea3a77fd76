"""Helpers shared by the modules of :mod:`train` (the bottom of its import graph).

This module imports no other module of :mod:`train`, so every one of them (:mod:`train.cli`,
:mod:`train.zoo`, :mod:`train.export`, :mod:`train.distill`, :mod:`train.sweep`) can import it
without making an import cycle.  :mod:`train.cli` re-exports :func:`env_slug` (its historical
home, which ``from train.cli import env_slug`` keeps working for).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from millenv.io import atomic_write_text

__all__ = ["env_slug", "plain", "dump_yaml"]


def env_slug(env_id: str) -> str:
    """File-system name of an env id (``millenv/RoboticMilling-v0`` -> ``millenv-RoboticMilling-v0``).

    Parameters
    ----------
    env_id : str
        A Gymnasium env id, possibly namespaced (``namespace/Name-vN``).

    Returns
    -------
    str
        ``env_id`` with every character outside ``[A-Za-z0-9_.-]`` replaced by ``-`` (RL Zoo's
        naming of run folders and of ``{run}/{env_slug}/``).
    """
    return re.sub(r"[^A-Za-z0-9_.-]", "-", env_id)


def plain(obj: Any) -> Any:
    """YAML/JSON-safe copy (numpy scalars, tuples, callables -> plain values / repr).

    Parameters
    ----------
    obj : Any
        A value to record: nested dicts, lists and tuples of numbers, strings, numpy scalars or
        arrays, or anything else.

    Returns
    -------
    Any
        Dicts with ``str`` keys, lists (for tuples and arrays), Python scalars for numpy ones,
        ``None``/``bool``/``int``/``float``/``str`` unchanged, and ``repr(obj)`` for the rest.
    """
    import numpy as np
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return repr(obj)


def dump_yaml(path: Path, obj: Any) -> None:
    """Write :func:`plain` of ``obj`` to ``path`` as YAML (sorted keys), atomically.

    Parameters
    ----------
    path : pathlib.Path
        The file to write (replaced whole: readers never see a partial file).
    obj : Any
        The value to record (made YAML-safe by :func:`plain`).
    """
    atomic_write_text(path, yaml.safe_dump(plain(obj), sort_keys=True))
