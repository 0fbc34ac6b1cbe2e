"""Bounded additive acceleration disturbances, and mapping sensor noise to a bound."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.errors import DisturbanceError
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._action_map import ActionMap, check_real, env_action_maps
from safe_joint_env.wrappers._contract import (
    PassesContractThrough,
    StateFn,
    refuse_unknown_actions,
    resolve_joint_access,
    stack,
)
from safe_joint_env.wrappers.keys import DISTURBANCE_W

__all__ = ["DISTURBANCE_KINDS", "AccelerationDisturbance", "DisturbanceFn", "pd_noise_to_w_max"]

DISTURBANCE_KINDS: tuple[str, ...] = ("none", "uniform", "constant", "adversarial")
DisturbanceKind = Literal["none", "uniform", "constant", "adversarial"]
#: ``fn(q, dq, acc, w_max, rng) -> w`` (rad/s^2, shape (n,), ``|w| <= w_max``).
DisturbanceFn = Callable[
    [
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        np.random.Generator,
    ],
    ArrayLike,
]
_SALT = 0x5AFE_D157


def pd_noise_to_w_max(
    kp: ArrayLike, kd: ArrayLike, w_q: ArrayLike, w_v: ArrayLike
) -> NDArray[np.float64]:
    """Acceleration disturbance bound caused by bounded sensor noise under PD control.

    Eq. (5)-(6): with ``|q_meas - q| <= w_q`` and ``|dq_meas - dq| <= w_v``, the PD
    law ``kp (q_d - q_meas) + kd (dq_d - dq_meas)`` errs by at most
    ``w_max = kp * w_q + kd * w_v``.

    Args:
        kp: Proportional gains, 1/s^2 (scalar or per joint, >= 0).
        kd: Derivative gains, 1/s.
        w_q: Position noise bounds, rad.
        w_v: Velocity noise bounds, rad/s.

    Returns:
        ``w_max`` in rad/s^2, broadcast shape of the inputs (at least 1-D).

    Examples:
        >>> pd_noise_to_w_max(100.0, 20.0, 1e-3, 1e-2)
        array([0.3])
    """
    arrs = [np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (kp, kd, w_q, w_v)]
    for name, arr in zip(("kp", "kd", "w_q", "w_v"), arrs, strict=True):
        if not (np.isfinite(arr).all() and (arr >= 0).all()):
            raise ValueError(f"Expected {name} to be finite and >= 0, got {arr}")
    kp_, kd_, wq_, wv_ = np.broadcast_arrays(*arrs)
    return kp_ * wq_ + kd_ * wv_


class AccelerationDisturbance(gym.Wrapper, gym.utils.RecordConstructorArgs, PassesContractThrough):
    """Add a disturbance ``w`` (constant over each step) to the acceleration passed on.

    Sits between the shield and the env: ``JointLimitShield(AccelerationDisturbance(env, ...))``,
    so that the shield's command is what gets disturbed.

    Args:
        env: An env whose Box action commands joint accelerations.
        w_max: Disturbance bound per joint, rad/s^2 (scalar or (n,), >= 0).
        kind: ``"none"``; ``"uniform"`` (i.i.d. in [-w_max, w_max]); ``"constant"``
            (``sign * w_max`` on every joint, every step); ``"adversarial"`` (+-w_max
            toward the limit each joint is heading for: the sign of the velocity at
            the step's end under the command, or toward the nearer limit when it is 0);
            or a callable ``fn(q, dq, acc, w_max, rng) -> w``.
        sign: +1 or -1 for ``"constant"``.
        limits: As for `JointLimitShield`.
        dt: As for `JointLimitShield`.
        state_fn: As for `JointLimitShield`.
        dq_max: As for `JointLimitShield`.
        ddq_max: As for `JointLimitShield`.
        action_to_acc: As for `JointLimitShield` (checked the
            same way: the disturbed action must be finite and round-trip).
        acc_to_action: As for `JointLimitShield` (checked the
            same way: the disturbed action must be finite and round-trip).
        actions_are_accelerations: As for `JointLimitShield`: opt-in for a MuJoCo
            env without the joint contract (refused with a ``TypeError`` otherwise).

    The random draws use the wrapper's own generator ``self.rng``, seeded by
    ``reset(seed=...)`` (so the env's own randomness is the same with or without
    the disturbance). ``info[DISTURBANCE_W]`` holds the ``w`` (rad/s^2) of the step
    (with several disturbances stacked: their sum, the total that reached the env).
    It must sit inside the shield (a ``ValueError`` otherwise).

    Raises:
        DisturbanceError: ``w_max`` negative or malformed; a callable returned
            ``|w| > w_max`` or a wrong shape (at step time).
        ValueError: ``env``'s stack holds a `JointLimitShield` (the disturbance
            must sit between the shield and the env).
    """

    def __init__(
        self,
        env: gym.Env,
        w_max: ArrayLike,
        kind: DisturbanceKind | DisturbanceFn = "uniform",
        *,
        sign: float = 1.0,
        limits: JointLimits | None = None,
        dt: float | None = None,
        state_fn: StateFn | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
        action_to_acc: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        acc_to_action: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        actions_are_accelerations: bool = False,
    ) -> None:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError(
                "AccelerationDisturbance needs a Box action space, got "
                f"{type(env.action_space).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self, w_max=w_max, kind=kind, sign=sign, limits=limits, dt=dt, state_fn=state_fn,
            dq_max=dq_max, ddq_max=ddq_max, action_to_acc=action_to_acc, acc_to_action=acc_to_action,
            actions_are_accelerations=actions_are_accelerations,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        if not callable(kind) and kind not in DISTURBANCE_KINDS:
            raise ValueError(
                f"Expected kind to be one of {DISTURBANCE_KINDS} or a callable, got {kind!r}"
            )
        if sign not in (1, -1, 1.0, -1.0):
            raise ValueError(f"Expected sign to be +1 or -1, got {sign}")
        refuse_unknown_actions(env, "AccelerationDisturbance", bool(actions_are_accelerations))
        _refuse_shield_below(env)
        access = resolve_joint_access(
            env, limits=limits, dt=dt, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max,
            who="AccelerationDisturbance",
        )  # fmt: skip
        self.joint_limits = access.limits
        self.dt = access.dt
        self._read_state = access.state
        n = self.joint_limits.n
        w = np.asarray(w_max, dtype=np.float64)
        if w.ndim > 1 or (w.ndim == 1 and w.shape != (n,)):
            raise DisturbanceError(
                f"Expected w_max to be a scalar or of shape ({n},), got {w.shape}"
            )
        w = np.broadcast_to(w, (n,)) + 0.0  # a new array; -0.0 -> 0.0
        for j in range(n):
            if not (np.isfinite(w[j]) and w[j] >= 0):
                raise DisturbanceError(
                    f"Expected w_max to be finite and >= 0 (rad/s^2) for {self.joint_limits.label(j)}, "
                    f"got w_max={w[j]}"
                )
            if not np.isfinite(w[j] + w[j]):  # the uniform draw's range 2 w_max
                raise DisturbanceError(
                    f"Expected 2 w_max to be finite for {self.joint_limits.label(j)}, "
                    f"got w_max={w[j]}"
                )
        w.setflags(write=False)
        self.w_max = w
        self._uniform_for: Any = None  # the w_max that _uniform_low / _range were made for
        self.kind = kind
        self.sign = float(sign)
        self._map = ActionMap(
            env.action_space, self.joint_limits, access.acc_scale,
            *env_action_maps(env, action_to_acc, acc_to_action), "AccelerationDisturbance",
        )  # fmt: skip
        self.rng = np.random.default_rng()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict]:
        """Reset the env; a ``seed`` also reseeds the disturbance generator ``self.rng``."""
        if seed is not None:
            self.rng = np.random.default_rng([seed, _SALT])
        return self.env.reset(seed=seed, options=options)

    def disturbance(self, acc: NDArray[np.float64]) -> NDArray[np.float64]:
        """Draw this step's ``w`` for the commanded acceleration ``acc`` (rad/s^2)."""
        n = self.joint_limits.n
        kind = self.kind
        if kind == "none":
            return np.zeros(n)
        if kind == "uniform":
            if self._uniform_for is not self.w_max:
                # w = -w_max + (2 w_max) u, u = rng.random(n): the very arithmetic of
                # rng.uniform(-w_max, w_max) (bitwise its draws) at a sixth of its cost
                w_max = self._uniform_for = self.w_max
                self._uniform_low, self._uniform_range = -w_max, w_max + w_max
            return self._uniform_low + self._uniform_range * self.rng.random(n)
        if kind == "constant":
            return self.sign * self.w_max
        q, dq = (np.asarray(x, dtype=np.float64) for x in self._read_state())
        if kind == "adversarial":
            heading = np.sign(dq + self.dt * acc)
            lim = self.joint_limits
            nearer = np.where(lim.q_max - q <= q - lim.q_min, 1.0, -1.0)
            return np.where(heading != 0, heading, nearer) * self.w_max
        # copies: the callable may keep them (a delay or noise model)
        w = np.asarray(
            kind(q.copy(), dq.copy(), acc.copy(), self.w_max, self.rng), dtype=np.float64
        )  # type: ignore[operator]
        if w.shape != (n,):
            raise DisturbanceError(
                f"Expected the disturbance callable to return shape ({n},), got {w.shape}"
            )
        if not (np.abs(w) <= self.w_max * (1 + 1e-12)).all():
            j = int(np.argmax(np.abs(w) - self.w_max))
            raise DisturbanceError(
                f"The disturbance callable returned w={w[j]} for {self.joint_limits.label(j)}, "
                f"outside [-w_max, w_max] = +-{self.w_max[j]}"
            )
        return w

    def step(self, action: ArrayLike) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step the env with ``action``'s acceleration plus this step's disturbance."""
        a = np.array(check_real(action, "AccelerationDisturbance"), dtype=np.float64)
        amap = self._map
        acc = amap.to_acc(a)
        w = self.disturbance(acc)
        disturbed = amap.to_action_checked(acc + w) if amap.custom else amap.to_action(acc + w)
        obs, reward, terminated, truncated, info = self.env.step(disturbed)
        inner = info.get(DISTURBANCE_W)
        # Stacked disturbances add up: report the total w that reached the env.
        info[DISTURBANCE_W] = w if inner is None else w + np.asarray(inner, dtype=np.float64)
        return obs, reward, terminated, truncated, info


def _refuse_shield_below(env: gym.Env) -> None:
    """A disturbance outside the shield is not a disturbance: the shield would correct it."""
    from safe_joint_env.wrappers.shield import JointLimitShield

    for level in stack(env):
        if isinstance(level, JointLimitShield):
            raise ValueError(
                "AccelerationDisturbance wraps a JointLimitShield: the shield would project "
                "the disturbed action back into its box, so the disturbance would not reach "
                "the env, and info['disturbance_w'] would claim a disturbance that did not "
                "happen. Put it inside: JointLimitShield(AccelerationDisturbance(env, ...))"
            )
