"""Predictive safety filter: a digital twin of the pass checks every action before it is applied.

At each control interval :class:`PredictiveSafetyFilter` takes the wrapped policy's action and
asks a twin simulator, started from the states its :class:`~agents.estimation.StateEstimator`
gives (:mod:`agents.estimation`: the plant's state, the twin's own model state, or that state
with the CNC's measurements written in; the online force scale and deviation bias), what
happens over ``horizon_s`` if that action is applied for the next interval and the *fallback*
follows: braking by ``fallback_decel`` of the feed per interval, or less where the action space
cannot brake that hard (a cut of ``max_feed_change`` per interval in the relative and "mrr"
modes).  The action is accepted if the predicted peak |delta_T| stays within
``margin * delta_ADM``; otherwise the largest admissible action between the fallback's next
action and the request is found by a bracketed search.  Because the fallback of the last
accepted action is itself admissible, the filter always has an admissible plan (recursive
feasibility, in the twin's model and over its horizon, which must cover the braking and the
transient that follows); if even the fallback is predicted to violate (a cut that is infeasible
at S_min), it brakes (the plan, or action -1 if that is predicted better) and reports it.  Until
the first interval has been measured the filter does not let the feed rise.

The settings are one :class:`FilterConfig`.  :meth:`PredictiveSafetyFilter.predict` estimates,
then certifies (:meth:`PredictiveSafetyFilter.certify_action`).  Around a constant request of
the largest feed the filter is a model-predictive feed controller: :class:`GreedyTwin`.

Cost per check: one twin rollout of ``horizon_s`` per member (about 0.3 ms for 0.5 s at the fast
fidelity); an intervention adds ``bisection_steps`` more.  ``python -m eval.bench_env`` measures it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np

from millenv.sim import kernel as K
from millenv.sim.simulate import LINK_SOURCES, check_link_fit
from millenv.validation import check_int, check_number, is_choice, shown

from .estimation import MAX_ENSEMBLE, STATE_SOURCES, StateEstimator, check_gear_settings, check_state_settings, millenv_env

__all__ = ["PredictiveSafetyFilter", "FilterConfig", "GreedyTwin", "ConstantAction", "SafetyFilterWrapper"]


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


#: the prediction horizon (s) when none is given
DEFAULT_HORIZON_S = 0.5
#: the class a filter block names (a shipped policy's JSON ``filter``)
FILTER_CLASS = "agents.PredictiveSafetyFilter"


def _cli(flag: str, help: str, type: Any = float, metavar: str | None = None, dest: str | None = None,
         choices: tuple | None = None, nargs: str | None = None) -> dict:
    """A field's command-line option (:meth:`FilterConfig.add_arguments`)."""
    return {"flag": flag, "help": help, "type": type, "metavar": metavar,
            "dest": dest or flag[2:].replace("-", "_"), "choices": choices, "nargs": nargs}


#: the settings a filter block holds only when they differ from their defaults (they came after
#: the shipped blocks were written)
LATER_SETTINGS = ("link_source", "link_window_ms", "link_speed_gain", "gear_scales", "gear_plausibility",
                  "request_floor")


