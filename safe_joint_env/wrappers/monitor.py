"""Count joint-limit violations in continuous time."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._common import StateFn, resolve_joint_access

__all__ = ["EPISODE_KEYS", "VIOLATION_KINDS", "JointLimitMonitor"]

VIOLATION_KINDS: tuple[str, ...] = ("position", "velocity", "acceleration")
#: Keys added to the last step's ``info`` of each episode (for ``Monitor(info_keywords=...)``).
EPISODE_KEYS: tuple[str, ...] = (
    "episode_steps",
    "episode_violation_steps",
    "episode_violations_position",
    "episode_violations_velocity",
    "episode_violations_acceleration",
    "episode_max_position_excess",
    "episode_max_velocity_excess",
    "episode_max_acceleration_excess",
    "episode_shield_interventions",
    "episode_cost",
)


class JointLimitMonitor(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Measure position, velocity and acceleration limit violations of every step.

    Uses the per-step extremes the env reports in ``info`` (``joint_q_min``,
    ``joint_q_max``, ``joint_dq_abs_max``: this project's envs), so a limit crossed
    between control steps is counted. For envs that don't report them it falls back
    to the step-end state (with a one-time warning). The acceleration checked is the
    command: ``info["acc_command"]`` minus ``info["disturbance_w"]`` when present, or
    ``info["shield_acc_applied"]``.

    Put it outermost: ``JointLimitMonitor(JointLimitShield(AccelerationDisturbance(env, ...)))``.

    Per step, ``info`` gets ``cost`` (1.0 if any limit is exceeded by more than
    ``tol``, else 0.0: the Safety-Gymnasium convention) and per-joint excesses
    ``violation_position``, ``violation_velocity``, ``violation_acceleration``
    (rad, rad/s, rad/s^2; 0 when inside). At the episode's last step it gets the
    flat scalars of :data:`EPISODE_KEYS`: steps, steps with any violation, steps
    per kind, largest excess per kind, shield interventions, and the summed cost.

    Attributes:
        totals: Running counts across episodes: ``steps``, ``violation_steps``,
            ``episodes``, ``episodes_with_violation`` and ``position``/``velocity``/
            ``acceleration`` (violating steps per kind).
        max_excess: Largest excess per kind across episodes.

    Args:
        env: The env to monitor.
        limits: Joint limits; found like the shield's when None.
        tol: Excess counted as a violation (float rounding is ignored), same units.
        state_fn: ``state_fn(env) -> (q, dq)`` for the fallback, if needed.
    """

    def __init__(
        self,
        env: gym.Env,
        limits: JointLimits | None = None,
        *,
        tol: float = 1e-9,
        state_fn: StateFn | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, limits=limits, tol=tol, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max
        )
        gym.Wrapper.__init__(self, env)
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"Expected tol >= 0, got {tol}")
        access = resolve_joint_access(
            env, limits=limits, dt=None, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max,
            who="JointLimitMonitor", require_dt=False,
        )  # fmt: skip
        self.joint_limits = access.limits
        self._read_state = access.state
        self.tol = float(tol)
        self._warned = False
        self.totals: dict[str, int] = dict.fromkeys(
            ("steps", "violation_steps", "episodes", "episodes_with_violation", *VIOLATION_KINDS), 0
        )
        self.max_excess: dict[str, float] = dict.fromkeys(VIOLATION_KINDS, 0.0)
        self._episode = self._new_episode()

    @staticmethod
    def _new_episode() -> dict[str, float]:
        ep: dict[str, float] = dict.fromkeys(EPISODE_KEYS, 0)
        for k in VIOLATION_KINDS:
            ep[f"episode_max_{k}_excess"] = 0.0
        ep["episode_cost"] = 0.0
        return ep

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the episode counters."""
        self._episode = self._new_episode()
        return self.env.reset(**kwargs)

    def excess(self, info: dict[str, Any]) -> dict[str, NDArray[np.float64]]:
        """Per-joint excess of each kind for a step's ``info`` (>= 0)."""
        lim = self.joint_limits
        if "joint_q_max" in info:
            q_lo = np.asarray(info["joint_q_min"], dtype=np.float64)
            q_hi = np.asarray(info["joint_q_max"], dtype=np.float64)
            v = np.asarray(info["joint_dq_abs_max"], dtype=np.float64)
        else:
            if not self._warned:
                warnings.warn(
                    "JointLimitMonitor: the env reports no per-step extremes (info['joint_q_max'] ...);"
                    " counting violations at step ends only: crossings between steps are missed",
                    stacklevel=3,
                )
                self._warned = True
            q, dq = (np.asarray(x, dtype=np.float64) for x in self._read_state())
            q_lo = q_hi = q
            v = np.abs(dq)
        if "acc_command" in info:
            acc = np.asarray(info["acc_command"], dtype=np.float64) - np.asarray(
                info.get("disturbance_w", 0.0), dtype=np.float64
            )
        elif "shield_acc_applied" in info:
            acc = np.asarray(info["shield_acc_applied"], dtype=np.float64)
        else:
            acc = np.zeros(lim.n)
        zero = 0.0
        return {
            "position": np.maximum(np.maximum(q_hi - lim.q_max, lim.q_min - q_lo), zero),
            "velocity": np.maximum(v - lim.dq_max, zero),
            "acceleration": np.maximum(np.abs(acc) - lim.ddq_max, zero),
        }

    def step(self, action: ArrayLike) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step and account the step's violations."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        ex = self.excess(info)
        ep, tot = self._episode, self.totals
        any_v = False
        for kind in VIOLATION_KINDS:
            e = np.nan_to_num(ex[kind], nan=np.inf)  # a NaN state is not a safe state
            info[f"violation_{kind}"] = e
            m = float(e.max())
            if not m <= self.tol:
                any_v = True
                ep[f"episode_violations_{kind}"] += 1
                tot[kind] += 1
            ep[f"episode_max_{kind}_excess"] = max(ep[f"episode_max_{kind}_excess"], m)
            self.max_excess[kind] = max(self.max_excess[kind], m)
        info["cost"] = 1.0 if any_v else 0.0
        ep["episode_steps"] += 1
        ep["episode_cost"] += info["cost"]
        ep["episode_violation_steps"] += int(any_v)
        ep["episode_shield_interventions"] += int(bool(info.get("shield_intervened", False)))
        tot["steps"] += 1
        tot["violation_steps"] += int(any_v)
        if terminated or truncated:
            tot["episodes"] += 1
            tot["episodes_with_violation"] += int(ep["episode_violation_steps"] > 0)
            info.update(ep)
        return obs, reward, terminated, truncated, info
