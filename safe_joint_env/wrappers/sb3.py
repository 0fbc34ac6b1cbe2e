"""`VecJointLimitShield`: the shield as a Stable-Baselines3 ``VecEnvWrapper``.

For SB3 users who build their envs with ``make_vec_env`` and stack ``VecNormalize``,
``VecMonitor`` and friends: one batched `Projector` call per vector step projects every
sub-env's action, as `VectorJointLimitShield` does for Gymnasium vector envs (the same
settings, `ShieldConfig`, and the same joint contract found on the sub-envs). Needs
``stable_baselines3`` (the ``train`` extra).

Example:
    >>> import numpy as np
    >>> from stable_baselines3.common.env_util import make_vec_env
    >>> venv = VecJointLimitShield(make_vec_env("SafeJoint/PlanarReach-v0", n_envs=2), w_max=0.5)
    >>> _ = venv.reset()
    >>> _, _, _, (info, _) = venv.step(np.ones((2, 3), dtype=np.float32))
    >>> bool(info.get("shield_correction") >= 0), "shield_lower" in info  # lean info
    (True, False)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.errors import require_extra

require_extra("VecJointLimitShield (safe_joint_env.wrappers.sb3)", "train")

from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper  # noqa: E402

from safe_joint_env.bounds import DisturbanceBound, Method  # noqa: E402
from safe_joint_env.limits import JointLimits  # noqa: E402
from safe_joint_env.wrappers._action_map import check_real  # noqa: E402
from safe_joint_env.wrappers.keys import REWARD_TASK  # noqa: E402
from safe_joint_env.wrappers.settings import (  # noqa: E402
    InfoMode,
    InvalidActionMode,
    Projection,
    ShieldConfig,
    config_from,
)
from safe_joint_env.wrappers.vector import (  # noqa: E402
    bind_batch_shield,
    check_state_shape,
    make_vector_reader,
    project_batch,
)

__all__ = ["VecJointLimitShield"]

_LEAN = (
    "shield_intervened",
    "shield_correction",
    "shield_viable",
    "shield_recovery",
    "shield_invalid_action",
)


class VecJointLimitShield(VecEnvWrapper):
    """Project every sub-env's action into its safe box (an SB3 ``VecEnvWrapper``).

    The sub-envs must take joint accelerations and carry the joint contract
    (``joint_limits``, ``dt``, ``joint_state()``), as for `JointLimitShield`; their
    actions map linearly onto ``[-ddq_max, ddq_max]`` (envs whose actions map through
    their state, this project's velocity and PD modes, are refused: use per-env
    `JointLimitShield` wrappers inside ``make_vec_env``'s ``wrapper_class``). With
    SB3's ``DummyVecEnv`` the state is read from the sub-envs' simulators directly;
    with ``SubprocVecEnv`` through ``env_method("joint_state")``.

    Each step writes flat keys into every sub-env's ``info``: ``shield_action_applied``
    (n,), ``shield_intervened``, ``shield_correction``, ``shield_viable``,
    ``shield_recovery``, ``shield_invalid_action``, ``shield_penalty``, ``reward_task``;
    with ``info="full"`` also ``shield_acc_proposed``, ``shield_acc_applied``,
    ``shield_lower``, ``shield_upper``, ``shield_active_lower``, ``shield_active_upper``.
    The reward is the env's less ``intervention_penalty * shield_correction**2``
    (``reward_task`` is the env's as the ``VecEnv`` reports it: float32 in SB3's
    ``DummyVecEnv``). SB3 resets a finished sub-env inside the step, so each action is
    projected from the state it is applied to.

    Args:
        venv: An SB3 ``VecEnv`` whose Box action commands joint accelerations.
        config: The settings (`ShieldConfig`), instead of the keywords below.
        limits: Joint limits (tighter than the sub-envs', never looser); theirs when None.
        dt: Control period, s; the sub-envs' when None.
        w_max: As for `JointLimitShield`.
        method: As for `JointLimitShield`.
        projection: As for `JointLimitShield`.
        intervention_penalty: As for `JointLimitShield`.
        on_invalid_action: As for `JointLimitShield`.
        bound: As for `JointLimitShield`.
        info: ``"full"`` or ``"lean"``; None: lean (SB3 copies every info each step),
            or the config's.
        actions_are_accelerations: As for `JointLimitShield`.
        dq_max: As for `JointLimitShield`.
        ddq_max: As for `JointLimitShield`.
        state_fn: ``state_fn(venv) -> (q, dq)``, each (num_envs, n).

    Raises:
        TypeError: not a Box action space or not an SB3 ``VecEnv``.
        ValueError: as for `VectorJointLimitShield`.
    """

    def __init__(
        self,
        venv: VecEnv,
        config: ShieldConfig | None = None,
        *,
        limits: JointLimits | None = None,
        dt: float | None = None,
        w_max: ArrayLike = 0.0,
        method: Method = "viability",
        projection: Projection = "clip",
        intervention_penalty: float = 0.0,
        on_invalid_action: InvalidActionMode = "raise",
        bound: DisturbanceBound = "paper",
        info: InfoMode | None = None,
        actions_are_accelerations: bool = False,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
        state_fn: Any = None,
    ) -> None:
        if not isinstance(venv, VecEnv):
            raise TypeError(
                f"VecJointLimitShield wraps an SB3 VecEnv, got {type(venv).__name__} "
                "(a Gymnasium vector env takes VectorJointLimitShield)"
            )
        if not isinstance(venv.action_space, gym.spaces.Box):
            raise TypeError(
                f"VecJointLimitShield needs a Box action space, got {type(venv.action_space).__name__}"
            )
        if state_fn is not None and not callable(state_fn):
            raise TypeError(
                f"Expected state_fn to be callable state_fn(venv) -> (q, dq), got {state_fn!r}"
            )
        cfg = config_from(
            config, "VecJointLimitShield", w_max=w_max, method=method, projection=projection,
            bound=bound, on_invalid_action=on_invalid_action,
            intervention_penalty=intervention_penalty, **({} if info is None else {"info": info}),
        )  # fmt: skip
        if config is None and info is None:
            cfg = cfg.replace(info="lean")
        super().__init__(venv)
        self.config: ShieldConfig = cfg
        lim, self.dt, self.bounds, self._map, self._projector = bind_batch_shield(
            venv, cfg, venv.action_space, limits=limits, dt=dt, dq_max=dq_max, ddq_max=ddq_max,
            state_fn=state_fn, opt_in=bool(actions_are_accelerations), maps=(None, None),
            who="VecJointLimitShield",
        )  # fmt: skip
        self.joint_limits = lim
        n = lim.n
        self._read = make_vector_reader(venv, n, state_fn, lim)
        self._shape = (self.num_envs, n)
        self._lean = cfg.info == "lean"
        self._k = cfg.intervention_penalty
        self._last: Any = None

    def reset(self) -> Any:
        """Reset every sub-env (SB3's ``VecEnv.reset``)."""
        obs = self.venv.reset()
        check_state_shape(self._read, self._shape, "VecJointLimitShield")
        return obs

    def step_async(self, actions: NDArray[Any]) -> None:
        """Project ``actions`` (num_envs, n) into the boxes and send them to the sub-envs."""
        a = actions
        if not (type(a) is np.ndarray and a.dtype == np.float64 and a.shape == self._shape):
            a = np.asarray(check_real(actions, "VecJointLimitShield", "actions"), dtype=np.float64)
            if a.shape != self._shape:
                raise ValueError(f"Expected actions of shape {self._shape}, got {a.shape}")
        r, applied = project_batch(self._projector, self._map, self._read, np.ascontiguousarray(a))
        self._last = r
        self.venv.step_async(applied)

    def step_wait(self) -> Any:
        """Step the sub-envs; add the shield's keys to each info and its penalty to the reward."""
        obs, rewards, dones, infos = self.venv.step_wait()
        r = self._last
        corr = r.correction
        task = np.asarray(rewards, dtype=np.float64)
        penalty = self._k * corr * corr if self._k else np.zeros(self.num_envs)
        cols = (r.intervened.tolist(), corr.tolist(), r.viable.tolist(), r.recovery.tolist(),
                r.invalid.tolist())  # fmt: skip
        pen, tk, act = penalty.tolist(), task.tolist(), r.action
        for i, info in enumerate(infos):
            for key, col in zip(_LEAN, cols, strict=True):
                info[key] = col[i]
            info["shield_action_applied"] = act[i]
            info["shield_penalty"] = pen[i]
            info[REWARD_TASK] = tk[i]
            if not self._lean:
                info["shield_acc_proposed"] = r.proposed[i]
                info["shield_acc_applied"] = r.applied[i]
                info["shield_lower"] = r.lower[i]
                info["shield_upper"] = r.upper[i]
                info["shield_active_lower"] = r.active_lower[i]
                info["shield_active_upper"] = r.active_upper[i]
        out = (task - penalty).astype(np.asarray(rewards).dtype, copy=False)
        return obs, out, dones, infos
