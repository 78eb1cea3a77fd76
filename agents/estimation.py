"""State estimation for a digital twin of the pass: the states its predictions start from.

:class:`StateEstimator` owns the twin (a :class:`~millenv.sim.simulate.PassSimulator` with the
nominal parameters, ``env.base_params``, never the episode's randomised truth) and, at every
control interval, gives the states a prediction starts from, one per ensemble member.  The
:class:`~agents.safety_filter.PredictiveSafetyFilter` (and :class:`~agents.safety_filter.GreedyTwin`,
the MPC baselines built on it) predicts from them; anything else that plans with the twin can.

Where a prediction starts (``state_source``): by default from a snapshot of the plant's full
state, which only a simulation has.  ``state_source="model"`` starts it from the twin's own
state instead, propagated from the pass's equilibrium start through every interval with the feed
the CNC commanded: with the spindle power for the material it needs nothing a cell lacks.  On a
noiseless nominal plant the two coincide (to rounding); with noisy sensors the model's state is
its own draw of the plant's, and how far its predicted peaks stray from the plant's is the price
of not measuring the state.  ``state_source="measured"`` writes into that model state, before
every prediction, what the CNC knows of the plant's drives (``PassSimulator.write_measured``):
its controller's own states and the resolver observers' estimates of the motor angles and
speeds; with ``link_gain`` it also moves the links toward the angles the CNC's load-torque
observers imply (a traditional drive's only motor-side evidence of its links), or, with
``link_source="encoder"``, toward what optional link-side encoders read (with
``link_window_ms``, toward a line fitted to their log over the interval's end less the twin's own
link angles, whose slope corrects the link speeds too).  An ``ensemble``
of members propagates the model state with a draw of the sensor noise each.  ``gear_scales``
makes the set a set of plants too: one twin per gear stiffness (a scale of the nominal), each
with its ``ensemble`` members, so that a prediction is the worst over the stiffnesses that are
still plausible (the gear stiffness is what the default sensors cannot tell from an unmodelled
backlash, ``python -m eval.identifiability``).  With ``plausibility`` the set shrinks to what the
sensors still allow, a multiple-model estimator (Magill 1965): every interval each stiffness's
members predict the interval just run from where they were, and the sensor means the observation
holds (motor and link encoder errors, motor currents, spindle power) weigh each model by its
innovations, each channel normalised by the models' mean squared innovation (a channel that no
model predicts better than another, the noise-dominated ones, does not discriminate), with a
forgetting factor; a model whose posterior falls below ``plausibility`` is left out of the
predictions (it keeps being propagated and weighed, and comes back if the evidence turns).

The twin adapts online from the observation (``adapt``):

* the material: the measured interval-mean cutting force against the twin's prediction for the
  same interval (:meth:`StateEstimator.expect`) updates a force scale (``k_f``),
  ``scale <- scale (F_meas / F_pred)^rate`` (the first samples are averaged,
  ``rate = max(adapt_rate, 1/n)``); without a force sensor the interval-mean spindle power does
  the same (it is linear in the force coefficients);
* the deviation: the measured interval peak |delta_T| against the predicted one gives a bias (an
  exponentially weighted mean of the positive part, ``rate``) to add to every prediction
  (unmodelled stiffness or backlash).

Either is used only if the observation holds it (``force_y``, else ``spindle_power``;
``dev_peak`` in the privileged mode).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from millenv.sim import kernel as K
from millenv.sim.simulate import SimSnapshot
from millenv.validation import check_choice, check_int, check_number, shown

__all__ = ["StateEstimator", "STATE_SOURCES", "MAX_ENSEMBLE", "MAX_GEAR_SCALES", "TWIN_NOISE", "check_state_settings",
           "check_gear_scales", "check_gear_settings", "MemberSnapshot"]

#: where a prediction starts (see the module docstring)
STATE_SOURCES = ("plant", "model", "measured")
#: the largest ensemble
MAX_ENSEMBLE = 16
#: the twin's sensor noise: its own draw, or the plant's stream replayed from the snapshot
TWIN_NOISE = ("own", "plant")
#: the most gear stiffnesses a twin set models
MAX_GEAR_SCALES = 5
#: the multiple-model weights' forgetting factor per interval (a memory of about 5 s at 50 ms)
MODEL_FORGETTING = 0.99
#: ... and the smoothing of each channel's mean squared innovation
INNOVATION_SMOOTHING = 0.05
#: the material scale's physical range: an estimate outside it is not trusted, and a set of gear
#: models is then planned against whole (the weights come from the same readings)
MATERIAL_SCALE_RANGE = (0.3, 3.0)


def check_gear_scales(gear_scales: Any) -> tuple[float, ...]:
    """The checked ``gear_scales``: a sequence of at most :data:`MAX_GEAR_SCALES` distinct gear
    stiffness scales, each within the randomisation limits
    (:data:`millenv.envs.milling_feed.DR_LIMITS`); () models the nominal gear alone.

    Raises
    ------
    ValueError
        Naming ``gear_scales``, the value and the allowed range.
    """
    from millenv.envs.milling_feed import DR_LIMITS
    lo, hi = DR_LIMITS["gear_stiffness_scale"]
    if gear_scales is None:
        return ()
    if isinstance(gear_scales, (str, bytes)) or not hasattr(gear_scales, "__iter__"):
        raise ValueError(f"gear_scales must be a sequence of gear stiffness scales in [{lo:g}, {hi:g}], "
                         f"got {shown(gear_scales)}")
    out = tuple(check_number("gear_scales", g, lo, hi) for g in gear_scales)
    if len(out) > MAX_GEAR_SCALES or len(set(out)) != len(out):
        raise ValueError(f"gear_scales must hold at most {MAX_GEAR_SCALES} distinct scales, got {shown(list(out))}")
    return out


def check_gear_settings(gear_scales: Any, plausibility: Any, state_source: str,
                        name: str = "plausibility") -> tuple[tuple[float, ...], float]:
    """The checked ``(gear_scales, plausibility)``: the one check of the gear set's settings
    (:class:`StateEstimator` and :class:`~agents.safety_filter.FilterConfig`, where the
    plausibility is called ``name``); :func:`check_gear_scales`, then ``plausibility`` in
    [0, 0.5), which needs two or more scales and a model state (``state_source`` not
    ``"plant"``).

    Raises
    ------
    ValueError
        Naming the setting, its value and what it needs.
    """
    gear_scales = check_gear_scales(gear_scales)
    plausibility = check_number(name, plausibility, 0.0, 0.5, hi_open=True)
    if plausibility > 0.0 and (len(gear_scales) < 2 or state_source == "plant"):
        raise ValueError(f"{name} = {plausibility:g} weighs two or more gear_scales by how well their model states "
                         f"predict the sensors: give gear_scales (got {list(gear_scales)}) and state_source 'model' "
                         f"or 'measured' (got {state_source!r})")
    return gear_scales, plausibility


class MemberSnapshot(SimSnapshot):
    """A member's state (a :class:`~millenv.sim.simulate.SimSnapshot`) and ``model``, the index
    of the plant model (in ``gear_scales``) it evolves under: :meth:`StateEstimator.restore`
    restores it into that model's twin."""

    def __init__(self, snap: SimSnapshot, model: int):
        super().__init__(snap.state, snap.stats, snap.rng, snap.init_force)
        object.__setattr__(self, "model", int(model))


