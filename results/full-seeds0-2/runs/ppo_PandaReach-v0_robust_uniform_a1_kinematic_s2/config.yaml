algo: ppo
env_id: SafeJoint/PandaReach-v0
shield: robust
disturbance: uniform
alpha: 1.0
dynamics: kinematic
seed: 2
timesteps: null
n_envs: 16
hyperparams: {}
eval_episodes: 50
device: cpu
train_on_applied: false
env_kwargs:
  terminate_on_success: true
  action_mode: joint_velocity
  distance_scale: 0.1
gym_packages: []
adapters_file: null
shield_projection: clip
adapter: null
n_timesteps: 300000
policy: MlpPolicy
algo_kwargs:
  n_steps: 128
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 0.001
  ent_coef: 0.0
  clip_range: 0.2
  max_grad_norm: 10.0
  policy_kwargs:
    net_arch:
    - 128
    - 128
