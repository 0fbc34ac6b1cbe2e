# SAC hyperparameters keyed by env id (see ppo.yml).
default:
  policy: MlpPolicy
  n_envs: 1
  n_timesteps: 30000
  learning_starts: 1000
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_rate: 0.0003
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}

SafeJoint/PandaReach-v0:
  n_timesteps: 30000
