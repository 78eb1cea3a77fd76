# PPO recipe for the traditional drive on millenv/RoboticMilling-Traditional-MRR-v1: ppo_iso_zv.yml
# with the reward shaping's deviation target at 0.9875 instead of 0.985, nothing else.  Train with
#   python -m train --algo ppo --env millenv/RoboticMilling-Traditional-MRR-v1 --seed S -conf train/hyperparams/ppo_iso_zv_t9875.yml
# (RL Zoo reads it the same way: -conf, --gym-packages millenv).
#
# Why the target moved: ppo_iso_zv.yml's policies track 0.985 delta_ADM and reach 0.961-0.966 of the
# Oracle, which rides at 0.995; the peak deviation grows only with about S^0.2, so each 1 % of
# margin costs about 5 % of feed.  How 0.9875 was chosen (on the training families, not on held-out
# work): one seed each of the targets 0.985, 0.9875 and 0.99 on `eval.compare --suite standard
# --seeds 0 1 2 3 4` (flat, step, ramp and random stock, the families the mixture draws); the rule
# was the largest target whose violation stays within half the 0.05 % budget (the other half left
# for unseen work) at a peak no worse than 0.985's.  Measured: 0.985 -> 0.962 of the Oracle, 0.004 %,
# peak 1.029 delta_ADM; 0.9875 -> 0.974, 0.009 %, 1.027; 0.99 -> 0.688, 0 % (its run collapsed on
# deep stock: evaluation return -3.0 at 1.5 M steps, flat 1.5 mm at 0.56 of the Oracle), so 0.99
# does not train reliably and 0.9875 is the pick.  See agents/policies/README.md.
millenv/RoboticMilling-Traditional-MRR-v1: &traditional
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
    mrr_hold_on_change: 0.05
    mrr_hold_settle_intervals: 1
    feed_zv_period_s: 0.0743
    feed_zv_damping: 0.057
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.6]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9875
        w_above: 1.0

# python -m train only (RL Zoo never reads this section), as in ppo_iso.yml
train:
  millenv/RoboticMilling-Traditional-MRR-v1:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.15, 1.6]
          cycle: true
    eval_episodes: 4
