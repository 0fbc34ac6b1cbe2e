"""An env's joint contract: its limits, control period and joint state, found once.

The contract is ``joint_limits`` (a `JointLimits`), ``dt`` and ``joint_state()`` on some
level of the env's wrapper stack; a MuJoCo env without it is read from its model
(`safe_joint_env.wrappers._mujoco`) when the user says its actions are accelerations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._mujoco import (
    limits_from_model,
    mujoco_joints,
    mujoco_model,
    unknown_actions_error,
)

__all__ = [
    "GoalEnvForwarding",
    "JointAccess",
    "PassesContractThrough",
    "StateFn",
    "action_wrapper_between",
    "check_dt_type",
    "check_not_looser",
    "describe",
    "find_contract",
    "refuse_action_wrappers",
    "refuse_unknown_actions",
    "resolve_joint_access",
    "stack",
    "vector_levels",
]

StateFn = Callable[[gym.Env], tuple[ArrayLike, ArrayLike]]


class JointAccess:
    """Limits, dt and a state reader for one env, found once at wrapper construction.

    ``acc_scale`` (n,) is the acceleration (rad/s^2) that the env's action map puts at
    the edge of its action Box: the env's own ``ddq_max`` when it has the contract,
    else ``limits.ddq_max``. ``holder`` is the object in the stack that exposes the
    contract (None without one).
    """

    def __init__(
        self,
        limits: JointLimits,
        dt: float,
        state_fn: Callable[[], tuple[Any, Any]],
        acc_scale: NDArray[np.float64] | None = None,
        holder: Any = None,
    ):
        self.limits = limits
        self.dt = dt
        self.state = state_fn
        self.acc_scale = limits.ddq_max if acc_scale is None else acc_scale
        self.holder = holder
        self.views = False  # state() returns live (n,) float64 views (no copies)
        #: The env's own ``joint_state()`` when ``state_fn`` was given and the env has
        #: one: the shield cross-checks the two (a stale ``state_fn`` voids the guarantee).
        self.reference: Callable[[], tuple[Any, Any]] | None = None

    def state_1d(self, who: str) -> Callable[[], tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """A reader that returns C-contiguous float64 arrays of shape (n,) (checked)."""
        if self.views:
            return self.state
        return StateReader1D(self.state, self.limits.n, who)


class StateReader1D:
    """Calls ``read()`` and checks/converts its ``(q, dq)`` to C-contiguous float64 (n,).

    A class rather than a closure so that ``copy.deepcopy`` of a wrapper rebinds a
    bound-method reader (e.g. ``env.joint_state``) to the copied env.
    """

    def __init__(self, read: Callable[[], tuple[Any, Any]], n: int, who: str) -> None:
        self.read, self.n, self.who = read, n, who

    def __call__(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        q, dq = self.read()
        q = np.ascontiguousarray(q, dtype=np.float64)
        dq = np.ascontiguousarray(dq, dtype=np.float64)
        n = self.n
        if q.shape != (n,) or dq.shape != (n,):
            raise ValueError(
                f"{self.who}: expected the joint state (q, dq) to have shape ({n},) each, "
                f"got {q.shape} and {dq.shape}"
            )
        return q, dq


class GoalEnvForwarding:
    """Forwards a goal env's ``compute_reward`` (Gymnasium's wrappers forward no methods).

    SB3's ``check_env`` calls it on the outermost wrapper; HER through ``env_method``.
    """

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any) -> Any:
        """The wrapped goal env's ``compute_reward(achieved_goal, desired_goal, info)``."""
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)  # type: ignore[attr-defined]


class PassesContractThrough(GoalEnvForwarding):
    """Marker of this package's wrappers: they pass the env's action units through unchanged.

    Their ``joint_limits``/``dt`` are what *they* enforce, not the env's own contract,
    so `find_contract` looks past them. They forward ``compute_reward``.
    """


def stack(env: Any) -> list[Any]:
    """Every level of a wrapper stack, outermost first, ending with the base env."""
    levels = [env]
    while isinstance(levels[-1], gym.Wrapper):
        levels.append(levels[-1].env)
    return levels


def find_contract(env: Any) -> Any | None:
    """The outermost object in ``env``'s stack that exposes the joint contract.

    The contract is a [`JointLimits`][safe_joint_env.limits.JointLimits] attribute ``joint_limits``
    (with ``dt`` and ``joint_state()``), as on this project's envs and on
    [`safe_joint_env.envs.AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl]. Any wrapper of the stack can
    expose it (what ``get_wrapper_attr`` would find); this package's own wrappers are
    skipped (their limits are what they enforce, possibly tighter than the env's).
    """
    for level in stack(env):
        if isinstance(level, PassesContractThrough):
            continue
        if isinstance(getattr(level, "joint_limits", None), JointLimits):
            return level
    return None