def millenv_env(env: Any):
    """The bare :class:`~millenv.envs.milling_feed.MillingFeedEnv` of ``env`` (a wrapper's too)."""
    from millenv.envs.milling_feed import MillingFeedEnv
    u = getattr(env, "unwrapped", env)
    if not isinstance(u, MillingFeedEnv):
        raise ValueError(f"env must be a millenv MillingFeedEnv or a wrapper of one, got {type(env).__name__}")
    return u


def has_load_observer(env: Any) -> bool:
    """Whether ``env``'s plant runs the CNC's load-torque observers, from its nominal parameters
    before any reset: ``PassSimulator.load_observer_on`` (domain randomisation leaves the
    effects alone, so every episode's plant agrees)."""
    eff = env.base_params.effects
    return bool(eff.load_observer_hz > 0.0 and env.drive != "dual" and eff.resolver_counts > 0)


def has_link_encoders(env: Any) -> bool:
    """Whether ``env``'s plant has link-side encoders, from its nominal parameters before any
    reset (``millenv.sim.simulate.has_link_encoders``, as ``PassSimulator.link_encoders_on``)."""
    from millenv.sim.simulate import has_link_encoders as on
    return on(env.drive, env.base_params)


def check_state_settings(state_source: Any, ensemble: Any, link_gain: Any,
                         link_source: Any = "observer") -> tuple[str, int, float, str]:
    """The checked ``(state_source, ensemble, link_gain, link_source)``: the one check of these
    settings (:class:`StateEstimator` and :class:`~agents.safety_filter.FilterConfig` both use it).

    Raises
    ------
    ValueError
        If ``state_source`` is not one of :data:`STATE_SOURCES`, ``ensemble`` no integer in
        [1, :data:`MAX_ENSEMBLE`], ``link_gain`` outside [0, 1], ``link_gain > 0`` without
        ``state_source="measured"`` (it corrects the measured state's links), ``link_source``
        not one of ``LINK_SOURCES``, or ``"encoder"`` without ``link_gain > 0`` (it is where
        that correction takes the links from).
    """
    from millenv.sim.simulate import LINK_SOURCES
    state_source = check_choice("state_source", state_source, STATE_SOURCES)
    ensemble = check_int("ensemble", ensemble, 1, MAX_ENSEMBLE)
    link_gain = check_number("link_gain", link_gain, 0.0, 1.0)
    link_source = check_choice("link_source", link_source, LINK_SOURCES)
    if link_gain > 0.0 and state_source != "measured":
        raise ValueError(f"link_gain = {link_gain:g} corrects the measured state's links; "
                         f"state_source is {state_source!r} (use 'measured')")
    if link_source == "encoder" and link_gain == 0.0:
        raise ValueError("link_source = 'encoder' is where link_gain moves the measured state's links from; "
                         "link_gain is 0 (give link_gain in (0, 1] with state_source 'measured')")
    return state_source, ensemble, link_gain, link_source


