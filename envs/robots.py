"""The project's three reaching environments."""

from __future__ import annotations

from typing import Any

import numpy as np
from safe_joint_env.envs.models import (
    ASSETS,
    PANDA_DDQ_MAX,
    PANDA_JOINTS,
    panda_urdf,
    urdf_joint_limits,
)
from safe_joint_env.envs.reach import ReachEnv

from safe_joint_env import JointLimits

__all__ = ["PandaReachEnv", "PlanarReachEnv", "SingleJointEnv"]

#: Planar arm: velocity and acceleration limits (position limits are in the MJCF).
PLANAR_DQ_MAX = np.array([2.0, 2.5, 3.0])
PLANAR_DDQ_MAX = np.array([8.0, 10.0, 12.0])


class SingleJointEnv(ReachEnv):
    """The paper's single joint (Sec. IV-A): q in [-2, 2] rad, 5 rad/s, 10 rad/s^2, dt 0.1 s.

    The joint swings a 0.5 m link about the vertical axis; the target is the tip
    position of a random joint angle. Keyword arguments go to `ReachEnv`.
    """

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("control_dt", 0.1)
        kwargs.setdefault("success_threshold", 0.02)
        kwargs.setdefault(
            "camera_config",
            {"distance": 1.6, "elevation": -60.0, "azimuth": 90.0, "lookat": np.zeros(3)},
        )
        super().__init__(
            ASSETS / "single_joint.xml",
            ["joint"],
            "ee",
            dq_max=5.0,
            ddq_max=10.0,
            **kwargs,
        )


class PlanarReachEnv(ReachEnv):
    """A 3-link planar arm (0.40, 0.35, 0.25 m) with tight limits, dt 0.05 s.

    Position limits [-1.6, 1.6], [-2.2, 2.2], [-2.0, 2.0] rad; velocity limits
    2.0, 2.5, 3.0 rad/s; acceleration limits 8, 10, 12 rad/s^2.
    """

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("control_dt", 0.05)
        super().__init__(
            ASSETS / "planar_arm.xml",
            ["joint1", "joint2", "joint3"],
            "ee",
            dq_max=PLANAR_DQ_MAX,
            ddq_max=PLANAR_DDQ_MAX,
            **kwargs,
        )


def panda_limits() -> JointLimits:
    """Panda limits: position and velocity from the URDF, acceleration from the datasheet."""
    urdf = urdf_joint_limits(panda_urdf(), PANDA_JOINTS)
    return JointLimits(
        urdf["lower"], urdf["upper"], urdf["velocity"], PANDA_DDQ_MAX, names=PANDA_JOINTS
    )


class PandaReachEnv(ReachEnv):
    """Franka Emika Panda (7 joints) from example-robot-data's ``panda_collision.urdf``.

    The fingers are welded (not part of the action). The end effector is the
    ``panda_hand_tcp`` frame. dt 0.05 s. Targets are redrawn when the hand would be
    below 5 cm (the mounting surface is the plane z = 0) or the arm in self-collision.
    Episodes start near the middle of every range (``init_fraction=0.1``, a neutral pose
    as in panda-gym) and targets come from the central 40 % of the ranges
    (``target_fraction=0.4``) or, for a quarter of them, with one joint next to a limit.
    ``limits`` defaults to `panda_limits` (e.g. pass the certified limits of
    `certified_limits` to make the action range the torque-feasible box).
    """

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("control_dt", 0.05)
        kwargs.setdefault("init_fraction", 0.1)
        kwargs.setdefault("target_fraction", 0.4)
        kwargs.setdefault("min_target_height", 0.05)
        kwargs.setdefault("reject_self_collision", True)
        kwargs.setdefault(
            "camera_config",
            {
                "distance": 2.4,
                "elevation": -25.0,
                "azimuth": 135.0,
                "lookat": np.array([0.0, 0.0, 0.4]),
            },
        )
        kwargs.setdefault("limits", panda_limits())
        super().__init__(panda_urdf(), PANDA_JOINTS, "panda_hand_tcp", **kwargs)
