"""Exception hierarchy of safe_joint_env.

Every error raised for bad input is a :class:`ValueError` subclass (or a plain
:class:`TypeError` for wrong types), so ``except ValueError`` keeps working for
callers who do not care about the finer classes.
"""

from __future__ import annotations

__all__ = [
    "DisturbanceError",
    "JointLimitsError",
    "SafeJointError",
    "StateError",
]


class SafeJointError(ValueError):
    """Base class of the project's input errors."""


class JointLimitsError(SafeJointError):
    """Malformed joint limits (shape, non-finite value, empty range, ...)."""


class StateError(SafeJointError):
    """Malformed joint state (shape or non-finite value) or time step."""


class DisturbanceError(SafeJointError):
    """Disturbance bound that is negative, malformed or past the admissible maximum."""
