# PPO hyperparameters keyed by env id, RL Zoo style; "default" applies to every env and
# an env's entry overrides it key by key. Read with yaml.safe_load (YAML merge keys `<<`
# share one block between entries).
#
# The SafeJoint entries are tuned for the reaching tasks (docs/tasks.md, docs/training.md):
# 16 envs x 128 steps per update, learning rate 1e-3, gamma 0.98, and the episode ends at
# the first success (env_kwargs terminate_on_success, panda-gym's convention; PlanarReach
# and PandaReach at the first arrival, with stop_speed, below). The
# observation is scaled in the env, so no VecNormalize; max_grad_norm 10 because with
# SB3's 0.5 the value loss's gradient dominates the shared clip (issue 10's review).
# Measured with the robust shield, uniform disturbance, seed 0, 50 evaluation episodes
# (one seed each, while tuning): PlanarReach 150k steps 0.84 (0.84 with 8 envs x 256 and
# lr 1e-3; 0.60 with the previous file's 4 x 512, lr 3e-4, gamma 0.99), PandaReach
# 200k steps 0.60 on its redesigned targets. The committed sweep has the figures over seeds.
# policy: picked from the observation space (MlpPolicy; MultiInputPolicy for a Dict)
default:
  n_envs: 4
  n_timesteps: 100000
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  max_grad_norm: 10.0
  policy_kwargs: {net_arch: [64, 64]}

# A shared block (not an env id), merged into the SafeJoint entries below.
reach: &reach
  n_envs: 16
  n_steps: 128
  batch_size: 256
  gamma: 0.98
  learning_rate: 0.001
  env_kwargs: {terminate_on_success: true}

SafeJoint/SingleJoint-v0:
  <<: *reach
  n_timesteps: 50000

# PlanarReach: the shields scale the action range onto the safe box (shield_projection;
# docs/shield.md). Robust shield, seeds 0-2 while tuning, 400k steps: success 0.90 / 0.96
# / 0.90 with scale, 0.92 / 0.84 / 0.80 with clip (0.92 / 0.80 / 0.68 at 200k, results/full
# at df4bf5e). The target - ee observation is in units of 10 cm (distance_scale 0.1, as
# for PandaReach): 0.94 / 1.00 / 0.90 with scale at 400k steps, and 80 % training success
# after 57k-62k steps instead of 121k-130k. The shields charge the changed part of a
# command (shield_intervention_penalty 0.2: -0.2 * shield_correction^2 per step): robust
# agents failed by pressing a joint into its limit (seed 2: 14 of 15 failed episodes of
# 150 ended with joint 2 or 3 within 1 % of its range from a limit); with the term, seeds
# 0 / 1 / 2 reach 0.98 / 1.00 / 0.98 instead of 0.94 / 1.00 / 0.90 at 400k steps (the
# full sweep at c6aa2ff); nominal, seed 2: 0.98 against 0.94.
# The episode ends at the first *arrival*, the target reached with every joint below
# stop_speed x dq_max (docs/tasks.md), so that the agents stop at the target instead of
# flying through it (issue 24; results/tuning/hold_target.md). Robust shield, tuning
# seeds 0 / 1 / 2, 50 episodes: success 0.96 / 0.98 / 0.96, held to the final step of an
# episode that does not end on success 0.96 / 0.94 / 0.90; with the first success ending
# the episode (no stop_speed) test seed 100 held 0.88.
SafeJoint/PlanarReach-v0:
  <<: *reach
  n_timesteps: 400000
  shield_projection: scale
  shield_intervention_penalty: 0.2
  env_kwargs: {terminate_on_success: true, stop_speed: 0.1, distance_scale: 0.1}

# PandaReach: the action is a joint-velocity target (action_mode joint_velocity, tracked
# by acc = ddq_max (action - dq / dq_max) before the shield; docs/tasks.md), and the
# target - ee observation is in units of 10 cm (distance_scale 0.1, as in sac.yml).
# Robust shield, 500k steps, seeds 1 / 2 while tuning: 1.00 / 0.98 success with the
# scale, 80 % training success after 67k / 59k steps; in metres 0.94 / 0.78 (results/full
# at 22bcf1a), 80 % after 169k / 157k. Training success at 300k steps 0.98 / 0.95 (0.95 /
# 0.96 at 250k), hence 300k.
# Arrival, as for PlanarReach, with stop_speed 0.3: PPO's exploration noise on the
# velocity targets keeps the joints above 0.1 dq_max (with 0.1, 0.06 of the training
# episodes ended in an arrival after 300k steps). Robust shield, seeds 0 / 1 / 2: success 0.94 / 0.98 / 0.98, hold 0.66 /
# 0.92 / 0.88; the first success ending the episode held 0.54 on test seed 100. Training
# without the termination held 0.70-0.92 (no variant reached 0.90 on every tuning seed it
# ran: seed 2 with bonus 5 failed 12 of 50 episodes, all ending 0.3-1.4 m from the
# target, 9 with several joints driven into their limits).
SafeJoint/PandaReach-v0:
  <<: *reach
  n_timesteps: 300000
  policy_kwargs: {net_arch: [128, 128]}
  env_kwargs:
    terminate_on_success: true
    stop_speed: 0.3
    action_mode: joint_velocity
    distance_scale: 0.1
