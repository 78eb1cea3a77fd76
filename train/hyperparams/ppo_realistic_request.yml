# The request recipe of the realistic tasks' sensor-only controller: a PPO policy that asks for
# removal, run behind agents.PredictiveSafetyFilter(margin=0.98, horizon_s=1.0,
# state_source="model"), which keeps delta_T within delta_ADM with its own model-propagated twin
# (no plant state, the material from the spindle power).  The policy's observation is the tasks'
# sensors mode (resolver, link-encoder and motor-current means, spindle power; no delta_T, no
# force).  Against ppo.yml's realistic entries only the reward differs: the paper recipe's light
# violation weights (w_violation 1, w_excess 5) and the gap shaping's target at delta_ADM itself
# (target 1.0, w_above 1), so that the request rides at the limit and the filter trims it; alone
# the policy violates (agents/policies/README.md, "Sensor-only controllers of the realistic tasks").
#
#   python -m train --algo ppo --env millenv/RoboticMilling-DualMotor-Realistic-v0 --seed 0 --exp-id 1 \
#       -f logs/i11req -tb logs/i11req/tb -conf train/hyperparams/ppo_realistic_request.yml \
#       --n-threads 1 --eval-freq 250000 --save-freq 250000
millenv/RoboticMilling-Traditional-Realistic-v0:
  n_envs: 4
  n_timesteps: 1000000.0
  policy: MlpPolicy
  normalize: dict(norm_obs=True, norm_reward=True)
  n_steps: 512
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)
  env_kwargs:
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
  env_wrapper:
  - train.wrappers.WorkpieceMixture:
      kinds:
      - flat
      - step
      - ramp
      - random
      depth_range_mm:
      - 2.0
      - 3.0
  - train.wrappers.DeviationGapShaping:
      w_gap: 1.0
      target: 1.0
      w_above: 1.0
millenv/RoboticMilling-Traditional-Realistic-v1:
  n_envs: 4
  n_timesteps: 1000000.0
  policy: MlpPolicy
  normalize: dict(norm_obs=True, norm_reward=True)
  n_steps: 512
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)
  env_kwargs:
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
  env_wrapper:
  - train.wrappers.WorkpieceMixture:
      kinds:
      - flat
      - step
      - ramp
      - random
      depth_range_mm:
      - 3.0
      - 3.4
  - train.wrappers.DeviationGapShaping:
      w_gap: 1.0
      target: 1.0
      w_above: 1.0
millenv/RoboticMilling-DualMotor-Realistic-v0:
  n_envs: 4
  n_timesteps: 1000000.0
  policy: MlpPolicy
  normalize: dict(norm_obs=True, norm_reward=True)
  n_steps: 512
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)
  env_kwargs:
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
  env_wrapper:
  - train.wrappers.WorkpieceMixture:
      kinds:
      - flat
      - step
      - ramp
      - random
      depth_range_mm:
      - 3.0
      - 4.0
  - train.wrappers.DeviationGapShaping:
      w_gap: 1.0
      target: 1.0
      w_above: 1.0
train:
  millenv/RoboticMilling-Traditional-Realistic-v0:
    eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds:
        - flat
        - step
        - ramp
        - random
        depth_range_mm:
        - 2.0
        - 3.0
        cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-Traditional-Realistic-v1:
    eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds:
        - flat
        - step
        - ramp
        - random
        depth_range_mm:
        - 3.0
        - 3.4
        cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-DualMotor-Realistic-v0:
    eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds:
        - flat
        - step
        - ramp
        - random
        depth_range_mm:
        - 3.0
        - 4.0
        cycle: true
    eval_episodes: 4
