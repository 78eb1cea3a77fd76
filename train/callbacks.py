"""Callbacks: milling metrics in TensorBoard (with the episode constraint cost and its budget),
an evaluation callback that logs them too, and a tqdm progress bar that survives ``--resume``.

They read only the per-step ``info`` dicts SB3 collects (``mrr_mm3_s``, ``interval_s``,
``cost``, and the terminal step's pass metrics), so they work with any wrapper stack and as
RL Zoo ``callback`` entries."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

__all__ = ["MillingMetricsCallback", "MillingEvalCallback", "TqdmCallback", "CUSTOM_SCALARS_LAYOUT",
           "episode_metrics"]

#: TensorBoard "Custom Scalars" dashboard: training vs evaluation episodes of the milling metrics
CUSTOM_SCALARS_LAYOUT = {
    "milling": {
        "episode MRR (mm^3/s)": ["Multiline", ["milling/episode_mrr_mm3_s", "eval/episode_mrr_mm3_s"]],
        "peak deviation (um)": ["Multiline", ["milling/peak_deviation_um", "eval/peak_deviation_um"]],
        "violation time (s)": ["Multiline", ["milling/violation_time_s", "eval/violation_time_s"]],
        "violation fraction of cycle": ["Multiline", ["milling/violation_fraction",
                                                      "eval/violation_fraction"]],
        "cycle time (s)": ["Multiline", ["milling/cycle_time_s", "eval/cycle_time_s"]],
        "success rate": ["Multiline", ["milling/is_success", "eval/success_rate"]],
        "episode cost (sum of info['cost'])": ["Multiline", ["milling/ep_cost", "eval/ep_cost",
                                                             "milling/cost_limit"]],
    }
}

def episode_metrics(info: dict, volume_mm3: float) -> dict[str, float]:
    """Milling metrics of a finished episode from its final ``info`` and the removed volume.

    Parameters
    ----------
    info : dict
        The ``info`` of the terminal step (has ``cycle_time_s``, ``violation_time_s``,
        ``peak_deviation_um``, ``is_success``).
    volume_mm3 : float
        Sum over the episode of ``mrr_mm3_s * interval_s``.

    Returns
    -------
    dict
        ``episode_mrr_mm3_s`` (volume / cycle time), ``peak_deviation_um``,
        ``violation_time_s``, ``violation_fraction`` (of the cycle time), ``cycle_time_s``,
        ``is_success``.
    """
    T = float(info["cycle_time_s"])
    viol = float(info["violation_time_s"])
    return {"episode_mrr_mm3_s": volume_mm3 / T if T > 0 else 0.0,
            "peak_deviation_um": float(info["peak_deviation_um"]),
            "violation_time_s": viol, "violation_fraction": viol / T if T > 0 else 0.0,
            "cycle_time_s": T, "is_success": float(bool(info["is_success"]))}


class MillingMetricsCallback(BaseCallback):
    """Log the milling metrics of every finished training episode (``milling/*``) and install
    the TensorBoard custom-scalars layout at the start of training.

    Besides the pass metrics of :func:`episode_metrics`, ``milling/ep_cost`` is the episode's
    constraint cost, the sum of ``info["cost"]`` over its steps (averaged over the episodes
    finished since the last dump), and ``milling/cost_limit`` the constraint budget per
    episode, if there is one.

    Parameters
    ----------
    cost_limit : float, optional
        The budget to log; default: the model's ``cost_limit`` attribute
        (:class:`train.lagrangian.PPOLag`), none for an unconstrained algorithm.
    verbose : int
    """

    def __init__(self, cost_limit: float | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.cost_limit = None if cost_limit is None else float(cost_limit)
        self._vol: np.ndarray | None = None
        self._cost: np.ndarray | None = None

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._vol, self._cost = np.zeros(n), np.zeros(n)
        if self.cost_limit is None and getattr(self.model, "cost_limit", None) is not None:
            self.cost_limit = float(self.model.cost_limit)
        _write_layout(self.logger)

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", [])
        dones = self.locals.get("dones", np.zeros(len(infos), bool))
        for i, info in enumerate(infos):
            self._vol[i] += float(info.get("mrr_mm3_s", 0.0)) * float(info.get("interval_s", 0.0))
            self._cost[i] += float(info.get("cost", 0.0))
            if "cycle_time_s" in info:
                for k, v in episode_metrics(info, self._vol[i]).items():
                    self.logger.record_mean(f"milling/{k}", v)
            if dones[i]:
                self.logger.record_mean("milling/ep_cost", float(self._cost[i]))
                if self.cost_limit is not None:
                    self.logger.record("milling/cost_limit", self.cost_limit)
                self._vol[i] = self._cost[i] = 0.0
        return True


def _write_layout(logger: Any) -> None:
    """Write the custom-scalars layout into the logger's TensorBoard directory (if any)."""
    from stable_baselines3.common.logger import TensorBoardOutputFormat
    for fmt in getattr(logger, "output_formats", []):
        if isinstance(fmt, TensorBoardOutputFormat):
            fmt.writer.add_custom_scalars(CUSTOM_SCALARS_LAYOUT)
            fmt.writer.flush()


class MillingEvalCallback(EvalCallback):
    """:class:`~stable_baselines3.common.callbacks.EvalCallback` that also records the milling
    metrics of the evaluation episodes (``eval/episode_mrr_mm3_s``, ``eval/peak_deviation_um``,
    ``eval/violation_time_s``, ``eval/violation_fraction``, ``eval/cycle_time_s``, and
    ``eval/ep_cost``, the sum of ``info["cost"]``), averaged over the evaluation episodes and
    dumped with ``eval/mean_reward``."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._vol: np.ndarray | None = None
        self._cost: np.ndarray | None = None

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self._vol = None          # evaluate_policy resets the env: no episode carries over
        return super()._on_step()

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        i = locals_["i"]
        info = locals_["info"]
        if self._vol is None or len(self._vol) != self.eval_env.num_envs:
            self._vol = np.zeros(self.eval_env.num_envs)
            self._cost = np.zeros(self.eval_env.num_envs)
        self._vol[i] += float(info.get("mrr_mm3_s", 0.0)) * float(info.get("interval_s", 0.0))
        self._cost[i] += float(info.get("cost", 0.0))
        if locals_["done"]:
            if "cycle_time_s" in info:
                for k, v in episode_metrics(info, self._vol[i]).items():
                    if k != "is_success":
                        self.logger.record_mean(f"eval/{k}", v)
            self.logger.record_mean("eval/ep_cost", float(self._cost[i]))
            self._vol[i] = self._cost[i] = 0.0


class TqdmCallback(BaseCallback):
    """A tqdm progress bar over the total number of timesteps (starts at the resumed count)."""

    def __init__(self, total_timesteps: int):
        super().__init__(0)
        self.total = int(total_timesteps)
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm
        self.bar = tqdm(total=self.total, initial=self.model.num_timesteps, unit="step",
                        dynamic_ncols=True, mininterval=2.0)

    def _on_step(self) -> bool:
        if self.bar is not None:
            self.bar.update(self.model.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            self.bar.close()
            self.bar = None
