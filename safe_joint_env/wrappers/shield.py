"""The joint-limit shield: project the agent's acceleration into the safe box."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import _kernel
from safe_joint_env.bounds import AccelerationBounds, Constraint, DisturbanceBound, Method
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._common import (
    LinearActionMap,
    StateFn,
    resolve_joint_access,
    run_shield_kernel,
)

__all__ = ["JointLimitShield", "Projection"]

Projection = Literal["clip", "scale"]
PROJECTIONS: tuple[str, ...] = ("clip", "scale")
INVALID_ACTION_MODES: tuple[str, ...] = ("raise", "brake")


class JointLimitShield(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Keep every joint inside its limits by projecting the commanded acceleration.

    Each step reads the joint state, computes the box of safe accelerations
    (:class:`~safe_joint_env.AccelerationBounds`), maps the agent's action to a
    commanded acceleration, projects it into the box and passes the result on. The
    agent keeps the env's action space; its action array is never modified.

    Args:
        env: An env whose Box action commands joint accelerations.
        limits: Joint limits; found from ``env.unwrapped.joint_limits`` or a MuJoCo
            model when None.
        dt: Control period, s; ``env.unwrapped.dt`` when None.
        w_max: Disturbance bound, rad/s^2 (scalar or per joint); 0 = nominal shield.
        method: ``"viability"`` (the paper) or ``"naive"`` (Eq. 2).
        projection: ``"clip"`` clips the commanded acceleration into [lower, upper];
            ``"scale"`` maps the whole action box affinely onto [lower, upper] (every
            action is safe, no dead zone).
        state_fn: ``state_fn(env) -> (q, dq)`` for envs the shield cannot read.
        dq_max: Velocity limits for a MuJoCo env without ``joint_limits``.
        ddq_max: Acceleration limits for a MuJoCo env without ``joint_limits``.
        action_to_acc: Map from an action (agent units) to accelerations (rad/s^2);
            default: the action Box mapped linearly onto [-ddq_max, ddq_max].
        acc_to_action: Its inverse (required with ``action_to_acc``).
        intervention_penalty: ``k``: the reward is reduced by
            ``k * sum(((applied - proposed) / ddq_max)^2)``.
        on_invalid_action: ``"raise"`` (``ValueError``) or ``"brake"`` (apply the box's
            strongest deceleration) for a non-finite action.
        bound: ``"paper"`` or ``"multistep"``: which ``max_disturbance`` caps ``w_max``.

    ``info`` keys added on every step (arrays have shape (n,)):
        ``shield_acc_proposed``, ``shield_acc_applied``, ``shield_lower``,
        ``shield_upper`` (rad/s^2); ``shield_action_applied`` (agent units);
        ``shield_active_lower``, ``shield_active_upper`` (int8
        :class:`~safe_joint_env.Constraint` codes); scalars ``shield_intervened``
        (bool), ``shield_correction`` (``||applied / ddq_max - clip(proposed / ddq_max, -1, 1)||``),
        ``shield_viable`` (all joints in the kernel), ``shield_recovery`` (Alg. 4
        used on some joint), ``shield_invalid_action`` (bool), ``shield_penalty``
        (subtracted from the reward) and ``reward_task`` (the reward before it).

    Example:
        >>> import gymnasium as gym, envs
        >>> env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), w_max=1.0)
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(env.action_space.sample())
        >>> bool(info["shield_lower"][0] <= info["shield_acc_applied"][0] <= info["shield_upper"][0])
        True
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        limits: JointLimits | None = None,
        dt: float | None = None,
        w_max: ArrayLike = 0.0,
        method: Method = "viability",
        projection: Projection = "clip",
        state_fn: StateFn | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
        action_to_acc: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        acc_to_action: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        intervention_penalty: float = 0.0,
        on_invalid_action: Literal["raise", "brake"] = "raise",
        bound: DisturbanceBound = "paper",
    ) -> None:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError(
                f"JointLimitShield needs a Box action space, got {type(env.action_space).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self,
            limits=limits,
            dt=dt,
            w_max=w_max,
            method=method,
            projection=projection,
            state_fn=state_fn,
            dq_max=dq_max,
            ddq_max=ddq_max,
            action_to_acc=action_to_acc,
            acc_to_action=acc_to_action,
            intervention_penalty=intervention_penalty,
            on_invalid_action=on_invalid_action,
            bound=bound,
        )
        gym.Wrapper.__init__(self, env)
        if projection not in PROJECTIONS:
            raise ValueError(f"Expected projection to be one of {PROJECTIONS}, got {projection!r}")
        if on_invalid_action not in INVALID_ACTION_MODES:
            raise ValueError(
                f"Expected on_invalid_action to be one of {INVALID_ACTION_MODES}, "
                f"got {on_invalid_action!r}"
            )
        if not (np.isfinite(intervention_penalty) and intervention_penalty >= 0):
            raise ValueError(f"Expected intervention_penalty >= 0, got {intervention_penalty}")
        access = resolve_joint_access(
            env, limits=limits, dt=dt, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max
        )
        self.joint_limits: JointLimits = access.limits
        self.dt = access.dt
        self._read_state = access.state
        n = self.joint_limits.n
        shape = env.action_space.shape
        if shape != (n,):
            raise ValueError(
                f"Expected the action space to have shape ({n},) (one acceleration per joint), "
                f"got {shape}"
            )
        self.bounds = AccelerationBounds(self.joint_limits, self.dt, w_max, method, bound=bound)
        self.projection: Projection = projection
        self.intervention_penalty = float(intervention_penalty)
        self.on_invalid_action = on_invalid_action
        self._scale = projection == "scale"
        self._brake = on_invalid_action == "brake"
        if (action_to_acc is None) != (acc_to_action is None):
            raise ValueError("Pass both action_to_acc and acc_to_action, or neither")
        self._ddq = self.joint_limits.ddq_max
        self._naive = method == "naive"
        self._custom_map = action_to_acc is not None
        if action_to_acc is None or acc_to_action is None:
            # The kernel applies the linear map itself: acc = (a - center) ddq_max / half.
            amap = LinearActionMap(env.action_space, self._ddq)
            self._center, self._half = amap.center, amap.half
        else:
            # Custom maps run in Python; the kernel then sees accelerations (identity map).
            self._to_acc, self._to_action = action_to_acc, acc_to_action
            self._center, self._half = np.zeros(self.joint_limits.n), self._ddq.copy()
        self._needs_reset = True

    # ----------------------------------------------------------------- gym API
    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env; ``info["shield_viable"]`` tells if the initial state is in the kernel."""
        obs, info = self.env.reset(**kwargs)
        self._needs_reset = False
        q, dq = self._read_state()
        info["shield_viable"] = bool(self.bounds.is_viable(q, dq).all())
        return obs, info

    def step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Project ``action`` into the safe box and step the env with the result."""
        if self._needs_reset:
            raise gym.error.ResetNeeded("Cannot call JointLimitShield.step before reset()")
        applied_action, extra = self.shield(action)
        obs, reward, terminated, truncated, info = self.env.step(applied_action)
        k = self.intervention_penalty
        penalty = k * extra["shield_correction"] ** 2 if k else 0.0
        info.update(extra)
        info["shield_penalty"] = penalty
        info["reward_task"] = reward
        return obs, float(reward) - penalty, terminated, truncated, info

    # ------------------------------------------------------------------ shield
    def shield(self, action: ArrayLike) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """The safe action for the current state, and the ``shield_*`` info, without stepping.

        Raises:
            ValueError: wrong shape, or a non-finite action with ``on_invalid_action="raise"``.
        """
        a = np.asarray(action, dtype=np.float64)  # read only: the caller's array stays untouched
        n = self.joint_limits.n
        if a.shape != (n,):
            raise ValueError(f"Expected action of shape ({n},), got {a.shape}")
        q, dq = self._read_state()
        raw = a
        if self._custom_map:
            a = np.asarray(self._to_acc(a), dtype=np.float64).reshape(n)  # accelerations
        out, flags, bad_actions = run_shield_kernel(
            self.bounds, q, dq, a.reshape(1, n), self._center, self._half, self._scale, self._brake
        )
        if bad_actions:
            j = int(np.flatnonzero(~np.isfinite(a))[0])
            what = "" if raw is a else f" (action_to_acc gave {a[j]})"
            raise ValueError(
                f"Expected a finite action, got {raw[j]} for {self.joint_limits.label(j)}{what}"
            )
        o = out[:, 0]
        applied_action = o[_kernel.OUT_ACTION]
        if self._custom_map:
            applied_action = np.asarray(self._to_action(o[_kernel.OUT_APPLIED]), dtype=np.float64)
        viable = bool(flags[_kernel.FLAG_VIABLE, 0])
        info = {
            "shield_acc_proposed": o[_kernel.OUT_PROPOSED],
            "shield_acc_applied": o[_kernel.OUT_APPLIED],
            "shield_lower": o[_kernel.OUT_LOWER],
            "shield_upper": o[_kernel.OUT_UPPER],
            "shield_action_applied": applied_action,
            "shield_active_lower": o[_kernel.OUT_ACTIVE_LOWER].astype(np.int8),
            "shield_active_upper": o[_kernel.OUT_ACTIVE_UPPER].astype(np.int8),
            "shield_intervened": bool(flags[_kernel.FLAG_INTERVENED, 0]),
            "shield_correction": float(flags[_kernel.FLAG_CORRECTION, 0]),
            "shield_viable": viable,
            "shield_recovery": (not viable) and not self._naive,
            "shield_invalid_action": bool(flags[_kernel.FLAG_INVALID, 0]),
        }
        return applied_action, info

    @staticmethod
    def constraint_names(codes: ArrayLike) -> list[str]:
        """Names of :class:`~safe_joint_env.Constraint` codes, e.g. from ``shield_active_upper``."""
        return [Constraint(int(c)).name.lower() for c in np.asarray(codes).reshape(-1)]
