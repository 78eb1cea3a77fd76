# Recipe v3 of the realistic tasks' sensor-only PPO: ppo.yml's v2 (the shipped
# agents/policies/ppo_realistic_*.zip) trained on a randomised plant.  Not shipped (see
# docs/ablations.md, "Randomised plants").  Train with
#   python -m train --algo ppo --env millenv/RoboticMilling-DualMotor-Realistic-v1 --seed 0 -conf train/hyperparams/ppo_realistic_dr.yml
# (RL Zoo reads it the same way: -conf, --gym-packages millenv).
#
# v2, trained on the nominal plant only, spends 7-12 % (traditional) and 1.3-2.1 % (dual) of its
# cycle above delta_ADM with 15 % softer gears.
# * Dual: the env's DR_DEFAULT_RANGES (material and gear stiffness +-20 %, backlash +-50 %,
#   reach +-5 cm).  Its link encoders see the gear deflection.
# * Traditional: half those ranges.  With the full ones (seed 0) the policy crept near S_min, at
#   0.22 of the Oracle on the seed-0 suite: the traditional drive has no link encoders, so its gear
#   compliance is not observable, and a policy robust to +-20 % must keep the softest plant's
#   margin everywhere.  With half the ranges, two of three seeds (0 and 2) still crept (0.67
#   and 0.14 of the Oracle).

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
    domain_randomization:
      k_f_scale: [0.9, 1.1]
      backlash_scale: [0.8, 1.2]
      gear_stiffness_scale: [0.9, 1.1]
      reach_offset_m: [-0.02, 0.02]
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
  env_kwargs:
    domain_randomization: true
    reward:
      w_mrr: 40.0
      w_violation: 10.0
      w_excess: 20.0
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
