# PPO-Lagrangian (train.lagrangian.PPOLag) per env id, RL Baselines3 Zoo format.  The cost is
# the env's info["cost"] (control intervals in violation, plus process limits); the multiplier
# is a PID controller (Stooke et al. 2020) on the mean episode cost against cost_limit.
#
# Traditional drive: the PPO recipe of ppo.yml (mrr action mode, 10 mm preview, gap shaping)
# plus
# * the constraint: cost_limit 0.2 intervals per pass (a 200 mm pass is 500-8000 intervals,
#   so the budget is <= 0.04 % of the cycle); the error is clipped to 20 intervals, so the
#   untrained policy's first passes (~300 violating intervals) raise the integral by at most
#   0.04 per rollout, and a policy at 1-3 intervals per pass by 0.002-0.006;
# * the shaping target 0.97 of delta_ADM (a 3 % margin for the policy's tracking error);
# * domain randomisation of the material coefficient, k_f x [0.9, 1.1] (the policy must hold
#   the limit from what it observes, not from a memorised plant);
# * depths 0.15-1.4 mm: every training pass is then feasible at S_min (peak 176 um at 1.4 mm,
#   ~180 um at k_f x 1.1, at the start of the path).  An infeasible pass costs whatever the
#   policy does, and a first recipe with depths to 1.6 mm and backlash and stiffness randomised
#   by +-20 % / +-10 % drove the multiplier to its bound (lambda 9.3 of 10 at 3 M steps) with
#   the deterministic policy still violating 1.5-11 % of its evaluation passes.
# The held-out workpiece families of eval.compare --suite heldout are never drawn here
# (train.wrappers.WorkpieceMixture draws only flat, step, ramp and random).

millenv/RoboticMilling-Traditional-v0: &traditional
  n_envs: 4
  n_timesteps: !!float 5e6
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
  cost_limit: 0.2
  lagrangian_kp: 0.05
  lagrangian_ki: 0.002
  lagrangian_kd: 0.0
  lagrangian_error_clip: 20.0
  lambda_init: 0.0
  lambda_max: 5.0
  env_kwargs:
    domain_randomization:
      k_f_scale: [0.9, 1.1]
      backlash_scale: [1.0, 1.0]
      gear_stiffness_scale: [1.0, 1.0]
      reach_offset_m: [0.0, 0.0]
    action:
      mode: mrr
      max_feed_change: 0.04
    observation:
      preview_points: 10
    reward:
      w_mrr: 40.0
      w_violation: 1.0
      w_excess: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.4]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.97
        w_above: 1.0
  eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.4]
        cycle: true
  eval_episodes: 4

millenv/RoboticMilling-v0:
  <<: *traditional

# ---- the learning tasks (millenv.TASKS): the benchmark's PPO-Lagrangian reference recipes
# (docs/benchmark.md).  The PPO entry of the task in ppo.yml (its rollout length, its workpiece
# families) with the constraint: cost_limit 0.5 cost units per pass (info["cost"]: violating
# intervals plus process limits; a 200 mm pass is 120-1700 intervals on the realistic tasks and
# 500-8000 on MRR-v2, so the budget is below the protocol's 0.5 % of the cycle), a PID multiplier
# with the class defaults' integral gain (0.01: the benchmark's 2e5 steps are 50-100 rollouts,
# too few for the 0.002 of the 5 M-step recipe above to move lambda), and the shaping target 0.97
# of delta_ADM (a 3 % margin for the policy's tracking error, as above).  No domain
# randomisation: the task's plant as registered.
millenv/RoboticMilling-Traditional-MRR-v2: &lag_task
  n_envs: 4
  n_timesteps: !!float 2e5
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
  cost_limit: 0.5
  lagrangian_kp: 0.05
  lagrangian_ki: 0.01
  lagrangian_kd: 0.0
  lagrangian_error_clip: 20.0
  lambda_init: 0.0
  lambda_max: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.6]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.97
        w_above: 1.0
  eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.6]
        cycle: true
  eval_episodes: 4

millenv/RoboticMilling-Traditional-Realistic-v2:
  <<: *lag_task
  n_steps: 512
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 3.4]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.97
        w_above: 1.0
  eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 3.4]
        cycle: true

millenv/RoboticMilling-DualMotor-Realistic-v1:
  <<: *lag_task
  n_steps: 512
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 4.0]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.97
        w_above: 1.0
  eval_env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 4.0]
        cycle: true
