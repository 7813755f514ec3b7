# Hyperparameters of the stable-baselines3 baselines on T42Caging-v0 (RL-Zoo style: per
# algorithm, the environment settings and the model's constructor keyword arguments).
#
# Read by agents.rl (ALGORITHMS); `t42 train ALGO --hyperparams FILE` trains from another file
# of this layout. None of these was tuned on the evaluation tasks: they are SB3 / RL-Zoo
# defaults for small discrete goal-conditioned tasks, scaled to small budgets.
#
# Budget: `t42 train` runs 20 000 env steps by default (minutes on 2 shared cores; `--big`
# 300 000). The learning curves at 100 000 steps, 3 seeds (docs/design/planners.md, "RL
# baselines") are flat for DQN and PPO from the first evaluation on and flatten for DQN+HER
# by ≈ 50 000.
#
# Classes are named, not imported: `replay_buffer_class` takes HerReplayBuffer and
# `features_extractor_class` takes ScaledDictExtractor (agents.rl maps the names).

dqn:
  env: &single_env
    n_envs: 1
    reward_type: sparse       # 1 on success, −1 on a drop, 0 otherwise
    max_episode_steps: 50     # 50 already covers every task the graph planner solves (median ≈ 4)
  model: &dqn_model
    policy: MultiInputPolicy
    learning_rate: 5.0e-4
    buffer_size: 100000
    learning_starts: 256      # capped at a quarter of a smaller budget
    batch_size: 64
    gamma: 0.95
    train_freq: 4
    gradient_steps: 1
    target_update_interval: 500
    exploration_fraction: 0.3
    exploration_final_eps: 0.05
    policy_kwargs: &policy_kwargs
      # positions scaled from the observation box to [−1, 1] inside the policy
      features_extractor_class: ScaledDictExtractor
      net_arch: [128, 128]

# The same DQN, with goal relabelling in the replay buffer.
dqn-her:
  env: *single_env
  model:
    <<: *dqn_model
    replay_buffer_class: HerReplayBuffer
    replay_buffer_kwargs:
      n_sampled_goal: 4
      goal_selection_strategy: future
      copy_info_dict: true    # relabelled rewards must still see info["dropped"] (drop penalty)

# On the native numpy vector env (agents.sb3_vec_env: one process, n_envs sub-envs).
ppo:
  env:
    n_envs: 8
    reward_type: sparse
    max_episode_steps: 50
  model:
    policy: MultiInputPolicy
    n_steps: 128              # per sub-env; shortened to fit a smaller budget
    batch_size: 256
    n_epochs: 10
    learning_rate: 3.0e-4
    gamma: 0.95
    gae_lambda: 0.95
    ent_coef: 0.01
    clip_range: 0.2
    policy_kwargs: *policy_kwargs
