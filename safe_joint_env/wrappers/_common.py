"""What the wrappers need to know about an env: its joint limits, dt, state, action map."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.limits import JointLimits

__all__ = [
    "ActionMap",
    "JointAccess",
    "LinearActionMap",
    "PassesContractThrough",
    "check_real",
    "disturbance_over_budget",
    "find_contract",
    "find_disturbance_bound",
    "limits_from_model",
    "refuse_action_wrappers",
    "refuse_unknown_actions",
    "resolve_joint_access",
]

StateFn = Callable[[gym.Env], tuple[ArrayLike, ArrayLike]]


def check_real(x: Any, who: str, name: str = "action") -> Any:
    """Refuse complex, object and string input before a float64 conversion drops or fails.

    Fast for the usual case (a real ndarray is returned as is).

    Raises:
        TypeError: ``x`` holds complex, object (e.g. None) or string values.
    """
    if type(x) is np.ndarray and x.dtype.kind in "fiub":
        return x
    arr = np.asarray(x)
    if arr.dtype.kind not in "fiub":
        raise TypeError(
            f"{who}: expected a real-valued {name}, got {arr.dtype} ({x!r}): complex, object "
            "or string values are not accelerations"
        )
    return arr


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

    for level in stack(env):
        if level is holder:
            return
        if isinstance(level, PassesContractThrough):  # this package's wrappers (a shield
            continue  # below only narrows the actions further)
        if isinstance(level, gym.ActionWrapper) and type(level) is not RescaleAction:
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


def limits_from_model(
    model: Any, dq_max: ArrayLike | None, ddq_max: ArrayLike | None, who: str
) -> tuple[JointLimits, list[int]]:
    """Joint limits of a MuJoCo model's actuated hinge/slide joints and the joints' ids.

    Position limits from ``jnt_range`` (unlimited joints: infinite); ``dq_max`` and
    ``ddq_max`` must be given (the model has none).
    """
    mj_joints = _mujoco_joints(model)
    if not mj_joints:
        raise ValueError(f"{who}: the MuJoCo model has no actuated hinge/slide joint; pass limits=")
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


def refuse_unknown_actions(env: Any, who: str, opt_in: bool) -> None:
    """Refuse a MuJoCo env whose actions cannot be known to be joint accelerations.

    Raises:
        TypeError: ``env`` wraps a MuJoCo model, no level of its stack exposes the
            ``joint_limits`` contract and ``opt_in`` (``actions_are_accelerations``)
            is False. The message names [`safe_joint_env.envs.AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl].
    """
    if opt_in or find_contract(env) is not None:
        return
    model = _mujoco_model(env)
    if model is None:
        return
    raise unknown_actions_error(who, describe(env), model)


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
    model = _mujoco_model(env)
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
    access = JointAccess(limits, dt, read, acc_scale, holder)
    access.views = state_fn is None and callable(own_state) and views
    access.reference = reference
    return access


#: Round-trip tolerance of custom action maps, relative to ddq_max.
ROUND_TRIP_RTOL = 1e-9


def env_action_maps(
    env: gym.Env,
    action_to_acc: Callable[[NDArray[np.float64]], ArrayLike] | None,
    acc_to_action: Callable[[NDArray[np.float64]], ArrayLike] | None,
) -> tuple[Any, Any]:
    """The action maps to use: the given ones, else the env's own state-dependent maps.

    An env whose action is not a fixed affine function of the acceleration (this project's
    PD action modes, ``action_map_state_dependent`` True) provides ``action_to_acc`` and
    ``acc_to_action`` evaluated at its current state; a wrapper that is given no maps
    uses them, so ``JointLimitShield(gym.make(id, action_mode="joint_delta"))`` projects
    the right accelerations. A transform between the wrapper and such an env is caught
    by the shield's first-step ``acc_command`` check.
    """
    if action_to_acc is not None or acc_to_action is not None:
        return action_to_acc, acc_to_action
    base = env.unwrapped
    if getattr(base, "action_map_state_dependent", False) is True:
        return base.action_to_acc, base.acc_to_action  # type: ignore[attr-defined]
    return None, None


class ActionMap:
    """How the agent's actions relate to accelerations, for the shield and the disturbance.

    Default: the action Box mapped affinely onto ``[-acc_scale, acc_scale]`` (the env's
    own map: for this project's envs ``acc = action * ddq_max``). With tighter
    ``limits`` than the env's, ``acc_scale`` stays the env's ``ddq_max``, so the
    acceleration that reaches the env is the one the box was computed for.

    Custom ``action_to_acc``/``acc_to_action`` are checked when given (shapes, finite
    values and the round trip ``to_acc(to_action(x)) == x`` within ``1e-9 ddq_max`` at
    ``-ddq_max``, 0 and ``ddq_max``) and every applied action is checked again
    (`to_action_checked`).

    Attributes:
        custom: True for user maps (the kernel then works on accelerations).
        center, half: The kernel's affine map ``acc = (a - center) * ddq_max / half``
            (for custom maps the identity: ``center = 0``, ``half = ddq_max``).
    """

    def __init__(
        self,
        space: gym.spaces.Box,
        limits: JointLimits,
        acc_scale: NDArray[np.float64],
        action_to_acc: Callable[[NDArray[np.float64]], ArrayLike] | None,
        acc_to_action: Callable[[NDArray[np.float64]], ArrayLike] | None,
        who: str,
        batch: int | None = None,
    ) -> None:
        if (action_to_acc is None) != (acc_to_action is None):
            raise ValueError("Pass both action_to_acc and acc_to_action, or neither")
        for name, fn in (("action_to_acc", action_to_acc), ("acc_to_action", acc_to_action)):
            if fn is not None and not callable(fn):
                raise TypeError(f"Expected {name} to be callable, got {fn!r}")
        self.limits = limits
        self.who = who
        ddq = limits.ddq_max
        self.custom = action_to_acc is not None
        self.shape = (limits.n,) if batch is None else (batch, limits.n)
        if action_to_acc is None or acc_to_action is None:
            lin = LinearActionMap(space, np.asarray(acc_scale, dtype=np.float64))
            self.center = lin.center
            # acc = (a - center) * acc_scale / half_space = (a - center) * ddq / half
            self.half = lin.half * ddq / lin.ddq_max
            self._lin = lin
        else:
            self._to_acc, self._to_action = action_to_acc, acc_to_action
            self.center, self.half = np.zeros(limits.n), ddq.copy()
            probe = np.broadcast_to(np.stack([-ddq, np.zeros(limits.n), ddq]), (3, limits.n))
            for x in probe:
                self.to_action_checked(
                    np.broadcast_to(x, self.shape).copy(), when="at construction"
                )

    def to_acc(self, action: NDArray[np.float64]) -> NDArray[np.float64]:
        """Action (agent units) -> acceleration, rad/s^2 (shape checked for custom maps)."""
        if not self.custom:
            return self._lin.to_acc(action)
        acc = np.asarray(self._to_acc(action), dtype=np.float64)
        if acc.shape != self.shape:
            raise ValueError(
                f"{self.who}: expected action_to_acc to return shape {self.shape}, got {acc.shape}"
            )
        return acc

    def to_action(self, acc: NDArray[np.float64]) -> NDArray[np.float64]:
        """Acceleration, rad/s^2 -> action (agent units), unchecked."""
        if not self.custom:
            return self._lin.to_action(acc)
        return np.asarray(self._to_action(acc), dtype=np.float64)

    def to_action_checked(self, acc: NDArray[np.float64], when: str = "") -> NDArray[np.float64]:
        """The action for ``acc``, checked finite and to map back to ``acc``.

        Raises:
            ValueError: wrong shape, a non-finite action, or
                ``|to_acc(to_action(acc)) - acc| > 1e-9 ddq_max`` (names the joint).
        """
        # The user's maps get copies: one that writes into its argument must not change
        # the reference ``acc`` nor the action passed to the env.
        action = self.to_action(acc.copy())
        lim = self.limits
        if action.shape != self.shape:
            raise ValueError(
                f"{self.who}: expected acc_to_action to return shape {self.shape}, got {action.shape}"
            )
        suffix = f" {when}" if when else ""
        if not np.isfinite(action).all():
            idx = tuple(np.argwhere(~np.isfinite(action))[0])
            j = int(idx[-1])
            raise ValueError(
                f"{self.who}: acc_to_action({acc[idx]}) gave {action[idx]} for {lim.label(j)}"
                f"{suffix}: the action passed to the env must be finite"
            )
        back = self.to_acc(action.copy())
        err = np.abs(back - acc)
        bad = ~(err <= ROUND_TRIP_RTOL * lim.ddq_max)
        if bad.any():
            idx = tuple(np.argwhere(bad)[0])
            j = int(idx[-1])
            raise ValueError(
                f"{self.who}: action_to_acc(acc_to_action({acc[idx]})) = {back[idx]} for "
                f"{lim.label(j)}{suffix}: the maps must be inverses (round trip within "
                f"{ROUND_TRIP_RTOL:g} ddq_max), else the env applies another acceleration than "
                "the shield's"
            )
        return action


def disturbance_over_budget(info: dict[str, Any], budget: NDArray[np.float64]) -> bool | None:
    """Whether a step's realised disturbance exceeded the shield's budget, if it is reported.

    The realised disturbance of the step is bounded by ``|disturbance_w|`` (the
    `AccelerationDisturbance` wrapper's ``w``) plus ``acc_error_max`` (the env's
    largest |realised - commanded| acceleration, torque-driven envs); ``budget`` is the
    shield's ``w_max`` (+ rounding slack), rad/s^2, shape (..., n).

    Returns:
        None when neither key is in ``info``; else True when some joint exceeds ``budget``
        or a measurement cannot be trusted (fails closed): a non-finite ``disturbance_w``,
        a non-finite or negative ``acc_error_max``.

    Raises:
        ValueError: a key holds something other than numbers, or a shape that does not
            broadcast to the budget's (both named).
    """
    w = info.get("disturbance_w")
    e = info.get("acc_error_max")
    if w is None and e is None:
        return None
    r = np.zeros(np.shape(budget))
    bad = False
    for key, value in (("disturbance_w", w), ("acc_error_max", e)):
        if value is None:
            continue
        a = measurement(info, key, np.shape(budget))
        bad = bad or not np.isfinite(a).all() or (key == "acc_error_max" and bool((a < 0).any()))
        r = r + (np.abs(a) if key == "disturbance_w" else a)
    return bool(bad or np.any(r > budget))


def measurement(
    info: dict[str, Any], key: str, shape: tuple[int, ...] | None = None
) -> NDArray[np.float64]:
    """``info[key]`` as float64 (broadcastable to ``shape`` if given), or a ValueError naming the key."""
    value = info[key]
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf":  # strings, objects, None: not a measurement
            raise TypeError(raw.dtype)
        a = raw.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected info[{key!r}] to be numbers, got {value!r}") from exc
    if shape is None:
        return a
    try:
        if a.size == 0:
            raise ValueError
        np.broadcast_to(a, shape)  # one way: a scalar or (n,) for (n,), never wider
    except ValueError:
        raise ValueError(
            f"Expected info[{key!r}] to have shape {shape} (or broadcast to it), got {a.shape}"
        ) from None
    return a


def find_disturbance_bound(env: Any, budget: NDArray[np.float64]) -> bool:
    """True when the `AccelerationDisturbance` wrappers below bound ``|w|`` within ``budget``.

    (Each one's ``w`` is checked against its own ``w_max`` every step; stacked ones add
    up, so the sum of their ``w_max`` is compared. The shield then needs no per-step
    comparison of ``disturbance_w``.)
    """
    total = None
    for level in stack(env):
        w_max = getattr(level, "w_max", None)
        if type(level).__name__ == "AccelerationDisturbance" and w_max is not None:
            w = np.asarray(w_max, dtype=np.float64)
            total = w if total is None else total + w
    return total is not None and bool(np.all(total <= budget))
