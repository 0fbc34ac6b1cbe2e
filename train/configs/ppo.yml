# PPO hyperparameters keyed by env id, RL Zoo style; "default" applies to every env and
# an env's entry overrides it key by key. Read with yaml.safe_load.
default:
  policy: MlpPolicy
  n_envs: 4
  n_timesteps: 100000
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: {net_arch: [64, 64]}

SafeJoint/SingleJoint-v0:
  n_timesteps: 50000

SafeJoint/PlanarReach-v0:
  n_timesteps: 150000

SafeJoint/PandaReach-v0:
  n_timesteps: 200000
  policy_kwargs: {net_arch: [128, 128]}
