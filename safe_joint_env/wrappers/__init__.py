"""Gymnasium wrappers: the shield, bounded disturbances, violation monitor, vector shield."""

from safe_joint_env.wrappers.disturbance import (
    DISTURBANCE_KINDS,
    AccelerationDisturbance,
    pd_noise_to_w_max,
)
from safe_joint_env.wrappers.monitor import EPISODE_KEYS, VIOLATION_KINDS, JointLimitMonitor
from safe_joint_env.wrappers.shield import JointLimitShield
from safe_joint_env.wrappers.vector import VectorJointLimitShield

__all__ = [
    "DISTURBANCE_KINDS",
    "EPISODE_KEYS",
    "VIOLATION_KINDS",
    "AccelerationDisturbance",
    "JointLimitMonitor",
    "JointLimitShield",
    "VectorJointLimitShield",
    "pd_noise_to_w_max",
]
