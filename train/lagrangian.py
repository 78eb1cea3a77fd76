"""PPO-Lagrangian: PPO on the constraint cost ``info["cost"]`` with a PID-controlled multiplier.

Design (anchors: OmniSafe's ``PPOLag`` and Stooke, Achiam & Abbeel 2020, "Responsive Safety in
Reinforcement Learning by PID Lagrangian Methods", ICML):

* **Lagrangian reward, no separate cost critic.**  Every transition's reward becomes
  ``(r - lambda c) / (1 + lambda)`` (:class:`LagrangianCostPenalty`, below VecNormalize), and
  PPO's own value head learns the Lagrangian's value.  OmniSafe combines the advantages the same
  way, ``(A_r - lambda A_c) / (1 + lambda)``; with one critic the two are identical for a fixed
  lambda (GAE is linear in the reward), and the ``1 / (1 + lambda)`` keeps the reward's scale
  bounded as the multiplier grows, so VecNormalize's running statistics stay valid.  A second
  critic would only pay off when lambda moves fast relative to the value fit, which the PID
  damping prevents.  It also keeps the saved model a plain SB3 PPO (``PPO.load`` works).
* **PID multiplier** (Stooke et al., Alg. 2), updated once per rollout from the mean episode
  cost ``J_c`` of the episodes finished in it against the budget ``cost_limit``:
  ``I <- max(0, I + ki e)``, ``lambda = max(0, kp e + I + kd max(0, J_c - J_prev))`` with
  ``e = min(J_c - d, error_clip)``, clipped to ``lambda_max``.  ``ki`` alone is the classical dual ascent; ``kp`` and ``kd`` damp
  its overshoot and oscillation.

The episode cost is ``sum_t info["cost"]``: the number of control intervals spent above
delta_ADM (fractionally), plus the process-limit components.  The multiplier's state is saved
with the model (``lagrangian_state``), so ``--resume`` continues it.  TensorBoard:
``lagrangian/lambda``, ``lagrangian/ep_cost``, ``lagrangian/cost_limit``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from millenv.validation import check_number

__all__ = ["PPOLag", "LagrangianCostPenalty", "pid_lagrangian_update", "check_lagrangian_params",
           "LAGRANGIAN_PARAMS"]

#: PPOLag's own constructor arguments: True where the value must be > 0, False where >= 0
LAGRANGIAN_PARAMS = {"cost_limit": False, "lagrangian_kp": False, "lagrangian_ki": False,
                     "lagrangian_kd": False, "lambda_init": False, "lambda_max": True,
                     "lagrangian_error_clip": True}


def check_lagrangian_params(params: Mapping[str, Any]) -> dict[str, float]:
    """The :data:`LAGRANGIAN_PARAMS` among ``params`` as floats, each checked.

    Parameters
    ----------
    params : mapping
        Any hyperparameters; keys that are not PPOLag's own are ignored.

    Returns
    -------
    dict
        The PPOLag settings found, as floats.

    Raises
    ------
    ValueError
        Naming the setting, its value and the allowed range (finite; ``> 0`` or ``>= 0``).
    """
    return {nm: check_number(nm, params[nm], 0.0, math.inf, lo_open=positive, hi_open=True)
            for nm, positive in LAGRANGIAN_PARAMS.items() if nm in params}


def pid_lagrangian_update(state: dict, ep_cost: float, cost_limit: float, kp: float, ki: float, kd: float,
                          lambda_max: float, error_clip: float = math.inf) -> dict:
    """One PID-Lagrangian step (Stooke et al. 2020, Alg. 2); returns the new state.

    ``state`` holds ``lambda``, ``integral`` and ``prev_cost`` (the last episode cost seen).
    The error ``J_c - d`` is clipped to ``error_clip`` so that the untrained policy's first
    episodes (hundreds of violating intervals) do not wind the integral up to ``lambda_max``,
    from where a budget near 0 would let it decay only at ``ki d`` per update.
    """
    err = min(ep_cost - cost_limit, error_clip)
    integral = max(0.0, state["integral"] + ki * err)
    deriv = max(0.0, ep_cost - state["prev_cost"]) if math.isfinite(state["prev_cost"]) else 0.0
    lam = min(lambda_max, max(0.0, kp * err + integral + kd * deriv))
    return {"lambda": lam, "integral": min(integral, lambda_max), "prev_cost": ep_cost}


class LagrangianCostPenalty(VecEnvWrapper):
    """Replace each reward by ``(r - lambda cost) / (1 + lambda)`` and collect episode costs.

    ``cost`` is ``info["cost"]`` (0 where absent).  ``multiplier`` is set by :class:`PPOLag`
    before every rollout.  Finished episodes' summed costs go to ``episode_costs``.
    """

    def __init__(self, venv: VecEnv):
        super().__init__(venv)
        self.multiplier = 0.0
        self._running = np.zeros(self.num_envs)
        self.episode_costs: deque = deque(maxlen=1000)

    def reset(self):
        self._running[:] = 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        cost = np.array([float(i.get("cost", 0.0)) for i in infos])
        self._running += cost
        lam = float(self.multiplier)
        rew = (np.asarray(rew, dtype=np.float64) - lam * cost) / (1.0 + lam)
        for i, d in enumerate(dones):
            infos[i]["lagrangian_cost"] = cost[i]
            if d:
                self.episode_costs.append(float(self._running[i]))
                infos[i]["episode_cost"] = float(self._running[i])
                self._running[i] = 0.0
        return obs, rew.astype(np.float32), dones, infos


def _find_penalty(env: Any) -> LagrangianCostPenalty | None:
    e = env
    while e is not None:
        if isinstance(e, LagrangianCostPenalty):
            return e
        e = getattr(e, "venv", None)
    return None


class PPOLag(PPO):
    """PPO with a PID Lagrangian multiplier on the episode cost (see the module docstring).

    Parameters
    ----------
    *args, **kwargs
        As :class:`stable_baselines3.PPO`.  ``env`` must contain a :class:`LagrangianCostPenalty`
        (``python -m train --algo ppo_lag`` inserts it below VecNormalize); ``learn`` raises a
        ``ValueError`` otherwise.
    cost_limit : float
        Budget d on the mean episode cost, >= 0 (cost units: control intervals in violation).
    lagrangian_kp, lagrangian_ki, lagrangian_kd : float
        PID gains, >= 0.
    lambda_init : float
        Starting multiplier, >= 0.
    lambda_max : float
        Upper bound of the multiplier, > 0.
    lagrangian_error_clip : float
        Upper clip of the cost error fed to the PID, > 0 (cost units).
    """

    def __init__(self, *args: Any, cost_limit: float = 0.5, lagrangian_kp: float = 0.05,
                 lagrangian_ki: float = 0.01, lagrangian_kd: float = 0.01, lambda_init: float = 0.0,
                 lambda_max: float = 100.0, lagrangian_error_clip: float = 20.0, **kwargs: Any):
        check_lagrangian_params({"cost_limit": cost_limit, "lagrangian_kp": lagrangian_kp,
                                 "lagrangian_ki": lagrangian_ki, "lagrangian_kd": lagrangian_kd,
                                 "lambda_init": lambda_init, "lambda_max": lambda_max,
                                 "lagrangian_error_clip": lagrangian_error_clip})
        self.lagrangian_error_clip = float(lagrangian_error_clip)
        self.cost_limit = float(cost_limit)
        self.lagrangian_kp, self.lagrangian_ki, self.lagrangian_kd = (float(lagrangian_kp), float(lagrangian_ki),
                                                                      float(lagrangian_kd))
        self.lambda_max = float(lambda_max)
        self.lagrangian_state = {"lambda": float(min(lambda_init, lambda_max)), "integral": float(lambda_init),
                                 "prev_cost": float("nan")}
        self._penalty: LagrangianCostPenalty | None = None
        super().__init__(*args, **kwargs)

    def set_env(self, env: Any, force_reset: bool = True) -> None:
        super().set_env(env, force_reset=force_reset)
        self._penalty = None

    def _penalty_env(self) -> LagrangianCostPenalty:
        if self._penalty is None:
            pen = _find_penalty(self.env)
            if pen is None:
                raise ValueError("PPOLag: the training env has no LagrangianCostPenalty wrapper; wrap the VecEnv "
                                 "(below VecNormalize) with train.lagrangian.LagrangianCostPenalty")
            self._penalty = pen
        return self._penalty

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
        pen = self._penalty_env()
        pen.multiplier = self.lagrangian_state["lambda"]
        pen.episode_costs.clear()
        ok = super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        costs = list(pen.episode_costs)
        if costs:
            jc = float(np.mean(costs))
            self.lagrangian_state = pid_lagrangian_update(self.lagrangian_state, jc, self.cost_limit,
                                                          self.lagrangian_kp, self.lagrangian_ki,
                                                          self.lagrangian_kd, self.lambda_max,
                                                          self.lagrangian_error_clip)
            self.logger.record("lagrangian/ep_cost", jc)
            self.logger.record("milling/ep_cost", jc)
        self.logger.record("lagrangian/lambda", self.lagrangian_state["lambda"])
        self.logger.record("lagrangian/cost_limit", self.cost_limit)
        return ok

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_penalty"]
