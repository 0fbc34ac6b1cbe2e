"""MuJoCo reaching environments with joint-acceleration actions.

Importing this package registers (``max_episode_steps`` set at registration):

* ``SafeJoint/SingleJoint-v0``: the paper's single joint, dt 0.1 s, 50 steps.
* ``SafeJoint/PlanarReach-v0``: a 3-link planar arm, dt 0.05 s, 100 steps.
* ``SafeJoint/PandaReach-v0``: the Franka Panda (7 joints), dt 0.05 s, 100 steps.

:class:`ReachEnv` builds the same task from any MJCF/URDF robot.
"""

from gymnasium.envs.registration import register, registry

from envs.models import load_spec, panda_urdf, urdf_joint_limits
from envs.reach import ModelError, ReachEnv, torque_mode_w_max
from envs.robots import PandaReachEnv, PlanarReachEnv, SingleJointEnv, panda_limits

__all__ = [
    "ENV_IDS",
    "ModelError",
    "PandaReachEnv",
    "PlanarReachEnv",
    "ReachEnv",
    "SingleJointEnv",
    "load_spec",
    "panda_limits",
    "panda_urdf",
    "torque_mode_w_max",
    "urdf_joint_limits",
]

ENV_IDS = ("SafeJoint/SingleJoint-v0", "SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0")

for _id, _entry, _steps in zip(
    ENV_IDS,
    ("envs.robots:SingleJointEnv", "envs.robots:PlanarReachEnv", "envs.robots:PandaReachEnv"),
    (50, 100, 100),
    strict=True,
):
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=_steps)
