"""A reference batched env in torch: n double-integrator joints reaching a target.

All ``num_envs`` sub-envs live in ``(num_envs, n)`` tensors on one device; a step is
a handful of elementwise ops (no Python loop over envs or joints), with Gymnasium's
vector API (``SAME_STEP`` autoreset: a finished sub-env is reset inside ``step`` and
its last observation is in ``infos["final_obs"]``).

The dynamics are the paper's (Eq. 4): the commanded acceleration plus the
disturbance is held over the step, integrated exactly (zero-order hold). Violations
are counted in continuous time: the position range over the step includes the
parabola's vertex when it falls inside it, the velocity is checked at both ends.
The check is evaluated in float64 from the state the env holds (whatever its dtype),
so it is exact up to float64 rounding of the trajectory, not the env's own rounding.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv

from safe_joint_env.bounds import max_disturbance
from safe_joint_env.limits import JointLimits

__all__ = ["DisturbanceFn", "TorchDoubleIntegratorEnv", "continuous_excess"]

#: ``(q, dq, acc, generator) -> w``: a disturbance of shape (num_envs, n), rad/s^2.
DisturbanceFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Generator], torch.Tensor]
DISTURBANCES = ("none", "uniform", "worst")


def continuous_excess(
    q: torch.Tensor,
    dq: torch.Tensor,
    g: torch.Tensor,
    dt: float,
    q_min: torch.Tensor,
    q_max: torch.Tensor,
    dq_max: torch.Tensor,
) -> torch.Tensor:
    """Largest limit excess over one step held at total acceleration ``g``, per joint.

    Positive where the position leaves ``[q_min, q_max]`` at some t in [0, dt] or the
    velocity exceeds ``dq_max`` (at an end: it is linear in t). Elementwise, any dtype.
    """
    q1 = q + dt * dq + (0.5 * dt * dt) * g
    dq1 = dq + dt * g
    lo = torch.minimum(q, q1)
    hi = torch.maximum(q, q1)
    inside = (dq * g < 0.0) & (dq.abs() < dt * g.abs())  # vertex t* = -dq/g in (0, dt)
    qv = q - 0.5 * dq * dq / torch.where(inside, g, torch.ones_like(g))
    lo = torch.where(inside, torch.minimum(lo, qv), lo)
    hi = torch.where(inside, torch.maximum(hi, qv), hi)
    e_pos = torch.maximum(hi - q_max, q_min - lo)
    e_vel = torch.maximum(dq.abs(), dq1.abs()) - dq_max
    return torch.maximum(e_pos, e_vel)


class TorchDoubleIntegratorEnv(VectorEnv):
    """``num_envs`` copies of an n-joint double-integrator reach task, batched in torch.

    Actions are normalised accelerations in ``[-1, 1]^n``: ``acc = action * ddq_max``
    (entries outside are clipped, non-finite ones count as 0). Observations are
    ``[q, dq, target]`` (``3 n``). Reward: ``-||q - target||``. Episodes are truncated
    after ``max_episode_steps``; nothing terminates.

    Args:
        num_envs: Number of sub-envs.
        limits: Joint limits (positions must be finite).
        dt: Control period, s.
        max_episode_steps: Episode length.
        w_max: Disturbance bound, rad/s^2, scalar or (n,) (default 0).
        disturbance: ``"none"``, ``"uniform"`` (i.i.d. in ``[-w_max, w_max]``),
            ``"worst"`` (``+-w_max`` along the step's end velocity: toward the limit the
            joint heads for, the paper's worst case) or a `DisturbanceFn`
            (clipped into ``[-w_max, w_max]``).
        init_w_max: Start states are sampled in the robust kernel for this disturbance
            bound (default ``w_max``): every start state is viable.
        device: Where the state lives.
        dtype: The state's precision.
        seed: Seed of the env's torch generator.
        tol: Excess (rad or rad/s) counted as a violation, as for
            [`JointLimitMonitor`][safe_joint_env.wrappers.monitor.JointLimitMonitor] (float rounding is ignored); 0
            counts any excess. ``infos["violation_excess"]`` has the raw value.

    Attributes:
        violations: Cumulative number of steps with a violation, per sub-env (int64).
        fresh: Which sub-envs start a new episode at the current state (bool).
        joint_limits, dt: As given.
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        limits: JointLimits,
        dt: float,
        *,
        max_episode_steps: int = 200,
        w_max: Any = 0.0,
        disturbance: str | DisturbanceFn = "none",
        init_w_max: Any = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
        tol: float = 1e-9,
    ) -> None:
        if not isinstance(limits, JointLimits):
            raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
        if not (np.isfinite(limits.q_min).all() and np.isfinite(limits.q_max).all()):
            raise ValueError("Expected finite position limits for the reach env")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"Expected num_envs to be an int >= 1, got {num_envs!r}")
        if not callable(disturbance) and disturbance not in DISTURBANCES:
            raise ValueError(
                f"Expected disturbance to be one of {DISTURBANCES} or a callable, got {disturbance!r}"
            )
        n = limits.n
        self.num_envs = num_envs
        self.joint_limits = limits
        self.dt = float(dt)
        self.max_episode_steps = int(max_episode_steps)
        self.device = torch.device("cpu") if device is None else torch.device(device)
        self.dtype = dtype
        w = np.broadcast_to(np.asarray(w_max, dtype=np.float64), (n,))
        if (w < 0).any() or not np.isfinite(w).all():
            raise ValueError(f"Expected w_max finite and >= 0, got {w}")
        self.w_max = w.copy()
        self.disturbance = disturbance
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"Expected tol >= 0, got {tol}")
        self.tol = float(tol)
        w0 = self.w_max if init_w_max is None else np.broadcast_to(init_w_max, (n,))
        self._init_brake = limits.ddq_max - w0
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (3 * n,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )

        def t64(x: Any) -> torch.Tensor:
            return torch.as_tensor(np.array(x, dtype=np.float64), device=self.device)

        self._q_min64, self._q_max64 = t64(limits.q_min), t64(limits.q_max)
        self._dq_max64, self._ddq64 = t64(limits.dq_max), t64(limits.ddq_max)
        self._w64 = t64(self.w_max)
        self._ddq = self._ddq64.to(dtype)
        self._w = self._w64.to(dtype)
        self._brake0 = t64(self._init_brake)
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(0 if seed is None else int(seed))
        shape = (num_envs, n)
        self.q = torch.zeros(shape, dtype=dtype, device=self.device)
        self.dq = torch.zeros(shape, dtype=dtype, device=self.device)
        self.target = torch.zeros(shape, dtype=dtype, device=self.device)
        self.steps = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.violations = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.fresh = torch.ones(num_envs, dtype=torch.bool, device=self.device)

    # ------------------------------------------------------------------ helpers
    def joint_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The live ``(q, dq)`` tensors, (num_envs, n) (do not modify them)."""
        return self.q, self.dq

    def action_to_acc(self, action: torch.Tensor) -> torch.Tensor:
        """Normalised action -> commanded acceleration, rad/s^2 (the env's own map)."""
        a = torch.nan_to_num(action.to(self.dtype), nan=0.0, posinf=1.0, neginf=-1.0)
        return torch.clamp(a, -1.0, 1.0) * self._ddq

    def acc_to_action(self, acc: torch.Tensor) -> torch.Tensor:
        """Commanded acceleration -> normalised action (inverse of `action_to_acc`)."""
        return acc.to(self.dtype) / self._ddq

    def _uniform(self, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.rand(shape, generator=self._gen, dtype=torch.float64, device=self.device)

    def _sample(self, rows: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Fresh viable states and targets, ``rows`` of them (default: one per sub-env)."""
        shape = (self.num_envs if rows is None else rows, self.joint_limits.n)
        lo, hi = self._q_min64, self._q_max64
        q = lo + (hi - lo) * self._uniform(shape)
        v_hi = torch.minimum(self._dq_max64, torch.sqrt(2.0 * self._brake0 * (hi - q)))
        v_lo = torch.maximum(-self._dq_max64, -torch.sqrt(2.0 * self._brake0 * (q - lo)))
        dq = (v_lo + (v_hi - v_lo) * self._uniform(shape)) * (1.0 - 1e-6)
        target = lo + (hi - lo) * self._uniform(shape)
        return q.to(self.dtype), dq.to(self.dtype), target.to(self.dtype)

    def _obs(self) -> torch.Tensor:
        return torch.cat([self.q, self.dq, self.target], dim=-1)

    def _reward(self, acc: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reward of the step just taken (state already advanced) and task infos."""
        return -torch.linalg.vector_norm(self.q - self.target, dim=-1), {}

    def _terminated(self, infos: dict[str, torch.Tensor]) -> torch.Tensor:
        """Which sub-envs end their episode on this step's outcome (none here)."""
        return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

    def disturbance_for(self, acc: torch.Tensor) -> torch.Tensor:
        """The disturbance of this step for commanded accelerations ``acc``, (num_envs, n)."""
        d = self.disturbance
        if d == "none":
            return torch.zeros_like(acc)
        if d == "uniform":
            u = self._uniform(tuple(acc.shape)).to(self.dtype)
            return (2.0 * u - 1.0) * self._w
        if d == "worst":
            v_end = self.dq + self.dt * acc
            sign = torch.where(v_end >= 0.0, 1.0, -1.0).to(self.dtype)
            return sign * self._w
        w = d(self.q, self.dq, acc, self._gen).to(self.dtype)  # type: ignore[operator]
        return torch.minimum(torch.maximum(w, -self._w), self._w)

    # ---------------------------------------------------------------------- API
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Reset every sub-env (``seed`` reseeds the env's generator)."""
        if seed is not None:
            self._gen.manual_seed(int(seed if isinstance(seed, int) else seed[0]))
        self.q, self.dq, self.target = self._sample()
        self.steps.zero_()
        self.fresh = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        return self._obs(), {}

    def step(
        self, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """One control step of every sub-env (exact ZOH, continuous-time violation check).

        ``infos``: ``violation`` (num_envs,) bool, ``violation_excess`` (num_envs,) the
        largest excess over the joints (rad or rad/s, <= 0 without violation),
        ``disturbance`` (num_envs, n), and ``final_obs``/``_final_obs`` for reset sub-envs.
        """
        if not isinstance(actions, torch.Tensor):
            raise TypeError(f"Expected actions to be a torch.Tensor, got {type(actions).__name__}")
        shape = (self.num_envs, self.joint_limits.n)
        if tuple(actions.shape) != shape:
            raise ValueError(f"Expected actions of shape {shape}, got {tuple(actions.shape)}")
        acc = self.action_to_acc(actions)
        w = self.disturbance_for(acc)
        g = acc + w
        excess = continuous_excess(
            self.q.double(), self.dq.double(), acc.double() + w.double(), self.dt,
            self._q_min64, self._q_max64, self._dq_max64,
        ).amax(dim=-1)  # fmt: skip
        dt = self.dt
        self.q = self.q + dt * self.dq + (0.5 * dt * dt) * g
        self.dq = self.dq + dt * g
        violation = excess > self.tol
        self.violations += violation.to(torch.int64)
        self.steps += 1
        reward, task_infos = self._reward(acc)
        terminated = self._terminated(task_infos)
        truncated = (self.steps >= self.max_episode_steps) & ~terminated
        ended = terminated | truncated
        final_obs = self._obs()
        # SAME_STEP autoreset without host synchronisation: fresh states, kept where done.
        q0, dq0, t0 = self._sample()
        done = ended[:, None]
        self.q = torch.where(done, q0, self.q)
        self.dq = torch.where(done, dq0, self.dq)
        self.target = torch.where(done, t0, self.target)
        self.steps = torch.where(ended, 0, self.steps)
        self.fresh = ended  # sub-envs whose state was just reset
        infos = {
            "violation": violation,
            "violation_excess": excess,
            "disturbance": w,
            "final_obs": final_obs,
            "_final_obs": ended,
            **task_infos,
        }
        return self._obs(), reward, terminated, truncated, infos

    def worst_case_disturbance(self) -> np.ndarray:
        """The largest ``w_max`` the paper's guarantee admits here (``max_disturbance``)."""
        return max_disturbance(self.joint_limits, self.dt)
