algo: sac
env_id: SafeJoint/PlanarReach-v0
shield: none
disturbance: uniform
alpha: 1.0
dynamics: kinematic
seed: 104
timesteps: null
n_envs: 4
hyperparams: {}
eval_episodes: 50
device: cpu
train_on_applied: false
env_kwargs:
  terminate_on_success: true
  stop_speed: 0.1
  success_bonus: 5.0
  distance_scale: 0.1
gym_packages: []
adapters_file: null
shield_projection: clip
shield_intervention_penalty: 0.0
adapter: null
n_timesteps: 60000
policy: MlpPolicy
algo_kwargs:
  learning_starts: 1000
  buffer_size: 300000
  batch_size: 128
  gamma: 0.98
  tau: 0.02
  learning_rate: 0.001
  train_freq: 1
  gradient_steps: 1
  policy_kwargs:
    net_arch:
    - 128
    - 128
