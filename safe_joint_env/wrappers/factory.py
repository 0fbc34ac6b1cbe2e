"""One call for the usual stack, and the supported way to use it with SB3's ``make_vec_env``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from numpy.typing import ArrayLike

from safe_joint_env.wrappers.disturbance import AccelerationDisturbance
from safe_joint_env.wrappers.monitor import JointLimitMonitor
from safe_joint_env.wrappers.shield import JointLimitShield

__all__ = ["make_shielded_env"]


def make_shielded_env(
    env_id: str | gym.Env,
    *,
    w_max: ArrayLike = 0.0,
    shield: bool = True,
    disturbance: str = "none",
    disturbance_w_max: ArrayLike | None = None,
    shield_kwargs: dict[str, Any] | None = None,
    monitor: bool = True,
    **env_kwargs: Any,
) -> gym.Env:
    """``JointLimitMonitor(JointLimitShield(AccelerationDisturbance(env)))`` in one call.

    Args:
        env_id: A registered id (``gym.make(env_id, **env_kwargs)``) or an env to wrap
            (so it also works as SB3's ``wrapper_class``).
        w_max: The shield's disturbance bound, rad/s^2 (0: nominal shield).
        shield: False leaves the shield out (the unshielded baseline).
        disturbance: A kind of `AccelerationDisturbance` (``"none"``: no wrapper).
        disturbance_w_max: Its bound, rad/s^2; ``w_max`` when None.
        shield_kwargs: More `JointLimitShield` arguments (``info="lean"`` ...).
        monitor: False leaves the `JointLimitMonitor` out.
        **env_kwargs: Passed to ``gym.make``.

    With SB3, pass this function as ``make_vec_env``'s env: SB3 then puts its ``Monitor``
    outside the whole stack, so ``monitor_kwargs=dict(info_keywords=EPISODE_KEYS)`` sees
    the episode keys (with ``wrapper_class`` SB3's Monitor sits inside and raises
    ``KeyError``). See ``docs/shield.md``.
    """
    if isinstance(env_id, gym.Env):
        if env_kwargs:
            raise ValueError(
                f"make_shielded_env: env kwargs {sorted(env_kwargs)} need an env id, got an env"
            )
        env = env_id
    else:
        env = gym.make(env_id, **env_kwargs)
    if disturbance != "none":
        bound = w_max if disturbance_w_max is None else disturbance_w_max
        env = AccelerationDisturbance(env, bound, disturbance)  # type: ignore[arg-type]
    if shield:
        env = JointLimitShield(env, w_max=w_max, **(shield_kwargs or {}))
    if monitor:
        env = JointLimitMonitor(env)
    return env