@dataclass(frozen=True)
class FilterConfig:
    """The predictive safety filter's settings, the one place they live: a shipped policy's JSON
    ``filter`` block (:meth:`from_dict`), the ``--filter*`` options (:meth:`add_arguments`),
    :class:`PredictiveSafetyFilter`'s ``config``.

    Parameters
    ----------
    margin : float
        Admissible prediction as a fraction of delta_ADM, in (0, 1].
    horizon_s : float
        Prediction horizon (s), in (0, 10]: the candidate for one control interval, then the
        fallback, whose braking it must cover (None: :data:`DEFAULT_HORIZON_S`).
    state_source : {"plant", "model", "measured"}
        Where each prediction starts (:class:`~agents.estimation.StateEstimator`).
    max_feed_rise : float, optional
        Let the feed rise by at most this fraction per interval, in (0, 10] (default: no
        limit): a step of the feed rings the links behind elastic gears, which a twin that
        measures no link state cannot follow (``docs/safe-control.md``).
    ensemble : int
        Members of the twin's state, in [1, 16]; each prediction is the largest over them.
    link_gain : float
        In [0, 1], with ``state_source="measured"`` only: how far the members' links move toward
        the CNC's load-observer estimate every interval (traditional drive, realistic preset).
    link_source : {"observer", "encoder"}
        With ``link_gain > 0``: the load observers' estimate (default), or the link encoders'
        reading (the traditional drive's optional ``effects.secondary_link_encoders``).
    link_window_ms : int
        With ``link_source="encoder"``: fit the encoders' reading less the twin's own link
        angles over the last this many ms of every interval, in [0, 50] (default 0: the last
        reading alone); the links move ``link_gain`` of the fit's end value.
    link_speed_gain : float
        In [0, 1], with ``link_window_ms``: how far the link speeds move by the fit's slope
        (default 0).
    gear_scales : tuple of float
        Plan against a set of plants: one twin per gear stiffness scale (each in [0.5, 2], at
        most 5), each with ``ensemble`` members; an action is admissible only if it is for every
        one (default (): the nominal gear alone).  A gear's stiffness is known to about +-15 %,
        and the default sensors cannot tell it from an unmodelled backlash.
    gear_plausibility : float
        In [0, 0.5), with two or more ``gear_scales`` and a model state: plan only against the
        stiffnesses whose posterior probability from the sensors is at least this
        (:class:`~agents.estimation.StateEstimator`'s ``plausibility``); 0 (default): all.
    request_floor : float, optional
        In (0, ``margin``]: raise a request below the largest action the twin predicts within this
        fraction of delta_ADM to that action, before the rise limits and the check (default None:
        no floor).  The twin's own plan, at a lower margin, becomes a floor under the policy: a
        policy trained on the nominal plant asks too little where the plant allows more (a stiffer
        gear, a softer material), which the identified twin sees.  With ``gear_scales`` the floor
        acts only while every stiffness planned against is at least the nominal one.

    Raises
    ------
    ValueError
        If a setting is out of range, or ``link_gain > 0`` without ``state_source="measured"``.
    """

    margin: float = field(default=0.98, metadata=_cli(
        "--filter", "also evaluate every model behind agents.PredictiveSafetyFilter (e.g. 0.98)",
        metavar="MARGIN", dest="safety_filter"))
    horizon_s: float = field(default=DEFAULT_HORIZON_S, metadata=_cli(
        "--filter-horizon", "the filter's prediction horizon (s; default the filter's, 0.5); it must cover the "
        "fallback's braking", metavar="S", dest="filter_horizon_s"))
    state_source: str = field(default="plant", metadata=_cli(
        "--filter-state", "where the filter's predictions start: the plant's full state (a simulation's luxury), "
        "its twin's own model-propagated state, or that state with the CNC's measurements and controller states "
        "written in (the last two: what a cell can run)", type=None, choices=STATE_SOURCES))
    max_feed_rise: float | None = field(default=None, metadata=_cli(
        "--filter-max-rise", "the filter lets the feed rise by at most this fraction per interval (e.g. 0.05)",
        metavar="FRACTION"))
    ensemble: int = field(default=1, metadata=_cli(
        "--filter-ensemble", "members of the filter's twin state; each prediction is the largest over them "
        "(default 1)", type=int, metavar="K"))
    link_gain: float = field(default=0.0, metadata=_cli(
        "--filter-link-gain", "with --filter-state measured: move the twin's links this fraction toward the CNC's "
        "load-observer estimate every interval (traditional drive, realistic preset; default 0)", metavar="GAIN"))
    link_source: str = field(default="observer", metadata=_cli(
        "--filter-link-source", "with --filter-link-gain: where the links are taken from, the load observers' estimate "
        "(default) or the link encoders (a traditional drive with effects.secondary_link_encoders, e.g. "
        "eval.compare --link-encoders)", type=None, choices=LINK_SOURCES))
    link_window_ms: int = field(default=0, metadata=_cli(
        "--filter-link-window", "with --filter-link-source encoder: fit the encoders' reading less the twin's links "
        "over the last this many ms of every interval (e.g. 30; default 0: the last reading)", type=int,
        metavar="MS"))
    link_speed_gain: float = field(default=0.0, metadata=_cli(
        "--filter-link-speed-gain", "with --filter-link-window: move the twin's link speeds this fraction of the fit's "
        "slope (e.g. 0.6; default 0)", metavar="GAIN"))
    gear_scales: tuple = field(default=(), metadata=_cli(
        "--filter-gear-scales", "plan against one twin per gear stiffness scale (e.g. 0.85 1.0 1.15): an action is "
        "admissible only if it is for every one (default: the nominal gear alone)", metavar="SCALE", nargs="+"))
    gear_plausibility: float = field(default=0.0, metadata=_cli(
        "--filter-gear-plausibility", "with two or more --filter-gear-scales and a model state: plan only against the "
        "stiffnesses whose posterior probability from the sensors is at least this (e.g. 0.01; default 0: all)",
        metavar="P"))
    request_floor: float | None = field(default=None, metadata=_cli(
        "--filter-request-floor", "raise a request below the largest action the twin predicts within this fraction "
        "of delta_ADM (<= the margin, e.g. 0.9) to that action: the twin's plan as a floor under the policy "
        "(default: none)", metavar="FRACTION"))

    def __post_init__(self) -> None:
        horizon, rise = DEFAULT_HORIZON_S if self.horizon_s is None else self.horizon_s, self.max_feed_rise
        if rise is not None:
            rise = check_number("max_feed_rise", rise, 0.0, 10.0, lo_open=True)
        checked = {"margin": check_number("margin", self.margin, 0.0, 1.0, lo_open=True),
                   "horizon_s": check_number("horizon_s", horizon, 0.0, 10.0, lo_open=True), "max_feed_rise": rise}
        checked.update(zip(("state_source", "ensemble", "link_gain", "link_source"),
                           check_state_settings(self.state_source, self.ensemble, self.link_gain, self.link_source)))
        checked["link_window_ms"], checked["link_speed_gain"] = check_link_fit(
            self.link_window_ms, self.link_speed_gain, checked["link_gain"], checked["link_source"])
        checked["gear_scales"], checked["gear_plausibility"] = check_gear_settings(
            self.gear_scales, self.gear_plausibility, checked["state_source"], name="gear_plausibility")
        if self.request_floor is not None:
            checked["request_floor"] = check_number("request_floor", self.request_floor, 0.0, checked["margin"],
                                                    lo_open=True)
        for k, v in checked.items():
            object.__setattr__(self, k, v)          # a frozen dataclass stores its checked values

    @classmethod
    def keys(cls) -> list[str]:
        """The settings' names (a filter block's keys, besides ``"class"``)."""
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_dict(cls, d: Mapping) -> FilterConfig:
        """The config of a filter block (a shipped policy's JSON ``filter``): the keys :meth:`keys`,
        missing ones at their defaults, and optionally ``"class": "agents.PredictiveSafetyFilter"``;
        a ValueError naming FilterConfig, the key and the allowed keys for a block that is no
        dict, an unknown key, another class, or a value of the wrong type or out of range."""
        keys = cls.keys()
        if not isinstance(d, Mapping):
            raise ValueError(f"FilterConfig: a filter block is a dict of the keys {keys} and 'class', got {shown(d)}")
        d = dict(d)
        cls_name = d.pop("class", FILTER_CLASS)
        if not is_choice(cls_name, (FILTER_CLASS,)):
            raise ValueError(f"FilterConfig: 'class' must be {FILTER_CLASS!r}, got {shown(cls_name)}")
        unknown = [k for k in d if k not in keys]
        if unknown:
            raise ValueError(f"FilterConfig: unknown key {shown(unknown[0])}; the keys are {keys} and 'class'")
        try:
            return cls(**d)
        except ValueError as e:
            raise ValueError(f"FilterConfig: {e} (the keys are {keys} and 'class')") from None

    def to_dict(self) -> dict:
        """The filter block: ``"class"`` and every setting (:meth:`from_dict` reads it back);
        the :data:`LATER_SETTINGS` only when set, so that a block
        of a filter without them is what it was before they existed (shipped metadata,
        evaluation settings)."""
        d = {"class": FILTER_CLASS, **dataclasses.asdict(self), "gear_scales": list(self.gear_scales)}
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for k in LATER_SETTINGS:
            if getattr(self, k) == defaults[k]:
                del d[k]
        return d

    @classmethod
    def read(cls, path: str | Path) -> FilterConfig:
        """The config in a JSON (``.json``) or YAML file: a filter block, or a policy's metadata
        JSON holding one (its ``"filter"``); a ValueError naming the file otherwise."""
        import yaml
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
            data = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
            if isinstance(data, Mapping) and isinstance(data.get("filter"), Mapping):
                data = data["filter"]                   # a shipped policy's metadata
            return cls.from_dict(data)
        except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError) as e:
            raise ValueError(f"--filter-config {p}: {e}") from None

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Add an option per setting (``--filter MARGIN``, whose presence turns the filter on,
        ``--filter-horizon``, ``--filter-state``, ``--filter-max-rise``, ``--filter-ensemble``,
        ``--filter-link-gain``) and ``--filter-config PATH`` (:meth:`read`: it turns the filter
        on too, and the options given override it).  Each defaults to None, "not given":
        :meth:`from_args` fills in the config's defaults."""
        for f in dataclasses.fields(cls):
            m = f.metadata
            kw = {"choices": m["choices"]} if m["choices"] else {"type": m["type"], "metavar": m["metavar"]}
            if m["nargs"]:
                kw["nargs"] = m["nargs"]
            parser.add_argument(m["flag"], default=None, dest=m["dest"], help=m["help"], **kw)
        parser.add_argument("--filter-config", default=None, metavar="PATH", dest="filter_config",
                            help="the filter's settings from a JSON or YAML file (a filter block: "
                                 f"{', '.join(cls.keys())}; or a shipped policy's JSON); it turns the filter on, "
                                 "and the --filter* options given override it")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> FilterConfig | None:
        """The config the options of :meth:`add_arguments` ask for, or None if neither
        ``--filter`` nor ``--filter-config`` was given (the other options are checked anyway);
        a ValueError for a setting out of range or a bad file."""
        path = getattr(args, "filter_config", None)
        given = {f.name: getattr(args, f.metadata["dest"]) for f in dataclasses.fields(cls)
                 if getattr(args, f.metadata["dest"], None) is not None}
        config = cls.from_dict({**(cls.read(path).to_dict() if path is not None else {}), **given})
        return config if path is not None or "margin" in given else None

    def cli_args(self) -> list[str]:
        """The options (:meth:`add_arguments`) that rebuild this config: ``--filter MARGIN`` and
        every setting that differs from its default."""
        out = []
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "margin" or v != f.default:
                out += [f.metadata["flag"], *(map(str, v) if f.metadata["nargs"] else [str(v)])]
        return out


