"""SAC whose critic is evaluated at the action the shield applies (``shield_box_critic``).

With a clip shield every proposal past a side of the box causes the same transition as
that side: the shield applies ``clip(a, lower, upper)``. SB3's critic is trained on the
proposals, so it has to learn from data that ``Q(s, a)`` is flat past the box, and where
it does not, the actor follows a gradient that points out of the box. That is what the
weak seed of SAC PlanarReach showed (docs/tasks.md, "A weak seed"): a joint pressed into
its limit for most of an episode while the critic rated the proposal above the applied
action.

``shield_box_critic: true`` (a hyperparameter of the SAC entries) makes that flatness
exact, for the replayed actions, the target's next actions and the actor's loss alike:

- `BoxObservation` appends the box of applied actions at the current state to the
  observation, ``[lower, upper]`` per joint in the policy's ``[-1, 1]`` action units;
- `BoxCritic` evaluates its Q-networks at ``clip(a, lower, upper)`` read from the
  observation, with the gradient of the clipped input passed to ``a`` unchanged
  (straight through): the actor is moved by the critic's slope at the applied action.

Without a shield (the unshielded settings) the box is the whole action space, so the
critic is SB3's: the same change for every setting, a no-op where nothing is projected.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.sac.policies import SACPolicy

__all__ = ["BoxCritic", "BoxCriticPolicy", "BoxCriticSAC", "BoxObservation", "applied_action"]


def _shield_of(env: gym.Env) -> Any:
    """The outermost `JointLimitShield` in ``env``'s wrapper stack, or None."""
    from safe_joint_env import JointLimitShield
    from safe_joint_env.wrappers._contract import stack

    return next((e for e in stack(env) if isinstance(e, JointLimitShield)), None)


class BoxObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Append the box of actions the shield applies at the current state to the observation.

    The observation becomes ``concat(obs, lower, upper)``, shape ``(d + 2 m,)`` for an
    observation of shape ``(d,)`` and ``m`` action entries. ``lower``/``upper`` are the
    shield's applied actions for the lowest and highest action of the space (with the
    clip projection every applied action lies between them), rescaled as SB3 rescales
    actions, ``2 (a - low) / (high - low) - 1``. In a state outside the kernel both are
    the shield's recovery action. Without a `JointLimitShield` in the wrapper chain (the
    unshielded settings) the box is ``[-1, 1]``; the vectorised shields are not looked for.
    With a custom action map (PandaReach's velocity targets) the applied action may lie
    past the action space: the ends are clipped into it, and the clip of the applied
    action into the space lies between them (the maps are monotone).

    Args:
        env: An env with a flat ``Box`` observation and a bounded ``Box`` action space,
            usually with a `JointLimitShield` (``projection="clip"``) inside.

    Raises:
        TypeError: a non-``Box`` observation or action space.
        ValueError: an unbounded action space, or a shield whose projection is not clip.

    Example:
        >>> import gymnasium as gym
        >>> import safe_joint_env.envs
        >>> from safe_joint_env import JointLimitShield
        >>> base = gym.make("SafeJoint/PlanarReach-v0")
        >>> env = BoxObservation(JointLimitShield(base))
        >>> obs, _ = env.reset(seed=0)
        >>> obs.shape, base.observation_space.shape
        ((21,), (15,))
        >>> bool((obs[-6:-3] <= obs[-3:]).all())
        True
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise TypeError(
                "BoxObservation: expected a flat Box observation space, got "
                f"{obs_space} (shield_box_critic needs observation='normalized' or 'raw')"
            )
        if not isinstance(act_space, spaces.Box):
            raise TypeError(f"BoxObservation: expected a Box action space, got {act_space}")
        low = np.asarray(act_space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(act_space.high, dtype=np.float64).reshape(-1)
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
            raise ValueError(f"BoxObservation: expected a bounded action space, got {act_space}")
        super().__init__(env)
        self._shield = _shield_of(env)
        if self._shield is not None and self._shield.config.projection != "clip":
            raise ValueError(
                "BoxObservation: the applied actions form a box with projection='clip' only, "
                f"got projection={self._shield.config.projection!r}"
            )
        self._low, self._span = low, high - low
        # the space's lowest and highest action, as the shield takes them
        self._ends = (low.reshape(act_space.shape), high.reshape(act_space.shape))
        m = low.size
        dtype = obs_space.dtype
        self.observation_space = spaces.Box(
            np.concatenate((obs_space.low.reshape(-1), -np.ones(2 * m))).astype(dtype),
            np.concatenate((obs_space.high.reshape(-1), np.ones(2 * m))).astype(dtype),
            dtype=dtype,
        )
        self._full = np.concatenate((-np.ones(m), np.ones(m)))

    def box(self) -> np.ndarray:
        """``[lower, upper]`` of the current state in ``[-1, 1]`` units, shape ``(2 m,)``."""
        if self._shield is None:
            return self._full.copy()
        applied = [self._shield.action(end).reshape(-1) for end in self._ends]
        lo, hi = (np.clip(2.0 * (a - self._low) / self._span - 1.0, -1.0, 1.0) for a in applied)
        return np.concatenate((lo, hi))

    def observation(self, observation: Any) -> np.ndarray:
        """``observation`` with the current box appended."""
        obs = np.asarray(observation).reshape(-1)
        return np.concatenate((obs, self.box())).astype(self.observation_space.dtype)


def applied_action(obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """``clip(actions, lower, upper)`` with ``lower, upper`` the observation's last entries.

    The value is the clipped action; the gradient with respect to ``actions`` is the
    gradient with respect to the clipped one (straight through).

    Args:
        obs: ``(batch, d + 2 m)``, a `BoxObservation` observation.
        actions: ``(batch, m)``, in ``[-1, 1]``.
    """
    m = actions.shape[-1]
    lo = obs[..., -2 * m : -m].to(actions.dtype)
    hi = obs[..., -m:].to(actions.dtype)
    clipped = th.minimum(th.maximum(actions, lo), hi).detach()
    return clipped + (actions - actions.detach())  # exactly the clip; d/da = 1


class BoxCritic(ContinuousCritic):
    """SB3's ``ContinuousCritic`` evaluated at `applied_action`."""

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """The Q-values at the applied action."""
        return super().forward(obs, applied_action(obs, actions))

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The first Q-network at the applied action."""
        return super().q1_forward(obs, applied_action(obs, actions))


class BoxCriticPolicy(SACPolicy):
    """SB3's SAC ``MlpPolicy`` with `BoxCritic` critics (the critic and its target)."""

    def make_critic(self, features_extractor: Any = None) -> BoxCritic:
        """A `BoxCritic` with the policy's critic settings."""
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return BoxCritic(**kwargs).to(self.device)


class BoxCriticSAC(SAC):
    """SAC with `BoxCriticPolicy` as its ``MlpPolicy`` (a `BoxObservation` env)."""

    policy_aliases = {"MlpPolicy": BoxCriticPolicy}  # noqa: RUF012 (SB3's class attribute)
