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
        self.name = name or f"{getattr(policy, 'name', type(policy).__name__)}+shield"
        self.interventions = 0

    def check_env(self, env: Any) -> None:
        if hasattr(self.policy, "check_env"):
            self.policy.check_env(env)

    def _feed_of(self, action: np.ndarray, obs: np.ndarray) -> float:
        sp = self.spec
        a = float(np.clip(np.asarray(action, float).reshape(-1)[0], -1, 1))
        span = sp.feed_max_mm_s - sp.feed_min_mm_s
        if sp.action_mode == "absolute":
            return sp.feed_min_mm_s + 0.5 * (a + 1) * span
        cur = float(obs[self._i_feed]) * sp.feed_max_mm_s
        if sp.action_mode == "mrr":       # at an unchanged depth ahead
            return cur * (1.0 + a * sp.max_feed_change)
        return cur + a * sp.max_feed_change * span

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
                        act[i] = max(-1.0, (cap / max(cur, 1e-12) - 1.0) / self.spec.max_feed_change)
                    else:
                        act[i] = self.spec.feed_to_action(cap, o)
                    self.interventions += 1
        return (act[0] if single else act), state

    def __repr__(self) -> str:
        return f"DeviationShield({self.policy!r}, threshold={self.threshold})"
