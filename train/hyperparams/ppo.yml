# PPO hyperparameters per env id (RL Baselines3 Zoo format).  Strings "dict(...)" are evaluated;
# "lin_X" is a linear schedule from X to 0.  env_wrapper / eval_env_wrapper only pick the
# workpiece of each episode (train.wrappers.WorkpieceMixture), so the trained policy runs on the
# plain env.  Reward weights: the default env reward puts one fully violating interval on a par
# with ~2000 intervals of stock removal at S = 2 mm/s, so a policy learns to creep at S_min;
# w_mrr = 40 (one violating interval ~ 50 intervals of removal) with a graded excess penalty
# (w_excess = 5: 1 % over delta_ADM costs 0.05) pulls it to the admissible limit.  Evaluation
# uses the physical metrics (eval.compare), not the reward.
# action_mode "relative" (a rate-limited feed override, max 2 % of the range per 50 ms): the
# policy starts at S_min and learns a feedback law; smooth feeds excite small transients.
# Depths up to 1.45 mm only: deeper flat cuts are not admissible even at S_min (their
# unavoidable violations would only add noise to the returns).

millenv/RoboticMilling-Traditional-v0: &traditional
  n_envs: 4
  n_timesteps: !!float 4e6
  policy: MlpPolicy
  normalize: "dict(norm_obs=True, norm_reward=True)"
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)"
  env_kwargs:
    action_mode: relative
    max_feed_change: 0.02
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.25, 1.45]
  eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.25, 1.45]
        cycle: true
  eval_episodes: 4

millenv/RoboticMilling-v0:
  <<: *traditional

millenv/RoboticMilling-DualMotor-v0:
  <<: *traditional
  n_timesteps: !!float 3e5
  env_kwargs:
    action_mode: relative
    max_feed_change: 0.05
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
