"""Gymnasium wrappers: the shield, bounded disturbances, violation monitors, vector versions."""

from safe_joint_env.wrappers.disturbance import (
    DISTURBANCE_KINDS,
    AccelerationDisturbance,
    pd_noise_to_w_max,
)
from safe_joint_env.wrappers.factory import make_shielded_env
from safe_joint_env.wrappers.monitor import EPISODE_KEYS, VIOLATION_KINDS, JointLimitMonitor
from safe_joint_env.wrappers.settings import ShieldConfig
from safe_joint_env.wrappers.shield import JointLimitShield
from safe_joint_env.wrappers.vector import VectorJointLimitMonitor, VectorJointLimitShield

__all__ = [
    "DISTURBANCE_KINDS",
    "EPISODE_KEYS",
    "VIOLATION_KINDS",
    "AccelerationDisturbance",
    "JointLimitMonitor",
    "JointLimitShield",
    "ShieldConfig",
    "VectorJointLimitMonitor",
    "VectorJointLimitShield",
    "make_shielded_env",
    "pd_noise_to_w_max",
]
