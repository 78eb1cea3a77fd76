"""Learned policies: load an SB3 model (PPO or SAC) with its VecNormalize statistics behind the
same ``predict`` interface as the baselines, and build the env it was trained for.

A model's metadata (:func:`policy_metadata`) is the shipped ``<stem>.json`` beside it, or the
run's ``config.yml`` (``python -m train``'s ``{run}/config.yml`` or RL Zoo's
``{run}/{env_slug}/config.yml``, with the env id from ``run.json`` / ``args.yml``).  From it
:meth:`SB3Policy.make_env` builds the env with the interface the policy was trained with, and
:func:`load_policy` refuses a model trained with VecNormalize whose statistics are missing
(its actions on raw observations would be meaningless: the shipped PPO then mills at S_min).
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

if TYPE_CHECKING:
    from .safety_filter import FilterConfig

__all__ = ["SB3Policy", "load_policy", "find_vecnormalize", "policy_metadata"]


def _detect_algo(path: Path) -> str:
    """'ppo' or 'sac' from the saved model's data (SAC has an entropy coefficient, PPO epochs)."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data").decode("utf-8"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is not a stable-baselines3 model zip: {e}") from None
    if "n_epochs" in data:
        return "ppo"
    if "ent_coef" in data and "replay_buffer_class" in data:
        return "sac"
    raise ValueError(f"{path}: cannot tell the algorithm (expected a PPO or SAC model)")


def _vecnormalize_candidates(model_path: str | os.PathLike) -> list[Path]:
    """Where :func:`find_vecnormalize` looks, in order."""
    p = Path(model_path)
    cands = [p.with_name(p.stem + "_vecnormalize.pkl")]
    if p.name.startswith("rl_model_") and p.name.endswith("_steps.zip"):
        cands.append(p.with_name(p.name.replace("rl_model_", "rl_model_vecnormalize_").replace(".zip", ".pkl")))
    cands += [p.with_name("vecnormalize.pkl"), p.parent / p.stem / "vecnormalize.pkl"]
    # RL Zoo's best_model.zip / rl_model_*.zip: the run's single {env_slug}/vecnormalize.pkl
    zoo = sorted(p.parent.glob("*/vecnormalize.pkl"))
    if len(zoo) == 1:
        cands.append(zoo[0])
    return list(dict.fromkeys(cands))


def find_vecnormalize(model_path: str | os.PathLike) -> Path | None:
    """The VecNormalize statistics belonging to a model file, if any: ``<stem>_vecnormalize.pkl``,
    a checkpoint's ``rl_model_vecnormalize_<N>_steps.pkl``, ``vecnormalize.pkl`` beside it (a
    ``python -m train`` run directory), or RL Zoo's ``{run}/{env_slug}/vecnormalize.pkl``."""
    for c in _vecnormalize_candidates(model_path):
        if c.is_file():
            return c
    return None


def _read(path: Path) -> Any:
    """A JSON or YAML metadata file; RL Zoo dumps its config.yml / args.yml as tagged
    ``OrderedDict``s, which are read as plain dicts (no other Python tag is accepted)."""
    import yaml

    class _Loader(yaml.SafeLoader):
        pass

    def _ordered(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
        pairs = loader.construct_sequence(node.value[0], deep=True) if node.value else []
        return {k: v for k, v in pairs}

    _Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered)
    text = path.read_text(encoding="utf-8")
    return json.loads(text) if path.suffix == ".json" else yaml.load(text, Loader=_Loader)  # noqa: S506


def _normalizes_obs(v: Any) -> bool | None:
    """Whether a ``normalize`` hyperparameter (bool, dict or RL Zoo's ``"dict(...)"`` string)
    normalises observations; None if absent."""
    if v is None:
        return None
    if isinstance(v, dict):
        return bool(v.get("norm_obs", True))
    if isinstance(v, str):
        t = v.replace(" ", "").lower()
        return not (t in ("false", "none", "0", "") or "norm_obs=false" in t)
    return bool(v)


