"""Wrappers for :class:`~millenv.envs.milling_feed.MillingFeedEnv`."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym


class SafetyGymnasiumWrapper(gym.Wrapper):
    """Return Safety-Gymnasium's 6-tuple ``(obs, reward, cost, terminated, truncated, info)``.

    The cost is ``info["cost"]`` of the wrapped env (see ``MillingFeedEnv``: the fraction of the
    interval with ``|delta_T| > delta_ADM`` plus the overload indicator); ``info`` keeps the
    ``cost_*`` components.  ``reset`` is unchanged (``(obs, info)``), as in Safety-Gymnasium.

    Examples
    --------
    >>> import gymnasium, millenv
    >>> from millenv.envs.wrappers import SafetyGymnasiumWrapper
    >>> env = SafetyGymnasiumWrapper(gymnasium.make("millenv/RoboticMilling-v0", length_mm=5.0))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, float(info.get("cost", 0.0)), terminated, truncated, info
