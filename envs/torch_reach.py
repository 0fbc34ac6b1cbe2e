"""A batched torch reach task on a MuJoCo arm's kinematics (GPU-style, thousands of envs).

`TorchReachEnv` is `TorchDoubleIntegratorEnv`'s joint dynamics (exact zero-order hold,
disturbances, continuous-time violation check) with the end effector of a real arm:
forward kinematics in torch (`safe_joint_env.torch.kinematics.TorchChain`, read from
the MuJoCo model once), targets that are end-effector positions of joint configurations
sampled in the central part of the ranges (reachable by construction), the reward
``-distance + success_bonus * [distance < success_radius]``, and ``is_success`` on
the step that reaches the target (the episode ends there by default). `make_torch_panda_reach` builds it for the Panda of PandaReach-v0.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch

from safe_joint_env.limits import JointLimits
from safe_joint_env.torch.envs import TorchDoubleIntegratorEnv
from safe_joint_env.torch.kinematics import TorchChain

__all__ = ["TorchReachEnv", "make_torch_panda_reach"]


class TorchReachEnv(TorchDoubleIntegratorEnv):
    """``num_envs`` copies of an arm reaching Cartesian targets, batched in torch.

    Observation (float, ``2 n + 6``): ``[q_n, dq / dq_max, ee, target - ee]`` with
    ``q_n = (q - mid) / half`` over each range; positions in m. Actions as the base
    class: ``acc = clip(action) * ddq_max``. Start states are viable: sampled in the
    robust kernel over the whole range, then moved toward the middle by
    ``init_fraction`` and slowed by ``init_speed`` (both keep a state viable); targets are ``chain.position(q_t)`` for
    ``q_t`` uniform in the central ``target_fraction`` of every range. Both are drawn
    from pools of ``pool_size`` samples made once (so a step computes the forward
    kinematics once, for the reward, and never synchronises with the host).

    ``infos`` adds ``distance`` (m), ``is_success`` (distance below ``success_radius``
    at this step) and, with the base class's keys, ``final_obs`` at truncation.

    Args:
        num_envs: Number of sub-envs.
        chain: The arm's forward kinematics (joint order of ``limits``).
        limits: Joint limits (finite positions).
        dt: Control period, s.
        target_fraction: Share of each range the target configurations are drawn from.
        success_radius: m.
        success_bonus: Reward added per step within ``success_radius``.
        pool_size: Start states and targets drawn once, sampled per episode.
        init_fraction: Start positions scaled toward the middle of each range (1: the
            whole range).
        init_speed: Start velocities scaled by this (1: any viable velocity).
        terminate_on_success: End the episode (``terminated``) on the first step within
            ``success_radius``, as panda-gym (PandaReach-v0's training configs end
            at the first arrival, with ``stop_speed``).
        **kwargs: `TorchDoubleIntegratorEnv`'s (``max_episode_steps``, ``w_max``,
            ``disturbance``, ``device``, ``dtype``, ``seed``, ``tol``).
    """

    def __init__(
        self,
        num_envs: int,
        chain: TorchChain,
        limits: JointLimits,
        dt: float,
        *,
        target_fraction: float = 0.4,
        success_radius: float = 0.05,
        success_bonus: float = 1.0,
        pool_size: int = 65536,
        init_fraction: float = 0.5,
        init_speed: float = 0.1,
        terminate_on_success: bool = True,
        **kwargs: Any,
    ) -> None:
        if not isinstance(chain, TorchChain):
            raise TypeError(f"Expected chain to be a TorchChain, got {type(chain).__name__}")
        if chain.n != limits.n:
            raise ValueError(f"Expected a chain of {limits.n} joints, got {chain.n}")
        if not 0.0 < target_fraction <= 1.0:
            raise ValueError(f"Expected target_fraction in (0, 1], got {target_fraction}")
        if not success_radius > 0.0:
            raise ValueError(f"Expected success_radius > 0, got {success_radius}")
        self.chain = chain
        self.target_fraction = float(target_fraction)
        self.success_radius = float(success_radius)
        self.success_bonus = float(success_bonus)
        for name, v in (("init_fraction", init_fraction), ("init_speed", init_speed)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"Expected {name} in [0, 1], got {v}")
        self.init_fraction = float(init_fraction)
        self.init_speed = float(init_speed)
        self.terminate_on_success = bool(terminate_on_success)
        if not isinstance(pool_size, int) or pool_size < 1:
            raise ValueError(f"Expected pool_size to be an int >= 1, got {pool_size!r}")
        self.pool_size = pool_size
        super().__init__(num_envs, limits, dt, **kwargs)
        n = limits.n
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (2 * n + 6,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self._mid = ((self._q_min64 + self._q_max64) / 2).to(self.dtype)
        self._half = ((self._q_max64 - self._q_min64) / 2).to(self.dtype)
        self._dq_scale = self._dq_max64.to(self.dtype)
        self.ee = torch.zeros(num_envs, 3, dtype=self.dtype, device=self.device)
        self._ee_stepped = self.ee
        self._build_pools()

    def _build_pools(self) -> None:
        """Draw the pools of start states and targets, with their end-effector positions."""
        n, size = self.joint_limits.n, self.pool_size
        q, dq, _ = super()._sample(size)
        mid = (self._q_min64 + self._q_max64) / 2
        # Viable states moved toward the middle and slowed down stay viable: the distance
        # to each limit grows and the braking distance shrinks.
        q = (mid + self.init_fraction * (q.double() - mid)).to(self.dtype)
        dq = (self.init_speed * dq.double()).to(self.dtype)
        half = (self._q_max64 - self._q_min64) / 2 * self.target_fraction
        q_t = mid + half * (2.0 * self._uniform((size, n)) - 1.0)
        self._pool_q, self._pool_dq = q, dq
        self._pool_ee = self.chain.position(q).to(self.dtype)
        self._pool_target = self.chain.position(q_t).to(self.dtype)

    def _sample(self, rows: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Start states and targets for every env, drawn from the pools (no FK per step)."""
        size, m = self.pool_size, self.num_envs if rows is None else rows
        i = torch.randint(size, (m,), generator=self._gen, device=self.device)
        k = torch.randint(size, (m,), generator=self._gen, device=self.device)
        self._ee_sampled = self._pool_ee[i]
        return self._pool_q[i], self._pool_dq[i], self._pool_target[k]

    def _obs(self) -> torch.Tensor:
        # Fresh episodes start at a pooled state whose FK is known; the others are where
        # the step's reward left them (not read from `steps`, which rsl_rl may rewrite).
        fresh = self.fresh[:, None]
        self.ee = torch.where(fresh, self._ee_sampled, self._ee_stepped)
        q_n = (self.q - self._mid) / self._half
        return torch.cat([q_n, self.dq / self._dq_scale, self.ee, self.target - self.ee], dim=-1)

    def _reward(self, acc: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        ee = self.chain.position(self.q).to(self.dtype)
        self._ee_stepped = ee
        dist = torch.linalg.vector_norm(self.target - ee, dim=-1)
        success = dist < self.success_radius
        reward = -dist + self.success_bonus * success.to(self.dtype)
        return reward, {"distance": dist, "is_success": success}

    def _terminated(self, infos: dict[str, torch.Tensor]) -> torch.Tensor:
        if self.terminate_on_success:
            return infos["is_success"]
        return super()._terminated(infos)


def make_torch_panda_reach(num_envs: int, **kwargs: Any) -> TorchReachEnv:
    """`TorchReachEnv` of the Panda of PandaReach-v0 (limits, end effector, dt 0.05 s).

    ``kwargs`` go to `TorchReachEnv` (``max_episode_steps`` defaults to 100, 5 s).
    """
    from safe_joint_env.envs.robots import PANDA_JOINTS, PandaReachEnv, panda_limits

    env = PandaReachEnv()
    try:
        model: mujoco.MjModel = env.unwrapped.model
        site = model.site(env.unwrapped._ee_site).name
        chain = TorchChain.from_mujoco(
            model,
            list(PANDA_JOINTS),
            site,
            device=kwargs.get("device"),
            dtype=kwargs.get("dtype", torch.float32),
        )
    finally:
        env.close()
    kwargs.setdefault("max_episode_steps", 100)
    return TorchReachEnv(num_envs, chain, panda_limits(), 0.05, **kwargs)
