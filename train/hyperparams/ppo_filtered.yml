# PPO recipe for a policy that runs behind agents.PredictiveSafetyFilter (the shipped
# agents/policies/ppo_filtered_traditional.zip).  It is ppo.yml's traditional recipe with one
# change: DeviationGapShaping tracks 0.99 of delta_ADM instead of 0.975.  Train with
#   python -m train --algo ppo --env millenv/RoboticMilling-Traditional-v0 --seed 1 -conf train/hyperparams/ppo_filtered.yml
# (RL Zoo reads it the same way: -conf, --gym-packages millenv).
#
# Why a second recipe: ppo.yml's 2.5 % margin is what a policy needs alone (its tracking error is
# about +-2 % of delta_ADM), and with d ~ S^0.2 on this drive 2.5 % of deviation is about 10 % of
# feed.  Behind the filter the margin is the filter's job (the twin predicts each interval's
# peak and caps the request), so the policy can ask for the limit itself.  Alone it violates
# (1.6 % of the cycle on the held-out suite, seed 0): run it behind the filter only.

millenv/RoboticMilling-Traditional-v0: &traditional
  n_envs: 4
  n_timesteps: !!float 5.4e6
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
        target: 0.99
        w_above: 1.0

# python -m train only (RL Zoo never reads this section), as in ppo.yml
train:
  millenv/RoboticMilling-Traditional-v0: &traditional_train
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.15, 1.6]
          cycle: true
    eval_episodes: 4
    env_kwargs:               # the interface of the retired MRR-v0 id
      action:
        mode: mrr
        max_feed_change: 0.04
      observation:
        preview_points: 10