def action_wrapper_between(
    levels: Any,
    *,
    wrapper_type: type,
    allowed: tuple[type, ...] = (),
    stop: Any = None,
    skip: tuple[type, ...] = (),
) -> Any | None:
    """The first action wrapper on the way down ``levels`` (outermost first), or None.

    One walker for every "action wrapper in between" check: the per-env shield's (stops
    at the contract holder, allows ``RescaleAction``), the vector shield's (vector action
    wrappers) and ``AccelerationControl``'s (any action wrapper above the MuJoCo env).
    ``wrapper_type`` is the action-wrapper base class; levels of ``skip`` types are looked
    past; the walk ends at ``stop``.
    """
    for level in levels:
        if level is stop:
            return None
        if isinstance(level, skip):
            continue
        if isinstance(level, wrapper_type) and type(level) not in allowed:
            return level
    return None


def vector_levels(env: Any) -> list[Any]:
    """Every level of a Gymnasium vector wrapper stack, outermost first."""
    from gymnasium.vector import VectorWrapper

    levels = [env]
    while isinstance(levels[-1], VectorWrapper):
        levels.append(levels[-1].env)
    return levels


def refuse_action_wrappers(env: Any, holder: Any, who: str) -> None:
    """Refuse action wrappers between a shield (or disturbance) and the env's contract.

    The shield's box is computed for the accelerations of the contract holder (the
    level that exposes ``joint_limits``, or the base env), through the affine map of
    ``env``'s action Box. A ``gym.ActionWrapper`` between them changes the action on
    its way down: ``TransformAction``/``StickyAction``/a user's wrapper would make the
    env apply another acceleration than the shield's, silently; ``ClipAction`` hides
    the env's Box behind an infinite one. Only ``RescaleAction`` (affine, Box edge to
    Box edge, so the map stays exact) is allowed. Wrappers that are not
    ``ActionWrapper`` subclasses but change the action in ``step`` cannot be seen.

    Raises:
        TypeError: such a wrapper is in the stack above ``holder`` (named, with where
            to put it instead).
    """
    from gymnasium.wrappers import RescaleAction

    level = action_wrapper_between(
        stack(env), wrapper_type=gym.ActionWrapper, allowed=(RescaleAction,), stop=holder,
        skip=(PassesContractThrough,),  # this package's wrappers: a shield below only
    )  # narrows the actions further  # fmt: skip
    if level is not None:
        raise TypeError(
            f"{who}: {type(level).__name__} sits between the {who} and the env's joint "
            "contract and changes the actions on their way down, so the env would apply "
            f"another acceleration than the one the {who} computed. Put "
            f"{type(level).__name__} outside (wrap the {who} with it), or give the {who} "
            "the env it wraps (only RescaleAction may sit in between)"
        )


def describe(env: Any) -> str:
    """A short name for an env in messages: its class and registered id."""
    base = getattr(env, "unwrapped", env)
    spec = getattr(env, "spec", None) or getattr(base, "spec", None)
    name = type(base).__name__
    return f"{name} ({spec.id})" if spec is not None and getattr(spec, "id", None) else name


def refuse_unknown_actions(env: Any, who: str, opt_in: bool) -> None:
    """Refuse a MuJoCo env whose actions cannot be known to be joint accelerations.

    Raises:
        TypeError: ``env`` wraps a MuJoCo model, no level of its stack exposes the
            ``joint_limits`` contract and ``opt_in`` (``actions_are_accelerations``)
            is False. The message names [`safe_joint_env.envs.AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl].
    """
    if opt_in or find_contract(env) is not None:
        return
    model = mujoco_model(env)
    if model is None:
        return
    raise unknown_actions_error(who, describe(env), model)


_LIMIT_FIELDS: tuple[tuple[str, int], ...] = (
    ("q_min", -1),
    ("q_max", 1),
    ("dq_max", 1),
    ("ddq_max", 1),
)


def check_not_looser(limits: JointLimits, own: JointLimits, who: str) -> None:
    """Explicit ``limits`` may be tighter than the env's own, never looser.

    Raises:
        ValueError: a different number of joints, or a limit past the env's own
            (names the field, the joint and both values).
    """
    if limits.n != own.n:
        raise ValueError(
            f"{who}: limits has {limits.n} joints but the env's own joint_limits has {own.n}"
        )
    for field, sign in _LIMIT_FIELDS:
        mine = getattr(limits, field)
        theirs = getattr(own, field)
        # Compare, not subtract: equal infinities (unlimited joints) are equal, not NaN.
        looser = mine < theirs if sign < 0 else mine > theirs
        if looser.any():
            j = int(np.flatnonzero(looser)[0])
            raise ValueError(
                f"{who}: limits.{field}={mine[j]} for {own.label(j)} is looser than the env's "
                f"own joint_limits.{field}={theirs[j]}: the env's limits are the real ones "
                "(tighter limits, a safety margin, are allowed)"
            )


