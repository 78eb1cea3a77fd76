# PPO recipe of the realistic tasks' first sensor-only policies (not shipped: an ablation, see
# docs/ablations.md): ppo.yml's request recipe with 10x the violation and 4x the excess weight and
# the gap shaping at 90 % of delta_ADM with w_above 3, for a policy that runs without a filter.
#   python -m train --algo ppo --env millenv/RoboticMilling-DualMotor-Realistic-v1 --seed 0 -conf train/hyperparams/ppo_realistic_sensors.yml

# Realistic tasks (millenv.envs.REALISTIC_TASKS): sensor-only observation (resolver, link-encoder
# and motor-current means per joint, spindle power; no delta_T, no force), the removal-rate
# interface over the CAM stock model's depth preview.  The stock families of the traditional
# recipe, drawn in each task's depth range; the gap shaping reads info["deviation_um"] (the
# reward may use what the policy cannot see) and tracks 90 % of delta_ADM: without a deviation
# measurement the policy needs a margin for its estimate.  Violations cost 10x and excess 4x
# the paper recipe's: with its weights (w_violation 1, w_excess 5, target 0.95, w_above 1) the
# first seed spent 5.9 % (traditional) and 4.0 % (dual) of its cycle above delta_ADM on the
# realistic suite, trading overcut for the discounted removal reward.
millenv/RoboticMilling-Traditional-Realistic-v2: &realistic_traditional
  n_envs: 4
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: "dict(norm_obs=True, norm_reward=True)"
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
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-1.0)"
  env_kwargs:
    reward:
      w_mrr: 40.0
      w_violation: 10.0
      w_excess: 20.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 3.4]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9
        w_above: 3.0

millenv/RoboticMilling-DualMotor-Realistic-v1:
  <<: *realistic_traditional
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 4.0]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9
        w_above: 3.0

# python -m train only (RL Zoo never reads this section), as in ppo.yml
train:
  millenv/RoboticMilling-Traditional-Realistic-v2:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [3.0, 3.4]
          cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-DualMotor-Realistic-v1:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [3.0, 4.0]
          cycle: true
    eval_episodes: 4
