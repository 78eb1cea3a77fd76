# PPO recipe for the traditional drive on millenv/RoboticMilling-Traditional-MRR-v2, a policy that
# runs alone (no filter).  Train with
#   python -m train --algo ppo --env millenv/RoboticMilling-Traditional-MRR-v2 --seed S -conf train/hyperparams/ppo_iso.yml
# (RL Zoo reads it the same way: -conf, --gym-packages millenv).
#
# It is ppo.yml's traditional recipe on the v1 interface, with the gap shaping tracking 0.985 of
# delta_ADM (ppo.yml: 0.975) and 4 M steps (ppo.yml: 5.4 M).  Why the interface: on held-out
# work every policy of the v0 interface overshot where the stock rises (peaks 1.08-1.14
# delta_ADM), and the cause was the interface, not the policy (docs/ablations.md):
# * v0 sets the feed for the deepest cut 0.9 mm ahead (the travel at S_max plus 0.5 mm), so at
#   1-2 mm/s the tool mills the shallow stock for 10-18 intervals at the deep stock's feed; the
#   deviation there is low, the policy speeds up, and it meets the rise too fast;
# * a constant removal rate does not hold the deviation across a depth change (backlash offset
#   plus compliance x force: the iso-deviation exponent is 0.8-1.3, not 1);
# * where the stock drops, the feed doubles within one interval and the acceleration transient
#   overshoots.
# v1 fixes the three in the action mapping (millenv.envs.actions.MrrAction).

millenv/RoboticMilling-Traditional-MRR-v2: &traditional
  n_envs: 4
  n_timesteps: !!float 4e6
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
  env_kwargs:                 # the reward weights: they change no space
    action:
      mrr_hold_on_change: null      # ablation: no hold, no shaper (MRR-v2 has both)
      mrr_hold_settle_intervals: 0
      feed_zv_period_s: 0.0
      feed_zv_damping: 0.0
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

# python -m train only (RL Zoo never reads this section), as in ppo.yml
train:
  millenv/RoboticMilling-Traditional-MRR-v2:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.15, 1.6]
          cycle: true
    eval_episodes: 4
