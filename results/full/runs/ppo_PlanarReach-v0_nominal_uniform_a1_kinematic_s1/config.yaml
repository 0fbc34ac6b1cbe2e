algo: ppo
env_id: SafeJoint/PlanarReach-v0
shield: nominal
disturbance: uniform
alpha: 1.0
dynamics: kinematic
seed: 1
timesteps: null
n_envs: 4
hyperparams: {}
eval_episodes: 20
device: cpu
n_timesteps: 150000
policy: MlpPolicy
algo_kwargs:
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs:
    net_arch:
    - 64
    - 64
