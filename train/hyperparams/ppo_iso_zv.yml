# PPO recipe for the traditional drive on millenv/RoboticMilling-Traditional-MRR-v2 with the feed
# shaped by a ZV input shaper and the hold extended over stale readings.  Train with
#   python -m train --algo ppo --env millenv/RoboticMilling-Traditional-MRR-v2 --seed S -conf train/hyperparams/ppo_iso_zv.yml
# (RL Zoo reads it the same way: -conf, --gym-packages millenv).
#
# It is ppo_iso_hold.yml with three env_kwargs more (all interface: a policy trained with them is
# evaluated with them):
# * feed_zv_period_s: 0.0743 (s) and feed_zv_damping: 0.057 (dimensionless): the undamped period and
#   damping of the traditional drive's dominant mode at mid-path, calibrated from the nominal model,
#   millenv.sim.linear.LinearModel("traditional").dominant_mode().  A feed step rings that 13.4 Hz
#   mode (a 1.0 -> 1.45 mm/s step at 0.9 mm peaks at 190.9 um against 177.7 um steady, decaying over
#   ~1 s); shaped, it peaks at 179.9 um and the new feed is in place after 37 ms;
# * mrr_hold_settle_intervals: 1 (assumed: the one interval whose reading is stale): the hold also
#   covers the interval after a transient or after the depth at the tool moved by more than 5 %,
#   and the first interval of the episode (no reading yet).
# Everything else, the reward shaping and the 2 M steps included, is ppo_iso_hold.yml's.
millenv/RoboticMilling-Traditional-MRR-v2: &traditional
  n_envs: 4
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)"
  env_kwargs:                 # the reward weights (they change no space), the hold, the shaper
    action:
      mrr_hold_on_change: 0.05
      mrr_hold_settle_intervals: 1
      feed_zv_period_s: 0.0743
      feed_zv_damping: 0.057
    reward:
      w_mrr: 40.0
      w_violation: 1.0
      w_excess: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.6]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.985
        w_above: 1.0

# python -m train only (RL Zoo never reads this section), as in ppo_iso.yml
train:
  millenv/RoboticMilling-Traditional-MRR-v2:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.15, 1.6]
          cycle: true
    eval_episodes: 4