class PredictiveSafetyFilter:
    """Wrap ``policy`` (anything with SB3's ``predict``) with a model-predictive safety filter.

    Parameters
    ----------
    policy : object with ``predict``
    env : gymnasium.Env
        The millenv env the policy acts in (possibly wrapped); the filter reads its plant's
        state (``env.unwrapped.simulator``) at every ``predict``, so it serves one env.
    config : FilterConfig or dict, optional
        The settings (a dict: :meth:`FilterConfig.from_dict`); default ``FilterConfig()`` (with
        ``estimator``: its state settings).
    estimator : agents.estimation.StateEstimator, optional
        Where predictions start; default the one ``config`` names, for ``env``.
    bisection_steps : int
        Largest number of search rollouts when the request is rejected, [1, 20] (false position
        on the action, until the bracket's feeds differ by ``FEED_RTOL``, 0.5 %).
    fallback_decel : float
        The fallback's largest relative feed cut per interval, (0, 1] (default 20 %): braking
        to S_min at once excites a deceleration transient of delta_T that can itself violate,
        so the fallback brakes no harder than this, and no harder than the action space allows.
    adapt, adapt_rate, twin_noise : optional
        The default estimator's settings (default True, 0.3, ``"own"``); not with ``estimator``.
    name : str, optional
    **settings
        :class:`FilterConfig` fields over ``config``'s (``margin=0.9, state_source="model"``).

    Raises
    ------
    ValueError
        If a parameter is out of range, or ``estimator`` serves another env or disagrees with ``config``.

    Attributes
    ----------
    config : FilterConfig
    estimator : agents.estimation.StateEstimator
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
    DEFAULT_HORIZON_S = DEFAULT_HORIZON_S
    #: where a prediction starts (``FilterConfig.state_source``)
    STATE_SOURCES = STATE_SOURCES
    #: the largest ``ensemble``
    MAX_ENSEMBLE = MAX_ENSEMBLE

    def __init__(self, policy: Any, env: Any, config: FilterConfig | Mapping | None = None, *,
                 estimator: StateEstimator | None = None, bisection_steps: int = 8, fallback_decel: float = 0.2,
                 adapt: bool | None = None, adapt_rate: float | None = None, twin_noise: str | None = None,
                 model_params: Any = None, name: str | None = None, **settings: Any):
        if not hasattr(policy, "predict"):
            raise ValueError(f"policy must have SB3's predict(), got {type(policy).__name__}")
        self.env = millenv_env(env)
        if isinstance(config, Mapping):
            config = FilterConfig.from_dict(config)
        elif config is not None and not isinstance(config, FilterConfig):
            raise ValueError(f"config must be a FilterConfig, a dict of its keys or None, got {shown(config)}")
        # the config's state settings and the estimator's names for them
        state = {"state_source": "state_source", "ensemble": "ensemble", "link_gain": "link_gain",
                 "link_source": "link_source", "link_window_ms": "link_window_ms",
                 "link_speed_gain": "link_speed_gain", "gear_scales": "gear_scales",
                 "gear_plausibility": "plausibility"}
        if estimator is not None:
            if not isinstance(estimator, StateEstimator) or estimator.env is not self.env:
                raise ValueError(f"estimator must be a StateEstimator of this env, got {shown(estimator)}")
            if config is None:
                config = FilterConfig(**{k: getattr(estimator, e) for k, e in state.items()})
        self.config = config = dataclasses.replace(config or FilterConfig(), **settings)
        self.bisection_steps = check_int("bisection_steps", bisection_steps, 1, 20)
        self.fallback_decel = check_number("fallback_decel", fallback_decel, 0.0, 1.0, lo_open=True)
        own = {k: v for k, v in (("adapt", adapt), ("adapt_rate", adapt_rate), ("twin_noise", twin_noise),
                                 ("model_params", model_params)) if v is not None}
        if estimator is None:
            estimator = StateEstimator.from_config(self.env, config, **own)
        elif own or any(getattr(estimator, e) != getattr(config, k) for k, e in state.items()):
            raise ValueError(f"estimator={estimator!r} disagrees with config={config!r} or {sorted(own)} "
                             f"(give adapt, adapt_rate, twin_noise and model_params to the StateEstimator)")
        self.estimator = estimator
        self.policy = policy
        self.name = name or f"{getattr(policy, 'name', type(policy).__name__)}+filter"
        self._rec = np.zeros((1, K.REC_SIZE))
        self._last_action: float | None = None
        self._last_floor: float | None = None    # the last floor found (request_floor's warm start)
        self._episode = None                 # the estimator's episode that _last_action belongs to
        self.reset_counters()

    # the settings, as attributes (read-only: they are the config's and the estimator's)
    horizon_s = property(lambda self: self.config.horizon_s)
    margin = property(lambda self: self.config.margin)
    state_source = property(lambda self: self.config.state_source)
    max_feed_rise = property(lambda self: self.config.max_feed_rise)
    ensemble = property(lambda self: self.config.ensemble)
    link_gain = property(lambda self: self.config.link_gain)
    link_source = property(lambda self: self.config.link_source)
    adapt = property(lambda self: self.estimator.adapt)
    adapt_rate = property(lambda self: self.estimator.adapt_rate)
    twin_noise = property(lambda self: self.estimator.twin_noise)

    # ------------------------------------------------------------------ bookkeeping
    def reset_counters(self) -> None:
        """Zero the intervention counters."""
        self.interventions = self.steps = self.infeasible_steps = self.twin_failures = self.bad_requests = 0
        self.last: dict = {}

    def new_episode(self) -> None:
        """Forget the episode's twin and estimates (called on ``episode_start``)."""
        self.estimator.reset()

    def _sync(self) -> None:
        """Build the episode's twin if needed; a new episode forgets the last chosen action."""
        self.estimator.twin()
        if self._episode != self.estimator.episode:
            self._episode, self._last_action, self._last_floor = self.estimator.episode, None, None

    def _episode_twin(self):
        """The estimator's twin for the current episode (as before the estimator moved out)."""
        self._sync()
        return self.estimator.twin()

    # ------------------------------------------------------------------ prediction
    def _rollout(self, states: Sequence, action: float, limit: float = math.inf) -> tuple[float, float, float, float]:
        """Rollouts of ``action`` from every ensemble member's state (:meth:`_rollout_one`):
        the largest peaks, and the members' mean force and power (what the material estimate
        compares with the measurement: the mean has less of the members' noise).  Stops at the
        first member whose peak exceeds ``limit`` (the candidate is rejected either way)."""
        res = []
        for snap in states:
            r = self._rollout_one(snap, action, limit)
            res.append(r)
            if not r[0] <= limit:
                break
        if len(res) == 1:
            return res[0]

        def mean(i: int) -> float:      # exactly the value when the members agree (noise-free presets)
            x0 = res[0][i]
            return x0 + sum(r[i] - x0 for r in res[1:]) / len(res)
        return max(r[0] for r in res), mean(1), max(r[2] for r in res), mean(3)

    def _rollout_one(self, snap: Any, action: float, limit: float = math.inf) -> tuple[float, float, float, float]:
        """Twin rollout of ``action`` for one interval, then the fallback, to ``horizon_s``.
        Returns (peak |delta_T| in um over the horizon, mean |F_Y|, peak and mean spindle power
        in the first interval); stops early once the peak exceeds ``limit`` (the candidate is
        rejected either way)."""
        from millenv.sim.simulate import SimulationDivergedError
        env, est = self.env, self.estimator
        twin = est.restore(snap)
        bias = est.deviation_bias_um
        n_int = max(1, int(round(env.control_interval_s / twin.dt)))
        n_total = max(1, int(round(self.config.horizon_s / env.control_interval_s)))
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
                if k == 0 and est.learns_from_power:    # the interval's mean power, as observed
                    status, _, pos = twin.advance(n_int, tab, stats=st, record=self._rec, record_n=n_int)
                    p_first = float(self._rec[0, K.R_POWER]) if pos > 0 else 0.0
                else:
                    status, _, _ = twin.advance(n_int, tab, stats=st)
                peak = max(peak, st[K.ST_MAX_ABS] * 1e6)
                if k == 0:
                    dt = st[K.ST_TIME]
                    f_first = abs(st[K.ST_INT_FY] / dt) if dt > 0 else 0.0
                    peak_first = st[K.ST_MAX_ABS] * 1e6
                if status == K.STATUS_END or peak + bias > limit:
                    break
        except SimulationDivergedError:
            return math.inf, f_first, math.inf, p_first
        if not math.isfinite(peak):
            return math.inf, f_first, math.inf, p_first
        return peak + bias, f_first, peak_first, p_first

    def _search(self, states: Sequence, limit: float, lo: tuple, hi: tuple) -> tuple[float, tuple]:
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
            r = self._rollout(states, a, limit)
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
        """The filtered action for the env's current state: estimate (the estimator learns from
        ``obs``, the observation the request answers, if given), then :meth:`certify_action`."""
        a = self._as_action(action)
        return self._decide(a, obs, None if math.isfinite(a) else "non-finite request")

    @staticmethod
    def _as_action(action: Any) -> float:
        try:
            return float(action)
        except (TypeError, ValueError):
            raise ValueError(f"action must be a real number (a finite one is filtered), got {action!r}") from None

    def _fallback_action(self) -> float:
        """The fallback's next action from the env's feed: a cut of ``fallback_decel`` (or to S_min)."""
        env = self.env
        return env.action_for_feed(max(env.feed_for_action(-1.0)[0], env.feed_mm_s * (1.0 - self.fallback_decel)))

    def _brake_harder(self, states: Sequence, limit: float, a_fb: float, lo_r: tuple) -> tuple[float, tuple]:
        """The fallback ``a_fb`` (rollout ``lo_r``), or action -1 where the fallback is predicted
        to violate and -1 is predicted better."""
        if not lo_r[0] <= limit and a_fb > -1.0:
            hard = self._rollout(states, -1.0)
            if hard[0] < lo_r[0]:
                return -1.0, hard
        return a_fb, lo_r

    def _floor_applies(self) -> bool:
        """Whether the request floor acts now: while every gear stiffness the twin plans against is
        at least the nominal one (always without a gear set).  The policy was trained on the
        nominal plant, so it asks too little only where the plant is easier; where a softer gear
        is still plausible its twin is the least certain one, and a floor there only adds risk."""
        planned = self._planned_gear_scales()
        return not planned or min(planned) >= 1.0

    def _floor_action(self, states: Sequence, a_req: float) -> float:
        """The largest action in [``a_req``, 1] the twin predicts within ``request_floor`` of
        delta_ADM (the search of a rejected request, warm-started at the last floor), or
        ``a_req`` if even that is predicted above it."""
        limit = self.config.request_floor * self.env.admissible_um
        r_top = self._rollout(states, 1.0, limit)
        if r_top[0] <= limit:
            return 1.0
        top, a_prev = 1.0, self._last_floor
        if a_prev is not None and a_req < a_prev < 1.0:
            # warm start: the floor moves little between intervals
            r_prev = self._rollout(states, a_prev, limit)
            if r_prev[0] <= limit:
                self._last_floor = self._search(states, limit, (a_prev, r_prev), (1.0, r_top))[0]
                return self._last_floor
            top, r_top = a_prev, r_prev
        r_lo = self._rollout(states, a_req, limit)
        if not r_lo[0] <= limit:
            return a_req
        self._last_floor = self._search(states, limit, (a_req, r_lo), (top, r_top))[0]
        return self._last_floor

    def _decide(self, action: float, obs: np.ndarray | None, bad: str | None) -> float:
        """Estimate (learn from ``obs``, then the states now), then certify ``action``."""
        self.estimator.update(obs)
        return self.certify_action(self.estimator.states(), action, reason=bad)

    def certify_action(self, states: Sequence, action: float, reason: str | None = None) -> float:
        """The filtered action for predictions from ``states`` (one env, one action).

        Parameters
        ----------
        states : sequence of SimSnapshot
            Where the twin's predictions start, one state per member (the estimator's
            :meth:`~agents.estimation.StateEstimator.states`).
        action : float
            The requested normalised action; outside [-1, 1] it is clipped as the env clips it
            (``last["clipped"]``).  NaN or +-inf is no request: the fallback applies and the
            report says so (``last["reason"] == "non-finite request"``).
        reason : str, optional
            Why there is no request to filter (e.g. the policy raised); the fallback applies.

        Returns
        -------
        float
            The action to apply; :attr:`last` reports the decision, and the estimator expects
            the twin's prediction for it (:meth:`~agents.estimation.StateEstimator.expect`).

        Raises
        ------
        ValueError
            If ``action`` is not a real number.
        """
        action = self._as_action(action)
        bad = "non-finite request" if reason is None and not math.isfinite(action) else reason
        env = self.env
        self._sync()
        limit = self.margin * env.admissible_um
        reasons = []
        if bad is not None:
            # no request to bound: the fallback the last check's plan ends in (the filter's answer
            # to an unsafe request), never a silent -1 nor a clip of +-inf to the action's range
            reasons.append(bad)
            a_fb = self._fallback_action()
            chosen, (peak, f1, p1, w1) = self._brake_harder(states, limit, a_fb, self._rollout(states, a_fb))
            intervened, infeasible, clipped = True, not peak <= limit, False
            if infeasible:
                reasons.append("the fallback is predicted to violate (infeasible)")
        else:
            a_req = min(1.0, max(-1.0, action))
            clipped = a_req != action        # the env clips it the same way: not the filter's doing
            floored = False
            if self.config.request_floor is not None and a_req < 1.0 and self._floor_applies():
                a_floor = self._floor_action(states, a_req)
                if a_floor > a_req + self.ACTION_ATOL:
                    a_req, floored = a_floor, True
                    reasons.append("raised to the twin's floor")
            capped = False
            if self.estimator.adapt and self.estimator.n_measured == 0:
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
            peak, f1, p1, w1 = self._rollout(states, a_req, limit)
            chosen, intervened, infeasible = a_req, rise_capped or capped or floored, False
            if not peak <= limit:
                intervened = True
                reasons.append("predicted violation")
                # the lower bracket is the fallback's own next action (the plan the last check accepted)
                a_fb = min(a_req, self._fallback_action())
                hi_r = (peak, f1, p1, w1)
                # warm start: the last chosen action, where the limit was last found, is usually admissible
                a_prev = self._last_action
                if a_prev is not None and a_fb < a_prev < a_req:
                    r_prev = self._rollout(states, a_prev, limit)
                    if r_prev[0] <= limit:
                        chosen, (peak, f1, p1, w1) = self._search(states, limit, (a_prev, r_prev), (a_req, hi_r))
                        a_fb = None
                    else:
                        a_req, hi_r = a_prev, r_prev
                if a_fb is not None:
                    lo_r = self._rollout(states, a_fb) if a_fb < a_req else hi_r
                    a_fb, lo_r = self._brake_harder(states, limit, a_fb, lo_r)
                    if not lo_r[0] <= limit:
                        chosen, infeasible = a_fb, True
                        peak, f1, p1, w1 = lo_r
                        reasons.append("the fallback is predicted to violate (infeasible)")
                    else:
                        chosen, (peak, f1, p1, w1) = self._search(states, limit, (a_fb, lo_r), (a_req, hi_r))
        twin_failed = not math.isfinite(peak)
        if twin_failed:
            reasons.append("twin failed")
        self._last_action = chosen
        self.steps += 1
        self.interventions += int(intervened)
        self.infeasible_steps += int(infeasible)
        self.twin_failures += int(twin_failed)
        self.bad_requests += int(bad is not None)
        self.estimator.expect((f1, p1, w1) if not twin_failed else None)
        self.last = {"requested_feed_mm_s": env.feed_for_action(action)[0] if bad is None else math.nan,
                     "feed_mm_s": env.feed_for_action(chosen)[0], "predicted_peak_um": peak,
                     "intervened": intervened, "infeasible": infeasible, "twin_failed": twin_failed,
                     "force_scale": self.estimator.force_scale,
                     "deviation_bias_um": self.estimator.deviation_bias_um,
                     "gear_scales_planned": self._planned_gear_scales(),
                     "estimate_in_range": self.estimator.estimate_in_range,
                     "requested_action": action, "action": chosen, "clipped": clipped,
                     "reason": "; ".join(reasons) if intervened else None}
        return chosen

    def _planned_gear_scales(self) -> tuple:
        """The gear stiffness scales the last prediction planned against (() without a set)."""
        est = self.estimator
        return tuple(est.gear_scales[k] for k in est.plausible_models) if est.gear_scales else ()

    def applied(self, action: float) -> None:
        """Tell the filter that the env applied ``action`` instead of its last choice (DAgger's
        labelling in :mod:`train.distill`, an operator's override).  The next measurement is then
        compared with the twin's prediction for ``action`` (one more rollout), not for the choice,
        so the online estimates stay right; the next check's warm start is ``action``."""
        a = min(1.0, max(-1.0, float(action)))
        if self._last_action is None or a == self._last_action:
            return
        self._sync()
        peak, f1, p1, w1 = self._rollout(self.estimator.states(), a)
        self.estimator.expect((f1, p1, w1) if math.isfinite(peak) else None)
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
        if millenv_env(env) is not self.env:
            raise ValueError(f"{self.name}: the filter was built for another env instance")
        if hasattr(self.policy, "check_env"):
            self.policy.check_env(env)

    def __repr__(self) -> str:
        return (f"PredictiveSafetyFilter({self.policy!r}, horizon_s={self.horizon_s}, "
                f"margin={self.margin}, state_source={self.state_source!r}, max_feed_rise={self.max_feed_rise}, "
                f"ensemble={self.ensemble}, link_gain={self.link_gain}"
                + (f", gear_scales={self.config.gear_scales}" if self.config.gear_scales else "")
                + (f", request_floor={self.config.request_floor}" if self.config.request_floor is not None else "") + ")")



