"""Learned policies: load an SB3 model (PPO or SAC) with its VecNormalize statistics behind the
same ``predict`` interface as the baselines."""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SB3Policy", "load_policy", "find_vecnormalize"]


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


def find_vecnormalize(model_path: str | os.PathLike) -> Path | None:
    """The VecNormalize statistics belonging to a model file, if any: ``<stem>_vecnormalize.pkl``,
    ``vecnormalize.pkl`` beside it (a run directory), or a checkpoint's
    ``rl_model_vecnormalize_<N>_steps.pkl``."""
    p = Path(model_path)
    cands = [p.with_name(p.stem + "_vecnormalize.pkl")]
    if p.name.startswith("rl_model_") and p.name.endswith("_steps.zip"):
        cands.append(p.with_name(p.name.replace("rl_model_", "rl_model_vecnormalize_").replace(".zip", ".pkl")))
    cands.append(p.with_name("vecnormalize.pkl"))
    for c in cands:
        if c.is_file():
            return c
    return None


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
                 name: str = "SB3"):
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.name = name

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

    def __repr__(self) -> str:
        return f"SB3Policy({self.name})"


def load_policy(path: str | os.PathLike, *, algo: str | None = None,
                vecnormalize: str | os.PathLike | None | bool = True, name: str | None = None) -> SB3Policy:
    """Load a PPO/SAC model zip as an :class:`SB3Policy`.

    Parameters
    ----------
    path : path
        The model ``.zip``.
    algo : {"ppo", "ppo_lag", "sac"}, optional
        Detected from the file if not given.
    vecnormalize : path, True or False
        Observation statistics: a ``.pkl`` path, ``True`` to look for one beside the model
        (:func:`find_vecnormalize`), ``False`` for none.
    name : str, optional
        Display name (default: the file stem).
    """
    import torch
    from stable_baselines3 import PPO, SAC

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
    vn = find_vecnormalize(p) if vecnormalize is True else (Path(vecnormalize) if vecnormalize else None)
    if vn is not None:
        if not vn.is_file():
            raise ValueError(f"VecNormalize file not found: {vn}")
        with open(vn, "rb") as f:
            v = pickle.load(f)
        if getattr(v, "norm_obs", True):
            rms = v.obs_rms
        clip, eps = float(v.clip_obs), float(v.epsilon)
    return SB3Policy(model, rms, clip, eps, name=name or f"{algo.upper()}:{p.stem}")
