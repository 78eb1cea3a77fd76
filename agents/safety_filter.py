"""Predictive safety filter: a digital twin of the pass checks every action before it is applied.

At each control interval :class:`PredictiveSafetyFilter` takes the wrapped policy's action and
asks a twin simulator, started from a snapshot of the plant's current state, what happens over
``horizon_s`` if that action is applied for the next interval and the *fallback* follows:
braking by ``fallback_decel`` of the feed per interval, or less where the action space cannot
brake that hard (a feed or removal-rate cut of ``max_feed_change`` per interval in the relative
and "mrr" modes).
The action is accepted if the predicted peak |delta_T| stays within ``margin * delta_ADM``;
otherwise the largest admissible action between the fallback's next action and the request is
found by a bracketed search.  Because the fallback of the last accepted action is itself
admissible, the filter always has an admissible plan (recursive feasibility, in the twin's model
and over its horizon, which must cover the braking and the transient that follows); if even the
fallback is predicted to violate (a cut that is infeasible at S_min), it brakes (the plan, or
action -1 if that is predicted better) and reports it.

The twin knows what a controller knows: the nominal parameters (``env.base_params``), never
the episode's randomised truth.  It adapts online from the policy's observation:

* the material: the measured interval-mean cutting force against the twin's prediction for
  the same interval updates a force scale (``k_f``), ``scale <- scale (F_meas / F_pred)^rate``
  (the first samples are averaged, ``rate = max(adapt_rate, 1/n)``); without a force sensor the
  interval-mean spindle power does the same (it is linear in the force coefficients);
* the deviation: the measured interval peak |delta_T| against the predicted one gives a bias
  (an exponentially weighted mean of the positive part, ``rate``) that is added to every
  prediction (unmodelled stiffness or backlash).

Either is used only if the observation holds it (``force_y``, else ``spindle_power``; ``dev_peak``
in the privileged mode).

Where a prediction starts (``state_source``): by default from a snapshot of the plant's full
state, which only a simulation has.  ``state_source="model"`` starts it from the twin's own
state instead, propagated from the pass's equilibrium start through every interval with the feed
the CNC commanded: with the spindle power for the material it needs nothing a cell lacks.  On a
noiseless nominal plant the two coincide (to rounding); with noisy sensors the model's state is
its own draw of the plant's, and how far its predicted peaks stray from the plant's is the
price of not measuring the state.  ``state_source="measured"`` writes into that model state,
before every prediction, what the CNC knows of the plant's drives
(``PassSimulator.write_measured``): its controller's own states and the resolver observers'
estimates of the motor angles and speeds; with ``link_gain`` it also moves the links toward the
angles the CNC's load-torque observers imply (a traditional drive's only motor-side evidence of
its links).  Until the first interval has been measured the filter does not let the feed rise.  Around a constant request of the largest feed the filter is a model-predictive feed
controller: :class:`GreedyTwin`.

Cost per check: one twin rollout of ``horizon_s`` (about 0.3 ms for 0.5 s at the fast fidelity);
an intervention adds ``bisection_steps`` more.  ``python -m eval.bench_env`` measures it.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from millenv.sim import kernel as K
from millenv.validation import check_choice, check_int, check_number

__all__ = ["PredictiveSafetyFilter", "GreedyTwin", "ConstantAction", "SafetyFilterWrapper"]


class ConstantAction:
    """A policy that always returns the same normalised action (SB3 ``predict``)."""

    name = "constant"

    def __init__(self, action: float = 1.0):
        self.action = np.array([float(action)], dtype=np.float32)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation)
        act = self.action if obs.ndim == 1 else np.tile(self.action, (obs.shape[0], 1))
        return act.copy(), state


def _has_load_observer(env: Any) -> bool:
    """Whether ``env``'s plant runs the CNC's load-torque observers, from its nominal parameters
    before any reset: ``PassSimulator.load_observer_on`` (domain randomisation leaves the
    effects alone, so every episode's plant agrees)."""
    eff = env.base_params.effects
    return bool(eff.load_observer_hz > 0.0 and env.drive != "dual" and eff.resolver_counts > 0)


def _millenv_env(env: Any):
    from millenv.envs.milling_feed import MillingFeedEnv
    u = getattr(env, "unwrapped", env)
    if not isinstance(u, MillingFeedEnv):
        raise ValueError(f"env must be a millenv MillingFeedEnv or a wrapper of one, got {type(env).__name__}")
    return u


class PredictiveSafetyFilter:
    """Wrap ``policy`` (anything with SB3's ``predict``) with a model-predictive safety filter.

    Parameters
    ----------
    policy : object with ``predict``
    env : gymnasium.Env
        The millenv env the policy acts in (possibly wrapped); the filter reads its plant's
        state (``env.unwrapped.simulator``) at every ``predict``, so it serves one env.
    horizon_s : float, optional
        Prediction horizon (s), > 0: the candidate for one control interval, then the fallback
        (None: :attr:`DEFAULT_HORIZON_S`).
    margin : float
        Admissible prediction as a fraction of delta_ADM, in (0, 1].
    bisection_steps : int
        Largest number of search rollouts when the request is rejected, [1, 20] (false position
        on the action, until the bracket's feeds differ by ``FEED_RTOL``, 0.5 %).
    adapt : bool
        Adapt the twin's force scale and deviation bias online (see the module docstring).
    adapt_rate : float
        Adaptation rate per interval, (0, 1].
    fallback_decel : float
        The fallback's largest relative feed cut per interval, (0, 1] (default 20 %): braking
        to S_min at once excites a deceleration transient of delta_T that can itself violate,
        so the fallback brakes no harder than this, and no harder than the action space allows.
    twin_noise : {"own", "plant"}
        The twin's sensor noise (presets with noisy sensors only): ``"own"`` (default) draws
        its own, as a real twin must, since it cannot know the noise to come; ``"plant"`` replays
        the plant's stream from the snapshot, a hindsight prediction that only the Oracle uses.
    state_source : {"plant", "model", "measured"}
        Where each prediction starts: ``"plant"`` (default) from a snapshot of the plant's full
        state, which a simulation has and a cell does not (the link-side state of an elastic
        gear is not measured); ``"model"`` from the twin's own state, propagated from the
        pass's static-equilibrium start through every interval with the feed the CNC commanded
        (an open-loop observer of the nominal model, corrected only through the force scale):
        what a cell can run, from its CNC and the signals the observation holds;
        ``"measured"``: that model state with the CNC's controller states and the resolver
        observers' estimates of the motor angles and speeds written in before every
        prediction, which a cell's CNC holds too.
    max_feed_rise : float, optional
        Let the feed rise by at most this fraction per interval, in (0, 10] (default: no
        limit).  A step of the feed steps the cutting force, which rings the links behind their
        elastic gears; a twin that measures no link state cannot follow that ringing, and its
        predictions err most right after a step (traditional drive, realistic task:
        ``docs/safe-control.md``).
    link_gain : float
        With ``state_source="measured"``, move each member's link angles this fraction, in
        [0, 1] (default 0: not at all), toward the link angles the CNC's load-torque observers
        imply (``PassSimulator.link_estimate``; traditional drive, realistic preset): the gear
        torque they estimate from the rotor's response to its known torque, through the gear's
        stiffness and backlash, is the only motor-side evidence of the link.
    ensemble : int
        Members of the twin's state, in [1, 16] (default 1): each prediction is the largest
        over the members, each propagated with its own draw of the sensor noise (with a model
        state, its own estimate of the unmeasured states).  The cost grows with the members.
    name : str, optional

    Raises
    ------
    ValueError
        If a parameter is out of range, or ``link_gain > 0`` on an env whose CNC runs no
        load-torque observers (``effects.load_observer_hz == 0``, a dual drive, no resolver).

    Attributes
    ----------
    interventions, steps, infeasible_steps, twin_failures, bad_requests : int
        Counters since construction (or :meth:`reset_counters`); ``bad_requests``: steps
        without a request to filter (a non-finite action, a policy that raised or returned
        no single number), each one an intervention too.
    last : dict
        The last decision: ``requested_feed_mm_s`` (NaN without a finite request),
        ``feed_mm_s``, ``predicted_peak_um``, ``intervened`` (the filter changed the request:
        bounded it, or applied its fallback for want of one), ``infeasible``, ``twin_failed``,
        ``force_scale``, ``deviation_bias_um``, ``requested_action`` (as the policy gave it;
        NaN if it gave none), ``action`` (the one applied), ``clipped`` (the request lay
        outside [-1, 1], which the env clips the same way: the env's mapping, not an
        intervention) and ``reason`` (why the filter intervened, e.g. ``"predicted
        violation"``, ``"nothing measured yet: no rise"``, ``"non-finite request"``, ``"policy
        raised ValueError: ..."``; None if it did not).

    Notes
    -----
    :meth:`predict` never passes a policy's exception out (``KeyboardInterrupt`` and
    ``SystemExit`` aside): a policy that raises, or returns NaN, +-inf or an action of the
    wrong shape, gets the fallback (braking by ``fallback_decel``, or -1 if that is predicted
    better) and the report says why.
    """

    #: the prediction horizon (s) when none is given
    DEFAULT_HORIZON_S = 0.5
    #: where a prediction starts (see ``state_source``)
    STATE_SOURCES = ("plant", "model", "measured")
    #: the largest ``ensemble``
    MAX_ENSEMBLE = 16

    def __init__(self, policy: Any, env: Any, horizon_s: float | None = DEFAULT_HORIZON_S, margin: float = 0.98,
                 bisection_steps: int = 8, adapt: bool = True, adapt_rate: float = 0.3,
                 fallback_decel: float = 0.2, twin_noise: str = "own", state_source: str = "plant",
                 max_feed_rise: float | None = None, ensemble: int = 1, link_gain: float = 0.0,
                 name: str | None = None):
        if not hasattr(policy, "predict"):
            raise ValueError(f"policy must have SB3's predict(), got {type(policy).__name__}")
        self.env = _millenv_env(env)
        horizon_s = check_number("horizon_s", self.DEFAULT_HORIZON_S if horizon_s is None else horizon_s,
                                 0.0, 10.0, lo_open=True)
        margin = check_number("margin", margin, 0.0, 1.0, lo_open=True)
        bisection_steps = check_int("bisection_steps", bisection_steps, 1, 20)
        adapt_rate = check_number("adapt_rate", adapt_rate, 0.0, 1.0, lo_open=True)
        fallback_decel = check_number("fallback_decel", fallback_decel, 0.0, 1.0, lo_open=True)
        self.fallback_decel = fallback_decel
        self.max_feed_rise = None if max_feed_rise is None else check_number("max_feed_rise", max_feed_rise,
                                                                             0.0, 10.0, lo_open=True)
        self.twin_noise = check_choice("twin_noise", twin_noise, ("own", "plant"))
        ensemble = check_int("ensemble", ensemble, 1, self.MAX_ENSEMBLE)
        if ensemble > 1 and self.twin_noise == "plant":
            raise ValueError("ensemble > 1 needs twin_noise='own': with the plant's noise every member is the same")
        self.ensemble = ensemble
        self.state_source = check_choice("state_source", state_source, self.STATE_SOURCES)
        self.link_gain = check_number("link_gain", link_gain, 0.0, 1.0)
        if self.link_gain > 0.0 and self.state_source != "measured":
            raise ValueError(f"link_gain = {self.link_gain:g} corrects the measured state's links; "
                             f"state_source is {self.state_source!r} (use 'measured')")
        if self.link_gain > 0.0 and not _has_load_observer(self.env):
            # refused here, not at the first predict: there it would fail every step
            eff = self.env.base_params.effects
            raise ValueError(f"link_gain = {self.link_gain:g} with state_source='measured' needs the CNC's "
                             f"load-torque observers (effects.load_observer_hz > 0 on a traditional drive with "
                             f"a resolver, effects.resolver_counts > 0: the realistic preset, e.g. "
                             f"millenv/RoboticMilling-Traditional-Realistic-v2); this env has "
                             f"load_observer_hz = {eff.load_observer_hz:g}, drive = {self.env.drive!r}, "
                             f"resolver_counts = {eff.resolver_counts} (use link_gain=0 here)")
        if self.state_source != "plant" and self.twin_noise == "plant":
            raise ValueError('twin_noise="plant" replays the plant\'s noise from its snapshot; '
                             f'state_source={self.state_source!r} takes no plant snapshot (use twin_noise="own")')
        self.policy = policy
        self.horizon_s, self.margin = horizon_s, margin
        self.bisection_steps = bisection_steps
        self.adapt, self.adapt_rate = bool(adapt), adapt_rate
        self.name = name or f"{getattr(policy, 'name', type(policy).__name__)}+filter"
        names = list(self.env.obs_names)
        self._i_force = names.index("force_y") if "force_y" in names else None
        self._i_dev = names.index("dev_peak") if "dev_peak" in names else None
        # no force sensor: the spindle power measures the material instead
        self._i_power = names.index("spindle_power") if self._i_force is None and "spindle_power" in names else None
        self._rec = np.zeros((1, K.REC_SIZE))
        self._tab = np.zeros(1)
        self._twin = None
        self._twin_for = None
        self.reset_counters()

    # ------------------------------------------------------------------ bookkeeping
    def reset_counters(self) -> None:
        """Zero the intervention counters."""
        self.interventions = self.steps = self.infeasible_steps = self.twin_failures = self.bad_requests = 0
        self.last: dict = {}

    def new_episode(self) -> None:
        """Forget the episode's twin and estimates (called on ``episode_start``)."""
        self._twin_for = None

    def _episode_twin(self):
        """The twin for the env's current episode (rebuilt when the workpiece or plant changes)."""
        from millenv.sim.simulate import PassSimulator
        env = self.env
        plant = env.simulator
        if plant is None:
            raise RuntimeError("PredictiveSafetyFilter: reset the env before predict()")
        if self._twin is None or self._twin_for is not plant:
            if self.link_gain > 0.0 and not plant.load_observer_on:
                raise ValueError(f"link_gain = {self.link_gain:g} needs the plant's CNC to run load-torque "
                                 "observers (effects.load_observer_hz > 0, a traditional drive with a resolver: "
                                 "the realistic preset)")
            twin = PassSimulator(env.drive, env.workpiece, env.base_params, length_mm=env.length_mm,
                                 admissible_deviation_um=env.admissible_um, **env.shaper_kwargs)
            model_states = None
            if self.state_source != "plant":
                # the pass starts in static equilibrium at the commanded feed, where the CNC is
                twin.reset(env.feed_mm_s, s0_mm=plant.s_mm, seed=0)
                model_states = [twin.snapshot() for _ in range(self.ensemble)]
            # committed only once all of it is built: a failure above leaves no half-built episode
            # (the next call builds it again)
            self._twin, self._twin_for = twin, plant
            if model_states is not None:
                self._model_states = model_states
            self._scale, self._bias, self._n_meas = 1.0, 0.0, 0
            self._rollouts = 0
            self._last_action = None
            self._pending = None                 # (predicted mean |F|, peak, mean power) of the interval applied
        return self._twin

    @property
    def _model_state(self):
        """The first ensemble member's model state."""
        return self._model_states[0]

    def _own_noise(self, twin) -> None:
        """Give the twin a fresh draw of the sensor noise to come (one stream per rollout)."""
        self._rollouts += 1
        twin.rng[0] = np.uint64((0x2545F4914F6CDD1D + self._rollouts * 0x9E3779B97F4A7C15) % 2**64 or 1)

    def _start_state(self, twin) -> tuple:
        """The states a prediction starts from, one per ensemble member: the plant's, or the
        model's own (``state_source``), advanced through the interval the env applied since the
        last call, each member with its own draw of the noise."""
        env = self.env
        if self.state_source == "plant":
            return (env.simulator.snapshot(),) * self.ensemble
        from millenv.sim.simulate import SimulationDivergedError
        # the CNC's clock: the steps the plant ran since the model state's time
        steps = int(round((env.simulator.time_s - self._model_states[0].state[K.S_T]) / twin.dt))
        if steps > 0:                    # the interval just applied, at the feed the CNC commanded
            self._tab[0] = env.feed_mm_s * 1e-3
            states = list(self._model_states)    # replaced whole: a failure leaves the members in step
            for i, member in enumerate(states):
                twin.restore(member)
                self._own_noise(twin)
                try:
                    twin.advance(steps, self._tab, stats=twin.new_stats())
                except SimulationDivergedError:
                    twin.reset(env.feed_mm_s, s0_mm=env.simulator.s_mm, seed=0)   # start over, in equilibrium
                states[i] = twin.snapshot()
                if self.state_source == "measured":
                    env.simulator.write_measured(states[i].state, link_gain=self.link_gain, model=twin)
            self._model_states = states
        return tuple(self._model_states)

    def _learn(self, obs: np.ndarray) -> None:
        """Compare the interval just measured with the twin's prediction for it."""
        if not self.adapt or self._pending is None:
            return
        f_pred, peak_pred, p_pred = self._pending
        self._pending = None
        self._n_meas += 1
        r = max(self.adapt_rate, 1.0 / self._n_meas)    # a running mean of the first samples, then EMA
        meas, pred = math.nan, math.nan
        if self._i_force is not None:
            meas, pred = abs(float(obs[self._i_force])) * self.env.force_scale_n, f_pred
        elif self._i_power is not None:
            meas, pred = float(obs[self._i_power]) * self.env.spindle_power_scale_w, p_pred
        if pred > 1.0 and meas > 1.0:                   # N or W: a cut, not air
            ratio = min(2.0, max(0.5, meas / pred))
            self._scale = min(5.0, max(0.2, self._scale * ratio ** r))
            self._twin.set_force_scale(self._scale)
        if self._i_dev is not None and math.isfinite(peak_pred):
            err = float(obs[self._i_dev]) * self.env.admissible_um - peak_pred
            self._bias = (1 - r) * self._bias + r * max(0.0, err)

    # ------------------------------------------------------------------ prediction
    def _rollout(self, twin, snaps: tuple, action: float, limit: float = math.inf) -> tuple[float, float, float, float]:
        """Rollouts of ``action`` from every ensemble member's state (:meth:`_rollout_one`):
        the largest peaks, and the members' mean force and power (what the material estimate
        compares with the measurement: the mean has less of the members' noise).  Stops at the
        first member whose peak exceeds ``limit`` (the candidate is rejected either way)."""
        res = []
        for snap in snaps:
            r = self._rollout_one(twin, snap, action, limit)
            res.append(r)
            if not r[0] <= limit:
                break
        if len(res) == 1:
            return res[0]

        def mean(i: int) -> float:      # exactly the value when the members agree (noise-free presets)
            x0 = res[0][i]
            return x0 + sum(r[i] - x0 for r in res[1:]) / len(res)
        return max(r[0] for r in res), mean(1), max(r[2] for r in res), mean(3)

    def _rollout_one(self, twin, snap, action: float, limit: float = math.inf) -> tuple[float, float, float, float]:
        """Twin rollout of ``action`` for one interval, then the fallback, to ``horizon_s``.
        Returns (peak |delta_T| in um over the horizon, mean |F_Y|, peak and mean spindle power
        in the first interval); stops early once the peak exceeds ``limit`` (the candidate is
        rejected either way)."""
        from millenv.sim.simulate import SimulationDivergedError
        env = self.env
        twin.restore(snap)
        # the snapshot carries the plant's sensor-noise stream; a real twin cannot know the noise
        # to come, so it draws its own (no effect on noise-free presets)
        if self.twin_noise == "own":
            self._own_noise(twin)
        else:
            self._rollouts += 1
        n_int = max(1, int(round(env.control_interval_s / twin.dt)))
        n_total = max(1, int(round(self.horizon_s / env.control_interval_s)))
        feed, q = env.feed_for_action(action)
        cur = feed
        tab = np.zeros(1)
        peak, f_first, peak_first, p_first = 0.0, 0.0, 0.0, 0.0
        try:
            for k in range(n_total):
                if k > 0:                    # fallback: brake, at most fallback_decel per interval
                    feed, q = env.feed_for_action(-1.0, s_mm=twin.s_mm, feed_mm_s=cur, q=q)
                    feed = max(feed, cur * (1.0 - self.fallback_decel))
                    cur = feed
                st = twin.new_stats()
                tab[0] = feed * 1e-3
                if k == 0 and self._i_power is not None:    # the interval's mean power, as observed
                    status, _, pos = twin.advance(n_int, tab, stats=st, record=self._rec, record_n=n_int)
                    p_first = float(self._rec[0, K.R_POWER]) if pos > 0 else 0.0
                else:
                    status, _, _ = twin.advance(n_int, tab, stats=st)
                peak = max(peak, st[K.ST_MAX_ABS] * 1e6)
                if k == 0:
                    dt = st[K.ST_TIME]
                    f_first = abs(st[K.ST_INT_FY] / dt) if dt > 0 else 0.0
                    peak_first = st[K.ST_MAX_ABS] * 1e6
                if status == K.STATUS_END or peak + self._bias > limit:
                    break
        except SimulationDivergedError:
            return math.inf, f_first, math.inf, p_first
        if not math.isfinite(peak):
            return math.inf, f_first, math.inf, p_first
        return peak + self._bias, f_first, peak_first, p_first

    def _search(self, twin, snap, limit: float, lo: tuple, hi: tuple) -> tuple[float, tuple]:
        """Largest admissible action in the bracket ``lo`` (admissible) .. ``hi`` (not): false
        position with the Illinois modification on ``peak - limit`` (the peak is smooth and
        monotone in the action), at most ``bisection_steps`` rollouts, until the bracket's feeds
        differ by ``FEED_RTOL``."""
        (a_lo, r_lo), (a_hi, r_hi) = lo, hi
        g_lo, g_hi = r_lo[0] - limit, (r_hi[0] - limit if math.isfinite(r_hi[0]) else math.inf)
        side = 0
        feed = self.env.feed_for_action
        for _ in range(self.bisection_steps):
            if feed(a_hi)[0] <= feed(a_lo)[0] * (1.0 + self.FEED_RTOL):
                break
            if math.isfinite(g_hi) and g_hi > g_lo:
                a = a_lo - g_lo * (a_hi - a_lo) / (g_hi - g_lo)
                a = min(a_hi - 0.1 * (a_hi - a_lo), max(a_lo + 0.1 * (a_hi - a_lo), a))
            else:
                a = 0.5 * (a_lo + a_hi)
            r = self._rollout(twin, snap, a, limit)
            g = r[0] - limit if math.isfinite(r[0]) else math.inf
            if g <= 0:
                a_lo, r_lo, g_lo = a, r, g
                if side == -1 and math.isfinite(g_hi):
                    g_hi *= 0.5
                side = -1
            else:
                a_hi, g_hi = a, g
                if side == 1:
                    g_lo *= 0.5
                side = 1
        return a_lo, r_lo

    #: the search stops when the feeds at the bracket's ends differ by this fraction
    FEED_RTOL = 0.005

    #: actions closer than this are the same action (float rounding of the action <-> feed maps)
    ACTION_ATOL = 1e-9
    #: the longest policy error message a report quotes
    REASON_CHARS = 200

    def filter_action(self, action: float, obs: np.ndarray | None = None) -> float:
        """The filtered action for the env's current state (one env, one action).

        Parameters
        ----------
        action : float
            The requested normalised action; outside [-1, 1] it is clipped as the env clips it
            (``last["clipped"]``).  NaN or +-inf is no request: the filter applies its fallback
            and reports it (``last["reason"] == "non-finite request"``).
        obs : numpy.ndarray, optional
            The observation the request answers (what the twin adapts from).

        Returns
        -------
        float
            The action to apply; :attr:`last` reports the decision.

        Raises
        ------
        ValueError
            If ``action`` is not a real number.
        """
        try:
            a = float(action)
        except (TypeError, ValueError):
            raise ValueError(f"action must be a real number (a finite one is filtered), got {action!r}") from None
        return self._decide(a, obs, None if math.isfinite(a) else "non-finite request")

    def _brake_harder(self, twin, snap, limit: float, a_fb: float, lo_r: tuple) -> tuple[float, tuple]:
        """The fallback ``a_fb`` (rollout ``lo_r``), or action -1 where the fallback is predicted
        to violate and -1 is predicted better."""
        if not lo_r[0] <= limit and a_fb > -1.0:
            hard = self._rollout(twin, snap, -1.0)
            if hard[0] < lo_r[0]:
                return -1.0, hard
        return a_fb, lo_r

    def _decide(self, action: float, obs: np.ndarray | None, bad: str | None) -> float:
        """:meth:`filter_action` for a float ``action``; ``bad``: why there is no request to
        filter (a non-finite action, a failed policy), the fallback then applies."""
        env = self.env
        twin = self._episode_twin()
        if obs is not None:
            self._learn(np.asarray(obs, float).reshape(-1))
        snap = self._start_state(twin)
        limit = self.margin * env.admissible_um
        reasons = []
        if bad is not None:
            # no request to bound: the fallback the last check's plan ends in (the filter's answer
            # to an unsafe request), never a silent -1 nor a clip of +-inf to the action's range
            reasons.append(bad)
            cur = env.feed_mm_s
            a_fb = env.action_for_feed(max(env.feed_for_action(-1.0)[0], cur * (1.0 - self.fallback_decel)))
            chosen, (peak, f1, p1, w1) = self._brake_harder(twin, snap, limit, a_fb, self._rollout(twin, snap, a_fb))
            intervened, infeasible, clipped = True, not peak <= limit, False
            if infeasible:
                reasons.append("the fallback is predicted to violate (infeasible)")
        else:
            a_req = min(1.0, max(-1.0, action))
            clipped = a_req != action        # the env clips it the same way: not the filter's doing
            capped = False
            if self.adapt and self._n_meas == 0:
                # nothing measured yet (the material may differ from the model): do not speed up
                a_cap = env.action_for_feed(env.feed_mm_s)
                if a_req > a_cap + self.ACTION_ATOL:
                    capped = True
                    reasons.append("nothing measured yet: no rise")
                a_req = min(a_req, a_cap)
            rise_capped = False
            if self.max_feed_rise is not None:
                # a step of the feed excites the link modes, which a twin without link sensors cannot follow
                cap = env.feed_mm_s * (1.0 + self.max_feed_rise)
                if env.feed_for_action(a_req)[0] > cap:
                    a_req, rise_capped = min(a_req, env.action_for_feed(cap)), True
                    reasons.append("max_feed_rise")
            peak, f1, p1, w1 = self._rollout(twin, snap, a_req, limit)
            chosen, intervened, infeasible = a_req, rise_capped or capped, False
            if not peak <= limit:
                intervened = True
                reasons.append("predicted violation")
                # the lower bracket is the fallback's own next action (the plan the last check accepted)
                cur = env.feed_mm_s
                a_fb = min(a_req, env.action_for_feed(max(env.feed_for_action(-1.0)[0], cur * (1.0 - self.fallback_decel))))
                hi_r = (peak, f1, p1, w1)
                # warm start: the last chosen action, where the limit was last found, is usually admissible
                a_prev = self._last_action
                if a_prev is not None and a_fb < a_prev < a_req:
                    r_prev = self._rollout(twin, snap, a_prev, limit)
                    if r_prev[0] <= limit:
                        chosen, (peak, f1, p1, w1) = self._search(twin, snap, limit, (a_prev, r_prev), (a_req, hi_r))
                        a_fb = None
                    else:
                        a_req, hi_r = a_prev, r_prev
                if a_fb is not None:
                    lo_r = self._rollout(twin, snap, a_fb) if a_fb < a_req else hi_r
                    a_fb, lo_r = self._brake_harder(twin, snap, limit, a_fb, lo_r)
                    if not lo_r[0] <= limit:
                        chosen, infeasible = a_fb, True
                        peak, f1, p1, w1 = lo_r
                        reasons.append("the fallback is predicted to violate (infeasible)")
                    else:
                        chosen, (peak, f1, p1, w1) = self._search(twin, snap, limit, (a_fb, lo_r), (a_req, hi_r))
        twin_failed = not math.isfinite(peak)
        if twin_failed:
            reasons.append("twin failed")
        self._last_action = chosen
        self.steps += 1
        self.interventions += int(intervened)
        self.infeasible_steps += int(infeasible)
        self.twin_failures += int(twin_failed)
        self.bad_requests += int(bad is not None)
        self._pending = (f1, p1, w1) if not twin_failed else None
        self.last = {"requested_feed_mm_s": env.feed_for_action(action)[0] if bad is None else math.nan,
                     "feed_mm_s": env.feed_for_action(chosen)[0], "predicted_peak_um": peak,
                     "intervened": intervened, "infeasible": infeasible, "twin_failed": twin_failed,
                     "force_scale": self._scale, "deviation_bias_um": self._bias,
                     "requested_action": action, "action": chosen, "clipped": clipped,
                     "reason": "; ".join(reasons) if intervened else None}
        return chosen

    def applied(self, action: float) -> None:
        """Tell the filter that the env applied ``action`` instead of its last choice (DAgger's
        labelling in :mod:`train.distill`, an operator's override).  The next measurement is then
        compared with the twin's prediction for ``action`` (one more rollout), not for the choice,
        so the online estimates stay right; the next check's warm start is ``action``."""
        a = min(1.0, max(-1.0, float(action)))
        if self._last_action is None or a == self._last_action:
            return
        twin = self._episode_twin()
        peak, f1, p1, w1 = self._rollout(twin, self._start_state(twin), a)
        self._pending = (f1, p1, w1) if math.isfinite(peak) else None
        self._last_action = a

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict`` of the wrapped policy, filtered (a single observation)."""
        obs = np.asarray(observation)
        if obs.ndim != 1:
            if obs.shape[0] != 1:
                raise ValueError("PredictiveSafetyFilter serves one env: pass a single observation")
            obs = obs[0]
        if episode_start is not None and bool(np.asarray(episode_start).reshape(-1)[0]):
            self.new_episode()
        try:
            action, state = self.policy.predict(observation, state=state, episode_start=episode_start,
                                                deterministic=deterministic)
            a, bad = self._policy_action(action)
        except Exception as e:       # noqa: BLE001 -- a failing policy gets the fallback, not the cell stopped
            msg = f"policy raised {type(e).__name__}: {e}"
            a, bad = math.nan, (msg if len(msg) <= self.REASON_CHARS else msg[:self.REASON_CHARS - 3] + "...")
        out = np.array([self._decide(a, obs, bad)], dtype=np.float32)
        return (out if np.asarray(observation).ndim == 1 else out[None]), state

    @staticmethod
    def _policy_action(action: Any) -> tuple[float, str | None]:
        """The policy's action as a float, and why it is no request (None if it is one)."""
        try:
            arr = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            return math.nan, f"policy returned a non-numeric action {action!r:.80}"
        if arr.size != 1:
            return math.nan, f"policy returned an action of shape {arr.shape}, expected (1,)"
        a = float(arr.reshape(-1)[0])
        return a, (None if math.isfinite(a) else "non-finite request")

    def check_env(self, env: Any) -> None:
        if _millenv_env(env) is not self.env:
            raise ValueError(f"{self.name}: the filter was built for another env instance")
        if hasattr(self.policy, "check_env"):
            self.policy.check_env(env)

    def __repr__(self) -> str:
        return (f"PredictiveSafetyFilter({self.policy!r}, horizon_s={self.horizon_s}, "
                f"margin={self.margin}, state_source={self.state_source!r}, max_feed_rise={self.max_feed_rise}, "
                f"ensemble={self.ensemble}, link_gain={self.link_gain})")


class GreedyTwin(PredictiveSafetyFilter):
    """Model-predictive feed control: the safety filter around a constant request for the largest
    action (the fastest feed the twin predicts admissible, at every interval)."""

    def __init__(self, env: Any, horizon_s: float | None = PredictiveSafetyFilter.DEFAULT_HORIZON_S,
                 margin: float = 0.98, **kwargs: Any):
        kwargs.setdefault("name", "GreedyTwin")
        super().__init__(ConstantAction(1.0), env, horizon_s=horizon_s, margin=margin, **kwargs)


class SafetyFilterWrapper(gym.Wrapper):
    """The predictive filter as a Gymnasium wrapper: every action passed to :meth:`step` is
    filtered before the env applies it, and ``info`` reports the decision.

    Use it to put any agent (a training run included) behind the filter.  ``info`` gains
    ``filter_<key>`` for every key of :attr:`PredictiveSafetyFilter.last`: ``filter_intervened``
    (bool), ``filter_infeasible`` (bool), ``filter_twin_failed`` (bool),
    ``filter_requested_feed_mm_s``, ``filter_feed_mm_s``, ``filter_predicted_peak_um``,
    ``filter_force_scale``, ``filter_deviation_bias_um``, ``filter_requested_action``,
    ``filter_action``, ``filter_clipped`` (bool) and ``filter_reason`` (str or None).

    Parameters
    ----------
    env : gymnasium.Env
        A millenv env (possibly wrapped).
    **filter_kwargs
        As :class:`PredictiveSafetyFilter` (``horizon_s``, ``margin``, ...).
    """

    def __init__(self, env: Any, **filter_kwargs: Any):
        super().__init__(env)
        self.filter = PredictiveSafetyFilter(ConstantAction(0.0), env, **filter_kwargs)
        self._obs = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.filter.new_episode()
        self._obs = obs
        return obs, info

    def step(self, action: Any):
        from millenv.envs.milling_feed import MillingFeedEnv
        a = MillingFeedEnv.check_action(action)        # the bare env's own check: the same errors
        filt = self.filter.filter_action(a, self._obs)
        obs, reward, terminated, truncated, info = self.env.step(np.array([filt], np.float32))
        info.update({f"filter_{k}": v for k, v in self.filter.last.items()})
        self._obs = obs
        return obs, reward, terminated, truncated, info
