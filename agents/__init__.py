"""Feed-control policies for millenv: baselines and learned policies behind one interface.

Every policy has SB3's ``predict(obs, state=None, episode_start=None, deterministic=True) ->
(action, state)``:

* :class:`FixedFeed` (+ :func:`best_fixed_feed`): the paper's constant feed;
* :class:`AdaptiveFeedPI` (+ :func:`force_reference`): CNC-style adaptive feed control of the
  cutting force;
* :class:`Oracle` (+ :func:`oracle_schedule`): offline S(x) with full knowledge of workpiece
  and model, refined by simulation (the upper bound);
* :func:`load_policy`: a trained PPO/SAC model with its observation normalisation;
* :class:`DeviationShield`: a reactive safety filter around any policy (reported separately);
* :class:`PredictiveSafetyFilter`: a digital-twin safety filter around any policy (its settings:
  :class:`FilterConfig`; where its predictions start: :class:`StateEstimator`), and
  :class:`GreedyTwin`, model-predictive feed control with the same twin.

:func:`run_episode` runs any of them through an env and returns the pass metrics.
"""

from .adaptive import AdaptiveFeedPI, force_reference
from ._sim import model_env, workpiece_dict
from .base import EpisodeResult, FeedEnvSpec, FeedPolicy, run_episode
from .fixed import FixedFeed, FixedFeedSearch, best_fixed_feed
from .oracle import Oracle, ScheduleFeed, oracle_schedule
from .sb3 import SB3Policy, load_policy
from .estimation import StateEstimator
from .safety_filter import ConstantAction, FilterConfig, GreedyTwin, PredictiveSafetyFilter, SafetyFilterWrapper
from .shield import DeviationShield

__all__ = ["AdaptiveFeedPI", "force_reference", "EpisodeResult", "FeedEnvSpec", "FeedPolicy",
           "run_episode", "FixedFeed", "FixedFeedSearch", "best_fixed_feed", "Oracle", "ScheduleFeed",
           "oracle_schedule", "SB3Policy", "load_policy", "DeviationShield", "PredictiveSafetyFilter",
           "SafetyFilterWrapper", "GreedyTwin", "ConstantAction", "FilterConfig", "StateEstimator",
           "POLICIES_DIR", "model_env", "workpiece_dict"]

from pathlib import Path as _Path

#: directory of the shipped policies
POLICIES_DIR = _Path(__file__).with_name("policies")
