"""MuJoCo model introspection shared by the wrappers and ``AccelerationControl``."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from safe_joint_env.limits import JointLimits

__all__ = [
    "actuator_kind",
    "hinge_slide_kinds",
    "joint_name",
    "limits_from_model",
    "mujoco_joints",
    "mujoco_model",
    "unknown_actions_error",
]


def mujoco_model(env: Any) -> Any:
    """The ``MjModel`` of ``env``'s base env, or None."""
    model = getattr(env.unwrapped, "model", None)
    if model is not None and type(model).__name__ == "MjModel":
        return model
    return None


def mujoco_joints(model: Any) -> list[int]:
    """Hinge/slide joints driven by the model's actuators, in actuator order."""
    import mujoco  # only reached for MuJoCo envs

    joints: list[int] = []
    kinds = hinge_slide_kinds()
    for i in range(model.nu):
        if int(model.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j = int(model.actuator_trnid[i, 0])
        if int(model.jnt_type[j]) in kinds and j not in joints:
            joints.append(j)
    return joints


def limits_from_model(
    model: Any, dq_max: ArrayLike | None, ddq_max: ArrayLike | None, who: str
) -> tuple[JointLimits, list[int]]:
    """Joint limits of a MuJoCo model's actuated hinge/slide joints and the joints' ids.

    Position limits from ``jnt_range`` (unlimited joints: infinite); ``dq_max`` and
    ``ddq_max`` must be given (the model has none).
    """
    mj_joints = mujoco_joints(model)
    if not mj_joints:
        raise ValueError(f"{who}: the MuJoCo model has no actuated hinge/slide joint; pass limits=")
    if dq_max is None or ddq_max is None:
        raise ValueError(
            f"{who}: dq_max and ddq_max are required for a MuJoCo env without joint_limits "
            "(its model only gives position ranges): pass dq_max=..., ddq_max=... or limits="
        )
    rng = model.jnt_range[mj_joints]
    limited = model.jnt_limited[mj_joints].astype(bool)
    names = [joint_name(model, j) for j in mj_joints]
    limits = JointLimits(
        np.where(limited, rng[:, 0], -np.inf),
        np.where(limited, rng[:, 1], np.inf),
        dq_max,
        ddq_max,
        names=names if len(set(names)) == len(names) else None,
    )
    return limits, mj_joints


def actuator_kind(model: Any) -> str:
    """What a MuJoCo model's actuators apply, in words (for error messages)."""
    import mujoco

    fixed = int(mujoco.mjtGain.mjGAIN_FIXED)
    none = int(mujoco.mjtBias.mjBIAS_NONE)
    if model.nu == 0:
        return "it has no actuators"
    force = all(
        int(model.actuator_gaintype[i]) == fixed and int(model.actuator_biastype[i]) == none
        for i in range(model.nu)
    )
    if force:
        return "its actuators apply joint forces (torques), not accelerations"
    return "its actuators are servos or general actuators, not acceleration commands"


def unknown_actions_error(who: str, name: str, model: Any) -> TypeError:
    """The ``TypeError`` of `refuse_unknown_actions`."""
    return TypeError(
        f"{who}: {name} is a MuJoCo env whose actions are not known to be joint "
        f"accelerations ({actuator_kind(model)}); the shield would treat them as "
        "accelerations and its guarantee would be void. Wrap it first: "
        "safe_joint_env.envs.AccelerationControl(env, dq_max=..., ddq_max=...) turns "
        "acceleration commands into actuator controls by inverse dynamics. If this env's "
        "actions really are joint accelerations, pass actions_are_accelerations=True."
    )


def hinge_slide_kinds() -> tuple[int, int]:
    """MuJoCo's hinge and slide joint types (the joints a shield can drive)."""
    import mujoco

    return int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)


def joint_name(model: Any, j: int) -> str:
    """Joint ``j``'s name in ``model``, or ``joint<j>`` for an unnamed one."""
    return model.joint(j).name or f"joint{j}"
