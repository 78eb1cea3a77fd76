"""Wrappers for :class:`~millenv.envs.milling_feed.MillingFeedEnv`: Safety-Gymnasium's 6-tuple
for one env and for a Gymnasium vector env.

The cost stays in ``info["cost"]`` (what SB3, RL Zoo and every 5-tuple wrapper pass through
unchanged); these wrappers only move it into the step tuple.  A 6-tuple wrapper must be the
outermost layer: anything stacked on top of it expects Gymnasium's 5-tuple.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

__all__ = ["SafetyGymnasiumWrapper", "SafetyGymnasiumVectorWrapper", "vector_cost"]


class SafetyGymnasiumWrapper(gym.Wrapper):
    """Return Safety-Gymnasium's 6-tuple ``(obs, reward, cost, terminated, truncated, info)``.

    The cost is ``info["cost"]`` of the wrapped env (see ``MillingFeedEnv``: the fraction of the
    interval with ``|delta_T| > delta_ADM`` plus the overload indicator); ``info`` keeps it and
    the ``cost_*`` components.  ``reset`` is unchanged (``(obs, info)``), as in Safety-Gymnasium.

    Put it on top of the whole stack (``TimeLimit``, ``Monitor``, training wrappers...): every
    Gymnasium wrapper passes ``info`` through, so the cost arrives intact; a wrapper above this
    one would receive six values where it expects five.  For a vector env use
    :class:`SafetyGymnasiumVectorWrapper`.

    Parameters
    ----------
    env : gymnasium.Env
        A (possibly wrapped) env whose ``step`` reports ``info["cost"]``.

    Raises
    ------
    TypeError
        If ``env`` is a ``gymnasium.vector.VectorEnv``.
    KeyError
        From ``step`` if the step's ``info`` has no ``"cost"`` (a missing cost is an error, not
        a zero cost).

    Examples
    --------
    >>> import gymnasium, millenv
    >>> from millenv.envs.wrappers import SafetyGymnasiumWrapper
    >>> env = SafetyGymnasiumWrapper(gymnasium.make("millenv/RoboticMilling-v0", length_mm=5.0))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
    """

    def __init__(self, env: gym.Env):
        if isinstance(env, gym.vector.VectorEnv):
            raise TypeError("SafetyGymnasiumWrapper wraps one env; for a gymnasium.vector.VectorEnv use "
                            "SafetyGymnasiumVectorWrapper")
        super().__init__(env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise KeyError(f"SafetyGymnasiumWrapper: the wrapped env's step info has no 'cost' "
                           f"(keys: {sorted(info)})")
        return obs, reward, float(info["cost"]), terminated, truncated, info


def vector_cost(infos: dict, num_envs: int) -> np.ndarray:
    """Per-env cost of one vector step from Gymnasium's batched ``infos``.

    ``infos["cost"]`` where its mask ``infos["_cost"]`` is set; 0 elsewhere (a sub-env that was
    reset in this step under ``AutoresetMode.NEXT_STEP`` reports the reset's info, which has no
    cost).  Under ``AutoresetMode.SAME_STEP`` the terminal step's info is in
    ``infos["final_info"]``, and its cost is taken from there.

    Parameters
    ----------
    infos : dict
        The batched info dict of ``VectorEnv.step``.
    num_envs : int

    Returns
    -------
    numpy.ndarray
        ``(num_envs,)`` float64.
    """
    cost = np.zeros(num_envs)
    if "cost" in infos:
        mask = np.asarray(infos.get("_cost", np.ones(num_envs, bool)), bool)
        cost = np.where(mask, np.asarray(infos["cost"], dtype=float), 0.0)
    final = infos.get("final_info")
    if isinstance(final, dict) and "cost" in final:
        mask = np.asarray(final.get("_cost", np.ones(num_envs, bool)), bool) & \
            np.asarray(infos.get("_final_info", np.ones(num_envs, bool)), bool)
        cost = np.where(mask, np.asarray(final["cost"], dtype=float), cost)
    return cost


class SafetyGymnasiumVectorWrapper(gym.vector.VectorWrapper):
    """Safety-Gymnasium's 6-tuple for a Gymnasium vector env: ``step`` returns ``(obs, rewards,
    costs, terminations, truncations, infos)`` with ``costs`` from :func:`vector_cost`.

    Use it as the outermost layer of a ``gymnasium.vector.SyncVectorEnv`` /
    ``AsyncVectorEnv`` (or ``gymnasium.make_vec``) of millenv envs; ``infos`` keeps ``"cost"``.

    Parameters
    ----------
    env : gymnasium.vector.VectorEnv

    Examples
    --------
    >>> import gymnasium
    >>> from millenv.envs.wrappers import SafetyGymnasiumVectorWrapper
    >>> venv = SafetyGymnasiumVectorWrapper(gymnasium.vector.SyncVectorEnv(
    ...     [lambda: gymnasium.make("millenv:millenv/RoboticMilling-v0", length_mm=2.0)] * 2))
    >>> obs, infos = venv.reset(seed=0)
    >>> obs, rewards, costs, terminations, truncations, infos = venv.step(venv.action_space.sample())
    >>> costs.shape
    (2,)
    """

    def __init__(self, env: gym.vector.VectorEnv):
        if not isinstance(env, gym.vector.VectorEnv):
            raise TypeError(f"SafetyGymnasiumVectorWrapper wraps a gymnasium.vector.VectorEnv, got "
                            f"{type(env).__name__}; for one env use SafetyGymnasiumWrapper")
        super().__init__(env)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        return obs, rewards, vector_cost(infos, self.num_envs), terminations, truncations, infos
