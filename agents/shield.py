"""A deviation shield: a safety filter around any feed policy (e.g. a learned one).

When the last interval's peak |delta_T| (the privileged ``dev_peak`` observation, or any
measured estimate of it) exceeds ``threshold * delta_ADM``, the shield forbids feed increases
and cuts the feed proportionally to the excess: ``S <= S_now (1 - gain (dev - threshold))``.
Otherwise the wrapped policy's action passes unchanged.  It is reported as its own policy
("<name>+shield") in :mod:`eval.compare`, never folded into the learned policy's figures.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from millenv.envs.actions import ActionState

from .base import FeedEnvSpec

__all__ = ["DeviationShield"]


class DeviationShield:
    """Wrap ``policy`` (anything with SB3's ``predict``) with a deviation safety filter.

    Parameters
    ----------
    policy : object with ``predict``
    spec : FeedEnvSpec or gymnasium.Env
        The env the policy acts in (action mapping, observation layout).
    threshold : float
        Intervention level as a fraction of delta_ADM.
    gain : float
        Relative feed cut per unit of excess (in delta_ADM units).
    name : str, optional
    """

    def __init__(self, policy: Any, spec: FeedEnvSpec | Any, threshold: float = 0.97, gain: float = 5.0,
                 name: str | None = None):
        self.policy = policy
        self.spec = spec if isinstance(spec, FeedEnvSpec) else FeedEnvSpec.from_env(spec)
        if not 0 < threshold <= 1.5 or not gain >= 0:
            raise ValueError(f"threshold must lie in (0, 1.5] and gain >= 0, got {threshold!r}, {gain!r}")
        self.threshold, self.gain = float(threshold), float(gain)
        self._i_dev = self.spec.index("dev_peak")
        self._i_feed = self.spec.index("feed_cmd")
        self._actions = self.spec.action_type
        self.name = name or f"{getattr(policy, 'name', type(policy).__name__)}+shield"
        self.interventions = 0

    def check_env(self, env: Any) -> None:
        if hasattr(self.policy, "check_env"):
            self.policy.check_env(env)

    def _state(self, obs: np.ndarray, q_min: float = 0.0) -> ActionState:
        """The action state the observation gives: the commanded feed; for "mrr" the depth ahead
        is taken as unchanged (the spec's unit cross-section: the held quantity is the feed)."""
        cur = float(obs[self._i_feed]) * self.spec.feed_max_mm_s
        return ActionState(cur, max(cur, q_min), 1.0)

    def _feed_of(self, action: np.ndarray, obs: np.ndarray) -> float:
        """The feed ``action`` asks for (not clipped to the feed range: compared with the cap)."""
        a = float(np.clip(np.asarray(action, float).reshape(-1)[0], -1, 1))
        if a != a:                        # NaN asks for no feed: never capped (the env rejects it)
            return a
        return self._actions.to_feed(a, self._state(obs), clip=False)[0]

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        action, state = self.policy.predict(observation, state=state, episode_start=episode_start,
                                            deterministic=deterministic)
        obs = np.asarray(observation, float)
        single = obs.ndim == 1
        ob = obs[None] if single else obs
        act = np.array(action, dtype=np.float32).reshape(len(ob), -1)
        for i, o in enumerate(ob):
            dev = float(o[self._i_dev])
            if dev > self.threshold:
                cur = float(o[self._i_feed]) * self.spec.feed_max_mm_s
                cap = cur * max(0.0, 1.0 - self.gain * (dev - self.threshold))
                if self._feed_of(act[i], o) > cap:
                    if self.spec.action_mode == "mrr":     # cap the removal rate's change instead
                        act[i] = max(-1.0, self._actions.to_action(cap, self._state(o, 1e-12), clip=False))
                    else:
                        act[i] = self.spec.feed_to_action(cap, o)
                    self.interventions += 1
        return (act[0] if single else act), state

    def __repr__(self) -> str:
        return f"DeviationShield({self.policy!r}, threshold={self.threshold})"
