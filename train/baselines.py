"""Reward-side safety baselines: a fixed violation penalty and a Lagrangian (dual-ascent) weight.

Unshielded agents are usually made "safe" by shaping the reward. Two standard forms:

* ``penalty``: ``reward - weight * cost`` with a fixed weight, as the joint-limit penalty
  terms of Isaac Lab's manager-based tasks (``joint_pos_limits``, ``joint_vel_limits``:
  the summed amounts by which joints exceed their limits, times a negative weight).
* ``lagrangian``: the same wrapper whose weight ``lambda`` is adapted by dual ascent on
  the mean episode cost ``J_c`` against a budget ``d``, as OmniSafe's PPOLag: the loss
  ``-lambda (J_c - d)`` is minimised by Adam (OmniSafe's defaults: ``lambda_init = 0.001``,
  ``lambda_lr = 0.035``, budget 25 per 1000-step episode) and ``lambda`` is clipped to
  ``[0, upper_bound]`` after each update. OmniSafe combines the advantages as
  ``(A_r - lambda A_c) / (1 + lambda)``; with ``normalize=True`` the wrapper's reward is
  ``(r - lambda c) / (1 + lambda)``, the same combination at the reward level.

Use (the wrapper goes outside [`JointLimitMonitor`][safe_joint_env.wrappers.monitor.JointLimitMonitor], whose
``info["cost"]`` and per-joint excesses it reads)::

    env = CostPenalty(JointLimitMonitor(gym.make("SafeJoint/PlanarReach-v0")), weight=1.0)
    model = PPO("MlpPolicy", DummyVecEnv([lambda: Monitor(env)]))
    model.learn(100_000, callback=LagrangianCallback(cost_limit=1.0))  # lagrangian only
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike
from stable_baselines3.common.callbacks import BaseCallback

from safe_joint_env.wrappers._contract import GoalEnvForwarding

__all__ = [
    "BASELINES",
    "COST_KINDS",
    "CostPenalty",
    "LagrangianCallback",
    "baseline_callback",
    "baseline_env_kwargs",
    "step_cost",
    "wrap_baseline",
]

#: The reward-side and physical baselines, as names for ``--shield``.
BASELINES: tuple[str, ...] = ("endstops", "penalty", "lagrangian")
CostKind = Literal["indicator", "excess"]
COST_KINDS: tuple[str, ...] = ("indicator", "excess")
#: Key of the wrapper's summed episode cost in the last step's ``info`` of each episode.
EPISODE_COST_KEY = "episode_penalty_cost"


def step_cost(info: Mapping[str, Any], kind: CostKind, ddq_max: ArrayLike | None = None) -> float:
    """The cost of one step from the monitor's ``info``.

    Args:
        info: A step's ``info`` after [`JointLimitMonitor`][safe_joint_env.wrappers.monitor.JointLimitMonitor].
        kind: ``"indicator"``: ``info["cost"]`` (1 if any limit was exceeded, the
            Safety-Gymnasium convention); ``"excess"``: the summed excesses, Isaac Lab
            style: ``sum(violation_position)`` (rad) ``+ sum(violation_velocity)`` (rad/s)
            ``+ sum(violation_acceleration / ddq_max)``, plus, with end stops,
            ``sum(endstop_impact_speed)`` (rad/s) and the number of saturated joints.
        ddq_max: Acceleration limits (rad/s^2) for the acceleration term; omitted if None.

    Raises:
        KeyError: the monitor's keys are missing (the wrapper is not outside a monitor).
    """
    if kind == "indicator":
        return float(info["cost"])
    total = float(np.sum(info["violation_position"])) + float(np.sum(info["violation_velocity"]))
    if ddq_max is not None:
        acc = np.asarray(info["violation_acceleration"], dtype=np.float64)
        total += float(np.sum(acc / np.asarray(ddq_max, dtype=np.float64)))
    if "endstop_impact_speed" in info:
        total += float(np.sum(info["endstop_impact_speed"]))
    if "velocity_saturated" in info:
        total += float(np.count_nonzero(info["velocity_saturated"]))
    return total


class CostPenalty(gym.Wrapper, gym.utils.RecordConstructorArgs, GoalEnvForwarding):
    """Subtract ``weight * cost`` from the reward (the ``penalty`` and ``lagrangian`` baselines).

    The agent's action is passed on unchanged: this is no shield. ``info`` gets
    ``reward_task`` (the reward before the penalty, unless an inner wrapper set it),
    ``penalty_cost`` (this step's cost), ``penalty_weight`` and ``penalty`` (subtracted);
    at an episode's last step ``episode_penalty_cost`` (the summed cost).

    Args:
        env: An env wrapped in [`JointLimitMonitor`][safe_joint_env.wrappers.monitor.JointLimitMonitor].
        weight: Penalty weight (>= 0); the Lagrangian callback sets it.
        cost: ``"indicator"`` or ``"excess"`` (see `step_cost`).
        normalize: Divide the penalised reward by ``1 + weight`` (OmniSafe's combination).

    Raises:
        ValueError: a negative or non-finite weight, or an unknown cost kind.
    """

    def __init__(
        self,
        env: gym.Env,
        weight: float = 1.0,
        *,
        cost: CostKind = "excess",
        normalize: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, weight=weight, cost=cost, normalize=normalize
        )
        gym.Wrapper.__init__(self, env)
        if cost not in COST_KINDS:
            raise ValueError(f"Expected cost to be one of {COST_KINDS}, got {cost!r}")
        self.cost_kind: CostKind = cost
        self.normalize = bool(normalize)
        self.weight = 0.0
        self.set_penalty_weight(weight)
        limits = getattr(env.unwrapped, "joint_limits", None)
        self._ddq_max = None if limits is None else limits.ddq_max
        self._episode_cost = 0.0

    def set_penalty_weight(self, weight: float) -> None:
        """Set the weight (>= 0, finite); called by `LagrangianCallback`."""
        w = float(weight)
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"Expected the penalty weight to be finite and >= 0, got {weight}")
        self.weight = w

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the episode cost."""
        self._episode_cost = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step and penalise the step's cost."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        c = step_cost(info, self.cost_kind, self._ddq_max)
        penalty = self.weight * c
        info.setdefault("reward_task", reward)
        info["penalty_cost"] = c
        info["penalty_weight"] = self.weight
        info["penalty"] = penalty
        self._episode_cost += c
        if terminated or truncated:
            info[EPISODE_COST_KEY] = self._episode_cost
        shaped = float(reward) - penalty
        if self.normalize:
            shaped /= 1.0 + self.weight
        return obs, shaped, terminated, truncated, info


class LagrangianCallback(BaseCallback):
    """Dual ascent on the penalty weight from the finished episodes' costs (PPO-Lagrangian).

    After each rollout in which episodes finished, with ``J_c`` their mean
    ``episode_penalty_cost``: one optimiser step on ``-lambda (J_c - cost_limit)``, then
    ``lambda`` clipped to ``[0, upper_bound]``, and every env's
    `CostPenalty` weight set to ``lambda`` (through ``env_method``). Logs
    ``lagrangian/lambda`` and ``lagrangian/episode_cost``.

    Args:
        cost_limit: Budget ``d`` on the episode cost (same units as the wrapper's cost).
        lambda_init: Initial ``lambda`` (OmniSafe: 0.001; at least 1e-5 as there).
        lambda_lr: Learning rate of the multiplier (OmniSafe: 0.035).
        optimizer: ``"adam"`` (OmniSafe's default) or ``"sgd"`` (plain projected
            gradient ascent ``lambda += lr (J_c - d)``).
        upper_bound: Largest ``lambda``, or None.
    """

    def __init__(
        self,
        cost_limit: float = 1.0,
        lambda_init: float = 0.001,
        lambda_lr: float = 0.035,
        optimizer: Literal["adam", "sgd"] = "adam",
        upper_bound: float | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        import torch

        for name, v in (
            ("cost_limit", cost_limit),
            ("lambda_init", lambda_init),
            ("lambda_lr", lambda_lr),
        ):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"Expected {name} to be finite and >= 0, got {v}")
        if optimizer not in ("adam", "sgd"):
            raise ValueError(f"Expected optimizer to be 'adam' or 'sgd', got {optimizer!r}")
        if upper_bound is not None and not upper_bound > 0:
            raise ValueError(f"Expected upper_bound > 0 or None, got {upper_bound}")
        self.cost_limit = float(cost_limit)
        self.upper_bound = upper_bound
        self._lambda = torch.nn.Parameter(torch.tensor(max(float(lambda_init), 1e-5)))
        opt = torch.optim.Adam if optimizer == "adam" else torch.optim.SGD
        self._opt = opt([self._lambda], lr=float(lambda_lr))
        self._costs: list[float] = []
        self.history: list[tuple[int, float, float]] = []  # (timesteps, J_c, lambda after)

    @property
    def lagrange_multiplier(self) -> float:
        """The current ``lambda``."""
        return float(self._lambda.detach())

    def _on_training_start(self) -> None:
        self._push()

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if EPISODE_COST_KEY in info:
                self._costs.append(float(info[EPISODE_COST_KEY]))
        return True

    def _on_rollout_end(self) -> None:
        if not self._costs:
            return
        jc = float(np.mean(self._costs))
        self._costs.clear()
        self.update(jc)
        self.logger.record("lagrangian/lambda", self.lagrange_multiplier)
        self.logger.record("lagrangian/episode_cost", jc)

    def update(self, mean_episode_cost: float) -> float:
        """One dual step for the mean episode cost; returns the new ``lambda``."""
        self._opt.zero_grad()
        loss = -self._lambda * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self._opt.step()
        self._lambda.data.clamp_(0.0, self.upper_bound)
        self.history.append(
            (int(self.num_timesteps), float(mean_episode_cost), self.lagrange_multiplier)
        )
        self._push()
        return self.lagrange_multiplier

    def _push(self) -> None:
        if getattr(self, "model", None) is not None:
            self.training_env.env_method("set_penalty_weight", self.lagrange_multiplier)


def baseline_env_kwargs(baseline: str) -> dict[str, Any]:
    """Keyword arguments for ``gym.make`` that a baseline needs (``endstops=True`` for ``endstops``)."""
    _check(baseline)
    return {"endstops": True} if baseline == "endstops" else {}


def wrap_baseline(env: gym.Env, baseline: str, *, weight: float | None = None) -> gym.Env:
    """Add the reward-side wrapper of ``baseline`` around a monitored env (identity for ``endstops``).

    ``penalty``: `CostPenalty` with the summed-excess cost and ``weight`` (default
    1.0). ``lagrangian``: `CostPenalty` with the indicator cost (violating steps,
    as OmniSafe's episode cost), ``normalize=True`` and the initial weight 0.001 (the
    callback of `baseline_callback` adapts it).
    """
    _check(baseline)
    if baseline == "penalty":
        return CostPenalty(env, 1.0 if weight is None else weight, cost="excess")
    if baseline == "lagrangian":
        return CostPenalty(
            env, 0.001 if weight is None else weight, cost="indicator", normalize=True
        )
    return env


def baseline_callback(baseline: str, **kwargs: Any) -> BaseCallback | None:
    """The training callback of ``baseline``: a `LagrangianCallback` or None."""
    _check(baseline)
    return LagrangianCallback(**kwargs) if baseline == "lagrangian" else None


def _check(baseline: str) -> None:
    if baseline not in BASELINES:
        raise ValueError(f"Expected baseline to be one of {BASELINES}, got {baseline!r}")
