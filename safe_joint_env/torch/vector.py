"""A shield for batched torch vector envs: every sub-env's box in one elementwise call."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import VectorEnv, VectorWrapper

from safe_joint_env.limits import JointLimits
from safe_joint_env.torch._bounds import AccelerationBounds

__all__ = ["TorchJointLimitShield"]

TorchStateFn = Callable[[VectorEnv], tuple[torch.Tensor, torch.Tensor]]


class TorchJointLimitShield(VectorWrapper, gym.utils.RecordConstructorArgs):
    """Projects a batched torch env's actions into the shield's box before each step.

    The env holds ``num_envs`` sub-envs in tensors (Isaac Lab / ManiSkill style) and
    takes a ``(num_envs, n)`` action tensor whose entries map affinely to joint
    accelerations. Each step reads ``(q, dq)``, computes the box with
    [`AccelerationBounds`][safe_joint_env.torch._bounds.AccelerationBounds] on the env's device (no host
    synchronisation), clips the commanded accelerations into it and steps the env with
    the corresponding actions. The agent's tensor is never modified.

    The env provides ``joint_limits``, ``dt`` and ``joint_state()`` (or pass
    ``limits``, ``dt``, ``state_fn``); its action map is ``action_to_acc`` /
    ``acc_to_action`` if it has them, else the affine map of its Box onto
    ``[-ddq_max, ddq_max]``. With the env's own map, the applied action is checked by
    mapping it forward again and nudged by one ulp toward the box where that round trip
    left it (so the env really applies an acceleration inside the box).

    ``infos`` gain ``shield_intervened`` (bool), ``shield_correction``
    (``||(applied - proposed) / ddq_max||``), ``shield_viable`` (all joints in the
    kernel), ``shield_certified`` (all boxes certified, float32), each ``(num_envs,)``.
    With ``NEXT_STEP`` autoreset the step after an episode's end is a reset, not an
    action: those sub-envs report no intervention.

    Args:
        env: A vector env with a Box action space of shape ``(n,)`` per sub-env.
        limits: The joint limits (default: the env's).
        dt: The control period, s (default: the env's).
        w_max: As for [`AccelerationBounds`][safe_joint_env.torch._bounds.AccelerationBounds].
        method: As for [`AccelerationBounds`][safe_joint_env.torch._bounds.AccelerationBounds].
        bound: As for [`AccelerationBounds`][safe_joint_env.torch._bounds.AccelerationBounds].
        dtype: Precision of the box (default: the env's ``dtype`` or float32).
        sim_dtype: The precision the env integrates its state in, as for
            [`AccelerationBounds`][safe_joint_env.torch._bounds.AccelerationBounds]
            (default ``"env"``: the env's ``dtype``; float32 covers the rounding of a
            float32 zero-order-hold step). None: the env applies commands exactly.
        state_fn: ``state_fn(env) -> (q, dq)`` when the env has no ``joint_state()``.
        compile: Run the box, the projection, the action round trip and the infos as one
            ``torch.compile(fullgraph=True)`` graph (inductor; the first step compiles,
            about a minute on a CPU).

    Raises:
        TypeError: the action space is not a Box, or ``limits`` not a JointLimits.
        ValueError: limits/dt missing or of the wrong shape.
    """

    def __init__(
        self,
        env: VectorEnv,
        *,
        limits: JointLimits | None = None,
        dt: float | None = None,
        w_max: Any = 0.0,
        method: str = "viability",
        bound: str = "paper",
        dtype: torch.dtype | None = None,
        sim_dtype: torch.dtype | str | None = "env",
        state_fn: TorchStateFn | None = None,
        compile: bool = False,
    ) -> None:
        if not isinstance(env.single_action_space, gym.spaces.Box):
            raise TypeError(
                "TorchJointLimitShield needs a Box action space, got "
                f"{type(env.single_action_space).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self, limits=limits, dt=dt, w_max=w_max, method=method, bound=bound, dtype=dtype,
            sim_dtype=sim_dtype, state_fn=state_fn, compile=compile,
        )  # fmt: skip
        VectorWrapper.__init__(self, env)
        base = env.unwrapped
        limits = getattr(base, "joint_limits", None) if limits is None else limits
        if limits is None:
            raise ValueError("TorchJointLimitShield: the env has no joint_limits: pass limits=")
        if not isinstance(limits, JointLimits):
            raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
        dt = getattr(base, "dt", None) if dt is None else dt
        if dt is None:
            raise ValueError("TorchJointLimitShield: the env has no dt: pass dt=")
        n = limits.n
        if env.single_action_space.shape != (n,):
            raise ValueError(
                f"Expected the action space to have shape ({n},), got "
                f"{env.single_action_space.shape}"
            )
        if state_fn is None and not callable(getattr(base, "joint_state", None)):
            raise ValueError("TorchJointLimitShield: the env has no joint_state(): pass state_fn=")
        self.joint_limits = limits
        self.dt = float(dt)
        device = getattr(base, "device", None)
        dtype = dtype if dtype is not None else getattr(base, "dtype", torch.float32)
        if isinstance(sim_dtype, str):
            if sim_dtype != "env":
                raise ValueError(
                    f"Expected sim_dtype to be 'env', a torch dtype or None, got {sim_dtype!r}"
                )
            env_dtype = getattr(base, "dtype", None)
            sim_dtype = torch.float32 if env_dtype == torch.float32 else None
        if not isinstance(compile, bool):
            raise TypeError(f"Expected compile to be a bool, got {type(compile).__name__}")
        self._compile = compile
        self.bounds = AccelerationBounds(  # the setter builds the (compiled) projection
            limits, self.dt, w_max, method, bound=bound, device=device, dtype=dtype,
            sim_dtype=sim_dtype,
        )  # fmt: skip
        dev, dty = self.bounds.device, self.bounds.dtype
        self._ddq = torch.as_tensor(np.array(limits.ddq_max), dtype=dty, device=dev)
        self._to_acc = getattr(base, "action_to_acc", None)
        self._to_action = getattr(base, "acc_to_action", None)
        if not (callable(self._to_acc) and callable(self._to_action)):
            space = env.single_action_space
            low = torch.as_tensor(space.low, dtype=dty, device=dev)
            high = torch.as_tensor(space.high, dtype=dty, device=dev)
            if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
                raise ValueError(
                    "The default action map needs a bounded action Box: give the env "
                    "action_to_acc / acc_to_action"
                )
            center, half = 0.5 * (low + high), 0.5 * (high - low)
            scale = self._ddq / half
            self._to_acc = lambda a: (a.to(dty) - center) * scale
            self._to_action = lambda acc: acc / scale + center
            self._own_map = False
        else:
            self._own_map = True
        self._state_fn = state_fn
        mode = getattr(env, "metadata", {}).get("autoreset_mode")
        self._next_step = mode is not None and getattr(mode, "name", str(mode)).upper().endswith(
            "NEXT_STEP"
        )
        self._resetting = torch.zeros(env.num_envs, dtype=torch.bool, device=dev)

    def _read(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._state_fn is not None:
            return self._state_fn(self.env)
        return self.env.unwrapped.joint_state()

    @property
    def bounds(self) -> AccelerationBounds:
        """The box the shield projects into; assigning one rebuilds the projection."""
        return self._bounds

    @bounds.setter
    def bounds(self, value: AccelerationBounds) -> None:
        if not isinstance(value, AccelerationBounds):
            raise TypeError(f"Expected an AccelerationBounds, got {type(value).__name__}")
        self._bounds = value
        self._project = value.project
        core = self._core
        if self._compile:
            core = torch.compile(core, fullgraph=True, dynamic=False)
        self._shield_core = core

    def shield(self, actions: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The actions to execute for the agent's ``actions`` (num_envs, n), and the info."""
        if not isinstance(actions, torch.Tensor):
            raise TypeError(f"Expected actions to be a torch.Tensor, got {type(actions).__name__}")
        shape = (self.num_envs, self.joint_limits.n)
        if tuple(actions.shape) != shape:
            raise ValueError(f"Expected actions of shape {shape}, got {tuple(actions.shape)}")
        q, dq = self._read()
        return self._shield_core(q, dq, actions, self._resetting)

    def _core(
        self, q: torch.Tensor, dq: torch.Tensor, actions: torch.Tensor, resetting: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Box, projection, action round trip and infos: one graph under ``compile``."""
        proposed = self._to_acc(actions)
        applied, d = self._project(q, dq, proposed)  # clip, non-finite -> braking
        out = self._to_action(applied)
        if self._own_map:
            # The env maps the action forward again: undo a one-ulp round-trip excess.
            # (acc increases with the action: ddq_max > 0.)
            back = self._to_acc(out)
            above = back > d.upper
            toward = torch.where(above, -torch.inf, torch.inf).to(out.dtype)
            out = torch.where(above | (back < d.lower), torch.nextafter(out, toward), out)
        diff = torch.nan_to_num((applied - proposed) / self._ddq, nan=1.0, posinf=1.0, neginf=1.0)
        active = ~resetting
        info = {
            "shield_intervened": (diff != 0.0).any(dim=-1) & active,
            "shield_correction": torch.linalg.vector_norm(diff, dim=-1) * active,
            "shield_viable": d.viable.all(dim=-1),
            "shield_certified": d.certified.all(dim=-1),
        }
        return out, info

    def step(self, actions: torch.Tensor) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Shield the actions, step the env, add the ``shield_*`` infos."""
        out, extra = self.shield(actions)
        obs, rewards, terminations, truncations, infos = self.env.step(out)
        if self._next_step:
            self._resetting = torch.as_tensor(terminations) | torch.as_tensor(truncations)
        infos = dict(infos)
        infos.update(extra)
        return obs, rewards, terminations, truncations, infos

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset all sub-envs."""
        self._resetting.zero_()
        return self.env.reset(**kwargs)