def _interface_part(kwargs: Mapping) -> dict:
    """``drive`` and the interface configs (action, observation) of env kwargs, as given; env
    kwargs of millenv 0.2's flat form (an older run's files) are converted first."""
    from millenv.envs.config import INTERFACE_CONFIGS, OLD_NAMES, nest
    kw = nest(kwargs) if any(k in OLD_NAMES for k in kwargs) else dict(kwargs)
    return {k: kw[k] for k in ("drive", *INTERFACE_CONFIGS) if k in kw}


def registered_interface(env_id: str | None) -> dict:
    """The drive and interface configs a registered id's registration carries ({} for none)."""
    import gymnasium as gym

    import millenv  # noqa: F401  (registers the ids)
    from millenv.envs import RETIRED_KWARGS
    if not env_id or env_id not in gym.registry:
        return {}
    # a run on a retired id keeps the interface that id registered
    return _interface_part(RETIRED_KWARGS.get(env_id) or gym.spec(env_id).kwargs)


def policy_metadata(model_path: str | os.PathLike) -> dict:
    """What is recorded about a model: its env id, interface and normalisation.

    Parameters
    ----------
    model_path : path
        A model ``.zip``: a shipped policy (``<stem>.json`` beside it), the final or best model
        of a ``python -m train`` or RL Zoo run, or a checkpoint in ``checkpoints/``.

    Returns
    -------
    dict
        ``source`` (the metadata file, or None if there is none), ``env`` (env id or None),
        ``env_kwargs`` (the drive and interface configs the policy was trained with: its env
        id's, completed by ``eval_env_kwargs`` of the JSON, else the run's ``env_kwargs``
        restricted to ``drive``, ``action`` and ``observation``), ``normalize``
        (whether observations were normalised: True/False, None if unknown) and ``raw`` (the
        metadata as read).
    """
    from millenv.envs.config import merge
    p = Path(model_path)
    out: dict = {"source": None, "env": None, "env_kwargs": {}, "normalize": None, "raw": {}}
    js = p.with_suffix(".json")
    if js.is_file():
        meta = _read(js)
        hp = meta.get("hyperparams") or {}
        # a task id's registered kwargs are its interface; eval_env_kwargs (older files) add to them
        kw = merge(registered_interface(meta.get("env")), _interface_part(meta.get("eval_env_kwargs") or {}))
        if "drive" in (hp.get("env_kwargs") or {}):
            kw.setdefault("drive", hp["env_kwargs"]["drive"])
        return {"source": js, "env": meta.get("env"), "env_kwargs": kw,
                "normalize": _normalizes_obs(hp.get("normalize")), "raw": meta}
    run = p.parent.parent if p.parent.name == "checkpoints" else p.parent
    cands = [run / "config.yml", run / p.stem / "config.yml"]
    zoo = [c for c in sorted(run.glob("*/config.yml")) if c.with_name("args.yml").is_file()]
    cands += zoo if len(zoo) == 1 else []             # RL Zoo's {run}/{env_slug}/ (best model, checkpoints)
    cfg_p = next((c for c in cands if c.is_file()), None)
    if cfg_p is not None:
        cfg = _read(cfg_p) or {}
        args = _read(cfg_p.with_name("args.yml")) or {} if cfg_p.with_name("args.yml").is_file() else {}
        if not args.get("env") and cfg_p.with_name("run.json").is_file():
            args = {"env": (_read(cfg_p.with_name("run.json")) or {}).get("env")}
        kw = dict(cfg.get("env_kwargs") or {})
        if cfg_p.parent != run and args.get("env_kwargs"):   # RL Zoo: args.yml's env_kwargs replace the config's
            kw = dict(args["env_kwargs"])
        return {"source": cfg_p, "env": args.get("env"),
                "env_kwargs": _interface_part(kw),
                "normalize": _normalizes_obs(cfg.get("normalize")), "raw": cfg}
    return out


