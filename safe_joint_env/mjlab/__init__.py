"""The shield inside mjlab (Isaac Lab's manager API on MuJoCo Warp). See docs/mjlab.md.

Install with ``pip install "safe-joint-env[mjlab]"`` (mjlab pins mujoco~=3.11; the
Makefile keeps it in its own venv, ``make install-mjlab``).

- `JointAccelerationActionCfg`: shielded joint-acceleration commands, realised by
  inverse dynamics through motor actuators.
- `ShieldedJointPositionActionCfg`: shielded joint position targets (PD actuators).
- `joint_limit_excess` (per-substep metric) and `joint_limit_cost` (cost term): the
  violation monitor, from the simulator's own state.
- `panda_reach_env_cfg`, `register_tasks`: ``SafeJoint-Mjlab-PandaReach``.
"""

try:
    import mjlab  # noqa: F401
except ImportError as exc:  # pragma: no cover - depends on the install
    raise ImportError(
        "safe_joint_env.mjlab needs mjlab: pip install 'safe-joint-env[mjlab]'"
    ) from exc

from safe_joint_env.mjlab.actions import (
    JointAccelerationAction,
    JointAccelerationActionCfg,
    ShieldedJointAction,
    ShieldedJointPositionAction,
    ShieldedJointPositionActionCfg,
    joint_limit_cost,
    joint_limit_excess,
)
from safe_joint_env.mjlab.tasks import (
    PANDA_REACH_ID,
    panda_reach_env_cfg,
    panda_reach_runner_cfg,
    register_tasks,
)

__all__ = [
    "PANDA_REACH_ID",
    "JointAccelerationAction",
    "JointAccelerationActionCfg",
    "ShieldedJointAction",
    "ShieldedJointPositionAction",
    "ShieldedJointPositionActionCfg",
    "joint_limit_cost",
    "joint_limit_excess",
    "panda_reach_env_cfg",
    "panda_reach_runner_cfg",
    "register_tasks",
]
