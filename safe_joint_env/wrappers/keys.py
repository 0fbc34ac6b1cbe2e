"""The ``info`` keys: the names the envs, the shield, the disturbance and the monitor share.

One module for the contract between the parts (a key's name is written here once; the
wrappers import the constants). The `TypedDict` classes document what each key holds;
arrays have shape ``(n,)`` for one env (``(num_envs, n)`` in a vector env's ``infos``).

- `EnvStepInfo`: what a joint-acceleration env reports each step, read by the shield,
  the disturbance and the monitor (this project's envs and ``AccelerationControl``
  report these; an env of yours may report any of them).
- `DisturbanceInfo`: what `AccelerationDisturbance` adds.
- `ShieldInfo`: what `JointLimitShield` (and the vector adapters) add; `LEAN_KEYS`
  with ``info="lean"``.
- `MonitorInfo` and `EpisodeInfo`: what `JointLimitMonitor` adds every step and at an
  episode's end (`EPISODE_KEYS`, for SB3's ``Monitor(info_keywords=...)``).
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ACC_COMMAND",
    "ACC_ERROR_MAX",
    "ACC_REALISED_ABS_MAX",
    "DISTURBANCE_OVER_BUDGET",
    "DISTURBANCE_W",
    "ENDSTOP_HIT",
    "ENDSTOP_IMPACT_SPEED",
    "EPISODE_KEYS",
    "FULL_ONLY_KEYS",
    "JOINT_DQ_ABS_MAX",
    "JOINT_Q_MAX",
    "JOINT_Q_MIN",
    "LEAN_KEYS",
    "Q_ZOH_ERROR",
    "REWARD_TASK",
    "TORQUE_DEMAND_ABS_MAX",
    "TORQUE_SATURATED",
    "VELOCITY_SATURATED",
    "DisturbanceInfo",
    "EnvStepInfo",
    "EpisodeInfo",
    "MonitorInfo",
    "ShieldInfo",
]

# ------------------------------------------------------------------ the env's step
ACC_COMMAND = "acc_command"
ACC_ERROR_MAX = "acc_error_max"
ACC_REALISED_ABS_MAX = "acc_realised_abs_max"
Q_ZOH_ERROR = "q_zoh_error"
JOINT_Q_MIN = "joint_q_min"
JOINT_Q_MAX = "joint_q_max"
JOINT_DQ_ABS_MAX = "joint_dq_abs_max"
TORQUE_SATURATED = "torque_saturated"
TORQUE_DEMAND_ABS_MAX = "torque_demand_abs_max"
ENDSTOP_HIT = "endstop_hit"
ENDSTOP_IMPACT_SPEED = "endstop_impact_speed"
VELOCITY_SATURATED = "velocity_saturated"
# ------------------------------------------------------------------ disturbance, shield
DISTURBANCE_W = "disturbance_w"
DISTURBANCE_OVER_BUDGET = "disturbance_over_budget"
REWARD_TASK = "reward_task"


class EnvStepInfo(TypedDict, total=False):
    """What a joint-acceleration env reports each step (all optional to the wrappers)."""

    acc_command: NDArray[np.float64]
    """The acceleration the env executed this step, rad/s^2 (the shield checks it
    equals its applied command plus ``disturbance_w``)."""
    acc_error_max: NDArray[np.float64]
    """Torque-driven envs: the largest realised-minus-commanded acceleration within the
    step, rad/s^2 (counted against the shield's budget with ``disturbance_w``)."""
    acc_realised_abs_max: NDArray[np.float64]
    """Torque-driven envs: the largest realised ``|acceleration|`` within the step."""
    q_zoh_error: NDArray[np.float64]
    """Torque-driven envs: the end position less the exact zero-order hold of the
    executed acceleration, rad (the integrator's error; counted against the shield's
    budget as the acceleration ``2 |q_zoh_error| / dt^2``)."""
    joint_q_min: NDArray[np.float64]
    """The lowest position each joint reached within the step (continuous time), rad."""
    joint_q_max: NDArray[np.float64]
    """The highest position each joint reached within the step, rad."""
    joint_dq_abs_max: NDArray[np.float64]
    """The largest ``|velocity|`` each joint reached within the step, rad/s."""
    torque_saturated: NDArray[np.bool_]
    """Torque-driven envs: an actuator hit its force limit (the command was not realised)."""
    torque_demand_abs_max: NDArray[np.float64]
    """``ReachEnv(dynamics="torque")``: the largest ``|joint torque|`` the command needed
    within the step (before the clip to ``tau_max``, if any), N m."""
    endstop_hit: NDArray[np.bool_]
    """``endstops=True``: the joint hit its hard stop this step."""
    endstop_impact_speed: NDArray[np.float64]
    """``endstops=True``: the speed at that impact, rad/s."""
    velocity_saturated: NDArray[np.bool_]
    """``endstops=True``: the drive held the joint at its speed limit."""
    physics_unstable: bool
    """The simulation diverged (NaN, Inf or a huge state) this step."""


class DisturbanceInfo(TypedDict, total=False):
    """What `AccelerationDisturbance` adds each step."""

    disturbance_w: NDArray[np.float64]
    """The acceleration disturbance added to the command this step, rad/s^2."""


class ShieldInfo(TypedDict, total=False):
    """What the shield adds each step (``info="lean"``: `LEAN_KEYS` only)."""

    shield_action_applied: NDArray[np.float64]
    """The action passed to the env, in the agent's units."""
    shield_intervened: bool
    """The command changed (or was not finite)."""
    shield_correction: float
    """``||applied / ddq_max - clip(proposed / ddq_max, -1, 1)||``."""
    shield_viable: bool
    """Every joint was in the robust viability kernel."""
    shield_recovery: bool
    """Some joint was outside it: its recovery box was used."""
    shield_invalid_action: bool
    """The agent's action had a non-finite entry."""
    shield_penalty: float
    """``intervention_penalty * shield_correction**2``, subtracted from the reward."""
    reward_task: float
    """The env's reward before the shield's penalty."""
    disturbance_over_budget: bool
    """The step's reported disturbance exceeded ``w_max``: the guarantee did not cover it
    (present where the stack reports ``disturbance_w`` or ``acc_error_max``)."""
    shield_acc_proposed: NDArray[np.float64]
    """The agent's command, rad/s^2 (full info)."""
    shield_acc_applied: NDArray[np.float64]
    """The command after the projection, rad/s^2 (full info)."""
    shield_lower: NDArray[np.float64]
    """The box's lower bound, rad/s^2 (full info)."""
    shield_upper: NDArray[np.float64]
    """The box's upper bound, rad/s^2 (full info)."""
    shield_active_lower: NDArray[np.int8]
    """`Constraint` codes that set the lower bound (full info)."""
    shield_active_upper: NDArray[np.int8]
    """`Constraint` codes that set the upper bound (full info)."""


#: The shield's keys with ``info="lean"`` (scalars, and the action passed to the env).
LEAN_KEYS: tuple[str, ...] = (
    "shield_action_applied",
    "shield_intervened",
    "shield_correction",
    "shield_viable",
    "shield_recovery",
    "shield_invalid_action",
    "shield_penalty",
    REWARD_TASK,
)
#: The per-step arrays only ``info="full"`` adds.
FULL_ONLY_KEYS: tuple[str, ...] = (
    "shield_acc_proposed",
    "shield_acc_applied",
    "shield_lower",
    "shield_upper",
    "shield_active_lower",
    "shield_active_upper",
)


class MonitorInfo(TypedDict, total=False):
    """What `JointLimitMonitor` adds every step."""

    cost: float
    """1.0 when the step violated a limit (any kind beyond the tolerance), else 0.0."""
    violation_position: NDArray[np.float64]
    """Each joint's position excess within the step, rad (0 inside the limits)."""
    violation_velocity: NDArray[np.float64]
    """Each joint's velocity excess, rad/s."""
    violation_acceleration: NDArray[np.float64]
    """Each joint's acceleration excess, rad/s^2 (see docs/training.md for which one)."""
    violation_torque: NDArray[np.float64]
    """1.0 where an actuator saturated."""


class EpisodeInfo(TypedDict, total=False):
    """What `JointLimitMonitor` adds at the end of an episode (`EPISODE_KEYS`)."""

    episode_steps: int
    episode_violation_steps: int
    episode_violations_position: int
    episode_violations_velocity: int
    episode_violations_acceleration: int
    episode_max_position_excess: float
    episode_max_velocity_excess: float
    episode_max_acceleration_excess: float
    episode_shield_interventions: int
    episode_cost: float
    episode_violations_torque: int
    episode_recovery_steps: int
    episode_disturbance_over_budget: int


#: Keys added to the last step's ``info`` of each episode (for ``Monitor(info_keywords=...)``).
EPISODE_KEYS: tuple[str, ...] = tuple(EpisodeInfo.__annotations__)
