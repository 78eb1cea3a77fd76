"""The environment's settings as typed, validated configs.

:class:`~millenv.envs.milling_feed.MillingFeedEnv` takes four of them, each a frozen dataclass
that validates itself and can be built from a plain dict (RL Zoo's ``env_kwargs``, the shipped
JSON files, ``gymnasium.make`` kwargs)::

    MillingFeedEnv("traditional",
                   action={"mode": "mrr", "max_feed_change": 0.04},   # ActionConfig
                   observation={"preview_points": 10},                # ObservationConfig
                   reward={"w_mrr": 40.0},                            # RewardConfig
                   task={"workpiece": "random"})                      # TaskConfig

A dict gives only the settings it changes; the rest keep their defaults (for a registered id:
the id's values, see :mod:`millenv.envs`).  An unknown key or a value out of range is a
ValueError naming the config, the key and what is allowed.

Every setting has one name across the four configs (:data:`SETTINGS`), so tools that set a
setting by name without caring where it lives use :func:`override`; :func:`flatten` gives the
``{name: value}`` view that cache keys hash.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from ..sim.simulate import COVER_TOL_MM, feed_shaper
from ..sim.workpiece import Workpiece
from ..validation import check_choice, check_int, check_number, check_pair, shown
from .actions import ACTION_TYPES, MrrAction

__all__ = ["ActionConfig", "ObservationConfig", "RewardConfig", "TaskConfig", "CONFIGS", "SETTINGS",
           "INTERFACE_CONFIGS", "config_from", "override", "flatten", "nest", "merge",
           "OLD_NAMES", "NOT_INTERFACE", "ENV_KWARGS", "check_kwargs", "flat_kwarg_error", "interface_of", "WORKPIECE_KINDS", "MIN_LENGTH_MM", "MIN_ADMISSIBLE_UM", "MRR_LOOKAHEAD_MM"]

#: the action modes (``millenv.envs.actions``: one class per mode)
ACTION_MODES = tuple(ACTION_TYPES)
OBSERVATION_MODES = ("privileged", "sensors")
WORKPIECE_KINDS = ("flat", "step", "ramp", "random")
#: "mrr" mode: the feed is set for the deepest nominal cut over the interval's travel at S_max
#: plus this much (mm), so a depth rise is met by the lower feed before the tool reaches it
#: (assumed: the same 0.5 mm as the Oracle's ``lookahead_mm``)
MRR_LOOKAHEAD_MM = 0.5
#: shortest pass (mm): 1 um (the tables of the nominal stock are sampled at L / 2000)
MIN_LENGTH_MM = 1e-3
#: smallest delta_ADM (um): 1 nm, below the paper's smallest deviation (0.01 um); the deviation
#: and excess terms divide by it, and a denormal one made them inf / NaN
MIN_ADMISSIBLE_UM = 1e-3


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)       # a frozen dataclass stores its checked values


class _Config:
    """Shared behaviour: construction from a dict, and the dict back."""

    #: the keyword under which MillingFeedEnv takes this config
    kwarg: str = ""

    @classmethod
    def from_dict(cls, d: Mapping | None) -> "_Config":
        """The config with the values of ``d`` (missing keys at their defaults); a ValueError
        for a key that is no field of the config."""
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            raise ValueError(f"{cls.kwarg} must be a {cls.__name__} or a dict of its fields "
                             f"{_field_names(cls)}, got {shown(d)}")
        unknown = [k for k in d if k not in _field_names(cls)]
        if unknown:
            k = unknown[0]
            old = OLD_NAMES.get(k) if isinstance(k, str) else None
            hint = f"; {k!r} belongs in {old[0]}={{{old[1]!r}: ...}}" if old else ""
            raise ValueError(f"{cls.__name__} ({cls.kwarg}=...): unknown key {shown(k)}; the keys are "
                             f"{_field_names(cls)}{hint}")
        return cls(**dict(d))

    def __post_init__(self) -> None:
        try:
            self._validate()
        except ValueError as e:          # name the config the setting came in
            raise ValueError(f"{type(self).__name__} ({self.kwarg}=...): {e}") from None

    def _validate(self) -> None:
        """Check every field, storing the checked values (subclasses)."""

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (JSON-ready for everything but a Workpiece)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


@dataclass(frozen=True)
class ActionConfig(_Config):
    """How an action in [-1, 1] becomes the commanded path velocity S.

    Parameters
    ----------
    mode : {"absolute", "relative", "mrr"}
        ``"absolute"``: the action maps linearly onto [S_min, S_max], rate-limited by
        ``max_feed_change`` of the range per interval; ``"relative"``: it changes the feed by at
        most ``max_feed_change`` of the range; ``"mrr"``: it scales a held quantity (the removal
        rate ``B h^gamma S``, or the nominal steady deviation) by at most ``max_feed_change``,
        and the feed follows the nominal depth ahead (:mod:`millenv.envs.actions`).
    feed_min_mm_s, feed_max_mm_s : float, optional
        The feed range [S_min, S_max] (mm/s); default the preset's for the drive.
    initial_feed_mm_s : float, optional
        The feed at reset (default S_min, as in the paper's experiment).
    max_feed_change : float
        The rate limit, a fraction in (0, 1].
    mrr_depth_exponent : float
        "mrr": gamma in ``B h^gamma S`` (1: the removal rate), in [0, 3].
    mrr_feedforward : {"removal_rate", "iso_deviation"}
        "mrr": hold the removal rate, or the nominal steady deviation (a steady map of the
        nominal model; then ``mrr_depth_exponent`` must stay 1).
    mrr_max_feed_rise : float, optional
        "mrr": the feed rises by at most this factor per interval, in (1, 100].
    mrr_lookahead_mm : float
        "mrr": the depth ahead is the deepest over the interval's reach plus this (mm).
    mrr_hold_on_change : float, optional
        "mrr": hold the action for one interval after a feed-forward change above this fraction.
    mrr_hold_settle_intervals : int
        "mrr": extend that hold by this many intervals (needs ``mrr_hold_on_change``).
    feed_ramp_s, feed_zv_period_s, feed_zv_damping : float
        The CNC's feed shaping: a ramp over this time (s), and a zero-vibration shaper for a
        mode of this period (s) and damping ratio (0: off).
    control_interval_s : float
        How long each action is held (s), in [1 ms, 1 s].
    """

    kwarg = "action"

    mode: str = "absolute"
    feed_min_mm_s: float | None = None
    feed_max_mm_s: float | None = None
    initial_feed_mm_s: float | None = None
    max_feed_change: float = 0.05
    # the "mrr" mode's depth feed-forward and hold
    mrr_depth_exponent: float = 1.0
    mrr_feedforward: str = "removal_rate"
    mrr_max_feed_rise: float | None = None
    mrr_lookahead_mm: float = MRR_LOOKAHEAD_MM
    mrr_hold_on_change: float | None = None
    mrr_hold_settle_intervals: int = 0
    # the CNC's shaping of each new feed, and how long an action holds
    feed_ramp_s: float = 0.0
    feed_zv_period_s: float = 0.0
    feed_zv_damping: float = 0.0
    control_interval_s: float = 0.05

    @property
    def shaper_kwargs(self) -> dict[str, float]:
        """The feed shaper's settings as :class:`~millenv.sim.simulate.PassSimulator` takes them."""
        return {"feed_ramp_s": self.feed_ramp_s, "feed_zv_period_s": self.feed_zv_period_s,
                "feed_zv_damping": self.feed_zv_damping}

    def _validate(self) -> None:
        _set(self, "mode", check_choice("mode", self.mode, ACTION_MODES))
        for name in ("feed_min_mm_s", "feed_max_mm_s", "initial_feed_mm_s"):
            v = getattr(self, name)       # the range is checked against the preset's by the env
            if v is not None:
                _set(self, name, check_number(f"action.{name}", v, -math.inf, math.inf))
        _set(self, "control_interval_s", check_number("control_interval_s", self.control_interval_s, 1e-3, 1.0))
        _set(self, "max_feed_change", check_number("max_feed_change", self.max_feed_change, 0.0, 1.0, lo_open=True))
        _set(self, "mrr_depth_exponent", check_number("mrr_depth_exponent", self.mrr_depth_exponent, 0.0, 3.0))
        _set(self, "mrr_feedforward", check_choice("mrr_feedforward", self.mrr_feedforward, MrrAction.FEEDFORWARDS))
        if self.mrr_max_feed_rise is not None:
            _set(self, "mrr_max_feed_rise", check_number("mrr_max_feed_rise", self.mrr_max_feed_rise, 1.0, 100.0,
                                                         lo_open=True))
        _set(self, "mrr_lookahead_mm", check_number("mrr_lookahead_mm", self.mrr_lookahead_mm, 0.0, 50.0))
        if self.mrr_hold_on_change is not None:
            _set(self, "mrr_hold_on_change", check_number("mrr_hold_on_change", self.mrr_hold_on_change, 0.0, 10.0,
                                                          lo_open=True))
        n = check_int("mrr_hold_settle_intervals", self.mrr_hold_settle_intervals, 0, 100)
        if n and (self.mrr_hold_on_change is None or self.mode != "mrr"):
            raise ValueError(f"mrr_hold_settle_intervals = {self.mrr_hold_settle_intervals!r} extends the hold of "
                             f"mrr_hold_on_change (action mode 'mrr' only), which is off here")
        _set(self, "mrr_hold_settle_intervals", int(n))
        # the simulator's validator: a bad shaper fails here, not at the first reset
        feed_shaper(self.feed_ramp_s, self.feed_zv_period_s, self.feed_zv_damping)
        for name in ("feed_ramp_s", "feed_zv_period_s", "feed_zv_damping"):
            _set(self, name, float(getattr(self, name)))
        if self.mrr_feedforward == "iso_deviation" and self.mrr_depth_exponent != 1.0:
            raise ValueError(f"mrr_depth_exponent = {self.mrr_depth_exponent!r} has no effect with "
                             f"mrr_feedforward='iso_deviation' (which holds the steady deviation); leave it at 1")


@dataclass(frozen=True)
class ObservationConfig(_Config):
    """What the policy sees.

    Parameters
    ----------
    mode : {"privileged", "sensors"}
        ``"privileged"``: the simulator's deviation and force; ``"sensors"``: what a cell
        measures (encoder errors, motor torques, spindle power).
    force_sensor : bool
        ``"sensors"``: add a wrist force sensor's F_Y.
    preview_points, preview_spacing_mm : int, float
        The nominal depths (CAM stock model) at this many points this far apart ahead of the tool.
    """

    kwarg = "observation"

    mode: str = "privileged"
    force_sensor: bool = True
    preview_points: int = 5
    preview_spacing_mm: float = 1.0

    def _validate(self) -> None:
        _set(self, "mode", check_choice("mode", self.mode, OBSERVATION_MODES))
        _set(self, "force_sensor", check_choice("force_sensor", self.force_sensor, (True, False)))
        _set(self, "preview_points", check_int("preview_points", self.preview_points, 0, 20))
        _set(self, "preview_spacing_mm", check_number("preview_spacing_mm", self.preview_spacing_mm, 0.0, 50.0,
                                                      lo_open=True))


@dataclass(frozen=True)
class RewardConfig(_Config):
    """The reward's weights (dimensionless, each in [0, 1e6]): removal, time, the violating
    fraction of an interval, the excess over delta_ADM, and the motor/tool overload."""

    kwarg = "reward"

    w_mrr: float = 1.0
    w_time: float = 1.0
    w_violation: float = 1.0
    w_excess: float = 0.1
    w_overload: float = 100.0

    def _validate(self) -> None:
        for f in dataclasses.fields(self):
            _set(self, f.name, check_number(f.name, getattr(self, f.name), 0.0, 1e6))


@dataclass(frozen=True)
class TaskConfig(_Config):
    """The pass: stock, constraint and episode end.

    Parameters
    ----------
    length_mm : float
        Pass length (mm), in [1 um, 300 mm].
    depth_mm : float
        Nominal radial depth h0 (mm) of the "flat", "step" and "ramp" stock, in (0, 6].
    workpiece : {"flat", "step", "ramp", "random"}, dict or Workpiece
        The stock: a family (``"random"`` is redrawn at every reset from ``np_random``), or a
        profile ``{"x_mm": ..., "depth_mm": ...}`` covering the pass.
    depth_range_mm : (float, float), optional
        ``"random"`` stock's depth range (mm), in (0, 6].
    admissible_deviation_um : float, optional
        delta_ADM (um); default the preset's for the drive.
    check_feasibility, require_feasible : bool
        Probe at reset whether S_min keeps every cost at 0 (``info["feasible"]``); with
        ``require_feasible`` an infeasible stock is redrawn ("random") or refused.
    terminate_on_overload : bool
        End the episode when a motor or the tool is loaded beyond ``overload_factor`` x its limit.
    overload_factor : float
        In [1, 1000].
    """

    kwarg = "task"

    length_mm: float = 200.0
    depth_mm: float = 0.5
    workpiece: Any = "flat"
    depth_range_mm: tuple[float, float] | None = None
    admissible_deviation_um: float | None = None
    check_feasibility: bool = True
    require_feasible: bool = False
    terminate_on_overload: bool = False
    overload_factor: float = 5.0

    def _validate(self) -> None:
        # 1 um, not 0: the stock and preview tables sample the pass at L / 2000, which underflows
        # for a denormal length (5e-324 mm gave an OverflowError in step)
        _set(self, "length_mm", check_number("length_mm", self.length_mm, MIN_LENGTH_MM, 300.0))
        _set(self, "depth_mm", check_number("depth_mm", self.depth_mm, 0.0, 6.0, lo_open=True))
        if self.depth_range_mm is not None:
            _set(self, "depth_range_mm", check_pair("depth_range_mm", self.depth_range_mm, 0.0, 6.0, lo_open=True,
                                                    what="in mm"))
        _set(self, "check_feasibility", check_choice("check_feasibility", self.check_feasibility, (True, False)))
        _set(self, "require_feasible", check_choice("require_feasible", self.require_feasible, (True, False)))
        if self.require_feasible and not self.check_feasibility:
            raise ValueError("require_feasible=True needs check_feasibility=True")
        if self.admissible_deviation_um is not None:
            _set(self, "admissible_deviation_um", check_number("admissible_deviation_um",
                                                               self.admissible_deviation_um, MIN_ADMISSIBLE_UM, 1e4))
        _set(self, "terminate_on_overload", check_choice("terminate_on_overload", self.terminate_on_overload,
                                                         (True, False)))
        _set(self, "overload_factor", check_number("overload_factor", self.overload_factor, 1.0, 1000.0))
        _set(self, "workpiece", check_workpiece(self.workpiece, "workpiece", self.length_mm))


def check_workpiece(wp: Any, name: str, length_mm: float) -> str | Workpiece:
    """``wp`` as the env keeps it: a family name, or a :class:`Workpiece` (a dict is copied into
    one) that covers ``[0, length_mm]``; else a ValueError naming ``name``."""
    if isinstance(wp, str):
        return check_choice(name, wp, WORKPIECE_KINDS)
    if isinstance(wp, Mapping):
        if set(wp) != {"x_mm", "depth_mm"}:
            raise ValueError(f"{name} as a dict must have exactly the keys 'x_mm' and 'depth_mm', "
                             f"got {sorted(wp)}")
        try:                            # Workpiece copies the arrays: the caller's stay theirs
            wp = Workpiece(wp["x_mm"], wp["depth_mm"])
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
    if isinstance(wp, Workpiece):
        x_end = float(wp.x_mm[-1])
        if x_end < length_mm - COVER_TOL_MM:     # the depth past x_end would be made up
            raise ValueError(f"{name} covers x_mm in [0, {x_end:g}] mm but the pass is {length_mm:g} mm "
                             f"long (length_mm); give a profile over the whole pass (it may extend beyond it)")
        return wp
    raise ValueError(f"{name} must be one of {list(WORKPIECE_KINDS)}, a dict with 'x_mm' and "
                     f"'depth_mm', or a Workpiece; got {shown(wp)}")


#: env kwarg -> its config class
CONFIGS: dict[str, type[_Config]] = {c.kwarg: c for c in (ActionConfig, ObservationConfig, RewardConfig, TaskConfig)}
#: the configs that make a policy's interface (what it sees and how it acts): a trained policy
#: must be evaluated with the values it was trained with
INTERFACE_CONFIGS = ("action", "observation")
#: setting name -> the env kwarg of the config that holds it (every name is unique)
SETTINGS: dict[str, str] = {f.name: kw for kw, c in CONFIGS.items() for f in dataclasses.fields(c)
                            if f.name != "mode"}
#: the two ``mode`` fields and their names as flat kwargs of millenv 0.2 (action_mode, ...)
OLD_NAMES: dict[str, tuple[str, str]] = {"action_mode": ("action", "mode"),
                                         "observation_mode": ("observation", "mode")}
OLD_NAMES.update({k: (v, k) for k, v in SETTINGS.items()})


#: MillingFeedEnv's parameters
ENV_KWARGS = ("drive", *CONFIGS, "domain_randomization", "fidelity", "physics", "params", "render_mode")


def flat_kwarg_error(names: Any) -> str:
    """The message for env kwargs of millenv 0.2's flat form (or unknown ones): each one's new place."""
    parts = []
    for k in names:
        if isinstance(k, str) and k in OLD_NAMES:
            kw, field = OLD_NAMES[k]
            parts.append(f"{k} is now {kw}={{{field!r}: ...}}")
        else:
            parts.append(f"{shown(k)} is no setting")
    return (f"MillingFeedEnv: {'; '.join(parts)} (the kwargs are {', '.join(ENV_KWARGS)}; "
            f"millenv.envs.config.nest converts old flat kwargs)")


def check_kwargs(kwargs: Mapping, extra: tuple[str, ...] = ()) -> None:
    """Refuse env kwargs MillingFeedEnv would refuse, before any env is built: an unknown or
    old flat kwarg (naming its new place) and any config that does not validate.  ``extra``:
    further accepted names (``gymnasium.make``'s own)."""
    bad = [k for k in kwargs if k not in ENV_KWARGS and k not in extra]
    if bad:
        raise ValueError(flat_kwarg_error(bad))
    for k in CONFIGS:
        if k in kwargs:
            config_from(k, kwargs[k])


def config_from(kwarg: str, value: Any) -> _Config:
    """The config of env kwarg ``kwarg`` (``"action"``, ...) from a config, a dict or None."""
    cls = CONFIGS[kwarg]
    if isinstance(value, cls):
        return value
    return cls.from_dict(value)


def merge(base: Mapping, kwargs: Mapping) -> dict:
    """``kwargs`` over ``base``, config by config: a dict given for a config changes only its
    keys (``gymnasium.make`` replaces a registered kwarg as a whole; :mod:`millenv.envs`' id
    entry points merge with this).  A config object given replaces the base's config."""
    out = dict(base)
    for k, v in kwargs.items():
        b = out.get(k)
        if k in CONFIGS and isinstance(v, Mapping) and isinstance(b, (Mapping, _Config)):
            b = b.to_dict() if isinstance(b, _Config) else b
            out[k] = {**b, **v}
        else:
            out[k] = v
    return out


def nest(flat: Mapping) -> dict:
    """Env kwargs of the old flat form (``action_mode="mrr", workpiece="random"``, millenv 0.2)
    in today's form (``action={"mode": "mrr"}, task={"workpiece": "random"}``); other kwargs
    (``drive``, ``physics``, ``params``, ...) unchanged.  For migrating old metadata."""
    out: dict[str, Any] = {}
    for k, v in flat.items():
        if k in OLD_NAMES:
            kw, field = OLD_NAMES[k]
            out.setdefault(kw, {})[field] = v
        else:
            out[k] = v
    return out


def override(kwargs: Mapping, **settings: Any) -> dict:
    """``kwargs`` (env kwargs of today's form) with ``settings`` given by name, each placed in
    its config (``override(kw, workpiece="random")`` sets ``task={"workpiece": ...}``)."""
    return merge(kwargs, nest(settings)) if settings else dict(kwargs)


def flatten(kwargs: Mapping) -> dict:
    """The ``{name: value}`` view of env kwargs: each config's given keys under their flat
    name (the two modes as ``action_mode`` and ``observation_mode``), the other kwargs as they
    are.  Only the keys given appear (defaults are not filled in), so the view of a dict equals
    that of the same settings given flat in millenv 0.2: the cache keys hash it."""
    out: dict[str, Any] = {}
    for k, v in kwargs.items():
        if k in CONFIGS and isinstance(v, (Mapping, _Config)):
            d = v.to_dict() if isinstance(v, _Config) else v
            for field, x in d.items():
                out[f"{k}_mode" if field == "mode" else field] = x
        else:
            out[k] = v
    return out


#: settings in the interface configs that are no part of a policy's interface
NOT_INTERFACE = ("initial_feed_mm_s",)


def interface_of(kwargs: Mapping) -> dict:
    """The part of env kwargs that is a policy's interface (what it sees and how it acts):
    ``drive`` and the action and observation configs with every default filled in, except
    :data:`NOT_INTERFACE` (a trained policy must be evaluated with the values it was trained
    with)."""
    out: dict[str, Any] = {"drive": kwargs.get("drive", "traditional")}
    for k in INTERFACE_CONFIGS:
        d = config_from(k, kwargs.get(k)).to_dict()
        out[k] = {f: v for f, v in d.items() if f not in NOT_INTERFACE}
    return out