class SB3Policy:
    """A trained SB3 model acting on raw env observations.

    Parameters
    ----------
    model : stable_baselines3 BaseAlgorithm
    obs_rms : RunningMeanStd, optional
        Observation statistics of the training VecNormalize.
    clip_obs, epsilon : float
        VecNormalize's clipping and epsilon.
    name : str
    """

    def __init__(self, model: Any, obs_rms: Any = None, clip_obs: float = 10.0, epsilon: float = 1e-8,
                 name: str = "SB3", metadata: dict | None = None):
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.name = name
        self.metadata = dict(metadata or {})

    @property
    def env_id(self) -> str | None:
        """The env id the policy was trained on (from its metadata), or None."""
        return self.metadata.get("env")

    @property
    def env_kwargs(self) -> dict:
        """The drive and interface kwargs the policy was trained with (from its metadata)."""
        return dict(self.metadata.get("env_kwargs") or {})

    def make_env(self, **overrides: Any) -> Any:
        """A gymnasium env with the interface this policy was trained with.

        Parameters
        ----------
        **overrides
            Further env kwargs (``task={"workpiece": ...}``, ``physics``, ...), merged config
            by config over the trained ones.  An interface setting (action, observation) may
            only repeat its trained value.

        Raises
        ------
        ValueError
            If the metadata names no env id, an override changes an interface kwarg, or the
            env's spaces do not match the model's.
        """
        import gymnasium as gym

        from millenv.envs import spawn_safe_id
        if not self.env_id:
            raise ValueError(f"{self.name}: no env id in the policy's metadata "
                             f"({self.metadata.get('source') or 'none found'}); make the env with gymnasium.make")
        from millenv.envs.config import interface_of, merge
        trained = self.env_kwargs
        kwargs = merge(trained, overrides)
        was, now = interface_of(trained), interface_of(kwargs)
        for cfg in now:
            for k, v in (now[cfg].items() if isinstance(now[cfg], dict) else [(None, now[cfg])]):
                old = was[cfg][k] if k is not None else was[cfg]
                if v != old:
                    name = cfg if k is None else f"{cfg}.{k}"
                    raise ValueError(f"{self.name}: {name} is part of the policy's interface: it must be "
                                     f"{old!r} (as trained), got {v!r}")
        env = gym.make(spawn_safe_id(self.env_id), **kwargs)
        self.check_env(env)
        return env

    @property
    def observation_space(self):
        return self.model.observation_space

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        o = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(o, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3 ``predict`` on the normalised observation."""
        obs = np.asarray(observation, dtype=np.float32)
        shape = self.model.observation_space.shape
        if obs.shape[-len(shape):] != shape:
            raise ValueError(f"{self.name}: observation shape {obs.shape} does not match the model's {shape}")
        return self.model.predict(self.normalize(obs), state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def check_env(self, env: Any) -> None:
        """``ValueError`` if ``env``'s observation/action spaces differ from the model's."""
        if env.observation_space.shape != self.model.observation_space.shape or \
                env.action_space.shape != self.model.action_space.shape:
            raise ValueError(f"{self.name}: model spaces {self.model.observation_space.shape}/"
                             f"{self.model.action_space.shape} do not match the env's "
                             f"{env.observation_space.shape}/{env.action_space.shape}")

    @property
    def filter_spec(self) -> FilterConfig | None:
        """The :class:`~agents.safety_filter.FilterConfig` of the safety filter the policy ships
        behind (its metadata's ``filter`` block), or None if it runs alone.

        Raises
        ------
        ValueError
            If the block is no filter config (:meth:`~agents.safety_filter.FilterConfig.from_dict`).
        """
        spec = self.metadata.get("filter")
        if not spec:
            return None
        from .safety_filter import FilterConfig
        return FilterConfig.from_dict(spec)

    def controller(self, env: Any) -> Any:
        """The policy as shipped, for ``env``: behind the
        :class:`~agents.safety_filter.PredictiveSafetyFilter` its metadata names (:attr:`filter_spec`),
        or alone.

        Parameters
        ----------
        env : gymnasium.Env
            An env with this policy's spaces (e.g. :meth:`make_env`); the filter's twin copies it.

        Returns
        -------
        object with ``predict``
        """
        self.check_env(env)
        config = self.filter_spec
        if config is None:
            return self
        from .safety_filter import PredictiveSafetyFilter
        return PredictiveSafetyFilter(self, env, config)

    def __repr__(self) -> str:
        return f"SB3Policy({self.name})"


def shipped_policy_path(task_id: str) -> Path:
    """The shipped policy zip of a learning task (``millenv.TASKS[task_id].policy``).

    Raises
    ------
    ValueError
        For an unknown or retired id (the message lists the current ids), or a task without a
        shipped policy.
    """
    from millenv.tasks import check_task_id, learning_ids
    task = check_task_id(task_id)
    if task.policy is None:
        raise ValueError(f"task {task_id!r} has no shipped policy; the tasks that have one: {learning_ids()}")
    from . import POLICIES_DIR
    return POLICIES_DIR / f"{task.policy}.zip"


def _is_task_id(path: str | os.PathLike) -> bool:
    """A registered-id-shaped string that is not a file: ``millenv/<Name>-v<N>``."""
    s = str(path)
    return s.startswith("millenv/") and not s.endswith(".zip") and not Path(s).exists()


def load_policy(path: str | os.PathLike, *, algo: str | None = None,
                vecnormalize: str | os.PathLike | None | bool = True, name: str | None = None) -> SB3Policy:
    """Load a PPO/SAC model zip, or a learning task's shipped policy, as an :class:`SB3Policy`.

    >>> pol = load_policy("millenv/RoboticMilling-Traditional-Realistic-v2")     # doctest: +SKIP
    >>> env = pol.make_env()
    >>> ctrl = pol.controller(env)          # behind the safety filter it ships with

    Parameters
    ----------
    path : path or str
        The model ``.zip``, or a learning task's id (``millenv.TASKS``): its shipped policy.
    algo : {"ppo", "ppo_lag", "sac"}, optional
        Detected from the file if not given.
    vecnormalize : path, True or False
        Observation statistics: a ``.pkl`` path, ``True`` to look for one beside the model
        (:func:`find_vecnormalize`), ``False`` for none.
    name : str, optional
        Display name (default: the file stem).

    Raises
    ------
    ValueError
        If a task id is unknown or retired (the message lists the current ids) or has no
        shipped policy; if the file is missing or not a PPO/SAC model, or if the model's metadata
        (:func:`policy_metadata`) says it was trained with VecNormalize and ``vecnormalize`` is
        True but no statistics file is found (the message names the files looked for).
    """
    import torch
    from stable_baselines3 import PPO, SAC

    if _is_task_id(path):
        p = shipped_policy_path(str(path))
        name = name or p.stem
    else:
        p = Path(path)
    if not p.is_file():
        raise ValueError(f"model file not found: {p}")
    algo = algo or _detect_algo(p)
    if algo == "ppo_lag":          # PPO-Lagrangian saves a plain PPO model (train.lagrangian)
        algo = "ppo"
    if algo not in ("ppo", "sac"):
        raise ValueError(f"algo must be 'ppo', 'ppo_lag' or 'sac', got {algo!r}")
    if torch.get_num_threads() > 1:
        torch.set_num_threads(1)
    model = {"ppo": PPO, "sac": SAC}[algo].load(str(p), device="cpu")
    rms, clip, eps = None, 10.0, 1e-8
    meta = policy_metadata(p)
    vn = find_vecnormalize(p) if vecnormalize is True else (Path(vecnormalize) if vecnormalize else None)
    if vecnormalize is True and vn is None and meta["normalize"]:
        looked = [str(c) for c in _vecnormalize_candidates(p)]
        raise ValueError(f"{p} was trained with VecNormalize (normalize in {meta['source']}) but its statistics "
                         f"file is missing: expected {looked[0]} (looked for {', '.join(looked)}); pass "
                         f"vecnormalize=PATH, or vecnormalize=False to run it on raw observations deliberately")
    if vn is not None:
        if not vn.is_file():
            raise ValueError(f"VecNormalize file not found: {vn}")
        with open(vn, "rb") as f:
            v = pickle.load(f)
        if getattr(v, "norm_obs", True):
            rms = v.obs_rms
        clip, eps = float(v.clip_obs), float(v.epsilon)
    return SB3Policy(model, rms, clip, eps, name=name or f"{algo.upper()}:{p.stem}",
                     metadata={**{k: meta[k] for k in ("source", "env", "env_kwargs", "normalize")},
                               "filter": (meta["raw"] or {}).get("filter")})
