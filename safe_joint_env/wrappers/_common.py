"""What the wrappers need to know about an env: its joint limits, dt, state, action map."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import _kernel
from safe_joint_env.bounds import AccelerationBounds
from safe_joint_env.limits import JointLimits

__all__ = ["JointAccess", "LinearActionMap", "resolve_joint_access", "run_shield_kernel"]

StateFn = Callable[[gym.Env], tuple[ArrayLike, ArrayLike]]


class LinearActionMap:
    """Affine map of a Box action onto accelerations ``[-ddq_max, ddq_max]`` and back.

    ``acc = ddq_max * (2 (a - low) / (high - low) - 1)``; for this project's envs
    (``Box(-1, 1)``) that is ``acc = a * ddq_max``.
    """

    def __init__(self, space: gym.spaces.Box, ddq_max: NDArray[np.float64]) -> None:
        low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(
                "The default action map needs a bounded action Box; got low="
                f"{space.low}, high={space.high}: give the shield your own mapping "
                "(JointLimitShield's action_to_acc and acc_to_action)"
            )
        self.center = 0.5 * (low + high)
        self.half = 0.5 * (high - low)
        self.ddq_max = ddq_max
        self._scale = ddq_max / self.half
        self._inv = self.half / ddq_max

    def to_acc(self, action: NDArray[np.float64]) -> NDArray[np.float64]:
        """Action (agent units) -> commanded acceleration, rad/s^2."""
        return (action - self.center) * self._scale

    def to_action(self, acc: NDArray[np.float64]) -> NDArray[np.float64]:
        """Commanded acceleration, rad/s^2 -> action (agent units)."""
        return acc * self._inv + self.center


def run_shield_kernel(
    bounds: AccelerationBounds,
    q: ArrayLike,
    dq: ArrayLike,
    actions: NDArray[np.float64],
    center: NDArray[np.float64],
    half: NDArray[np.float64],
    scale: bool,
    brake: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """One call of :func:`safe_joint_env._kernel.shield_loop` for states and actions (m, n).

    Shared by the per-env and the vector shield. Returns ``(out, flags, bad_actions)``
    (see the kernel's ``OUT_*``/``FLAG_*`` rows); a non-finite state raises the
    ``StateError`` of ``bounds`` naming the joint and value.
    """
    m, n = actions.shape
    q2 = np.asarray(q, dtype=np.float64).reshape(m, n)
    dq2 = np.asarray(dq, dtype=np.float64).reshape(m, n)
    out = np.empty((_kernel.OUT_ROWS, m, n))
    flags = np.empty((_kernel.FLAG_ROWS, m))
    bad_states, bad_actions = _kernel.shield_loop(
        q2, dq2, actions, bounds._params, bounds.dt, bounds.method == "naive", center, half, scale, brake,
        out, flags,
    )  # fmt: skip
    if bad_states:
        bounds(q2, dq2)  # raises the StateError naming the joint and value
    return out, flags, bad_actions


class JointAccess:
    """Limits, dt and a state reader for one env, found once at wrapper construction."""

    def __init__(self, limits: JointLimits, dt: float, state_fn: Callable[[], tuple[Any, Any]]):
        self.limits = limits
        self.dt = dt
        self.state = state_fn


def _mujoco_model(env: gym.Env) -> Any:
    model = getattr(env.unwrapped, "model", None)
    if model is not None and type(model).__name__ == "MjModel":
        return model
    return None


def _mujoco_joints(model: Any) -> list[int]:
    """Hinge/slide joints driven by the model's actuators, in actuator order."""
    import mujoco  # only reached for MuJoCo envs

    joints: list[int] = []
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    for i in range(model.nu):
        if int(model.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j = int(model.actuator_trnid[i, 0])
        if int(model.jnt_type[j]) in kinds and j not in joints:
            joints.append(j)
    return joints


def resolve_joint_access(
    env: gym.Env,
    *,
    limits: JointLimits | None,
    dt: float | None,
    state_fn: StateFn | None,
    dq_max: ArrayLike | None = None,
    ddq_max: ArrayLike | None = None,
    who: str = "JointLimitShield",
    require_dt: bool = True,
) -> JointAccess:
    """Find the joint limits, the control period and how to read ``(q, dq)``.

    In order: explicit arguments; this project's env API (``joint_limits``,
    ``dt``, ``joint_state()`` on ``env.unwrapped``); a Gymnasium MuJoCo env's model
    (hinge/slide joints driven by actuators, ``jnt_range``; unlimited joints get
    infinite position limits; ``dq_max`` and ``ddq_max`` are then required).

    Raises:
        TypeError: ``limits`` is not a JointLimits or ``state_fn`` not callable.
        ValueError: something could not be found; the message says what to pass.
    """
    base = env.unwrapped
    model = _mujoco_model(env)
    if limits is not None and not isinstance(limits, JointLimits):
        raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
    if state_fn is not None and not callable(state_fn):
        raise TypeError(
            f"Expected state_fn to be callable state_fn(env) -> (q, dq), got {state_fn!r}"
        )

    own_limits = getattr(base, "joint_limits", None)
    own_state = getattr(base, "joint_state", None)
    if limits is None and isinstance(own_limits, JointLimits):
        limits = own_limits
    mj_joints: list[int] | None = None
    if limits is None and model is not None:
        mj_joints = _mujoco_joints(model)
        if not mj_joints:
            raise ValueError(
                f"{who}: the MuJoCo model has no actuated hinge/slide joint; pass limits="
            )
        if dq_max is None or ddq_max is None:
            raise ValueError(
                f"{who}: dq_max and ddq_max are required for a MuJoCo env without joint_limits "
                "(its model only gives position ranges): pass dq_max=..., ddq_max=... or limits="
            )
        rng = model.jnt_range[mj_joints]
        limited = model.jnt_limited[mj_joints].astype(bool)
        names = [model.joint(j).name or f"joint{j}" for j in mj_joints]
        limits = JointLimits(
            np.where(limited, rng[:, 0], -np.inf),
            np.where(limited, rng[:, 1], np.inf),
            dq_max,
            ddq_max,
            names=names if len(set(names)) == len(names) else None,
        )
    if limits is None:
        raise ValueError(
            f"{who}: cannot find the joint limits of {base!r}: pass limits=JointLimits(...), "
            "dt= and state_fn="
        )

    if dt is None:
        dt = getattr(base, "dt", None)
        if dt is None and require_dt:
            raise ValueError(f"{who}: cannot find the control period of {base!r}: pass dt=")
    dt = float("nan") if dt is None else float(dt)
    if require_dt and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"{who}: expected dt > 0 (s), got {dt}")

    if state_fn is not None:
        fn = state_fn
        read = lambda: fn(env)  # noqa: E731
    elif callable(own_state):
        views_fn = getattr(base, "joint_state_views", None)
        if callable(views_fn) and views_fn() is not None:
            # Live read-only views into the simulator, fetched through the bound method at
            # every step (a deep-copied env rebinds it): no per-step copies of the state.
            read = views_fn
        else:
            read = own_state
    elif model is not None:
        joints = mj_joints if mj_joints is not None else _mujoco_joints(model)
        if len(joints) != limits.n:
            raise ValueError(
                f"{who}: limits has {limits.n} joints but the MuJoCo model actuates {len(joints)}: "
                "pass state_fn="
            )
        qadr = model.jnt_qposadr[joints]
        dadr = model.jnt_dofadr[joints]
        data = base.data
        read = lambda: (data.qpos[qadr], data.qvel[dadr])  # noqa: E731
    else:
        raise ValueError(f"{who}: cannot read the joint state of {base!r}: pass state_fn=")
    return JointAccess(limits, dt, read)
