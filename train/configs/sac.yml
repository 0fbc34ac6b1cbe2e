# SAC hyperparameters keyed by env id (see ppo.yml).
#
# The SafeJoint entries end the episode at the first success (env_kwargs
# terminate_on_success, panda-gym's convention), as ppo.yml does. Measured while tuning
# (robust shield, uniform disturbance, seed 0, 50 evaluation episodes): PlanarReach 20k
# steps 0.84 success; without the termination 0.70 at the final step / 0.90 at any step,
# with HER on the goal observation (observation: goal, MultiInputPolicy,
# replay_buffer_class: HerReplayBuffer, n_sampled_goal 4, future) 0.70 / 0.90 at 20k.
# About 110-150 steps/s on one core of this machine.
default:
  policy: MlpPolicy
  n_envs: 1
  n_timesteps: 30000
  learning_starts: 1000
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.02
  learning_rate: 0.001
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [128, 128]}

SafeJoint/SingleJoint-v0:
  n_timesteps: 10000
  env_kwargs: {terminate_on_success: true}

SafeJoint/PlanarReach-v0:
  n_timesteps: 20000
  env_kwargs: {terminate_on_success: true}

# PandaReach with joint-velocity targets (as in ppo.yml): robust shield, seed 0, 20k
# steps, 0.50 success against 0.16 ± 0.07 with joint accelerations (results/full at
# df4bf5e, 3 seeds).
SafeJoint/PandaReach-v0:
  n_timesteps: 20000
  policy_kwargs: {net_arch: [256, 256]}
  env_kwargs: {terminate_on_success: true, action_mode: joint_velocity}
