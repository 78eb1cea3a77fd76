"""Action types of :class:`~millenv.envs.milling_feed.MillingFeedEnv`: one class per action mode.

Each maps a normalised action ``a`` in [-1, 1] to a commanded feed S (mm/s) and back, from a
small :class:`ActionState` (what the mode needs: the current feed, the "mrr" mode's held
quantity Q and the nominal depth ahead).  The environment, the feed policies'
:class:`agents.base.FeedEnvSpec` and :class:`agents.shield.DeviationShield` all use these, so
the modes are defined once:

* :class:`AbsoluteAction`: ``S = S_min + (a + 1)/2 (S_max - S_min)``;
* :class:`RelativeAction`: ``S <- clip(S + a * max_feed_change * (S_max - S_min))``;
* :class:`MrrAction`: ``Q <- Q (1 + a * max_feed_change)``, ``S = clip(Q / (B h^gamma))`` and Q
  reset to ``B h^gamma S`` (no wind-up at the feed limits); optionally holding the nominal steady
  deviation instead of Q across a depth change, and with the feed-forward's rise limited.

:func:`action_type` builds the one for a mode name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["ActionState", "ActionType", "AbsoluteAction", "RelativeAction", "MrrAction", "ACTION_TYPES",
           "action_type", "held_quantity"]


@dataclass(frozen=True)
class ActionState:
    """What an action mode maps from.

    Parameters
    ----------
    feed_mm_s : float
        The feed commanded for the current interval (relative, mrr).
    q : float
        "mrr" mode: the held quantity ``B h^gamma S`` (mm^3/s for gamma = 1); passed through
        unchanged by the other modes.
    depth_mm : float
        "mrr" mode: the nominal depth ahead the feed is set for (mm).
    depth_tool_mm : float
        "mrr" mode with ``hold_on_change``: the nominal depth at the tool (mm), where the
        deviation the policy last read was cut; NaN: no hold.
    settling : bool
        "mrr" mode with ``hold_on_change``: hold as in a transient although none is under way
        (the env's ``mrr_hold_settle_intervals`` after one, and before the first reading).
    """

    feed_mm_s: float = math.nan
    q: float = math.nan
    depth_mm: float = math.nan
    depth_tool_mm: float = math.nan
    settling: bool = False


def held_quantity(feed_mm_s: float, width_mm: float, depth_mm: float, depth_exponent: float = 1.0) -> float:
    """The "mrr" mode's held quantity ``B h^gamma S`` at a feed and depth (the removal rate in
    mm^3/s for gamma = 1)."""
    return feed_mm_s * width_mm * depth_mm ** depth_exponent


def _clip(x: float, lo: float, hi: float) -> float:
    # min/max, not np.clip: the scalar path of every step (and NaN maps to lo as it always did)
    return min(hi, max(lo, x))


class ActionType:
    """Base class of the action modes.

    Parameters
    ----------
    feed_min_mm_s, feed_max_mm_s : float
        Action range [S_min, S_max] (mm/s).
    max_feed_change : float
        Relative mode: largest change of S per step as a fraction of ``S_max - S_min``; mrr
        mode: largest relative change of Q per step.
    """

    #: the mode's name (``action_mode``)
    mode: str = ""
    #: the mapping reads ``ActionState.feed_mm_s`` / ``q`` (False: the action alone sets S)
    needs_state: bool = True
    #: the mapping reads ``ActionState.depth_mm``
    needs_depth: bool = False

    def __init__(self, feed_min_mm_s: float, feed_max_mm_s: float, max_feed_change: float = 0.05):
        self.feed_min = float(feed_min_mm_s)
        self.feed_max = float(feed_max_mm_s)
        self.max_feed_change = float(max_feed_change)
        self.span = self.feed_max - self.feed_min

    def to_feed(self, action: float, state: ActionState, *, clip: bool = True) -> tuple[float, ActionState]:
        """The feed (mm/s) ``action`` commands from ``state``, and the state after it; pure.

        ``action`` is clipped to [-1, 1].  ``clip=False`` leaves the feed unclipped to
        [S_min, S_max]: the feed the action asks for, what a safety filter compares with its cap.
        """
        raise NotImplementedError

    def to_action(self, feed_mm_s: float, state: ActionState, *, clip: bool = True) -> float:
        """The action whose feed is closest to ``feed_mm_s`` from ``state`` (the inverse of
        :meth:`to_feed`, saturated at the action's reach).  ``clip=False``: neither the feed nor
        the action is clipped (the exact inverse of ``to_feed(..., clip=False)``)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(feed_min_mm_s={self.feed_min:g}, feed_max_mm_s={self.feed_max:g}, "
                f"max_feed_change={self.max_feed_change:g})")


class AbsoluteAction(ActionType):
    """``S = S_min + (a + 1)/2 (S_max - S_min)``: the action is the feed (no state)."""

    mode = "absolute"
    needs_state = False

    def to_feed(self, action: float, state: ActionState, *, clip: bool = True) -> tuple[float, ActionState]:
        a0 = _clip(float(action), -1.0, 1.0)
        # never clipped to [S_min, S_max]: a in [-1, 1] lands there (up to rounding, as it always did)
        feed = self.feed_min + 0.5 * (a0 + 1.0) * self.span
        return feed, ActionState(feed, state.q, state.depth_mm, state.depth_tool_mm, state.settling)

    def to_action(self, feed_mm_s: float, state: ActionState, *, clip: bool = True) -> float:
        s = _clip(float(feed_mm_s), self.feed_min, self.feed_max) if clip else float(feed_mm_s)
        a = 2.0 * (s - self.feed_min) / self.span - 1.0
        return _clip(a, -1.0, 1.0) if clip else a


class RelativeAction(ActionType):
    """``S <- clip(S + a * max_feed_change * (S_max - S_min), S_min, S_max)``: a feed-override
    change with a rate limit."""

    mode = "relative"

    def to_feed(self, action: float, state: ActionState, *, clip: bool = True) -> tuple[float, ActionState]:
        a0 = _clip(float(action), -1.0, 1.0)
        feed = state.feed_mm_s + a0 * self.max_feed_change * self.span
        if clip:
            feed = _clip(feed, self.feed_min, self.feed_max)
        return feed, ActionState(feed, state.q, state.depth_mm, state.depth_tool_mm, state.settling)

    def to_action(self, feed_mm_s: float, state: ActionState, *, clip: bool = True) -> float:
        s = _clip(float(feed_mm_s), self.feed_min, self.feed_max) if clip else float(feed_mm_s)
        a = (s - state.feed_mm_s) / (self.max_feed_change * self.span)
        return _clip(a, -1.0, 1.0) if clip else a


class MrrAction(ActionType):
    """Removal-rate override: ``Q <- Q (1 + a * max_feed_change)``, ``S = clip(Q / (B h^gamma))``
    with h the depth ahead, then ``Q = B h^gamma S`` (no wind-up at the feed limits).

    Two options change how a change of the depth ahead moves the feed (the policy's own action
    is the same relative change of S at an unchanged depth either way):

    * ``feedforward="iso_deviation"``: the held quantity is the nominal steady deviation
      ``D = d(h, S)`` (um) of a :class:`~millenv.sim.steady.SteadyDeviationMap`, and
      ``S = d^-1(h, D) (1 + a * max_feed_change)``: a depth change keeps the steady deviation
      instead of the removal rate.
    * ``max_feed_rise``: the feed rises by at most this factor per interval beyond the
      action's own change (a drop of the stock otherwise doubles S within one interval, and the
      acceleration transient overshoots); the held quantity keeps the unlimited target, so the
      feed keeps rising towards it over the next intervals.
    * ``hold_on_change``: a positive action counts as 0 (the held quantity may fall but not
      rise) while the feed-forward is in a transient: the depth the feed is set for differs
      from the depth at the tool (``ActionState.depth_tool_mm``) by more than this fraction,
      or the rise limit caps the feed below the held target (anti-windup: the target must not
      run ahead of a feed that cannot follow).  In both, the deviation the policy last read
      is off for a reason that ends with the transient: the feed is already cut for deeper
      stock ahead, or still short of the feed it is rising to.  Traced on held-out work,
      policies without it raised the held deviation by their full action for the 3-5
      intervals of such a transient and overshot where it ended.  ``ActionState.settling`` holds the same way without
      a transient (the env's ``mrr_hold_settle_intervals``: the intervals after one, and the
      first of an episode).

    Parameters
    ----------
    feed_min_mm_s, feed_max_mm_s, max_feed_change
        See :class:`ActionType`.
    width_mm : float
        Axial width of cut B (mm).
    depth_exponent : float
        gamma (1: Q is the removal rate).
    feedforward : {"removal_rate", "iso_deviation"}
    deviation_map : SteadyDeviationMap, optional
        Required by ``"iso_deviation"``.
    max_feed_rise : float, optional
        > 1; None: unlimited.
    hold_on_change : float, optional
        > 0; None: no hold.
    """

    mode = "mrr"
    needs_depth = True
    FEEDFORWARDS = ("removal_rate", "iso_deviation")

    def __init__(self, feed_min_mm_s: float, feed_max_mm_s: float, max_feed_change: float = 0.05, *,
                 width_mm: float = 1.0, depth_exponent: float = 1.0, feedforward: str = "removal_rate",
                 deviation_map: Any = None, max_feed_rise: float | None = None,
                 hold_on_change: float | None = None):
        super().__init__(feed_min_mm_s, feed_max_mm_s, max_feed_change)
        self.width_mm = float(width_mm)
        self.depth_exponent = float(depth_exponent)
        if feedforward not in self.FEEDFORWARDS:
            raise ValueError(f"feedforward must be one of {self.FEEDFORWARDS}, got {feedforward!r}")
        if feedforward == "iso_deviation" and deviation_map is None:
            raise ValueError("feedforward='iso_deviation' needs a deviation_map")
        self.feedforward = feedforward
        self.deviation_map = deviation_map
        self.max_feed_rise = None if max_feed_rise is None else float(max_feed_rise)
        self.hold_on_change = None if hold_on_change is None else float(hold_on_change)
        self._legacy = feedforward == "removal_rate" and max_feed_rise is None and hold_on_change is None

    def area(self, depth_mm: float) -> float:
        """The cross-section ``B h^gamma`` that turns a feed into the removal-rate quantity."""
        return self.width_mm * depth_mm ** self.depth_exponent

    def held_quantity(self, feed_mm_s: float, depth_mm: float) -> float:
        """The held quantity at ``feed_mm_s`` over ``depth_mm`` (the episode's start value):
        ``B h^gamma S``, or the steady deviation (um) with ``"iso_deviation"``."""
        if self.feedforward == "iso_deviation":
            return self.deviation_map.deviation_um(depth_mm, feed_mm_s)
        return held_quantity(feed_mm_s, self.width_mm, depth_mm, self.depth_exponent)

    def target_feed(self, state: ActionState) -> float:
        """The feed that holds ``state.q`` over ``state.depth_mm`` (the action-0 feed, unclipped
        and before the rise limit)."""
        if self.feedforward == "iso_deviation":
            return self.deviation_map.feed_mm_s(state.depth_mm, state.q)
        return state.q / self.area(state.depth_mm)

    def holds(self, state: ActionState) -> bool:
        """Whether ``hold_on_change`` holds the action at <= 0 in ``state``: ``state.settling``,
        the depth ahead differs from the depth at the tool by more than the fraction, or the
        rise limit caps the action-0 feed."""
        return self._holds(state, None)

    def _holds(self, state: ActionState, target: float | None) -> bool:
        # target: the action-0 feed target_feed(state) where the caller has it (one map lookup)
        if self.hold_on_change is None or not math.isfinite(state.depth_tool_mm):
            return False
        if state.settling:
            return True
        if abs(state.depth_mm - state.depth_tool_mm) > self.hold_on_change * state.depth_tool_mm:
            return True
        if self.max_feed_rise is None or not math.isfinite(state.feed_mm_s):
            return False
        return (self.target_feed(state) if target is None else target) > self._rise_cap(state.feed_mm_s)

    def to_feed(self, action: float, state: ActionState, *, clip: bool = True) -> tuple[float, ActionState]:
        a0 = _clip(float(action), -1.0, 1.0)
        if self._legacy:                 # the shipped policies' mapping, bit for bit
            area = self.area(state.depth_mm)
            feed = state.q * (1.0 + a0 * self.max_feed_change) / area
            if clip:
                feed = _clip(feed, self.feed_min, self.feed_max)
            return feed, ActionState(feed, feed * area, state.depth_mm, state.depth_tool_mm, state.settling)
        target0 = self.target_feed(state)
        if a0 > 0.0 and self._holds(state, target0):
            a0 = 0.0
        target = target0 * (1.0 + a0 * self.max_feed_change)
        if clip:
            target = _clip(target, self.feed_min, self.feed_max)
        feed = target
        if self.max_feed_rise is not None and math.isfinite(state.feed_mm_s):
            feed = min(feed, self._rise_cap(state.feed_mm_s))
            if clip:
                feed = _clip(feed, self.feed_min, self.feed_max)
        return feed, ActionState(feed, self.held_quantity(target, state.depth_mm), state.depth_mm,
                                 state.depth_tool_mm, state.settling)

    def to_action(self, feed_mm_s: float, state: ActionState, *, clip: bool = True) -> float:
        s = _clip(float(feed_mm_s), self.feed_min, self.feed_max) if clip else float(feed_mm_s)
        if self._legacy:
            a = (s * self.area(state.depth_mm) / state.q - 1.0) / self.max_feed_change
        else:
            # below the rise limit (where every feed an action reaches lies) the limit is inactive
            target0 = self.target_feed(state)
            a = (s / target0 - 1.0) / self.max_feed_change
            if a > 0.0 and self._holds(state, target0):    # beyond the held action's reach, clipped or not
                a = 0.0
        return _clip(a, -1.0, 1.0) if clip else a

    def _rise_cap(self, feed_mm_s: float) -> float:
        # never below the action's own rise: the limit is on the feed-forward's jump
        return feed_mm_s * max(self.max_feed_rise, 1.0 + self.max_feed_change)

    def reach_feed_mm_s(self, feed_mm_s: float) -> float:
        """The fastest feed the next interval can command from ``feed_mm_s`` at an unchanged or
        falling depth: S_max, or ``feed_mm_s`` times the rise limit (or the action's own change)."""
        if self.max_feed_rise is None or not math.isfinite(feed_mm_s):
            return self.feed_max
        return min(self.feed_max, self._rise_cap(feed_mm_s))

    def __repr__(self) -> str:
        extra = "" if self._legacy else (f", feedforward={self.feedforward!r}, max_feed_rise={self.max_feed_rise}"
                                         + (f", hold_on_change={self.hold_on_change}" if self.hold_on_change else ""))
        return (f"{super().__repr__()[:-1]}, width_mm={self.width_mm:g}, depth_exponent={self.depth_exponent:g}"
                f"{extra})")


#: action mode -> its class
ACTION_TYPES: dict[str, type[ActionType]] = {c.mode: c for c in (AbsoluteAction, RelativeAction, MrrAction)}


def action_type(mode: str, feed_min_mm_s: float, feed_max_mm_s: float, max_feed_change: float = 0.05, *,
                width_mm: float = 1.0, depth_exponent: float = 1.0, feedforward: str = "removal_rate",
                deviation_map: Any = None, max_feed_rise: float | None = None,
                hold_on_change: float | None = None) -> ActionType:
    """The :class:`ActionType` of ``mode`` (``"absolute"``, ``"relative"`` or ``"mrr"``).

    ``width_mm``, ``depth_exponent``, ``feedforward``, ``deviation_map``, ``max_feed_rise`` and
    ``hold_on_change`` apply to the "mrr" mode only (see :class:`MrrAction`).

    Raises
    ------
    ValueError
        For an unknown mode.
    """
    try:
        cls = ACTION_TYPES[mode]
    except (KeyError, TypeError):
        raise ValueError(f"action_mode must be one of {list(ACTION_TYPES)}, got {mode!r}") from None
    if cls is MrrAction:
        return cls(feed_min_mm_s, feed_max_mm_s, max_feed_change, width_mm=width_mm, depth_exponent=depth_exponent,
                   feedforward=feedforward, deviation_map=deviation_map, max_feed_rise=max_feed_rise,
                   hold_on_change=hold_on_change)
    return cls(feed_min_mm_s, feed_max_mm_s, max_feed_change)
