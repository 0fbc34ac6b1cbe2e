"""safe-joint-env: robust joint-limit shields for joint-acceleration control.

Closed-form acceleration bounds that keep every joint inside its position,
velocity and acceleration limits in continuous time, for ever, despite a bounded
additive acceleration disturbance, while the controller acts at discrete steps
(Zanolli & Del Prete, IROS 2023; Del Prete, RA-L 2018).

Only numpy (and, for the wrappers, gymnasium) are needed to import this package;
numba, when installed, compiles the kernel.
"""

from safe_joint_env._registration import register_envs
from safe_joint_env.bounds import (
    AccBounds,
    AccelerationBounds,
    BoundsDetail,
    Constraint,
    acc_bounds,
    acc_bounds_detail,
    is_viable,
    max_disturbance,
)
from safe_joint_env.errors import DisturbanceError, JointLimitsError, SafeJointError, StateError
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers import (
    EPISODE_KEYS,
    AccelerationDisturbance,
    JointLimitMonitor,
    JointLimitShield,
    ShieldConfig,
    VectorJointLimitMonitor,
    VectorJointLimitShield,
    make_shielded_env,
    pd_noise_to_w_max,
)

__version__ = "0.1.0"

# Cheap (string entry points, no MuJoCo import): after `import safe_joint_env`, or with
# Gymnasium's module prefix `gym.make("safe_joint_env:SafeJoint/PandaReach-v0")`, the ids exist.
register_envs()

__all__ = [
    "EPISODE_KEYS",
    "AccBounds",
    "AccelerationBounds",
    "AccelerationDisturbance",
    "BoundsDetail",
    "Constraint",
    "DisturbanceError",
    "JointLimitMonitor",
    "JointLimitShield",
    "JointLimits",
    "JointLimitsError",
    "SafeJointError",
    "ShieldConfig",
    "StateError",
    "VectorJointLimitMonitor",
    "VectorJointLimitShield",
    "acc_bounds",
    "acc_bounds_detail",
    "is_viable",
    "make_shielded_env",
    "max_disturbance",
    "pd_noise_to_w_max",
]
