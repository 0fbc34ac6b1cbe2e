"""MuJoCo reaching environments with joint-acceleration actions.

Importing this package registers (``max_episode_steps`` set at registration):

* ``SafeJoint/SingleJoint-v0``: the paper's single joint, dt 0.1 s, 50 steps.
* ``SafeJoint/PlanarReach-v0``: a 3-link planar arm, dt 0.05 s, 100 steps.
* ``SafeJoint/PandaReach-v0``: the Franka Panda (7 joints), dt 0.05 s, 100 steps.

`ReachEnv` builds the same task from any MJCF/URDF robot.
"""

from safe_joint_env.errors import ExtraNotInstalled, require_extra

require_extra("safe_joint_env.envs (the SafeJoint/* envs, AccelerationControl)", "envs")
try:  # what Gymnasium's MuJoCo envs import (its own 'mujoco' extra)
    import gymnasium.envs.mujoco.mujoco_env  # noqa: F401
except ImportError as exc:
    raise ExtraNotInstalled(
        "safe_joint_env.envs (the SafeJoint/* envs, AccelerationControl)", "envs", exc.name
    ) from exc

from safe_joint_env.envs.acceleration_control import (
    AccelerationControl,
    Calibration,
    calibrate,
    calibrate_w_max,
)
from safe_joint_env.envs.models import load_spec, panda_urdf, urdf_joint_limits
from safe_joint_env.envs.reach import ModelError, ReachEnv, torque_mode_w_max
from safe_joint_env.envs.robots import PandaReachEnv, PlanarReachEnv, SingleJointEnv, panda_limits
from safe_joint_env.envs.torque import (
    STATE_SPEED_LEVELS,
    TorqueCertificate,
    TorqueLimitError,
    certified_limits,
    certify_ddq_max,
    reuse_certificate,
    sampled_torque,
)

from safe_joint_env._registration import ENV_IDS, register_envs

__all__ = [
    "ENV_IDS",
    "STATE_SPEED_LEVELS",
    "AccelerationControl",
    "Calibration",
    "ModelError",
    "PandaReachEnv",
    "PlanarReachEnv",
    "ReachEnv",
    "SingleJointEnv",
    "TorqueCertificate",
    "TorqueLimitError",
    "calibrate",
    "calibrate_w_max",
    "certified_limits",
    "certify_ddq_max",
    "load_spec",
    "panda_limits",
    "panda_urdf",
    "register_envs",
    "reuse_certificate",
    "sampled_torque",
    "torque_mode_w_max",
    "urdf_joint_limits",
]

register_envs()
