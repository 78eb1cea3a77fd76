# PPO hyperparameters per env id, in RL Baselines3 Zoo's format: both
#   python -m train --algo ppo --env ID
#   python -m rl_zoo3.train --algo ppo --env ID --gym-packages millenv -conf train/hyperparams/ppo.yml
# read this file as it is.  Strings "dict(...)" are evaluated; "lin_X" is a linear schedule from X
# to 0.  An entry keyed by an env id holds RL Zoo's keys only; the policy's interface (action
# mode, feed-change limit, depth preview) is part of the env id (the learning tasks of
# millenv.TASKS), and the `train:` section at the end holds what only python -m train reads (the
# evaluation workpieces, and the interface of the plain ids).  train/zoo.py explains why.
#
# env_wrapper / eval_env_wrapper only pick the workpiece of each episode
# (train.wrappers.WorkpieceMixture) and shape the training reward
# (train.wrappers.DeviationGapShaping), so the trained policy runs on the plain env and is
# evaluated on the physical metrics (eval.compare), not on the reward.
#
# ---- the plain paper-preset ids: the first recipes (not shipped; docs/ablations.md).  python -m
# train adds the interface of the train: section below (the removal-rate action of the retired
# MRR-v0 id on the traditional drive, the relative override on the dual drive); RL Zoo trains the
# plain ids with the env's default interface.
# * action_mode "mrr" (a removal-rate override: the feed follows the nominal depth ahead, so a
#   depth step is met before the tool reaches it; the policy corrects the rest), at most 4 % per
#   50 ms interval, with 10 mm of depth preview;
# * reward weights: the env's default puts one fully violating interval on a par with ~2000
#   intervals of stock removal, so a policy learns to creep at S_min; w_mrr = 40 with a graded
#   excess penalty (w_excess = 5: 1 % over delta_ADM costs 0.05) pulls it to the limit;
# * DeviationGapShaping (target 0.975, w_gap = w_above = 1): the peak deviation here depends
#   weakly on the feed (d ~ S^0.2 on the traditional drive at h0 = 0.5 mm: a backlash offset
#   plus the compliance times the force), so the MRR term alone gives almost no gradient near
#   the limit; the term tracks a peak 2.5 % below delta_ADM;
# * learning rate decayed linearly to 0 (the policy otherwise kept creeping above its target
#   late in training);
# * depths 0.15-1.6 mm (shallow wavy stock is where the deviation depends least on the feed;
#   the suite's deepest flat cut is 1.5 mm, and at 1.6 mm even S_min exceeds
#   delta_ADM near the start of the path).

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
        target: 0.975
        w_above: 1.0

# the plain ids: RL Zoo trains them with the env's default interface; python -m train adds the
# interface of the train: section below
millenv/RoboticMilling-v0:
  <<: *traditional

# Dual drive: the first recipe (relative feed override, no shaping; the paper-preset dual drive is
# no learning task: a fixed feed comes within 0.4 % of the Oracle).
millenv/RoboticMilling-DualMotor-v0: &dual
  n_envs: 4
  n_timesteps: !!float 3e5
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
    reward:
      w_mrr: 40.0
      w_violation: 1.0
      w_excess: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.25, 1.45]

# ---- the learning tasks' shipped recipes (millenv.TASKS; agents.load_policy(task_id) loads the policy
# each trained).  The interface and the reward weights are the task id's own registered kwargs; an
# entry holds what RL Zoo reads, the wrappers pick each episode's workpiece and shape the reward.
#
# Traditional-MRR-v2: the gap shaping tracks 0.9875 delta_ADM (chosen on the training families;
# docs/training.md); 2 M steps, about 13 min on one core.
millenv/RoboticMilling-Traditional-MRR-v2:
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
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.15, 1.6]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9875
        w_above: 1.0

# The realistic tasks' request recipe: the policy asks for removal and runs behind
# agents.PredictiveSafetyFilter (its shipped JSON names the settings), so the shaping target is
# delta_ADM itself (target 1.0, w_above 1); 1 M steps, 9-13 min on one core.
millenv/RoboticMilling-Traditional-Realistic-v2:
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
millenv/RoboticMilling-DualMotor-Realistic-v1:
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
# python -m train only (RL Zoo never reads this section): per env id, merged into the entry
# above (env_kwargs merged key by key).  eval_env_wrapper: the evaluation workpieces (the
# training families in turn, no reward shaping); eval_episodes: passes per evaluation.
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
  millenv/RoboticMilling-v0:
    <<: *traditional_train
  millenv/RoboticMilling-DualMotor-v0: &dual_train
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.25, 1.45]
          cycle: true
    eval_episodes: 4
    env_kwargs:               # the interface of the retired DualMotor-Relative-v0 id
      action:
        mode: relative
        max_feed_change: 0.05
  millenv/RoboticMilling-Traditional-MRR-v2:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.15, 1.6]
          cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-Traditional-Realistic-v2:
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
  millenv/RoboticMilling-DualMotor-Realistic-v1:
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
