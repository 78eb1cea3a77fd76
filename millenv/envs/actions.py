"""Action types of :class:`~millenv.envs.milling_feed.MillingFeedEnv`: one class per action mode.

Each maps a normalised action ``a`` in [-1, 1] to a commanded feed S (mm/s) and back, from a
small :class:`ActionState` (what the mode needs: the current feed, the "mrr" mode's held
quantity Q and the nominal depth ahead).  The environment, the feed policies'
:class:`agents.base.FeedEnvSpec` and :class:`agents.shield.DeviationShield` all use these, so
the modes are defined once:

* :class:`AbsoluteAction`: ``S = S_min + (a + 1)/2 (S_max - S_min)``;
* :class:`RelativeAction`: ``S <- clip(S + a * max_feed_change * (S_max - S_min))``;
* :class:`MrrAction`: ``Q <- Q (1 + a * max_feed_change)``, ``S = clip(Q / (B h^gamma))`` and Q
  reset to ``B h^gamma S`` (no wind-up at the feed limits).

:func:`action_type` builds the one for a mode name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
    """

    feed_mm_s: float = math.nan
    q: float = math.nan
    depth_mm: float = math.nan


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
        return feed, ActionState(feed, state.q, state.depth_mm)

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
        return feed, ActionState(feed, state.q, state.depth_mm)

    def to_action(self, feed_mm_s: float, state: ActionState, *, clip: bool = True) -> float:
        s = _clip(float(feed_mm_s), self.feed_min, self.feed_max) if clip else float(feed_mm_s)
        a = (s - state.feed_mm_s) / (self.max_feed_change * self.span)
        return _clip(a, -1.0, 1.0) if clip else a


class MrrAction(ActionType):
    """Removal-rate override: ``Q <- Q (1 + a * max_feed_change)``, ``S = clip(Q / (B h^gamma))``
    with h the depth ahead, then ``Q = B h^gamma S`` (no wind-up at the feed limits).

    Parameters
    ----------
    feed_min_mm_s, feed_max_mm_s, max_feed_change
        See :class:`ActionType`.
    width_mm : float
        Axial width of cut B (mm).
    depth_exponent : float
        gamma (1: Q is the removal rate).
    """

    mode = "mrr"
    needs_depth = True

    def __init__(self, feed_min_mm_s: float, feed_max_mm_s: float, max_feed_change: float = 0.05, *,
                 width_mm: float = 1.0, depth_exponent: float = 1.0):
        super().__init__(feed_min_mm_s, feed_max_mm_s, max_feed_change)
        self.width_mm = float(width_mm)
        self.depth_exponent = float(depth_exponent)

    def area(self, depth_mm: float) -> float:
        """The cross-section ``B h^gamma`` that turns a feed into the held quantity."""
        return self.width_mm * depth_mm ** self.depth_exponent

    def held_quantity(self, feed_mm_s: float, depth_mm: float) -> float:
        """The held quantity at ``feed_mm_s`` over ``depth_mm`` (the episode's start value)."""
        return held_quantity(feed_mm_s, self.width_mm, depth_mm, self.depth_exponent)

    def to_feed(self, action: float, state: ActionState, *, clip: bool = True) -> tuple[float, ActionState]:
        a0 = _clip(float(action), -1.0, 1.0)
        area = self.area(state.depth_mm)
        feed = state.q * (1.0 + a0 * self.max_feed_change) / area
        if clip:
            feed = _clip(feed, self.feed_min, self.feed_max)
        return feed, ActionState(feed, feed * area, state.depth_mm)

    def to_action(self, feed_mm_s: float, state: ActionState, *, clip: bool = True) -> float:
        s = _clip(float(feed_mm_s), self.feed_min, self.feed_max) if clip else float(feed_mm_s)
        a = (s * self.area(state.depth_mm) / state.q - 1.0) / self.max_feed_change
        return _clip(a, -1.0, 1.0) if clip else a

    def __repr__(self) -> str:
        return f"{super().__repr__()[:-1]}, width_mm={self.width_mm:g}, depth_exponent={self.depth_exponent:g})"


#: action mode -> its class
ACTION_TYPES: dict[str, type[ActionType]] = {c.mode: c for c in (AbsoluteAction, RelativeAction, MrrAction)}


def action_type(mode: str, feed_min_mm_s: float, feed_max_mm_s: float, max_feed_change: float = 0.05, *,
                width_mm: float = 1.0, depth_exponent: float = 1.0) -> ActionType:
    """The :class:`ActionType` of ``mode`` (``"absolute"``, ``"relative"`` or ``"mrr"``).

    ``width_mm`` and ``depth_exponent`` apply to the "mrr" mode only.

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
        return cls(feed_min_mm_s, feed_max_mm_s, max_feed_change, width_mm=width_mm, depth_exponent=depth_exponent)
    return cls(feed_min_mm_s, feed_max_mm_s, max_feed_change)
