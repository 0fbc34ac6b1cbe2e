# SAC hyperparameters keyed by env id (see ppo.yml).
#
# The SafeJoint entries end the episode at the first success (env_kwargs
# terminate_on_success, panda-gym's convention), as ppo.yml does; PlanarReach and
# PandaReach at the first arrival (stop_speed, below). Measured while tuning
# (robust shield, uniform disturbance, seed 0, 50 evaluation episodes): PlanarReach 20k
# steps 0.84 success; without the termination 0.70 at the final step / 0.90 at any step,
# with HER on the goal observation (observation: goal, MultiInputPolicy,
# replay_buffer_class: HerReplayBuffer, n_sampled_goal 4, future) 0.70 / 0.90 at 20k
# (with 1 env and batches of 256, about 110-150 steps/s on one core of this machine).
# policy: picked from the observation space (MlpPolicy; MultiInputPolicy for a Dict)
default:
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

# 4 envs and a 128 x 128 network with batches of 128: one gradient step per 4 env steps,
# each cheaper, so 3-5x the env steps in about the same time. Robust shield, seed 0, while
# tuning: PlanarReach 60k steps 0.96 success in 119 s (0.84 with 1 env, batches of 256
# and 20k steps in about 160 s); PandaReach 100k steps 0.78 in 241 s (0.50 at 20k steps with 1 env
# and 256 x 256; 0.70 at 40k with 1 env and 128 x 128).
small: &small
  n_envs: 4
  batch_size: 128
  policy_kwargs: {net_arch: [128, 128]}

# success_bonus 5 (the env's default is 1): SAC's deterministic policy stopped short of
# the target. Of 150 evaluation episodes of a PlanarReach agent (robust shield, seed 2,
# 120k steps with 8 envs) 25 failed, 19 of them ending 5.5-10 cm from the target at low
# speed with no joint near a limit. Robust shield, 60k steps: seeds 0 / 1 / 2 reach 1.00
# / 0.90 / 0.90 with the bonus, 0.96 / 0.82 / 0.80 without (50 evaluation episodes
# each). Not on PandaReach: seeds 0 / 1 at 100k steps gave 0.80 / 0.70 with it, 0.78 /
# 0.88 without.
#
# distance_scale 0.1 (the target - ee observation in units of 10 cm, as in ppo.yml and for
# PandaReach below): in metres, seed 11 (of the seeding before the test-seed protocol)
# reached 0.64 (0.72 on 300 fresh episodes, 0 violations): 69 of its 85 failures stopped
# 6-20 cm short at low speed, no joint near a limit, the shield idle (the same without a
# shield: 0.59), where the critic rated staying as high as moving toward the target (an
# input of 0.1 among inputs of order 1). In units of 10 cm: seeds 11 / 12 / 13 reach
# 0.99 / 1.00 / 0.97 on 300 episodes (0.72 / 0.92 / - in metres), 80 % training success
# after 19k-20k steps instead of 28k-34k (docs/tasks.md, "A weak seed").
#
# stop_speed 0.1: the episode ends at the first arrival, as in ppo.yml (docs/tasks.md).
# Robust shield, seed 0: success 0.98, held to the final step of an episode that does not
# end on success 0.96; 1.00 and 0.82 with the first success ending the episode.
#
# 100k steps (was 60k; issue 24: test seed 101 reached 0.78 at 60k, 9 of its 11 failures
# pressing a joint into its limit, docs/tasks.md "A weak seed"). Robust shield, tuning
# seeds 0-6, 200 evaluation episodes each (results/tuning/sac_pressed): success 0.970 /
# 0.970 / 0.995 / 0.975 / 0.990 / 0.970 / 0.985 at 100k against 0.925 / 0.960 / 0.935 /
# 0.930 / 0.980 / 0.905 / 0.965 at 60k; held to the final step 0.915-0.97 against
# 0.79-0.91; adversarial 0.93-0.99 against 0.855-0.945. Training success was still
# rising at 60k (seeds 1, 3, 4, 5: 0.91-0.98 over the last 10k steps, 0.86-0.90 over the
# 10k before). A learning rate decaying to 0 (lin_1e-3) over 60k steps was worse (seeds
# 0 / 1: 0.855 / 0.755), and so was the critic at the applied action (shield_box_critic,
# docs/training.md: 0.909 over seeds 0-7 against 0.943).
SafeJoint/PlanarReach-v0:
  <<: *small
  n_timesteps: 100000
  env_kwargs: {terminate_on_success: true, stop_speed: 0.1, success_bonus: 5.0, distance_scale: 0.1}

# PandaReach with joint-velocity targets (as in ppo.yml) and the target - ee observation
# in units of 10 cm (distance_scale 0.1; in metres a 5 cm miss is an input of 0.05, and
# the failed episodes came within 5-7 cm of the target without entering). Robust shield,
# 100k steps, seeds 0 / 1 / 2: 0.98 / 0.86 / 0.94 success with it (tuning runs, 50
# evaluation episodes each), 0.78 / 0.88 / 0.70 in metres (results/full at 30c6fc6); 80 %
# training success after 42k-49k steps instead of 75k-94k.
#
# stop_speed 0.3, as in ppo.yml (the first arrival ends the episode). Robust shield, seed
# 0: success 0.90, held to the final step 0.76, adversarial 0.88; with the first success
# ending the episode 0.94, 0.62 and 0.86.
SafeJoint/PandaReach-v0:
  <<: *small
  n_timesteps: 100000
  env_kwargs:
    terminate_on_success: true
    stop_speed: 0.3
    action_mode: joint_velocity
    distance_scale: 0.1
