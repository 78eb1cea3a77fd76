# PPO hyperparameters per env id, in RL Baselines3 Zoo's format: both
#   python -m train --algo ppo --env ID
#   python -m rl_zoo3.train --algo ppo --env ID --gym-packages millenv -conf train/hyperparams/ppo.yml
# read this file as it is.  Strings "dict(...)" are evaluated; "lin_X" is a linear schedule from X
# to 0.  An entry keyed by an env id holds RL Zoo's keys only; the policy's interface (action
# mode, feed-change limit, depth preview) is part of the env id (the interface ids of
# millenv.envs), and the `train:` section at the end holds what only python -m train reads (the
# evaluation workpieces, and the interface of the plain ids, so that
# `python -m train --algo ppo --env millenv/RoboticMilling-Traditional-v0` trains the shipped
# recipe).  train/zoo.py explains why.
#
# env_wrapper / eval_env_wrapper only pick the workpiece of each episode
# (train.wrappers.WorkpieceMixture) and shape the training reward
# (train.wrappers.DeviationGapShaping), so the trained policy runs on the plain env and is
# evaluated on the physical metrics (eval.compare), not on the reward.
#
# Traditional drive (the shipped agents/policies/ppo_traditional.zip; what each choice bought,
# measured with eval.compare's suite, is in agents/policies/README.md):
# * action_mode "mrr" (a removal-rate override: the feed follows the nominal depth ahead, so a
#   depth step is met before the tool reaches it; the policy corrects the rest), at most 4 % per
#   50 ms interval, with 10 mm of depth preview: the interface of
#   millenv/RoboticMilling-Traditional-MRR-v0;
# * reward weights: the env's default puts one fully violating interval on a par with ~2000
#   intervals of stock removal, so a policy learns to creep at S_min; w_mrr = 40 with a graded
#   excess penalty (w_excess = 5: 1 % over delta_ADM costs 0.05) pulls it to the limit;
# * DeviationGapShaping (target 0.975, w_gap = w_above = 1): the peak deviation here depends
#   weakly on the feed (d ~ S^0.2 on the traditional drive at h0 = 0.5 mm: a backlash offset
#   plus the compliance times the force), so the MRR term alone gives almost no gradient near
#   the limit; the term tracks a peak 2.5 % below delta_ADM (a margin for the policy's +-2 %
#   tracking error on wavy stock);
# * learning rate decayed linearly to 0 (the policy otherwise kept creeping above its target
#   late in training);
# * depths 0.15-1.6 mm (shallow wavy stock is where the deviation depends least on the feed;
#   the suite's deepest flat cut is 1.5 mm, and at 1.6 mm even S_min exceeds
#   delta_ADM near the start of the path).

millenv/RoboticMilling-Traditional-MRR-v0: &traditional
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
millenv/RoboticMilling-Traditional-v0:
  <<: *traditional

millenv/RoboticMilling-v0:
  <<: *traditional

# Dual drive: the first recipe (relative feed override, no shaping); 300 k steps reach 0.954 of
# the Oracle with 0.16 % violation time (the figures in agents/policies/README.md).  Interface:
# millenv/RoboticMilling-DualMotor-Relative-v0 (action_mode relative, max_feed_change 0.05).
millenv/RoboticMilling-DualMotor-Relative-v0: &dual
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
    w_mrr: 40.0
    w_violation: 1.0
    w_excess: 5.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [0.25, 1.45]

millenv/RoboticMilling-DualMotor-v0:
  <<: *dual

# Realistic tasks (millenv.envs.REALISTIC_TASKS): sensor-only observation (resolver, link-encoder
# and motor-current means per joint, spindle power; no delta_T, no force), the removal-rate
# interface over the CAM stock model's depth preview.  The stock families of the traditional
# recipe, drawn in each task's depth range; the gap shaping reads info["deviation_um"] (the
# reward may use what the policy cannot see) and tracks 90 % of delta_ADM: without a deviation
# measurement the policy needs a margin for its estimate.  Violations cost 10x and excess 4x
# the paper recipe's: with its weights (w_violation 1, w_excess 5, target 0.95, w_above 1) the
# first seed spent 5.9 % (traditional) and 4.0 % (dual) of its cycle above delta_ADM on the
# realistic suite, trading overcut for the discounted removal reward.
# Traditional-Realistic-v1 (the task on its preloaded depths, 3-3.4 mm) uses v0's entry with its
# own depth range.
millenv/RoboticMilling-Traditional-Realistic-v0: &realistic_traditional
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
    w_mrr: 40.0
    w_violation: 10.0
    w_excess: 20.0
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [2.0, 3.0]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9
        w_above: 3.0

# v1: the traditional task on its preloaded depths (millenv.envs.REALISTIC_TASKS)
millenv/RoboticMilling-Traditional-Realistic-v1:
  <<: *realistic_traditional
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 3.4]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9
        w_above: 3.0

millenv/RoboticMilling-DualMotor-Realistic-v0:
  <<: *realistic_traditional
  env_wrapper:
    - train.wrappers.WorkpieceMixture:
        kinds: [flat, step, ramp, random]
        depth_range_mm: [3.0, 4.0]
    - train.wrappers.DeviationGapShaping:
        w_gap: 1.0
        target: 0.9
        w_above: 3.0

# python -m train only (RL Zoo never reads this section): per env id, merged into the entry
# above (env_kwargs merged key by key).  eval_env_wrapper: the evaluation workpieces (the
# training families in turn, no reward shaping); eval_episodes: passes per evaluation.
train:
  millenv/RoboticMilling-Traditional-MRR-v0: &traditional_train
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.15, 1.6]
          cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-Traditional-v0: &traditional_plain
    <<: *traditional_train
    env_kwargs:               # = the defaults of millenv/RoboticMilling-Traditional-MRR-v0
      action_mode: mrr
      max_feed_change: 0.04
      preview_points: 10
  millenv/RoboticMilling-v0:
    <<: *traditional_plain
  millenv/RoboticMilling-DualMotor-Relative-v0: &dual_train
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [0.25, 1.45]
          cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-DualMotor-v0:
    <<: *dual_train
    env_kwargs:               # = the defaults of millenv/RoboticMilling-DualMotor-Relative-v0
      action_mode: relative
      max_feed_change: 0.05
  millenv/RoboticMilling-Traditional-Realistic-v0:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [2.0, 3.0]
          cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-Traditional-Realistic-v1:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [3.0, 3.4]
          cycle: true
    eval_episodes: 4
  millenv/RoboticMilling-DualMotor-Realistic-v0:
    eval_env_wrapper:
      - train.wrappers.WorkpieceMixture:
          kinds: [flat, step, ramp, random]
          depth_range_mm: [3.0, 4.0]
          cycle: true
    eval_episodes: 4
