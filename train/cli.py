"""Train PPO or SAC on a millenv environment, in the shape of RL Baselines3 Zoo.

Example
-------
::

    python -m train --algo ppo --env millenv/RoboticMilling-Traditional-v0 -n 2000000 --seed 0 \\
        -tb logs/tb -f logs --eval-freq 100000 --save-freq 100000
    python -m train --algo ppo --env millenv/RoboticMilling-Traditional-v0 -f logs --resume

Layout of a run ``{f}/{algo}/{env_slug}_{exp_id}/`` (RL Zoo's): ``{env_slug}.zip`` (final model),
``vecnormalize.pkl`` (if ``normalize``), ``best_model.zip`` (EvalCallback),
``checkpoints/rl_model_{N}_steps.zip`` (+ ``rl_model_vecnormalize_{N}_steps.pkl``,
``rl_model_replay_buffer_{N}_steps.pkl`` for off-policy algorithms; the model and statistics
also appear as hard links in the run folder, where ``rl_zoo3.enjoy --load-checkpoint N`` and
``--load-last-checkpoint`` look), ``evaluations.npz``,
``config.yml`` (the resolved hyperparameters), ``args.yml`` (the command-line arguments),
``run.json`` (command, wall times, timesteps, versions), and ``{env_slug}/config.yml``,
``{env_slug}/args.yml`` (with the env kwargs in effect), ``{env_slug}/vecnormalize.pkl`` and
``{env_slug}/command.txt``: the files where RL Zoo's tools look, so ``python -m rl_zoo3.enjoy
--algo ppo --env ID -f {f} --gym-packages millenv`` replays a run (:mod:`train.zoo`).

The hyperparameter files are RL Zoo's format and RL Zoo reads them as they are; the settings
only this CLI knows live in their ``train:`` section (:mod:`train.zoo` explains the layout).

``python -m train.export RUN_DIR --out agents/policies/NAME`` ships a run's model (small zip,
VecNormalize statistics, JSON metadata with the training command and wall time).

``--resume`` continues the latest run of the algo/env that has a checkpoint (or ``--exp-id N``)
from its newest intact checkpoint (model with its ``num_timesteps`` and optimiser state,
VecNormalize statistics, replay buffer) up to ``n_timesteps`` in total, logging into the same
TensorBoard run.

Every input is checked before anything starts (no run folder is made for a bad one): the
command-line numbers (:func:`check_cli_args`), the algorithm's hyperparameters
(:func:`check_hyperparams`, which ``python -m train.sweep`` applies to every grid point too) and
the env kwargs against the env's signature (:func:`check_env_kwargs`).
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import os
import platform
import re
import shlex
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable

import yaml

from millenv.io import atomic_write_text
from millenv.validation import check_choice, check_int, check_number

from .common import dump_yaml, env_slug, plain
from .zoo import PROJECT_SECTION, merge_project_section, write_zoo_params, zoo_params_dir

__all__ = ["main", "parse_args", "dotted_kwargs", "load_hyperparams", "env_slug", "ALGOS", "check_cli_args", "check_hyperparams",
           "check_env_kwargs", "env_kwarg_names", "resolve_hyperparams", "check_config"]

ALGOS = ("ppo", "sac", "ppo_lag")
#: vector env classes of make_venv (SB3's)
VEC_ENVS = ("dummy", "subproc")
HYPERPARAMS_DIR = Path(__file__).with_name("hyperparams")
#: keys of the YAML entry that are not constructor arguments of the algorithm
_META_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "env_wrapper",
              "eval_env_wrapper", "vec_env", "eval_episodes", "eval_env_kwargs")
#: RL Zoo keys this CLI does not implement (refused by name rather than passed to the algorithm)
_ZOO_ONLY_KEYS = ("frame_stack", "vec_env_wrapper", "callback", "monitor_kwargs", "noise_type", "noise_std")
#: upper end of the counts (steps, envs, epochs, episodes, ids): what a C int holds
_MAX_COUNT = 2**31 - 1


# ---------------------------------------------------------------------------------- parsing
def dotted_kwargs(pairs: Any) -> dict[str, Any]:
    """``--env-kwargs`` pairs as env kwargs: ``task.length_mm:2`` sets one key of a config
    (``{"task": {"length_mm": 2}}``); ``task:{length_mm: 2}`` and plain kwargs pass as they are."""
    out: dict[str, Any] = {}
    for k, v in (pairs.items() if isinstance(pairs, dict) else pairs):
        if isinstance(k, str) and "." in k:
            cfg, field = k.split(".", 1)
            if not isinstance(out.get(cfg, {}), dict):
                raise ValueError(f"--env-kwargs: {k} sets a key of {cfg}, which is also given whole")
            out.setdefault(cfg, {})[field] = v
        else:
            out[k] = v
    return out


def parse_kv(s: str) -> tuple[str, Any]:
    if ":" not in s:
        raise argparse.ArgumentTypeError(f"expected key:value, got {s!r}")
    k, v = s.split(":", 1)
    if not k:
        raise argparse.ArgumentTypeError(f"empty key in {s!r}")
    return k, yaml.safe_load(v) if v != "" else ""


def _positive_int(s: str) -> int:
    try:
        v = int(float(s))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v <= 0 or v != float(s):
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", required=True, choices=ALGOS, help="RL algorithm")
    p.add_argument("--env", default="millenv/RoboticMilling-Traditional-v0", help="Gymnasium env id")
    p.add_argument("--env-kwargs", type=parse_kv, nargs="+", default=[], metavar="K:V",
                   help="env kwargs overriding the YAML's, a config's keys merged into it (values parsed as "
                        "YAML: task.depth_mm:1.0 'action:{mode: mrr}' drive:dual)")
    p.add_argument("-params", "--hyperparams", type=parse_kv, nargs="+", default=[], metavar="K:V",
                   help="hyperparameters overriding the YAML's (e.g. learning_rate:1e-4 n_envs:2); with "
                        "--resume they override the run's saved config for the continued part")
    p.add_argument("-yaml", "-conf", "--yaml-file", "--conf-file", dest="yaml_file", default=None,
                   help="hyperparameter YAML (default train/hyperparams/{algo}.yml); -conf as in RL Zoo")
    p.add_argument("--gym-packages", nargs="+", default=[], metavar="MODULE",
                   help="modules to import before making the env (RL Zoo's flag; millenv registers its ids)")
    p.add_argument("--eval-env-kwargs", type=parse_kv, nargs="+", default=[], metavar="K:V",
                   help="kwargs of the evaluation env (default: the training env's)")
    p.add_argument("--vec-env", choices=VEC_ENVS, default=None,
                   help="vector env class (default: the YAML's vec_env, else dummy)")
    p.add_argument("-n", "--n-timesteps", type=_positive_int, default=None,
                   help="total timesteps (overrides n_timesteps; with --resume: the new total)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard log dir ('' = none)")
    p.add_argument("--eval-freq", type=int, default=100_000,
                   help="evaluate every N timesteps (<= 0: no evaluation)")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="episodes per evaluation, >= 1 (default: the YAML's eval_episodes, else 4; "
                        "--eval-freq 0 turns evaluation off)")
    p.add_argument("--save-freq", type=int, default=100_000,
                   help="checkpoint every N timesteps (<= 0: only at the end)")
    p.add_argument("-f", "--log-folder", default="logs")
    p.add_argument("--exp-id", type=int, default=None,
                   help="run id, >= 0: the run to resume (default or 0: the latest with a checkpoint, as "
                        "RL Zoo's 0); for a new run the id to create (default or 0: the next free one)")
    p.add_argument("--resume", action="store_true", help="continue the latest run from its last checkpoint")
    p.add_argument("--n-threads", type=int, default=1, help="torch CPU threads (default 1: the env needs a core)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", type=int, default=0)
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    if args.n_threads < 1:
        raise SystemExit("error: --n-threads must be >= 1")
    return args


# ---------------------------------------------------------------------------------- hyperparams
def _eval_expr(v: Any) -> Any:
    """RL Zoo writes ``policy_kwargs: "dict(net_arch=[64, 64])"``; accept those strings."""
    if isinstance(v, str) and re.match(r"^\s*dict\(", v):
        import torch.nn as nn
        return eval(v, {"__builtins__": {}}, {"dict": dict, "nn": nn, "True": True, "False": False})  # noqa: S307
    return v


def load_hyperparams(algo: str, env_id: str, yaml_file: str | os.PathLike | None = None) -> dict:
    """The YAML entry for ``env_id`` (falling back to ``default``) merged with the file's
    ``train:`` section for the same id (:func:`train.zoo.merge_project_section`: the settings
    RL Zoo does not read), with ``dict(...)`` strings evaluated.

    Raises ``ValueError`` if neither the entry nor ``default`` exists.  Files without a
    ``train:`` section (project keys inside the entries) are read as they are.
    """
    path = Path(yaml_file) if yaml_file else HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"hyperparameter file not found: {path}")
    with open(path, encoding="utf-8") as f:
        table = yaml.safe_load(f) or {}
    if not isinstance(table, dict):
        raise ValueError(f"{path}: expected a mapping of env ids to hyperparameters, got {type(table).__name__}")
    project = table.pop(PROJECT_SECTION, None) or {}
    if not isinstance(project, dict) or not all(isinstance(v, dict) for v in project.values()):
        raise ValueError(f"{path}: the {PROJECT_SECTION!r} section must map env ids to mappings of settings")
    key = env_id if env_id in table else "default" if "default" in table else None
    if key is None:
        raise ValueError(f"no hyperparameters for {env_id!r} (nor 'default') in {path}; "
                         f"entries: {sorted(table)}")
    hp = merge_project_section(table[key], project.get(env_id, project.get("default")))
    return {k: _eval_expr(v) for k, v in hp.items()}


def _schedule(v: Any) -> Any:
    """``"lin_3e-4"`` -> linear schedule from 3e-4 to 0 (RL Zoo's convention)."""
    if isinstance(v, str) and v.startswith("lin_"):
        v0 = float(v[4:])

        def f(progress_remaining: float) -> float:
            return progress_remaining * v0
        return f
    return float(v) if isinstance(v, str) else v


def _resolve_normalize(v: Any) -> dict | None:
    if v in (None, False):
        return None
    if v is True:
        return {}
    if isinstance(v, dict):
        return dict(v)
    raise ValueError(f"normalize must be a bool or dict(...), got {v!r}")


def _resolve_wrappers(spec: Any) -> list[tuple[Callable, dict]]:
    """``env_wrapper``: a dotted name, a {name: kwargs} mapping or a list of those."""
    import importlib
    if spec is None:
        return []
    items = spec if isinstance(spec, list) else [spec]
    out = []
    for it in items:
        if isinstance(it, str):
            name, kw = it, {}
        elif isinstance(it, dict) and len(it) == 1:
            name, kw = next(iter(it.items()))
            kw = dict(kw or {})
        else:
            raise ValueError(f"env_wrapper entries must be 'module.Class' or {{'module.Class': kwargs}}, got {it!r}")
        mod, _, cls = name.rpartition(".")
        if not mod:
            raise ValueError(f"env_wrapper {name!r} must be a dotted 'module.Class' name")
        out.append((getattr(importlib.import_module(mod), cls), kw))
    return out


# ---------------------------------------------------------------------------------- checks
def check_cli_args(*, exp_id: int | None = None, eval_episodes: int | None = None) -> None:
    """Refuse command-line numbers no run can use.

    Parameters
    ----------
    exp_id : int, optional
        ``--exp-id``: >= 0 (0, as in RL Zoo, is the default: the latest run for ``--resume``,
        the next free id for a new run); a negative id would make a folder ``..._-1`` that
        ``--resume`` never finds.
    eval_episodes : int, optional
        ``--eval-episodes``: >= 1.  RL Zoo passes 0 on to SB3's evaluation, which then logs the
        mean of no episodes (NaN); ``--eval-freq 0`` is the way to evaluate nothing.

    Raises
    ------
    ValueError
        Naming the option, its value and the allowed range.
    """
    if exp_id is not None:
        check_int("--exp-id", exp_id, 0, _MAX_COUNT)
    if eval_episodes is not None:
        check_int("--eval-episodes", eval_episodes, 1, _MAX_COUNT)


def _check_schedule(name: str, v: Any) -> Any:
    """A number in (0, inf) or RL Zoo's ``"lin_X"`` (linear from X in (0, inf) to 0): the number
    as a float (YAML reads ``1e-4`` as a string), the schedule string as it is."""
    if callable(v):
        return v
    try:
        if isinstance(v, str) and v.startswith("lin_"):
            check_number(name, v[4:], 0.0, math.inf, lo_open=True, hi_open=True)
            return v
        return check_number(name, v, 0.0, math.inf, lo_open=True, hi_open=True)
    except ValueError:
        raise ValueError(f"{name} must be a number in (0, inf) or 'lin_X' (a linear schedule from X in "
                         f"(0, inf) to 0), got {v!r}") from None


def _algo_defaults(algo: str) -> dict[str, Any]:
    """The algorithm's constructor defaults (what a hyperparameter left out means)."""
    from stable_baselines3 import PPO, SAC
    cls = {"ppo": PPO, "sac": SAC, "ppo_lag": PPO}[algo]
    return {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items()
            if p.default is not inspect.Parameter.empty}


def check_hyperparams(algo: str, hp: dict[str, Any]) -> dict[str, Any]:
    """Check the numeric hyperparameters of a run before any work starts.

    The one validator of ``python -m train`` (new runs and ``--resume``) and of every grid
    point of ``python -m train.sweep``: each present key must be in its range, and the mini-batch
    must fit the rollout (SB3 asserts ``batch_size > 1`` and ``n_steps * n_envs > 1`` with
    advantage normalisation; a ``batch_size`` above ``n_steps * n_envs`` would silently train on
    the whole rollout).  Keys left out are the algorithm's defaults.

    Parameters
    ----------
    algo : {"ppo", "sac", "ppo_lag"}
    hp : dict
        The resolved hyperparameters (YAML entry with the ``-params`` overrides).

    Returns
    -------
    dict
        A copy of ``hp`` with the real-valued settings as floats (YAML reads ``1e-3`` as a
        string, which SB3 would multiply into a loss); ``"lin_X"`` schedules stay strings.

    Raises
    ------
    ValueError
        Naming the hyperparameter, its value and the allowed range.
    """
    check_choice("--algo", algo, ALGOS)
    out = dict(hp)
    big, inf = _MAX_COUNT, math.inf

    def num(key: str, lo: float, hi: float = inf, *, lo_open: bool = False, optional: bool = False) -> None:
        if key in out and not (optional and out[key] is None):
            out[key] = check_number(key, out[key], lo, hi, lo_open=lo_open, hi_open=hi == inf)

    def count(key: str, lo: int, hi: int = big) -> None:
        if key in out:
            check_int(key, out[key], lo, hi)

    count("n_envs", 1)
    count("eval_episodes", 1)
    num("n_timesteps", 1)
    num("gamma", 0.0, 1.0, lo_open=True)
    for key in ("learning_rate", "clip_range"):
        if key in out and (algo != "sac" or key == "learning_rate"):
            out[key] = _check_schedule(key, out[key])
    count("sde_sample_freq", -1)
    count("stats_window_size", 1)
    defaults = {**_algo_defaults(algo), "n_envs": 1, **out}
    if algo in ("ppo", "ppo_lag"):
        count("n_steps", 1)
        count("n_epochs", 1)
        num("gae_lambda", 0.0, 1.0)
        num("clip_range_vf", 0.0, lo_open=True, optional=True)
        num("ent_coef", 0.0)
        num("vf_coef", 0.0)
        num("max_grad_norm", 0.0, lo_open=True)
        num("target_kl", 0.0, lo_open=True, optional=True)
        rollout = int(defaults["n_steps"]) * int(defaults["n_envs"])
        if defaults.get("normalize_advantage", True):
            if rollout < 2:        # SB3 normalises the advantages over the rollout: NaN for one sample
                raise ValueError(f"n_steps * n_envs must be >= 2 with normalize_advantage, got n_steps="
                                 f"{defaults['n_steps']!r} and n_envs={defaults['n_envs']!r}")
            lo = 2
        else:
            lo = 1
        try:
            check_int("batch_size", defaults["batch_size"], lo, rollout)
        except ValueError as e:
            raise ValueError(f"{e} (the mini-batch must fit in the rollout of n_steps * n_envs = "
                             f"{defaults['n_steps']} * {defaults['n_envs']} samples)") from None
        if algo == "ppo_lag":
            from .lagrangian import check_lagrangian_params
            out.update(check_lagrangian_params(out))
    else:
        count("batch_size", 1)
        count("buffer_size", 1)
        count("learning_starts", 0)
        count("target_update_interval", 1)
        num("tau", 0.0, 1.0, lo_open=True)
        if "gradient_steps" in out and out["gradient_steps"] != -1:
            try:
                check_int("gradient_steps", out["gradient_steps"], 1, big)
            except ValueError:
                raise ValueError(f"gradient_steps must be -1 (as many as env steps) or an integer in "
                                 f"[1, {big}], got {out['gradient_steps']!r}") from None
        if "train_freq" in out:
            tf = out["train_freq"]
            freq, unit = (tf[0], tf[1]) if isinstance(tf, (list, tuple)) and len(tf) == 2 else (tf, "step")
            try:
                check_int("train_freq", freq, 1, big)
                check_choice("train_freq unit", unit, ("step", "episode"))
            except ValueError:
                raise ValueError(f"train_freq must be an integer in [1, {big}] or [N, 'step' | 'episode'], "
                                 f"got {tf!r}") from None
        if "ent_coef" in out:
            v = out["ent_coef"]
            try:
                if isinstance(v, str) and v.startswith("auto"):
                    if v != "auto":    # "auto_X": learnt, starting at X
                        check_number("ent_coef", v[5:] if v[4:5] == "_" else "", 0.0, inf, lo_open=True,
                                     hi_open=True)
                else:
                    out["ent_coef"] = check_number("ent_coef", v, 0.0, inf, hi_open=True)
            except ValueError:
                raise ValueError(f"ent_coef must be a number in [0, inf), 'auto' or 'auto_X' (X in (0, inf)), "
                                 f"got {v!r}") from None
        if "target_entropy" in out and out["target_entropy"] != "auto":
            out["target_entropy"] = check_number("target_entropy", out["target_entropy"], -inf, inf,
                                                 lo_open=True, hi_open=True)
    return out


def env_kwarg_names(env_id: str) -> set[str] | None:
    """The keyword arguments ``gymnasium.make(env_id, ...)`` accepts, or None if unknown.

    They are ``gymnasium.make``'s own and the entry point's parameters; an entry point that
    takes ``**kwargs`` and passes them on (as millenv's ``make_milling_env`` does) is read
    through the class its return annotation names.  None for an id that is not registered (the
    env's own error says so later) or an entry point whose arguments cannot be read.
    """
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    import millenv  # noqa: F401  (registers the ids)
    try:
        spec = gym.spec(env_id)
        creator = spec.entry_point if callable(spec.entry_point) else load_env_creator(spec.entry_point)
        sig = inspect.signature(creator)
        if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
            target = inspect.signature(creator, eval_str=True).return_annotation
            if not inspect.isclass(target):
                return None
            sig = inspect.signature(target)
            if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
                return None
    except Exception:  # noqa: BLE001 - an unreadable entry point is not checked here
        return None
    names = {p.name for p in sig.parameters.values() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
    return (names | _make_kwarg_names()) - {"self", "id"}


def _make_kwarg_names() -> set[str]:
    """The keyword arguments ``gymnasium.make`` takes itself (``max_episode_steps``, ...)."""
    import gymnasium as gym
    return {p.name for p in inspect.signature(gym.make).parameters.values()
            if p.kind is p.KEYWORD_ONLY or p.default is not p.empty}


def check_env_kwargs(env_id: str, kwargs: dict[str, Any], name: str = "env_kwargs") -> None:
    """Refuse env kwargs the env does not take (``gymnasium.make`` would raise a TypeError deep
    inside the first env built).

    Parameters
    ----------
    env_id : str
    kwargs : dict
        The env kwargs in effect (the YAML's with ``--env-kwargs`` over them).
    name : str
        How the error names them (``env_kwargs``, ``eval_env_kwargs``).

    Raises
    ------
    ValueError
        Naming the unknown kwargs and listing the allowed ones.
    """
    allowed = env_kwarg_names(env_id)
    if allowed is None and env_id.removeprefix("millenv:").startswith("millenv/"):
        # millenv's env takes **kwargs only to name an old flat kwarg's new place: check its configs
        from millenv.envs.config import check_kwargs
        try:
            check_kwargs(kwargs, extra=tuple(sorted(_make_kwarg_names())))
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
        return
    unknown = sorted(k for k in kwargs if allowed is not None and k not in allowed)
    if unknown:
        raise ValueError(f"{name}: unknown keyword argument(s) {unknown} for {env_id}; allowed: {sorted(allowed)}")


def resolve_hyperparams(algo: str, env_id: str, yaml_file: str | os.PathLike | None,
                        overrides: list[tuple[str, Any]], env_kwargs: list[tuple[str, Any]] = (),
                        eval_env_kwargs: list[tuple[str, Any]] = (), vec_env: str | None = None) -> dict:
    """The hyperparameters of a new run: the YAML entry (:func:`load_hyperparams`), the
    ``-params`` ``overrides`` over it, ``--env-kwargs`` over its ``env_kwargs``,
    ``--eval-env-kwargs`` over its ``eval_env_kwargs`` (default: the env kwargs), ``--vec-env``."""
    hp = load_hyperparams(algo, env_id, yaml_file)
    for k, v in overrides:
        hp[k] = _eval_expr(v)
    from millenv.envs.config import merge         # a config given on the command line changes only its keys
    kw = merge(dict(hp.get("env_kwargs") or {}), dotted_kwargs(env_kwargs))
    hp["env_kwargs"] = kw
    if eval_env_kwargs:
        hp["eval_env_kwargs"] = merge(dict(hp.get("eval_env_kwargs") or kw), dotted_kwargs(eval_env_kwargs))
    if vec_env:
        hp["vec_env"] = vec_env
    return hp


def check_config(algo: str, env_id: str, hp: dict[str, Any]) -> dict[str, Any]:
    """Every check of a run's resolved hyperparameters, before anything is written: the vector
    env class, RL Zoo keys this CLI does not implement, :func:`check_hyperparams` (whose result
    it returns) and :func:`check_env_kwargs` (training and evaluation kwargs).

    Raises
    ------
    ValueError
        Naming the setting, its value and what is allowed.
    """
    vec_kind = hp.get("vec_env", "dummy")
    if vec_kind not in VEC_ENVS:
        raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {vec_kind!r}")
    zoo_only = [k for k in _ZOO_ONLY_KEYS if hp.get(k) is not None]
    if zoo_only:
        raise ValueError(f"hyperparameters {zoo_only} are RL Zoo keys python -m train does not implement "
                         f"(it implements {list(_META_KEYS)} and the algorithm's arguments)")
    hp = check_hyperparams(algo, hp)
    for key in ("env_kwargs", "eval_env_kwargs"):
        kw = hp.get(key)
        if kw is not None and not isinstance(kw, dict):
            raise ValueError(f"{key} must be a mapping of keyword arguments, got {kw!r}")
        check_env_kwargs(env_id, kw or {}, key)
    return hp


# ---------------------------------------------------------------------------------- env
def make_venv(env_id: str, env_kwargs: dict, n_envs: int, seed: int, wrappers: list, *,
              vec_env: str = "dummy", monitor_dir: str | None = None):
    """A monitored, wrapped VecEnv of ``n_envs`` copies (``vec_env="subproc"`` runs them in
    worker processes; keep it to one worker on a shared 2-core machine)."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import millenv  # noqa: F401  (registers the ids)

    def factory(rank: int) -> Callable[[], gym.Env]:
        def _init() -> gym.Env:
            import millenv  # noqa: F401,F811  (workers)
            env = gym.make(env_id, **env_kwargs)
            env = Monitor(env, None if monitor_dir is None else os.path.join(monitor_dir, str(rank)),
                          info_keywords=())
            for w, kw in wrappers:
                env = w(env, **kw)
            env.reset(seed=seed + rank)
            env.action_space.seed(seed + rank)
            return env
        return _init

    fns = [factory(i) for i in range(n_envs)]
    venv = SubprocVecEnv(fns) if vec_env == "subproc" else DummyVecEnv(fns)
    venv.seed(seed)
    return venv


# ---------------------------------------------------------------------------------- runs
def _run_dirs(log_folder: str, algo: str, env_id: str) -> list[tuple[int, Path]]:
    base = Path(log_folder) / algo
    slug = env_slug(env_id)
    out = []
    if base.is_dir():
        for d in base.iterdir():
            m = re.fullmatch(re.escape(slug) + r"_(\d+)", d.name)
            if m and d.is_dir():
                out.append((int(m.group(1)), d))
    return sorted(out)


def new_run_dir(log_folder: str, algo: str, env_id: str, exp_id: int | None) -> tuple[int, Path]:
    """``(exp_id, folder)`` of a new run: ``exp_id``, or (None or 0, RL Zoo's "default") one past
    the newest run's."""
    runs = _run_dirs(log_folder, algo, env_id)
    n = exp_id if exp_id else (runs[-1][0] + 1 if runs else 1)
    return n, Path(log_folder) / algo / f"{env_slug(env_id)}_{n}"


def resumable_run(log_folder: str, algo: str, env_id: str, exp_id: int | None, marker: str, *,
                  need_checkpoint: bool = False) -> tuple[int, Path] | None:
    """``(exp_id, folder)`` of the newest run (or of run ``exp_id``) that holds the file ``marker``
    (a start that failed before writing it has none), or None.

    With ``need_checkpoint`` the newest run is the newest that also holds a checkpoint
    (:func:`last_checkpoint`): a start stopped before its first checkpoint has nothing to
    continue.  An explicit ``exp_id`` is taken as it is (the caller says what it lacks).
    """
    cand = [r for r in _run_dirs(log_folder, algo, env_id)
            if (exp_id is None or r[0] == exp_id) and (r[1] / marker).is_file()
            and (exp_id is not None or not need_checkpoint or last_checkpoint(r[1]) is not None)]
    return cand[-1] if cand else None


def _observation_space(env_id: str, hp: dict[str, Any]) -> Any:
    """The observation space of one training env of ``hp`` (its wrappers may change it), which
    saved statistics and replay buffers must match."""
    import gymnasium as gym

    import millenv  # noqa: F401  (registers the ids)
    env = gym.make(env_id, **dict(hp.get("env_kwargs") or {}))
    try:
        for w, kw in _resolve_wrappers(hp.get("env_wrapper")):
            env = w(env, **kw)
        return env.observation_space
    finally:
        env.close()


def last_checkpoint(run_dir: str | os.PathLike) -> tuple[Path, int] | None:
    """Newest ``checkpoints/rl_model_{N}_steps.zip`` of a run, or the final model, as (path, N)."""
    run_dir = Path(run_dir)
    best: tuple[Path, int] | None = None
    ck = run_dir / "checkpoints"
    if ck.is_dir():
        for f in ck.glob("rl_model_*_steps.zip"):
            m = re.fullmatch(r"rl_model_(\d+)_steps\.zip", f.name)
            if m and (best is None or int(m.group(1)) > best[1]):
                best = (f, int(m.group(1)))
    return best


#: the former private names of :func:`train.common.dump_yaml` and :func:`train.common.plain`
_dump_yaml = dump_yaml
_plain = plain


# ---------------------------------------------------------------------------------- main
#: hyperparameters that ``-params`` may change on ``--resume``: the environment side (rebuilt on
#: every start) and the optimiser settings SB3 re-reads on load; the rest (network, n_steps,
#: n_envs, normalize, gamma, ...) are baked into the saved model or its buffers
RESUME_ENV_KEYS = ("env_kwargs", "env_wrapper", "eval_env_wrapper", "eval_episodes", "n_timesteps")
RESUME_ALGO_KEYS = ("learning_rate", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "n_epochs",
                    "batch_size", "target_kl", "cost_limit", "lagrangian_kp", "lagrangian_ki", "lagrangian_kd",
                    "lambda_max", "lagrangian_error_clip")


class _Run:
    """The phases of one training run, in the shape of RL Zoo's ExperimentManager: set up the
    run folder and hyperparameters, build the envs, build or load the model, build the
    callbacks, learn and save.  Every artefact is written atomically (``train.checkpoints``)."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        from .lagrangian import PPOLag
        from stable_baselines3 import PPO, SAC
        self.algo_cls = {"ppo": PPO, "sac": SAC, "ppo_lag": PPOLag}[args.algo]
        self.created_dir = False
        self.applied: dict = {}

    # -- phase 1: folder and hyperparameters (all checks before anything is written)
    def setup(self) -> None:
        args = self.args
        self.ck = None
        exp_id = args.exp_id or None           # 0 is RL Zoo's "default" (latest / next)
        if args.resume:
            from .checkpoints import intact_checkpoints
            found = resumable_run(args.log_folder, args.algo, args.env, exp_id, "config.yml", need_checkpoint=True)
            if found is None:
                raise SystemExit(f"error: --resume: no run of {args.algo} on {args.env} under {args.log_folder}"
                                 + (f" with --exp-id {exp_id}" if exp_id is not None else " with a checkpoint"))
            self.exp_id, self.run_dir = found
            for n, d in _run_dirs(args.log_folder, args.algo, args.env):
                if exp_id is None and n > self.exp_id:   # say why a newer folder is not the one resumed
                    print(f"warning: --resume: skipping {d} (no checkpoint: its start was stopped before the "
                          f"first one); resuming the newest run with one, {self.run_dir.name}", file=sys.stderr)
            with open(self.run_dir / "config.yml", encoding="utf-8") as f:
                hp = {k: _eval_expr(v) for k, v in (yaml.safe_load(f) or {}).items()}
            fixed = [k for k, _ in args.hyperparams if k not in RESUME_ENV_KEYS + RESUME_ALGO_KEYS]
            if fixed:
                raise ValueError(f"-params {fixed} cannot change on --resume (they are part of the saved model or "
                                 f"its buffers); allowed: {sorted(RESUME_ENV_KEYS + RESUME_ALGO_KEYS)}. "
                                 f"Start a new run to change them")
            for k, v in args.hyperparams:
                hp[k] = self.applied[k] = _eval_expr(v)
            hp = check_config(args.algo, args.env, hp)
            self.applied = {k: hp[k] for k in self.applied}
            norm = _resolve_normalize(hp.get("normalize")) is not None
            # the statistics and buffers must fit the env the run continues in
            space = _observation_space(args.env, hp) if norm or args.algo == "sac" else None
            ok, bad = intact_checkpoints(self.run_dir, need_vecnormalize=norm,
                                         need_replay_buffer=args.algo == "sac", obs_space=space)
            for n, why in bad.items():
                print(f"warning: --resume: skipping the damaged checkpoint at {n} steps ({why})", file=sys.stderr)
            if not ok:
                raise SystemExit(f"error: --resume: {self.run_dir} has no intact checkpoint"
                                 + (f" (damaged: {bad})" if bad else ""))
            from .checkpoints import checkpoint_files
            self.ck = (checkpoint_files(self.run_dir / "checkpoints", ok[0])["model"], ok[0])
            print(f"resuming {self.run_dir} from the checkpoint at {ok[0]} steps", file=sys.stderr)
        else:
            hp = resolve_hyperparams(args.algo, args.env, args.yaml_file, args.hyperparams, args.env_kwargs,
                                     args.eval_env_kwargs, args.vec_env)
            hp = check_config(args.algo, args.env, hp)
            self.exp_id, self.run_dir = new_run_dir(args.log_folder, args.algo, args.env, exp_id)
            if self.run_dir.exists() and any(self.run_dir.iterdir()):
                raise SystemExit(f"error: {self.run_dir} exists; use --resume or another --exp-id")
        if args.n_timesteps is not None:
            hp["n_timesteps"] = int(args.n_timesteps)
        self.hp = hp
        self.created_dir = not self.run_dir.exists()
        (self.run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)

    # -- phase 2: environments
    def build_envs(self) -> None:
        from stable_baselines3.common.vec_env import VecNormalize

        from .lagrangian import LagrangianCostPenalty, PPOLag
        args, hp, ck = self.args, self.hp, self.ck
        self.n_envs = int(hp.get("n_envs", 1))
        self.total = int(float(hp.get("n_timesteps", 1e6)))
        self.env_kwargs = dict(hp.get("env_kwargs") or {})
        wrappers = _resolve_wrappers(hp.get("env_wrapper"))
        self.eval_wrappers = _resolve_wrappers(hp.get("eval_env_wrapper", hp.get("env_wrapper")))
        self.norm = _resolve_normalize(hp.get("normalize"))
        seed = args.seed + (1000 * (ck[1] // 1000 + 1) if ck else 0)   # fresh episodes after a resume
        venv = make_venv(args.env, self.env_kwargs, self.n_envs, seed, wrappers, vec_env=hp.get("vec_env", "dummy"))
        if self.algo_cls is PPOLag:          # the cost penalty acts on raw rewards, below VecNormalize
            venv = LagrangianCostPenalty(venv)
        if self.norm is not None:
            if ck is not None:
                venv = VecNormalize.load(str(ck[0].with_name(f"rl_model_vecnormalize_{ck[1]}_steps.pkl")), venv)
                venv.training = True
            else:
                venv = VecNormalize(venv, **{"gamma": float(hp.get("gamma", 0.99)), **self.norm})
        self.venv = venv

    # -- phase 3: the model
    def build_model(self) -> None:
        args, hp, ck = self.args, self.hp, self.ck
        # one TensorBoard folder per run, {tb}/{algo}/{env_slug}_{exp_id}_1: concurrent runs (and
        # their --resume) never share SB3's auto-numbered folder
        tb = str(Path(args.tensorboard_log) / args.algo) if args.tensorboard_log else None
        algo_kwargs = {k: v for k, v in hp.items() if k not in _META_KEYS}
        for key in ("learning_rate", "clip_range"):
            if key in algo_kwargs:
                algo_kwargs[key] = _schedule(algo_kwargs[key])
        for key in ("train_freq",):
            if isinstance(algo_kwargs.get(key), list):
                algo_kwargs[key] = tuple(algo_kwargs[key])
        if ck is not None:
            custom = {k: algo_kwargs[k] for k in self.applied if k in RESUME_ALGO_KEYS}
            if "learning_rate" in custom:      # SB3 rebuilds lr_schedule from learning_rate on load
                custom["lr_schedule"] = custom["learning_rate"] if callable(custom["learning_rate"]) \
                    else (lambda _p, v=float(custom["learning_rate"]): v)
            model = self.algo_cls.load(str(ck[0]), env=self.venv, device=args.device, tensorboard_log=tb,
                                       custom_objects=custom)
            rb = ck[0].with_name(f"rl_model_replay_buffer_{ck[1]}_steps.pkl")
            if hasattr(model, "replay_buffer") and rb.is_file():
                model.load_replay_buffer(str(rb))
            if model.num_timesteps != ck[1]:
                print(f"warning: checkpoint name says {ck[1]} steps, model has {model.num_timesteps}", file=sys.stderr)
        else:
            model = self.algo_cls(hp.get("policy", "MlpPolicy"), self.venv, seed=args.seed, device=args.device,
                                  tensorboard_log=tb, verbose=args.verbose, **algo_kwargs)
        self.model = model

    # -- phase 4: callbacks
    def build_callbacks(self) -> list:
        from stable_baselines3.common.vec_env import VecNormalize

        from .callbacks import MillingEvalCallback, MillingMetricsCallback, TqdmCallback
        from .checkpoints import AtomicCheckpointCallback, SaveBestWithStats
        from .lagrangian import LagrangianCostPenalty, PPOLag
        args, hp = self.args, self.hp
        callbacks: list = [MillingMetricsCallback()]
        save_freq = args.save_freq if args.save_freq > 0 else self.total
        # mirrored into the run folder, where rl_zoo3.enjoy --load-(last-)checkpoint looks
        self.ck_cb = AtomicCheckpointCallback(max(save_freq // self.n_envs, 1), self.run_dir / "checkpoints",
                                              save_vecnormalize=self.norm is not None,
                                              save_replay_buffer=hasattr(self.model, "replay_buffer"),
                                              mirror_dir=self.run_dir,
                                              zoo_stats_dir=zoo_params_dir(self.run_dir, args.env))
        callbacks.append(self.ck_cb)
        if args.eval_freq > 0:
            eval_kwargs = dict(hp.get("eval_env_kwargs") or self.env_kwargs)
            eval_env = make_venv(args.env, eval_kwargs, 1, args.seed + 10_000, self.eval_wrappers)
            if self.algo_cls is PPOLag:      # the same wrapper stack as training, so VecNormalize syncs
                eval_env = LagrangianCostPenalty(eval_env)
            if self.norm is not None:
                eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                        **{k: v for k, v in self.norm.items() if k not in ("norm_reward", "training")})
            n_eval = args.eval_episodes if args.eval_episodes is not None else int(hp.get("eval_episodes", 4))
            callbacks.append(MillingEvalCallback(eval_env, n_eval_episodes=n_eval,
                                                 eval_freq=max(args.eval_freq // self.n_envs, 1),
                                                 best_model_save_path=None, log_path=str(self.run_dir),
                                                 callback_on_new_best=SaveBestWithStats(self.run_dir,
                                                                                        self.norm is not None),
                                                 deterministic=True, verbose=args.verbose))
        if not args.no_progress:
            callbacks.append(TqdmCallback(self.total))
        return callbacks

    # -- phase 5: learn, save, record
    def learn(self, callbacks: list) -> None:
        from stable_baselines3.common.callbacks import CallbackList

        from .checkpoints import save_model, save_vecnormalize
        args, model, run_dir = self.args, self.model, self.run_dir
        slug = env_slug(args.env)
        start_steps = int(model.num_timesteps)
        t0 = time.time()
        meta_path = run_dir / "run.json"
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {"segments": []}
        meta.update(algo=args.algo, env=args.env, seed=args.seed, n_envs=self.n_envs, n_timesteps=self.total,
                    torch_threads=args.n_threads, python=platform.python_version(), run_dir=str(run_dir))
        seg = {"command": _command(args),
               "start_timesteps": start_steps, "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
               "applied_overrides": plain(self.applied)}
        status, error = "finished", None
        try:
            with _sigterm_as_interrupt():        # left before the saves below, as before
                if self.total - start_steps > 0:
                    model.learn(self.total - start_steps, callback=CallbackList(callbacks),
                                tb_log_name=f"{slug}_{self.exp_id}", reset_num_timesteps=self.ck is None,
                                progress_bar=False)
        except KeyboardInterrupt:
            status = "interrupted"
            print("interrupted: saving a checkpoint", file=sys.stderr)
        except Exception as e:  # noqa: BLE001 - recorded as a failed segment, then re-raised
            status, error = "failed", f"{type(e).__name__}: {e}"
            raise
        finally:
            n = int(model.num_timesteps)
            if self.ck_cb.model is None:         # learn() stopped before the callbacks were set up
                self.ck_cb.init_callback(model)
            self.ck_cb.save_now()
            if status == "finished":             # a failed or interrupted run has no "final" model
                if self.norm is not None:
                    save_vecnormalize(model.get_vec_normalize_env(), run_dir / "vecnormalize.pkl")
                    # and where RL Zoo's enjoy looks for it
                    save_vecnormalize(model.get_vec_normalize_env(),
                                      zoo_params_dir(run_dir, args.env) / "vecnormalize.pkl")
                save_model(model, run_dir / f"{slug}.zip")
            seg.update(end_timesteps=n, wall_time_s=round(time.time() - t0, 1), status=status,
                       interrupted=status == "interrupted")
            if error:
                seg["error"] = error
            meta["segments"].append(seg)
            meta["status"] = status
            meta["wall_time_s_total"] = round(sum(s["wall_time_s"] for s in meta["segments"]), 1)
            meta["num_timesteps"] = n
            atomic_write_text(meta_path, json.dumps(plain(meta), indent=2, sort_keys=True) + "\n")
            self.venv.close()
        print(f"{status}: {run_dir} at {model.num_timesteps} timesteps ({time.time() - t0:.0f} s)")


def _args_record(args: argparse.Namespace) -> dict:
    """The command-line arguments as args.yml records them (``K:V`` lists as mappings, and
    ``conf_file``, RL Zoo's name for the hyperparameter file)."""
    rec = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    for k in ("env_kwargs", "eval_env_kwargs"):       # task.length_mm:2 as {"task": {"length_mm": 2}}
        rec[k] = dotted_kwargs(rec.get(k) or []) or None
    rec["hyperparams"] = dict(rec.get("hyperparams") or []) or None
    rec["conf_file"] = rec.get("yaml_file")
    return rec


def _command(args: argparse.Namespace) -> str:
    """The command line as typed (``python -m train ARGS``)."""
    return "python -m train " + " ".join(shlex.quote(a) for a in (getattr(args, "_argv", None) or []))


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's stop), raised as a KeyboardInterrupt so that it leaves the way
    Ctrl-C does: a checkpoint during training, no half-made run folder during start-up."""

    signum = int(signal.SIGTERM)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Raise :class:`Terminated` on SIGTERM inside the block (main thread only: Python runs
    signal handlers there; the previous handler comes back on exit)."""
    if not _main_thread():
        yield
        return

    def on_term(signum: int, frame: Any) -> None:
        raise Terminated(f"signal {signum}")
    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def train(args: argparse.Namespace) -> Path:
    """Run (or resume) one training; returns the run directory.

    Phases (:class:`_Run`): setup (every check before anything is written; a failed start
    leaves no run folder behind), envs, model, callbacks, learn.  SIGTERM is handled like
    SIGINT from the first line on (:class:`Terminated`): during start-up a new run's folder is
    removed, during training a checkpoint is saved, then it exits; a crash is recorded in
    ``run.json`` as a failed segment and re-raised, and only a finished run gets the final
    ``{env_slug}.zip``.
    """
    check_cli_args(exp_id=args.exp_id, eval_episodes=args.eval_episodes)
    with _sigterm_as_interrupt():
        return _train(args)


def _train(args: argparse.Namespace) -> Path:
    import torch
    torch.set_num_threads(args.n_threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.n_threads))
    for mod in args.gym_packages or []:
        import importlib
        importlib.import_module(mod)
    run = _Run(args)
    run.setup()
    try:
        dump_yaml(run.run_dir / "config.yml", run.hp)
        cli_args = _args_record(args)
        dump_yaml(run.run_dir / ("args_resume.yml" if args.resume else "args.yml"), cli_args)
        env_kwargs = dict(run.hp.get("env_kwargs") or {})
        write_zoo_params(run.run_dir, args.env, run.hp,
                         {**cli_args, "env_kwargs": env_kwargs,
                          "eval_env_kwargs": dict(run.hp.get("eval_env_kwargs") or env_kwargs)},
                         _command(args))
        run.build_envs()
        run.build_model()
        callbacks = run.build_callbacks()
    except BaseException:
        if run.created_dir:                    # a failed start leaves no run folder behind
            import shutil
            shutil.rmtree(run.run_dir, ignore_errors=True)
        raise
    run.learn(callbacks)
    return run.run_dir


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    args._argv = argv
    try:
        train(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Terminated as e:                    # stopped during start-up (training catches its own)
        print(f"terminated by {e} before training started (no checkpoint yet; a new run's folder is removed)",
              file=sys.stderr)
        return 128 + e.signum                  # the shell's code for a process ended by the signal
    return 0
