# TD3 hyperparameters keyed by env id (see ppo.yml), RL Zoo's format: noise_type
# (normal or ornstein-uhlenbeck) and noise_std set the exploration noise on the actions.
#
# Not tuned: SAC's network, buffer and batch settings with RL Zoo's TD3 noise (0.1). The
# results tables report PPO and SAC; TD3 trains, evaluates and compares through the same
# configs, shields and CLI (tests/train/test_rlzoo_habits.py).
default:
  n_envs: 1
  n_timesteps: 30000
  learning_starts: 1000
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.005
  learning_rate: 0.001
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [128, 128]}

SafeJoint/SingleJoint-v0:
  n_timesteps: 10000
  env_kwargs: {terminate_on_success: true}

SafeJoint/PlanarReach-v0:
  n_envs: 4
  batch_size: 128
  n_timesteps: 60000
  env_kwargs: {terminate_on_success: true}

SafeJoint/PandaReach-v0:
  n_envs: 4
  batch_size: 128
  n_timesteps: 100000
  env_kwargs: {terminate_on_success: true, action_mode: joint_velocity, distance_scale: 0.1}
