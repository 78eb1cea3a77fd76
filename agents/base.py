"""Common policy interface of the baselines and the learned policies.

Every policy has SB3's ``predict(obs, state=None, episode_start=None, deterministic=True) ->
(action, state)``, so the environment loop (and :mod:`eval.compare`) treats them alike.  The
baselines think in feeds (mm/s); :class:`FeedEnvSpec` converts a desired feed into the env's
normalised action, for the absolute and the relative action modes (with the env's own action
types, :mod:`millenv.envs.actions`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from millenv.envs.actions import ActionState, ActionType, action_type

__all__ = ["FeedEnvSpec", "FeedPolicy", "run_episode", "EpisodeResult"]


@dataclass(frozen=True)
class FeedEnvSpec:
    """What a feed policy needs to know about a :class:`~millenv.envs.milling_feed.MillingFeedEnv`.

    Parameters
    ----------
    drive : str
    feed_min_mm_s, feed_max_mm_s : float
        Action range [S_min, S_max].
    action_mode : {"absolute", "relative", "mrr"}
    max_feed_change : float
        Relative mode: largest change of S per step as a fraction of ``S_max - S_min``.
    obs_names : tuple of str
        Names of the observation entries (``env.unwrapped.obs_names``).
    length_mm : float
    admissible_um : float
        delta_ADM (um).
    control_interval_s : float
    spindle_power_w : float
        The spindle's rating (the scale of the ``spindle_power`` observation).
    """

    drive: str
    feed_min_mm_s: float
    feed_max_mm_s: float
    action_mode: str
    max_feed_change: float
    obs_names: tuple
    length_mm: float
    admissible_um: float
    control_interval_s: float
    spindle_power_w: float = 2000.0

    @classmethod
    def from_env(cls, env: Any) -> "FeedEnvSpec":
        """Read the spec of a (possibly wrapped) millenv environment."""
        u = getattr(env, "unwrapped", env)
        try:
            return cls(u.drive, float(u.feed_min), float(u.feed_max), u.action_mode,
                       float(u.max_feed_change), tuple(u.obs_names), float(u.length_mm),
                       float(u.admissible_um), float(u.control_interval_s),
                       float(u.base_params.process.spindle_power_w))
        except AttributeError as e:
            raise ValueError(f"env must be a millenv MillingFeedEnv (or a wrapper of one): {e}") from None

    @property
    def action_type(self) -> ActionType:
        """The env's :class:`~millenv.envs.actions.ActionType`.  The spec does not know the width
        of cut, so an "mrr" one has a unit cross-section (``B h^gamma = 1``): with the depth
        ahead unchanged, the held quantity is then the feed itself."""
        return action_type(self.action_mode, self.feed_min_mm_s, self.feed_max_mm_s, self.max_feed_change)

    def index(self, name: str) -> int:
        """Index of observation entry ``name``; ``ValueError`` if the layout lacks it."""
        try:
            return self.obs_names.index(name)
        except ValueError:
            raise ValueError(f"the observation has no {name!r} entry (entries: {list(self.obs_names)}); "
                             f"check observation_mode / force_sensor") from None

    def feed_to_action(self, feed_mm_s: float, obs: np.ndarray | None = None) -> np.ndarray:
        """Normalised action that commands ``feed_mm_s`` (clipped to the action range).

        In the relative mode the change is taken from the commanded feed in ``obs``
        (``feed_cmd * S_max``) and limited to one step's ``max_feed_change``.
        """
        s = min(self.feed_max_mm_s, max(self.feed_min_mm_s, float(feed_mm_s)))
        if self.action_mode == "mrr":
            raise ValueError("feed policies act in the 'absolute' or 'relative' action mode; the 'mrr' mode's "
                             "action depends on the depth ahead, which the observation does not determine")
        state = ActionState()
        if self.action_mode == "relative":
            if obs is None:
                raise ValueError("relative action mode: obs is needed to convert a feed to an action")
            state = ActionState(float(np.asarray(obs).reshape(-1)[self.index("feed_cmd")]) * self.feed_max_mm_s)
        return np.array([self.action_type.to_action(s, state)], dtype=np.float32)


class FeedPolicy:
    """Base class: a policy that decides a feed per step from one observation.

    Subclasses implement :meth:`feed` (and :meth:`reset` if they keep state).  :meth:`predict`
    accepts a single observation ``(n,)`` or a batch ``(n_envs, n)`` (SB3's convention) and
    returns actions of shape ``(1,)`` or ``(n_envs, 1)``; for a batch every row must come from
    the same kind of env, and stateful policies keep one state per row.

    Parameters
    ----------
    spec : FeedEnvSpec or gymnasium.Env
        The environment the policy acts in.
    """

    name = "feed_policy"

    def __init__(self, spec: FeedEnvSpec | Any):
        self.spec = spec if isinstance(spec, FeedEnvSpec) else FeedEnvSpec.from_env(spec)
        self._i_progress = self.spec.index("progress")
        self._last_progress: dict[int, float] = {}

    # -- to implement
    def feed(self, obs: np.ndarray, row: int = 0) -> float:
        """Desired feed (mm/s) for the next control interval."""
        raise NotImplementedError

    def reset(self, row: int | None = None) -> None:
        """Forget the episode state (of one row, or of all)."""

    # -- SB3 interface
    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict``: returns ``(action, state)`` (``state`` is passed through).

        A new episode is recognised from ``episode_start`` or from the progress observation
        going back, so the policy also works in a loop that does not pass ``episode_start``.
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None, :] if single else obs
        if batch.ndim != 2 or batch.shape[1] != len(self.spec.obs_names):
            raise ValueError(f"observation must have shape ({len(self.spec.obs_names)},) or "
                             f"(n_envs, {len(self.spec.obs_names)}), got {obs.shape}")
        starts = np.zeros(len(batch), bool) if episode_start is None else \
            np.broadcast_to(np.asarray(episode_start, bool).reshape(-1), (len(batch),))
        acts = np.empty((len(batch), 1), np.float32)
        for i, o in enumerate(batch):
            p = float(o[self._i_progress])
            if starts[i] or p < self._last_progress.get(i, -1.0) - 1e-9:
                self.reset(i)
            self._last_progress[i] = p
            acts[i] = self.spec.feed_to_action(self.feed(o, i), o)
        return (acts[0] if single else acts), state

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.predict(obs)[0]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec.drive})"


@dataclass
class EpisodeResult:
    """Metrics and per-step trace of one episode (see :func:`run_episode`)."""

    mrr_mm3_s: float
    cycle_time_s: float
    peak_deviation_um: float
    violation_time_s: float
    is_success: bool
    d_um: float
    episode_return: float
    steps: int
    finished: bool
    diverged: bool
    x_mm: np.ndarray
    feed_mm_s: np.ndarray
    deviation_um: np.ndarray
    depth_mm: np.ndarray

    @property
    def violation_fraction(self) -> float:
        return self.violation_time_s / self.cycle_time_s if self.cycle_time_s > 0 else 0.0

    def metrics(self) -> dict[str, float]:
        """Scalar metrics as a dict."""
        return {"mrr_mm3_s": self.mrr_mm3_s, "cycle_time_s": self.cycle_time_s,
                "peak_deviation_um": self.peak_deviation_um, "violation_time_s": self.violation_time_s,
                "violation_fraction": self.violation_fraction, "is_success": bool(self.is_success),
                "d_um": self.d_um, "episode_return": self.episode_return, "steps": self.steps,
                "finished": self.finished, "diverged": self.diverged}


def run_episode(env: Any, policy: Any, *, seed: int | None = None, options: dict | None = None,
                max_steps: int | None = None, deterministic: bool = True,
                stop: Callable[[dict], bool] | None = None, on_diverge: str = "raise") -> EpisodeResult:
    """Run one episode of ``policy`` (anything with SB3's ``predict``) in a single env.

    Parameters
    ----------
    env : gymnasium.Env
    policy : object with ``predict(obs, state, episode_start, deterministic)``
    seed, options
        Passed to ``env.reset``.
    max_steps : int, optional
        Stop after this many steps (the metrics then cover the partial pass).
    deterministic : bool
    stop : callable, optional
        ``stop(info) -> bool`` ends the episode early.
    on_diverge : {"raise", "stop"}
        On :class:`millenv.SimulationDivergedError` raised by ``env.step``: re-raise, or end the
        episode there and return the partial result with ``diverged=True`` (not finished, not a
        success).  A millenv env itself ends a diverged episode (``terminated`` with
        ``info["diverged"] = True``) without raising; that step counts (its reward and cost are
        the env's divergence penalty) and the result is ``diverged=True``, not finished,
        whatever ``on_diverge``.

    Returns
    -------
    EpisodeResult
        MRR is the removed volume over the cycle time (sum of ``mrr_mm3_s * interval_s`` /
        time); peak deviation and violation time are the env's full-rate episode statistics.
    """
    obs, info = env.reset(seed=seed, options=options)
    state, start = None, True
    xs, fs, ds, hs = [], [], [], []
    vol, ret, n, peak, viol, t = 0.0, 0.0, 0, 0.0, 0.0, 0.0
    done = diverged = False
    info = {}
    if on_diverge not in ("raise", "stop"):
        raise ValueError(f"on_diverge must be 'raise' or 'stop', got {on_diverge!r}")
    from millenv import SimulationDivergedError
    while not done:
        action, state = policy.predict(obs, state=state, episode_start=np.array([start]),
                                       deterministic=deterministic)
        start = False
        try:
            obs, r, term, trunc, info = env.step(action)
        except SimulationDivergedError:
            if on_diverge == "raise":
                raise
            diverged = True
            info = {}
            break
        n += 1
        ret += float(r)
        dt = float(info.get("interval_s", 0.0))
        vol += float(info["mrr_mm3_s"]) * dt
        t += dt
        peak = max(peak, float(info["deviation_um"]))
        viol += float(info.get("cost_deviation", 0.0)) * dt
        xs.append(float(info["x_mm"]))
        fs.append(float(info["feed_mm_s"]))
        ds.append(float(info["deviation_um"]))
        hs.append(float(info["depth_mm"]))
        if info.get("diverged", False):
            diverged = True
            break
        done = term or trunc or (max_steps is not None and n >= max_steps) or (stop is not None and stop(info))
    finished = "cycle_time_s" in info and not diverged
    if finished:
        T = float(info["cycle_time_s"])
        peak = float(info["peak_deviation_um"])
        viol = float(info["violation_time_s"])
        succ, d = bool(info["is_success"]), float(info["d_um"])
    else:
        T, succ, d = t, False, float("nan")
    return EpisodeResult(mrr_mm3_s=vol / T if T > 0 else 0.0, cycle_time_s=T, peak_deviation_um=peak,
                         violation_time_s=viol, is_success=succ, d_um=d, episode_return=ret, steps=n,
                         finished=finished, diverged=diverged, x_mm=np.array(xs), feed_mm_s=np.array(fs),
                         deviation_um=np.array(ds), depth_mm=np.array(hs))