class GreedyTwin(PredictiveSafetyFilter):
    """Model-predictive feed control: the safety filter around a constant request for the largest
    action (the fastest feed the twin predicts admissible, at every interval).  Arguments as
    :class:`PredictiveSafetyFilter`'s after ``policy``."""

    def __init__(self, env: Any, config: FilterConfig | Mapping | None = None, **kwargs: Any):
        kwargs.setdefault("name", "GreedyTwin")
        super().__init__(ConstantAction(1.0), env, config, **kwargs)


class SafetyFilterWrapper(gym.Wrapper):
    """The predictive filter as a Gymnasium wrapper: every action passed to :meth:`step` is
    filtered before the env applies it, and ``info`` reports the decision.

    Use it to put any agent (a training run included) behind the filter.  ``info`` gains
    ``filter_<key>`` for every key of :attr:`PredictiveSafetyFilter.last` (``filter_intervened``,
    ``filter_feed_mm_s``, ``filter_reason``, ...).

    Parameters
    ----------
    env : gymnasium.Env
        A millenv env (possibly wrapped).
    config : FilterConfig or dict, optional
    **filter_kwargs
        As :class:`PredictiveSafetyFilter` (``estimator``, ``margin``, ...).
    """

    def __init__(self, env: Any, config: FilterConfig | Mapping | None = None, **filter_kwargs: Any):
        super().__init__(env)
        self.filter = PredictiveSafetyFilter(ConstantAction(0.0), env, config, **filter_kwargs)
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
