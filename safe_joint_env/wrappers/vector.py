"""A batched shield for Gymnasium vector envs: all sub-envs' boxes in one call."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.vector import SyncVectorEnv, VectorEnv, VectorWrapper
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import _kernel
from safe_joint_env.bounds import AccelerationBounds, DisturbanceBound, Method
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._common import LinearActionMap, run_shield_kernel
from safe_joint_env.wrappers.shield import INVALID_ACTION_MODES, PROJECTIONS, Projection

__all__ = ["VectorJointLimitShield"]

VectorStateFn = Callable[[VectorEnv], tuple[ArrayLike, ArrayLike]]


class VectorJointLimitShield(VectorWrapper, gym.utils.RecordConstructorArgs):
    """:class:`JointLimitShield` for a whole ``VectorEnv``, computing every box in one call.

    Gives exactly the per-env shield's applied actions (the same elementwise kernel on
    a ``(num_envs, n)`` batch). The sub-envs must be this project's kind (``joint_limits``,
    ``dt``, ``joint_state()`` on ``unwrapped``) or ``limits``, ``dt`` and
    ``state_fn(vector_env) -> (q, dq)`` of shape ``(num_envs, n)`` are given. A
    ``SyncVectorEnv`` is read directly; other vector envs through ``call("joint_state")``.

    ``infos`` get the same ``shield_*`` keys as the per-env shield, stacked over
    sub-envs (with Gymnasium's ``_key`` masks), plus ``reward_task``.

    Args:
        env: The vector env.
        limits, dt, w_max, method, projection, intervention_penalty, on_invalid_action:
            As for :class:`JointLimitShield`.
        state_fn: Reads the batched state when the sub-envs cannot be read.
    """

    def __init__(
        self,
        env: VectorEnv,
        *,
        limits: JointLimits | None = None,
        dt: float | None = None,
        w_max: ArrayLike = 0.0,
        method: Method = "viability",
        projection: Projection = "clip",
        state_fn: VectorStateFn | None = None,
        intervention_penalty: float = 0.0,
        on_invalid_action: Literal["raise", "brake"] = "raise",
        bound: DisturbanceBound = "paper",
    ) -> None:
        if not isinstance(env.single_action_space, gym.spaces.Box):
            raise TypeError(
                "VectorJointLimitShield needs a Box action space, got "
                f"{type(env.single_action_space).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self, limits=limits, dt=dt, w_max=w_max, method=method, projection=projection,
            state_fn=state_fn, intervention_penalty=intervention_penalty,
            on_invalid_action=on_invalid_action, bound=bound,
        )  # fmt: skip
        VectorWrapper.__init__(self, env)
        if projection not in PROJECTIONS:
            raise ValueError(f"Expected projection to be one of {PROJECTIONS}, got {projection!r}")
        if on_invalid_action not in INVALID_ACTION_MODES:
            raise ValueError(
                f"Expected on_invalid_action to be one of {INVALID_ACTION_MODES}, got {on_invalid_action!r}"
            )
        if limits is None:
            found = env.get_attr("joint_limits")
            if not all(isinstance(x, JointLimits) for x in found):
                raise ValueError(
                    "VectorJointLimitShield: sub-envs have no joint_limits: pass limits="
                )
            if any(x != found[0] for x in found):
                raise ValueError("VectorJointLimitShield: sub-envs have different joint_limits")
            limits = found[0]
        if not isinstance(limits, JointLimits):
            raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
        if dt is None:
            dts = env.get_attr("dt")
            if any(x is None or x != dts[0] for x in dts):
                raise ValueError(
                    f"VectorJointLimitShield: sub-envs' dt differ or are missing ({dts}): pass dt="
                )
            dt = float(dts[0])
        self.joint_limits = limits
        self.dt = float(dt)
        n = limits.n
        if env.single_action_space.shape != (n,):
            raise ValueError(
                f"Expected the action space to have shape ({n},), got {env.single_action_space.shape}"
            )
        self.bounds = AccelerationBounds(limits, self.dt, w_max, method, bound=bound)
        self.projection = projection
        self.intervention_penalty = float(intervention_penalty)
        self.on_invalid_action = on_invalid_action
        self._ddq = limits.ddq_max
        self._map = LinearActionMap(env.single_action_space, self._ddq)
        self._state_fn = state_fn
        self._read = self._make_reader()
        self._needs_reset = True
        # Gymnasium's default NEXT_STEP autoreset ignores the action of a sub-env whose
        # episode ended at the previous step (it resets instead): no shield on that step.
        mode = getattr(env, "metadata", {}).get("autoreset_mode")
        self._next_step_reset = mode is None or getattr(mode, "name", str(mode)).upper().endswith(
            "NEXT_STEP"
        )
        self._resetting = np.zeros(env.num_envs, dtype=bool)

    def _make_reader(self) -> Callable[[], tuple[Any, Any]]:
        """How to read every sub-env's (q, dq) as (num_envs, n) arrays."""
        env, n, state_fn = self.env, self.joint_limits.n, self._state_fn
        if state_fn is not None:
            return lambda: state_fn(env)
        if not isinstance(env, SyncVectorEnv):

            def read_call() -> tuple[NDArray, NDArray]:
                states = env.call("joint_state")
                return np.stack([s[0] for s in states]), np.stack([s[1] for s in states])

            return read_call
        q_buf = np.empty((env.num_envs, n))
        dq_buf = np.empty((env.num_envs, n))
        views_fn = [getattr(e.unwrapped, "joint_state_views", None) for e in env.envs]
        views = [f() if callable(f) else None for f in views_fn]
        if all(v is not None for v in views):
            # Live views into each sub-env's MjData, taken once (its buffers never move;
            # __deepcopy__ takes them again from the copies).
            rows = [(q_buf[i], dq_buf[i], v[0], v[1]) for i, v in enumerate(views)]  # type: ignore[index]

            def read() -> tuple[NDArray, NDArray]:
                for qb, db, qv, dv in rows:
                    qb[:] = qv
                    db[:] = dv
                return q_buf, dq_buf

            return read
        readers = [e.unwrapped.joint_state for e in env.envs]

        def read_copies() -> tuple[NDArray, NDArray]:
            for i, r in enumerate(readers):
                q_buf[i], dq_buf[i] = r()
            return q_buf, dq_buf

        return read_copies

    def __deepcopy__(self, memo: dict[int, Any]) -> VectorJointLimitShield:
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            if key != "_read":
                new.__dict__[key] = copy.deepcopy(value, memo)
        new._read = new._make_reader()  # the copy reads its own simulators
        return new

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset all sub-envs."""
        out = self.env.reset(**kwargs)
        self._needs_reset = False
        self._resetting[:] = False
        return out

    def step(self, actions: ArrayLike) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Project every sub-env's action into its box, then step the vector env."""
        if self._needs_reset:
            raise gym.error.ResetNeeded("Cannot call VectorJointLimitShield.step before reset()")
        a = np.array(actions, dtype=np.float64)
        shape = (self.num_envs, self.joint_limits.n)
        if a.shape != shape:
            raise ValueError(f"Expected actions of shape {shape}, got {a.shape}")
        q, dq = self._read()
        b = self.bounds
        out, flags, bad_actions = run_shield_kernel(
            b, q, dq, a, self._map.center, self._map.half, self.projection == "scale",
            self.on_invalid_action == "brake",
        )  # fmt: skip
        if bad_actions:
            i, j = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(
                f"Expected finite actions, got {a[i, j]} for sub-env {i}, {self.joint_limits.label(int(j))}"
            )
        applied_actions = out[_kernel.OUT_ACTION]
        obs, rewards, terminations, truncations, infos = self.env.step(applied_actions)
        correction = flags[_kernel.FLAG_CORRECTION]
        active = ~self._resetting  # sub-envs whose action was really executed
        if self._next_step_reset:
            self._resetting = np.asarray(terminations, dtype=bool) | np.asarray(
                truncations, dtype=bool
            )
        k = self.intervention_penalty
        penalty = np.where(active, k * correction**2, 0.0) if k else np.zeros(self.num_envs)
        viable = flags[_kernel.FLAG_VIABLE].astype(bool)
        extra = {
            "shield_acc_proposed": out[_kernel.OUT_PROPOSED],
            "shield_acc_applied": out[_kernel.OUT_APPLIED],
            "shield_lower": out[_kernel.OUT_LOWER],
            "shield_upper": out[_kernel.OUT_UPPER],
            "shield_action_applied": applied_actions,
            "shield_active_lower": out[_kernel.OUT_ACTIVE_LOWER].astype(np.int8),
            "shield_active_upper": out[_kernel.OUT_ACTIVE_UPPER].astype(np.int8),
            "shield_intervened": flags[_kernel.FLAG_INTERVENED].astype(bool) & active,
            "shield_correction": correction,
            "shield_viable": viable,
            "shield_recovery": ~viable & (b.method == "viability"),
            "shield_invalid_action": flags[_kernel.FLAG_INVALID].astype(bool),
            "shield_penalty": penalty,
            "reward_task": np.asarray(rewards, dtype=np.float64),
        }
        for key, v in extra.items():
            infos[key] = v
            infos["_" + key] = active.copy()
        return (
            obs,
            np.asarray(rewards, dtype=np.float64) - penalty,
            terminations,
            truncations,
            infos,
        )
