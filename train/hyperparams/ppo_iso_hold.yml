# PPO recipe for the traditional drive on millenv/RoboticMilling-Traditional-MRR-v2, trained through
# the "mrr" mode's hold on positive actions during feed-forward transients (mrr_hold_on_change=0.05,
# millenv.envs.actions.MrrAction).  Train with
#   python -m train --algo ppo --env millenv/RoboticMilling-Traditional-MRR-v2 --seed S -conf train/hyperparams/ppo_iso_hold.yml
# (RL Zoo reads it the same way: -conf, --gym-packages millenv).
#
# It is ppo_iso.yml with two changes:
# * env_kwargs mrr_hold_on_change: 0.05 (dimensionless fraction of the depth at the tool; assumed:
#   set before any evaluation, not tuned).  The four ppo_iso.yml networks, evaluated through the hold
#   without retraining, halved their held-out violation (docs/ablations.md); here the policy
#   learns with the hold in the loop, so it need not learn to fight it;
# * 2 M steps (ppo_iso.yml: 4 M).  The ppo_iso.yml runs' evaluation return was on its plateau by
#   1 M steps (33-36 from 1 M to 4 M where the evaluation saw no violation), and 2 M steps fit the
#   30 min per seed budget on one core of this machine (~1500 steps/s).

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
  env_kwargs:                 # the reward weights (they change no space) and the hold
    action:
      mrr_hold_settle_intervals: 0  # ablation: the hold without the settle interval and the shaper
      feed_zv_period_s: 0.0
      feed_zv_damping: 0.0
      mrr_hold_on_change: 0.05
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
