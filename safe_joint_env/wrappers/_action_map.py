"""How an env's actions map to joint accelerations, for the shield and the disturbance."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.limits import JointLimits

__all__ = [
    "ACTION_MODES",
    "ROUND_TRIP_RTOL",
    "ActionMap",
    "LinearActionMap",
    "ModeActionMap",
    "check_real",
    "env_action_maps",
]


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


#: The action modes of `ModeActionMap` (and of this project's envs).
ACTION_MODES: tuple[str, ...] = ("acceleration", "joint_target", "joint_delta", "joint_velocity")


class ModeActionMap:
    """An env's action mode: ``acc = slope * action + offset(q, dq)``, per joint.

    The map this project's envs apply and hand to the shield (their ``action_to_acc``
    and ``acc_to_action`` evaluate it at the state of the step about to be taken).
    Shapes ``(..., n)``: batches of states work (the vector shield).

    Modes:
        ``"acceleration"``: ``acc = action * ddq_max`` (`LinearActionMap` on
        ``Box(-1, 1)``; the state is not read).
        ``"joint_target"``: ``q_target = mid + action * half`` over each range, tracked by
        the PD law ``acc = kp (q_target - q) - kd dq`` (kp in 1/s^2, kd in 1/s).
        ``"joint_delta"``: ``q_target = q + action * target_delta * dq_max``, same PD law.
        ``"joint_velocity"``: ``dq_target = action * dq_max`` tracked by
        ``acc = ddq_max (action - dq / dq_max)`` (time constant ``dq_max / ddq_max``).

    Args:
        mode: One of `ACTION_MODES`.
        ddq_max, dq_max: Limits, (n,), rad/s^2 and rad/s.
        mid, half: Middle and half-width of each joint's (finite) range, (n,), rad.
        kp, kd: PD gains, (n,) (the PD modes).
        target_delta: Largest target step per action in ``"joint_delta"``, s at ``dq_max``.
    """

    def __init__(
        self,
        mode: str,
        ddq_max: NDArray[np.float64],
        dq_max: NDArray[np.float64],
        mid: NDArray[np.float64],
        half: NDArray[np.float64],
        kp: NDArray[np.float64],
        kd: NDArray[np.float64],
        target_delta: float,
    ) -> None:
        if mode not in ACTION_MODES:
            raise ValueError(f"Expected action_mode to be one of {ACTION_MODES}, got {mode!r}")
        self.mode = mode
        self.ddq_max = ddq_max
        self.inv_dq = 1.0 / dq_max
        self.mid = mid
        self.kp, self.kd = kp, kd
        if mode == "joint_velocity":
            self.slope = ddq_max.copy()
        elif mode == "joint_target":
            self.slope = kp * half
        else:
            self.slope = kp * (target_delta * dq_max)

    @property
    def state_dependent(self) -> bool:
        """True in the PD and velocity modes: the map depends on ``(q, dq)``."""
        return self.mode != "acceleration"

    def offset(self, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64] | float:
        """``acc - slope * action`` at ``(q, dq)`` (0 in acceleration mode)."""
        if self.mode == "acceleration":
            return 0.0
        if self.mode == "joint_velocity":
            return -self.ddq_max * (np.asarray(dq, dtype=np.float64) * self.inv_dq)
        if self.mode == "joint_target":
            return self.kp * (self.mid - np.asarray(q)) - self.kd * np.asarray(dq)
        return -self.kd * np.asarray(dq, dtype=np.float64)

    def to_acc(self, action: ArrayLike, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
        """The acceleration (rad/s^2) that ``action`` commands at ``(q, dq)``."""
        a = np.asarray(action, dtype=np.float64)
        if self.mode == "acceleration":
            return a * self.ddq_max
        return self.slope * a + self.offset(q, dq)

    def to_action(self, acc: ArrayLike, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
        """The action that commands ``acc`` (rad/s^2) at ``(q, dq)``: the inverse map."""
        x = np.asarray(acc, dtype=np.float64)
        if self.mode == "acceleration":
            return x / self.ddq_max
        return (x - self.offset(q, dq)) / self.slope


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