class StateEstimator:
    """The twin of one env's pass and the states its predictions start from.

    Per control interval: :meth:`update` with the observation of the interval just run (the
    online adaptation), then :meth:`states` (the members' states now), then predictions from
    them with :meth:`restore`; :meth:`expect` records what the twin predicts for the interval
    about to run, which the next :meth:`update` compares with the measurement.

    Parameters
    ----------
    env : gymnasium.Env
        The millenv env (possibly wrapped) whose plant the twin follows (one env).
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
    ensemble : int
        Members of the twin's state, in [1, 16] (default 1), each propagated with its own draw
        of the sensor noise (with a model state, its own estimate of the unmeasured states).
    link_gain : float
        With ``state_source="measured"``, move each member's link angles this fraction, in
        [0, 1] (default 0: not at all), toward the link angles the CNC's load-torque observers
        imply (``PassSimulator.link_estimate``; traditional drive, realistic preset): the gear
        torque they estimate from the rotor's response to its known torque, through the gear's
        stiffness and backlash, is the only motor-side evidence of the link.
    link_source : {"observer", "encoder"}
        Where ``link_gain`` takes the link angles from: ``"observer"`` (default), the
        load-torque observers' estimate, which assumes the model's gear stiffness; ``"encoder"``,
        the link encoders' reading (``PassSimulator.link_encoder_reading``: the traditional
        drive's optional ``effects.secondary_link_encoders``, or the dual drive's own).
    link_window_ms : int
        With ``link_source="encoder"``: fit the encoders' reading less each member's own link
        angles over the last this many ms of the interval (in [0, 50]; default 0: the last
        reading alone), and move the angles ``link_gain`` of the fit's end value
        (``PassSimulator.write_measured``).
    link_speed_gain : float
        With ``link_window_ms``: move the link speeds this fraction, in [0, 1] (default 0), of
        the fit's slope.
    twin_noise : {"own", "plant"}
        The twin's sensor noise (presets with noisy sensors only): ``"own"`` (default) draws
        its own for every prediction, as a real twin must, since it cannot know the noise to
        come; ``"plant"`` replays the plant's stream from the snapshot, a hindsight prediction
        that only the Oracle uses (one member, ``state_source="plant"``).
    adapt : bool
        Adapt the twin's force scale and deviation bias online (see the module docstring).
    adapt_rate : float
        Adaptation rate per interval, (0, 1].
    model_params : MillingParams, optional
        The parameters the twin models the plant with (default: the env's nominal
        ``base_params``); the Oracle planned on a plant's truth passes that truth
        (``eval.compare --oracle-plant true``).
    gear_scales : sequence of float
        Model the plant as a set (default (): the one twin of ``model_params``): one twin per
        gear stiffness scale of ``model_params``, each scale within the randomisation limits
        [0.5, 2], at most 5; every one carries ``ensemble`` members, and a prediction is the
        worst over all (``PredictiveSafetyFilter``).  :meth:`twin` is the first scale's.
    plausibility : float
        In [0, 0.5): with two or more ``gear_scales`` and a model state (``state_source``
        ``"model"`` or ``"measured"``), leave out of the predictions every stiffness whose
        posterior probability falls below it (module docstring); 0 (default): plan against
        the whole set.

    Raises
    ------
    ValueError
        If a parameter is out of range, or ``link_gain > 0`` on an env whose CNC runs no
        load-torque observers (``effects.load_observer_hz == 0``, a dual drive, no resolver), or
        with ``link_source="encoder"`` no link encoders.

    Attributes
    ----------
    episode : int
        How many twins have been built (one per episode): a user that keeps per-episode state
        of its own (a filter's last action) compares it.
    """

    STATE_SOURCES = STATE_SOURCES
    MAX_ENSEMBLE = MAX_ENSEMBLE

    def __init__(self, env: Any, state_source: str = "plant", ensemble: int = 1, link_gain: float = 0.0, *,
                 link_source: str = "observer", twin_noise: str = "own", adapt: bool = True, adapt_rate: float = 0.3,
                 model_params: Any = None,
                 gear_scales: Any = (), plausibility: float = 0.0, link_window_ms: int = 0,
                 link_speed_gain: float = 0.0):
        from millenv.params import MillingParams
        self.env = millenv_env(env)
        if model_params is not None and not isinstance(model_params, MillingParams):
            raise ValueError(f"model_params must be a millenv.params.MillingParams or None, got {shown(model_params)}")
        self.model_params = model_params
        self.gear_scales, self.plausibility = check_gear_settings(gear_scales, plausibility, state_source)
        self._link_channel = has_link_encoders(self.env)      # the weights read the link encoders
        self.state_source, self.ensemble, self.link_gain, self.link_source = check_state_settings(
            state_source, ensemble, link_gain, link_source)
        from millenv.sim.simulate import check_link_fit
        self.link_window_ms, self.link_speed_gain = check_link_fit(link_window_ms, link_speed_gain, self.link_gain,
                                                                   self.link_source)
        self.twin_noise = check_choice("twin_noise", twin_noise, TWIN_NOISE)
        self.adapt, self.adapt_rate = bool(adapt), check_number("adapt_rate", adapt_rate, 0.0, 1.0, lo_open=True)
        if self.ensemble > 1 and self.twin_noise == "plant":
            raise ValueError("ensemble > 1 needs twin_noise='own': with the plant's noise every member is the same")
        if self.link_gain > 0.0 and self.link_source == "encoder" and not self._link_channel:
            raise ValueError("link_source = 'encoder' needs link encoders on the plant: the dual drive, or "
                             "effects.secondary_link_encoders = True on the traditional drive (e.g. "
                             "gymnasium.make(..., params={'effects.secondary_link_encoders': True})); this env's "
                             "traditional drive has none (use link_source 'observer')")
        if self.link_gain > 0.0 and self.link_source == "observer" and not has_load_observer(self.env):
            # refused here, not at the first prediction: there it would fail every step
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
        if self.plausibility > 0.0 and not self._link_channel:
            # after the errors: a setting refused is not warned about too.  Measured: on the
            # traditional realistic task the material and the stiffness confound
            warnings.warn(f"plausibility = {self.plausibility:g} on the {self.env.drive} drive: the gear weights are "
                          "not reliable there (the material estimate and the stiffness explain the same readings; "
                          "docs/safe-control.md, 'A robust twin set over the gear stiffness'); plan against the whole "
                          "set (plausibility 0) instead", UserWarning, stacklevel=2)
        names = list(self.env.obs_names)
        self._i_force = names.index("force_y") if "force_y" in names else None
        self._i_dev = names.index("dev_peak") if "dev_peak" in names else None
        # no force sensor: the spindle power measures the material instead
        self._i_power = names.index("spindle_power") if self._i_force is None and "spindle_power" in names else None
        self._tab = np.zeros(1)
        self._twin = None
        self._twins: list = []
        self._plant = None
        self._model_states: list | None = None
        self._weigh_states: list = []
        self._scale, self._bias, self._n_meas, self._draws, self._pending = 1.0, 0.0, 0, 0, None
        self._channels = self._sensor_channels(names)
        self._weigh_groups = self._weighing_groups()
        self._measured: np.ndarray | None = None      # the last observation's sensor means, for the weights
        self._wrec = np.zeros((1, K.REC_SIZE))        # a member's record row of the interval it is propagated
        # a member's link angles over the end of the interval it is propagated (no rows: no fit)
        from millenv.sim.simulate import LINK_LOG_ROWS
        self._member_log = np.full((LINK_LOG_ROWS if self.link_window_ms > 0 else 0, K.N_JOINTS), np.nan)
        self._loglik = np.zeros(max(1, len(self.gear_scales)))
        self._msq: np.ndarray | None = None
        self.episode = 0

    @classmethod
    def from_config(cls, env: Any, config: Any, **kwargs: Any) -> StateEstimator:
        """The estimator a :class:`~agents.safety_filter.FilterConfig` names (its
        ``state_source``, ``ensemble``, ``link_gain`` and ``gear_scales``); ``kwargs``:
        ``twin_noise``, ``adapt``, ``adapt_rate``, ``model_params``."""
        return cls(env, config.state_source, config.ensemble, config.link_gain, link_source=config.link_source,
                   gear_scales=config.gear_scales, plausibility=config.gear_plausibility,
                   link_window_ms=config.link_window_ms, link_speed_gain=config.link_speed_gain, **kwargs)

    # ------------------------------------------------------------------ the episode's twin
    def reset(self) -> None:
        """Forget the episode: the next call builds a new twin, at the plant's state then."""
        self._plant = None

    def twin(self):
        """The twin for the env's current episode, built anew after :meth:`reset` or when the
        env's plant object changes (a reset to another stock or parameters; a reset to the same
        ones keeps the plant, and so the twin: call :meth:`reset` at every episode start).

        Raises
        ------
        RuntimeError
            If the env has not been reset.
        """
        from millenv.sim.simulate import PassSimulator
        env = self.env
        plant = env.simulator
        if plant is None:
            raise RuntimeError("StateEstimator: reset the env before predicting from it (predict())")
        if self._twin is None or self._plant is not plant:
            if self.link_gain > 0.0 and self.link_source == "observer" and not plant.load_observer_on:
                raise ValueError(f"link_gain = {self.link_gain:g} needs the plant's CNC to run load-torque "
                                 "observers (effects.load_observer_hz > 0, a traditional drive with a resolver: "
                                 "the realistic preset)")
            twins = [PassSimulator(env.drive, env.workpiece, params, length_mm=env.length_mm,
                                   admissible_deviation_um=env.admissible_um, **env.shaper_kwargs)
                     for params in self._model_set()]
            model_states = None
            if self.state_source != "plant":
                # the pass starts in static equilibrium at the commanded feed, where the CNC is;
                # each model in its own
                model_states = []
                for k, twin in enumerate(twins):
                    twin.reset(env.feed_mm_s, s0_mm=plant.s_mm, seed=0)
                    model_states += [MemberSnapshot(twin.snapshot(), k) for _ in range(self.ensemble)]
                # each model's open-loop member for the weights (plausibility): its first member
                weigh_states = model_states[::self.ensemble]
            # committed only once all of it is built: a failure above leaves no half-built episode
            # (the next call builds it again)
            self._twin, self._twins, self._plant = twins[0], twins, plant
            if model_states is not None:
                self._model_states, self._weigh_states = model_states, weigh_states
            self._scale, self._bias, self._n_meas = 1.0, 0.0, 0
            self._loglik, self._msq, self._measured = np.zeros(len(twins)), None, None
            self._draws = 0
            self._pending = None                 # (predicted mean |F|, peak, mean power) of the interval applied
            self.episode += 1
        return self._twin

    def _model_set(self) -> list:
        """The parameters of each twin: ``model_params`` (or the env's nominal ones), with each
        of ``gear_scales``."""
        from millenv.envs.milling_feed import plant_params
        params = self.env.base_params if self.model_params is None else self.model_params
        if not self.gear_scales:
            return [params]
        return [plant_params(params, {"gear_stiffness_scale": g}) for g in self.gear_scales]

    @property
    def twins(self) -> tuple:
        """The episode's twins, one per model of the set (:meth:`twin` builds them)."""
        self.twin()
        return tuple(self._twins)

    # ------------------------------------------------------------------ per interval
    def update(self, observation: np.ndarray | None = None) -> None:
        """Learn from the interval just run: its measured force (or power) and peak against
        what :meth:`expect` was told the twin predicted for it (nothing without ``adapt``, an
        observation or a prediction).  Call it before :meth:`states`, which propagates the
        model state with what it learnt."""
        self.twin()
        if observation is not None and self.plausibility > 0.0:
            self._measured = self._sensor_means(np.asarray(observation, float).reshape(-1))
        if observation is None or not self.adapt or self._pending is None:
            return
        obs = np.asarray(observation, float).reshape(-1)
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
            for twin in self._twins:
                twin.set_force_scale(self._scale)
        if self._i_dev is not None and math.isfinite(peak_pred):
            err = float(obs[self._i_dev]) * self.env.admissible_um - peak_pred
            self._bias = (1 - r) * self._bias + r * max(0.0, err)

    def states(self) -> tuple:
        """The states a prediction starts from now, one :class:`~millenv.sim.simulate.SimSnapshot`
        per ensemble member: the plant's, or the model's own (``state_source``), advanced
        through the interval the env applied since the last call, each member with its own
        draw of the noise."""
        twin = self.twin()
        env = self.env
        if self.state_source == "plant":
            snap = env.simulator.snapshot()
            if len(self._twins) == 1:
                return (snap,) * self.ensemble
            return tuple(MemberSnapshot(snap, k) for k in range(len(self._twins)) for _ in range(self.ensemble))
        from millenv.sim.simulate import SimulationDivergedError
        # the CNC's clock: the steps the plant ran since the model state's time
        steps = int(round((env.simulator.time_s - self._model_states[0].state[K.S_T]) / twin.dt))
        if steps > 0:                    # the interval just applied, at the feed the CNC commanded
            self._tab[0] = env.feed_mm_s * 1e-3
            states = list(self._model_states)    # replaced whole: a failure leaves the members in step
            for i, member in enumerate(states):
                k = member.model
                twin = self._twins[k]
                twin.restore(member)
                self._own_noise(twin)
                log = self._member_log
                log.fill(np.nan)
                try:
                    # the member's own link angles where the CNC logs the encoders' (a fit's model)
                    twin.advance(steps, self._tab, stats=twin.new_stats(), link_log=log)
                except SimulationDivergedError:
                    twin.reset(env.feed_mm_s, s0_mm=env.simulator.s_mm, seed=0)   # start over, in equilibrium
                    log.fill(np.nan)
                states[i] = MemberSnapshot(twin.snapshot(), k)
                if self.state_source == "measured":
                    env.simulator.write_measured(states[i].state, link_gain=self.link_gain, model=twin,
                                                 link_source=self.link_source, link_window_ms=self.link_window_ms,
                                                 link_speed_gain=self.link_speed_gain, model_log=log)
            self._model_states = states
            if self.plausibility > 0.0:
                self._propagate_and_weigh(steps)
        if self.plausibility > 0.0:
            keep = self.plausible_models
            return tuple(m for m in self._model_states if m.model in keep)
        return tuple(self._model_states)

    # ------------------------------------------------------------------ the multiple-model weights
    @staticmethod
    def _sensor_channels(names: list[str]) -> dict[str, list[int]]:
        """The observation's indices of each sensor mean the weights use."""
        pick = {g: [i for i, n in enumerate(names) if n.startswith(g)]
                for g in ("motor_error_", "link_error_", "motor_torque_")}
        pick["spindle_power"] = [names.index("spindle_power")] if "spindle_power" in names else []
        return pick

    def _weighing_groups(self) -> tuple[str, ...]:
        """The sensor groups the weights read: on the traditional drive with its secondary link
        encoders those alone, since they measure the links and an open-loop member's motor-side
        means follow the plant's only loosely (measured on the nominal realistic task, random
        stock seed 0, the first 14 intervals: the link channels' normalised innovations summed
        0-1.9 for the true stiffness against 3.5-19 for 0.85 and 1.15, the motor encoders' 3-69
        for all three, and with them the weights picked 1.15); else every mean the observation
        holds (the link encoders on the dual drive)."""
        if self._link_channel and self.env.drive != "dual":
            return ("link",)
        return ("motor", *(("link",) if self._link_channel else ()), "torque",
                *(("power",) if self._channels["spindle_power"] else ()))

    def _sensor_means(self, obs: np.ndarray) -> np.ndarray:
        """The measured interval means of the weighing groups, in physical units (rad, torque
        ratio, W): the observation shows the encoder errors compressed (``slog``), and the
        traditional drive's secondary link encoders are the CNC's, not the observation's."""
        from millenv.envs.milling_feed import SLOG_X0_RAD
        c = self._channels

        def decoded(idx: list[int]) -> np.ndarray:
            x = obs[idx]
            return np.sign(x) * SLOG_X0_RAD * (10.0 ** np.abs(x) - 1.0)
        parts = {"motor": lambda: decoded(c["motor_error_"]),
                 "link": lambda: (decoded(c["link_error_"]) if self.env.drive == "dual"
                                  else self.env.link_encoder_error_rad),
                 "torque": lambda: obs[c["motor_torque_"]],
                 "power": lambda: obs[c["spindle_power"]] * self.env.spindle_power_scale_w}
        return np.concatenate([parts[g]() for g in self._weigh_groups])

    def _sensor_prediction(self, row: np.ndarray, twin) -> np.ndarray:
        """A twin's interval means (one record row) of the channels of :meth:`_sensor_means`."""
        from millenv.sim.simulate import joint_columns
        parts = {"motor": lambda: joint_columns(row[None, :], K.RJ_MOTOR_ERR)[0],
                 "link": lambda: joint_columns(row[None, :], K.RJ_LINK_ERR)[0],
                 "torque": lambda: joint_columns(row[None, :], K.RJ_TAU_M)[0] / twin.rated_torque_nm,
                 "power": lambda: np.array([row[K.R_POWER]])}
        return np.concatenate([parts[g]() for g in self._weigh_groups])

    def _propagate_and_weigh(self, steps: int) -> None:
        """Advance each model's open-loop member through the interval just applied and, if the
        observation of it was given (:meth:`update`), weigh the models by their predictions of
        it.  The weighing members are the models' own, never written with the plant's
        measurements: a member whose motor states are the plant's predicts the motor-side
        readings alike under any stiffness (and misleads the weights, measured on the
        traditional realistic task)."""
        from millenv.sim.simulate import SimulationDivergedError
        meas, weigh = self._measured, self._measured is not None
        self._measured = None
        pred = np.zeros((len(self._twins), len(meas))) if weigh else None
        states = list(self._weigh_states)
        for k, (twin, member) in enumerate(zip(self._twins, states)):
            twin.restore(member)
            self._own_noise(twin)
            try:
                _, _, pos = twin.advance(steps, self._tab, stats=twin.new_stats(), record=self._wrec if weigh else None,
                                         record_n=steps if weigh else None)
                if weigh:
                    if pos > 0:
                        pred[k] = self._sensor_prediction(self._wrec[0], twin)
                    else:
                        weigh = False            # the interval was cut short (the pass's end): no weights
            except SimulationDivergedError:
                twin.reset(self.env.feed_mm_s, s0_mm=self.env.simulator.s_mm, seed=0)
                weigh = False
            states[k] = MemberSnapshot(twin.snapshot(), k)
        self._weigh_states = states
        if weigh:
            self._weigh(pred, meas)

    def _weigh(self, pred: np.ndarray, meas: np.ndarray) -> None:
        """One interval's update of the models' log-likelihoods from their predictions
        ``pred`` (models x channels) of the measured means ``meas``."""
        r2 = (pred - meas[None, :]) ** 2
        m = r2.mean(axis=0)
        self._msq = m if self._msq is None else (1 - INNOVATION_SMOOTHING) * self._msq + INNOVATION_SMOOTHING * m
        ll = -0.5 * (r2 / (self._msq[None, :] + 1e-300)).sum(axis=1)
        self._loglik = MODEL_FORGETTING * self._loglik + ll
        self._loglik -= self._loglik.max()

    @property
    def model_probabilities(self) -> np.ndarray:
        """The posterior probability of each of ``gear_scales`` (uniform until weighed)."""
        w = np.exp(self._loglik - self._loglik.max())
        return w / w.sum()

    @property
    def plausible_models(self) -> tuple[int, ...]:
        """The indices of the gear models the predictions use: those whose probability is at
        least ``plausibility``, and always the most probable one; all of them without a
        ``plausibility`` or while the material estimate is outside :data:`MATERIAL_SCALE_RANGE`
        (:attr:`estimate_in_range`)."""
        p = self.model_probabilities
        if self.plausibility == 0.0 or not self.estimate_in_range:
            return tuple(range(len(p)))
        keep = {int(np.argmax(p))} | {k for k in range(len(p)) if p[k] >= self.plausibility}
        return tuple(sorted(keep))

    def restore(self, state: Any):
        """The twin, restored to ``state`` (one of :meth:`states`) for a prediction, with a fresh
        draw of the sensor noise to come (``twin_noise="own"``; no effect on noise-free presets).
        A member of a set of models (``gear_scales``) goes into its model's twin."""
        self.twin()
        twin = self._twins[getattr(state, "model", 0)]
        twin.restore(state)
        if self.twin_noise == "own":
            self._own_noise(twin)
        else:
            self._draws += 1
        return twin

    def expect(self, prediction: tuple[float, float, float] | None) -> None:
        """What the twin predicts for the interval about to run: (mean |F_Y| in N, peak
        |delta_T| in um, mean spindle power in W), or None (no prediction: nothing to learn)."""
        self._pending = prediction

    def _own_noise(self, twin) -> None:
        """Give the twin a fresh draw of the sensor noise to come (one stream per draw)."""
        self._draws += 1
        twin.rng[0] = np.uint64((0x2545F4914F6CDD1D + self._draws * 0x9E3779B97F4A7C15) % 2**64 or 1)

    # ------------------------------------------------------------------ what it knows
    @property
    def force_scale(self) -> float:
        """The twin's force scale (1 until a cut has been measured)."""
        return self._scale

    @property
    def estimate_in_range(self) -> bool:
        """The material estimate lies in its physical range, :data:`MATERIAL_SCALE_RANGE`."""
        return MATERIAL_SCALE_RANGE[0] <= self._scale <= MATERIAL_SCALE_RANGE[1]

    @property
    def deviation_bias_um(self) -> float:
        """The bias (um) to add to every predicted peak |delta_T|."""
        return float(self._bias)

    @property
    def n_measured(self) -> int:
        """Intervals learnt from this episode."""
        return int(self._n_meas)

    @property
    def learns_from_power(self) -> bool:
        """The material is learnt from the spindle power (no force sensor): predictions must
        give the interval's mean power."""
        return self._i_power is not None

    @property
    def model_states(self) -> tuple | None:
        """The members' model states (None with ``state_source="plant"`` or before a twin)."""
        return None if self._model_states is None else tuple(self._model_states)

    def __repr__(self) -> str:
        return (f"StateEstimator(state_source={self.state_source!r}, ensemble={self.ensemble}, "
                f"link_gain={self.link_gain}, link_source={self.link_source!r}, twin_noise={self.twin_noise!r}, "
                f"adapt={self.adapt}"
                + (f", gear_scales={self.gear_scales}" if self.gear_scales else "")
                + (f", plausibility={self.plausibility:g}" if self.plausibility else "")
                + (f", link_window_ms={self.link_window_ms}, link_speed_gain={self.link_speed_gain:g}"
                   if self.link_window_ms else "") + ")")