def check_dt_type(dt: Any, who: str) -> None:
    """A ``TypeError`` unless ``dt`` is None or a real number (not a bool, not a string)."""
    if dt is not None and (
        isinstance(dt, (bool, np.bool_))
        or not isinstance(dt, (int, float, np.integer, np.floating))
    ):
        raise TypeError(f"{who}: expected dt to be a float (s), got {type(dt).__name__} {dt!r}")


def _check_dt_matches(dt: float, own_dt: Any, who: str, where: str) -> None:
    if own_dt is None:
        return
    try:
        own = float(own_dt)
    except (TypeError, ValueError):
        return
    if np.isfinite(own) and own > 0 and abs(dt - own) > 1e-9 * own:
        raise ValueError(
            f"{who}: dt={dt} s differs from the env's control period {where}.dt={own} s: the "
            "box would be computed for the wrong step and the guarantee would be void "
            f"(leave dt=None, or pass dt={own})"
        )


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
    check_actions: bool = True,
) -> JointAccess:
    """Find the joint limits, the control period and how to read ``(q, dq)``.

    In order: explicit arguments; the joint contract (``joint_limits``, ``dt``,
    ``joint_state()``) on any level of the wrapper stack (`find_contract`);
    a Gymnasium MuJoCo env's model (hinge/slide joints driven by actuators,
    ``jnt_range``; unlimited joints get infinite position limits; ``dq_max`` and
    ``ddq_max`` are then required).

    Explicit ``limits`` may be tighter than the env's own, not looser; an explicit
    ``dt`` must equal the env's control period when the env has one. With
    ``check_actions`` (wrappers that send actions down), action wrappers between ``env``
    and the contract are refused (`refuse_action_wrappers`).

    Raises:
        TypeError: ``limits`` is not a JointLimits, ``state_fn`` not callable, or an
            action wrapper other than ``RescaleAction`` above the contract.
        ValueError: something could not be found (the message says what to pass),
            ``limits`` looser than the env's own, or ``dt`` not the env's period.
    """
    base = env.unwrapped
    model = mujoco_model(env)
    holder = find_contract(env)
    if check_actions:
        refuse_action_wrappers(env, holder, who)
    if limits is not None and not isinstance(limits, JointLimits):
        raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
    if state_fn is not None and not callable(state_fn):
        raise TypeError(
            f"Expected state_fn to be callable state_fn(env) -> (q, dq), got {state_fn!r}"
        )

    own_limits: JointLimits | None = None if holder is None else holder.joint_limits
    acc_scale = None if own_limits is None else own_limits.ddq_max
    if limits is None:
        limits = own_limits
    elif own_limits is not None:
        check_not_looser(limits, own_limits, who)
    mj_joints: list[int] | None = None
    if limits is None and model is not None:
        limits, mj_joints = limits_from_model(model, dq_max, ddq_max, who)
    if limits is None:
        raise ValueError(
            f"{who}: cannot find the joint limits of {base!r}: pass limits=JointLimits(...), "
            "dt= and state_fn="
        )

    dt_owner, where = (
        (holder, type(holder).__name__) if holder is not None else (base, "env.unwrapped")
    )
    own_dt = getattr(dt_owner, "dt", None)
    if own_dt is None and holder is not None:
        own_dt, where = getattr(base, "dt", None), "env.unwrapped"
    check_dt_type(dt, who)
    if dt is None:
        dt = own_dt
        if dt is None and require_dt:
            raise ValueError(f"{who}: cannot find the control period of {base!r}: pass dt=")
    dt = float("nan") if dt is None else float(dt)
    if require_dt and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"{who}: expected dt > 0 (s), got {dt}")
    if np.isfinite(dt):
        _check_dt_matches(dt, own_dt, who, where)

    own_state = None if holder is None else getattr(holder, "joint_state", None)
    views = False
    reference = None
    if state_fn is not None:
        fn = state_fn
        read = lambda: fn(env)  # noqa: E731
        if callable(own_state):
            reference = own_state  # a bound method: a deep copy rebinds it
    elif callable(own_state):
        views_fn = getattr(holder, "joint_state_views", None)
        views = False
        if callable(views_fn) and views_fn() is not None:
            # Live read-only views into the simulator, fetched through the bound method at
            # every step (a deep-copied env rebinds it): no per-step copies of the state.
            read, views = views_fn, True
        else:
            read = own_state
    elif model is not None:
        views = False
        joints = mj_joints if mj_joints is not None else mujoco_joints(model)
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
    access = JointAccess(limits, dt, read, acc_scale, holder)
    access.views = state_fn is None and callable(own_state) and views
    access.reference = reference
    return access
