"""RL Baselines3 Zoo compatibility: where the hyperparameter files keep what, and the run-folder
files RL Zoo's tools read.

Hyperparameter files (``train/hyperparams/{algo}.yml``)
--------------------------------------------------------
``python -m rl_zoo3.train --algo ppo --env ID --gym-packages millenv -conf train/hyperparams/ppo.yml``
and ``python -m train --algo ppo --env ID`` read the same file.  RL Zoo passes every key of the
entry ``ID`` that it does not consume itself (:data:`ZOO_KEYS`) to the algorithm's constructor,
and it builds its evaluation env from ``--eval-env-kwargs`` only, never from the entry's
``env_kwargs`` (nor does ``rl_zoo3.enjoy`` use them when the run was started with
``--env-kwargs``).  Hence:

* **An entry keyed by an env id holds RL Zoo's keys only** (:func:`zoo_unknown_keys` checks).
* **The policy's interface is part of the env id.**  The interface kwargs (action mode,
  feed-change limit, depth preview...: what the policy observes and how it acts) change the
  spaces or their meaning; given as YAML ``env_kwargs`` they reach RL Zoo's training env but
  not its evaluation env, which then fails on the observation shape (or, for the action mode,
  silently evaluates another controller).  An env wrapper cannot supply them either (the spaces
  are fixed when the env is built).  So ``millenv`` registers *interface ids* whose defaults
  are the interface (``millenv/RoboticMilling-Traditional-MRR-v2`` is the shipped PPO policy's,
  :data:`millenv.envs.INTERFACE_IDS`), and the entries of those ids carry only kwargs that
  change no space (the reward weights).  Every RL Zoo tool (training, evaluation,
  ``rl_zoo3.enjoy``) and plain ``gymnasium.make`` then builds the same interface from the id.
* **What only python -m train reads lives in the top-level section** :data:`PROJECT_SECTION`
  (``train:``), keyed by env id like the entries: the evaluation workpieces
  (``eval_env_wrapper``), ``eval_episodes``, ``eval_env_kwargs``, ``vec_env``, and, for the
  plain ids (``millenv/RoboticMilling-Traditional-v0``...), the interface as ``env_kwargs``.
  RL Zoo looks up only the entry of its ``--env`` (or ``default``), so it never sees this
  section; :func:`train.cli.load_hyperparams` merges it into the entry (``env_kwargs``
  dict-merged).  ``python -m train --algo ppo --env millenv/RoboticMilling-Traditional-v0`` thus
  still trains the shipped recipe, while RL Zoo trains the plain id with the env's default
  interface (and the recipe's other settings); give RL Zoo the interface id for the shipped
  recipe.

The alternative, one interface id per entry and no interface kwargs anywhere, would change
the training command of the shipped policy and the id recorded in its metadata; keeping the
plain ids' interface in the project section keeps both.

Run folders
-----------
A run of ``python -m train`` is ``{log_folder}/{algo}/{env_slug}_{exp_id}/`` (RL Zoo's naming),
and RL Zoo's tools read ``{run}/{env_slug}/config.yml``, ``args.yml`` (its ``env_kwargs``
replace the config's) and ``vecnormalize.pkl``.  :func:`write_zoo_params` writes those (next to
the project's own ``{run}/config.yml``, ``args.yml`` and ``vecnormalize.pkl``, which the
project's readers use), so ``python -m rl_zoo3.enjoy --algo ppo --env ID -f LOG_FOLDER
--gym-packages millenv`` replays a run with its interface and normalisation.
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Any, Mapping

import yaml

from millenv.io import atomic_write_text

from .common import env_slug, plain

__all__ = ["PROJECT_SECTION", "PROJECT_KEYS", "ZOO_KEYS", "zoo_unknown_keys", "zoo_params_dir",
           "write_zoo_params", "merge_project_section"]

#: the top-level YAML key of the settings only python -m train reads
PROJECT_SECTION = "train"
#: keys of an entry that only python -m train knows (they belong in :data:`PROJECT_SECTION`)
PROJECT_KEYS = ("eval_env_wrapper", "eval_episodes", "eval_env_kwargs", "vec_env")
#: keys RL Zoo's ExperimentManager consumes itself (the rest go to the algorithm's constructor)
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "env_wrapper", "vec_env_wrapper",
            "frame_stack", "callback", "monitor_kwargs", "noise_type", "noise_std")


def zoo_unknown_keys(entry: Mapping[str, Any], algo_cls: type) -> list[str]:
    """Keys of a hyperparameter entry that RL Zoo would pass to ``algo_cls`` but that its
    constructor does not take (RL Zoo then fails with ``TypeError: unexpected keyword``)."""
    params = inspect.signature(algo_cls.__init__).parameters
    return sorted(k for k in entry if k not in ZOO_KEYS and k not in params)


def merge_project_section(entry: Mapping[str, Any], extra: Mapping[str, Any] | None) -> dict:
    """``entry`` with the project section's settings for the same env id: ``env_kwargs`` are
    merged config by config (:func:`millenv.envs.config.merge`: the section's keys win), every
    other key of the section replaces the entry's."""
    hp = dict(entry)
    for k, v in (extra or {}).items():
        if k == "env_kwargs":
            from millenv.envs.config import merge      # config by config: the section's keys win
            hp["env_kwargs"] = merge(dict(hp.get("env_kwargs") or {}), dict(v or {}))
        else:
            hp[k] = v
    return hp


def zoo_params_dir(run_dir: str | os.PathLike, env_id: str) -> Path:
    """``{run}/{env_slug}``: where RL Zoo keeps a run's config.yml, args.yml and vecnormalize.pkl."""
    return Path(run_dir) / env_slug(env_id)


def write_zoo_params(run_dir: str | os.PathLike, env_id: str, config: Mapping[str, Any], args: Mapping[str, Any],
                     command: str) -> Path:
    """Write ``{run}/{env_slug}/config.yml`` (the resolved hyperparameters), ``args.yml`` (the
    arguments, with ``env_kwargs`` / ``eval_env_kwargs`` the kwargs in effect, as
    ``rl_zoo3.enjoy`` uses them) and ``command.txt``; returns the directory."""
    d = zoo_params_dir(run_dir, env_id)
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_text(d / "config.yml", yaml.safe_dump(plain(dict(config)), sort_keys=True))
    atomic_write_text(d / "args.yml", yaml.safe_dump(plain(dict(args)), sort_keys=True))
    atomic_write_text(d / "command.txt", command + "\n")
    return d
