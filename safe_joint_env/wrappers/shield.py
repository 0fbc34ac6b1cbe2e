"""The joint-limit shield: project the agent's acceleration into the safe box."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.bounds import (
    AccelerationBounds,
    Constraint,
    DisturbanceBound,
    Method,
    ShieldStep,
)
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._action_map import ActionMap, check_real, env_action_maps
from safe_joint_env.wrappers._budget import (
    disturbance_over_budget,
    find_disturbance_bound,
    measurement,
)
from safe_joint_env.wrappers._contract import (
    PassesContractThrough,
    StateFn,
    refuse_unknown_actions,
    resolve_joint_access,
)
from safe_joint_env.wrappers.keys import (
    ACC_COMMAND,
    ACC_ERROR_MAX,
    DISTURBANCE_OVER_BUDGET,
    DISTURBANCE_W,
    LEAN_KEYS,
    REWARD_TASK,
)
from safe_joint_env.wrappers.settings import (
    INFO_MODES,
    PROJECTIONS,
    InfoMode,
    InvalidActionMode,
    Projection,
    ShieldConfig,
    config_from,
)

__all__ = [
    "INFO_MODES",
    "LEAN_KEYS",
    "PROJECTIONS",
    "TORQUE_BOXES",
    "InfoMode",
    "JointLimitShield",
    "Projection",
    "ShieldConfig",
    "TorqueBox",
]

#: How ``tau_max`` limits the box: the certified constant ``ddq_max``, or per state.
TorqueBox = Literal["constant", "state"]
TORQUE_BOXES: tuple[str, ...] = ("constant", "state")

_F64 = np.dtype(np.float64)
_F32 = np.dtype(np.float32)


class JointLimitShield(gym.ActionWrapper, gym.utils.RecordConstructorArgs, PassesContractThrough):
    """Keep every joint inside its limits by projecting the commanded acceleration.

    A Gymnasium ``ActionWrapper``: `action` is the projection (usable on its
    own: ``safe = shield.action(a)`` for the env's current state). Each step reads the
    joint state, computes the box of safe accelerations
    ([`AccelerationBounds`][safe_joint_env.bounds.AccelerationBounds], Alg. 3 with the recovery box outside
    the kernel), maps the agent's action to a commanded acceleration, projects it into
    the box and passes the result on. The agent keeps the env's action space; its
    action array is never modified.

    The env must take joint accelerations: this project's envs,
    [`safe_joint_env.envs.AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl] (a torque-driven MuJoCo env behind
    inverse dynamics), or any env with the contract ``joint_limits``, ``dt`` and
    ``joint_state()`` on some level of its wrapper stack. A MuJoCo env without that
    contract (e.g. ``gym.make("Reacher-v5")``, whose actions are torques) is refused with
    a ``TypeError`` unless ``actions_are_accelerations=True``.

    Args:
        env: An env whose Box action commands joint accelerations.
        config: The settings (`ShieldConfig`: ``w_max``, ``method``, ``projection``,
            ``bound``, ``on_invalid_action``, ``intervention_penalty``, ``info``), instead
            of those keywords (given both, a keyword that differs from its default is a
            ``TypeError``). ``shield.config`` is the one in use.
        limits: Joint limits; the env's own ``joint_limits`` when None. Explicit limits
            may be tighter than the env's (a safety margin), never looser.
        dt: Control period, s; the env's ``dt`` when None (an explicit value must
            equal it when the env has one).
        w_max: Disturbance bound, rad/s^2 (scalar or per joint); 0 = nominal shield.
        method: ``"viability"`` (the paper) or ``"naive"`` (Eq. 2).
        projection: ``"clip"`` clips the commanded acceleration into [lower, upper];
            ``"scale"`` maps the whole action box affinely onto [lower, upper] (every
            action is safe, no dead zone).
        state_fn: ``state_fn(env) -> (q, dq)`` for envs the shield cannot read.
        dq_max: Velocity limits for a MuJoCo env without ``joint_limits`` (with
            ``actions_are_accelerations=True``).
        ddq_max: Acceleration limits, likewise.
        action_to_acc: Map from an action (agent units) to accelerations (rad/s^2);
            default: the action Box mapped linearly onto the env's [-ddq_max, ddq_max].
        acc_to_action: Its inverse (required with ``action_to_acc``). Both are checked:
            every applied action must be finite and map back to its acceleration within
            ``1e-9 ddq_max`` (``ValueError`` otherwise).
        intervention_penalty: ``k``: the reward is reduced by ``k * shield_correction**2``,
            the correction ``||applied / ddq_max - u||`` with ``u`` the proposal over
            ``ddq_max`` clipped to [-1, 1] (``info["shield_penalty"]``; the env's reward is
            ``info[REWARD_TASK]``).
        on_invalid_action: ``"raise"`` (``ValueError``) or ``"brake"`` (apply the box's
            strongest deceleration) for a non-finite action.
        bound: ``"paper"`` or ``"multistep"``: which ``max_disturbance`` caps ``w_max``.
        actions_are_accelerations: Opt-in for a MuJoCo env without the joint contract
            whose actions you know to be joint accelerations (the shield cannot check it).
        info: ``"full"`` (every key below) or ``"lean"``: only `LEAN_KEYS` (and
            ``disturbance_over_budget``), leaving out the per-step arrays of the box,
            proposal and active constraints that training does not read (the cheaper
            shield for training; the same applied actions).
        tau_max: Joint torque limits, N m (scalar or (n,)), of a MuJoCo env whose
            degrees of freedom are exactly the shield's joints: ``ddq_max`` is lowered
            to what [`certify_ddq_max`][safe_joint_env.envs.torque.certify_ddq_max]
            proves the torques can realise over the whole joint box, for accelerations
            up to ``ddq_max + w_max`` (``torque_certificate`` keeps the certificate;
            the action scale stays the env's). Or a `TorqueCertificate` computed before
            (for these joints, covering the limits and ``w_max``: `reuse_certificate`),
            which saves the search when making many envs. Needs the ``envs`` extra.
        torque_box: With ``tau_max``: ``"constant"`` (the certified ``ddq_max`` on
            every step) or ``"state"``: each step's box uses the accelerations the
            torques realise from the current state over the step
            (`TorqueCertificate.ddq_max_at`, up to the env's own ``ddq_max``; the
            certificate then also covers slower speeds, ``STATE_SPEED_LEVELS``), while
            braking is still planned with the certified ``ddq_max``
            (`Projector.step_widened`): more of the torque where the arm can use it,
            the same guarantee. ``w_max`` must then cover disturbances of commands up
            to the env's ``ddq_max`` (torque mode's Euler term grows with them).

    ``info`` keys added on every step (arrays have shape (n,)):
        ``shield_acc_proposed``, ``shield_acc_applied``, ``shield_lower``,
        ``shield_upper`` (rad/s^2); ``shield_action_applied`` (agent units);
        ``shield_active_lower``, ``shield_active_upper`` (int8
        [`Constraint`][safe_joint_env.bounds.Constraint] codes); scalars ``shield_intervened``
        (bool), ``shield_correction`` (``||applied / ddq_max - clip(proposed / ddq_max, -1, 1)||``),
        ``shield_viable`` (all joints in the kernel), ``shield_recovery`` (some joint
        was outside the kernel, so the recovery box was used), ``shield_invalid_action``
        (bool), ``shield_penalty`` (subtracted from the reward) and ``reward_task`` (the
        reward before it). ``disturbance_over_budget`` (bool) when the stack reports
        the step's realised disturbance (``disturbance_w`` of
        `AccelerationDisturbance`, ``acc_error_max`` of torque-driven envs):
        ``|disturbance_w| + acc_error_max + 2 |q_zoh_error| / dt^2 > w_max`` on some
        joint, i.e. the guarantee
        did not cover this step.

    Examples:
        >>> import gymnasium as gym
        >>> env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), w_max=1.0)
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(env.action_space.sample())
        >>> bool(info["shield_lower"][0] <= info["shield_acc_applied"][0] <= info["shield_upper"][0])
        True
        >>> safe = env.action(env.action_space.sample())  # the projection alone, no step
    """

    def __init__(
        self,
        env: gym.Env,
        config: ShieldConfig | None = None,
        *,
        limits: JointLimits | None = None,
        dt: float | None = None,
        w_max: ArrayLike = 0.0,
        method: Method = "viability",
        projection: Projection = "clip",
        state_fn: StateFn | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
        action_to_acc: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        acc_to_action: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        intervention_penalty: float = 0.0,
        on_invalid_action: InvalidActionMode = "raise",
        bound: DisturbanceBound = "paper",
        actions_are_accelerations: bool = False,
        info: InfoMode = "full",
        tau_max: ArrayLike | Any | None = None,
        torque_box: TorqueBox = "constant",
    ) -> None:
        if not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError(
                f"JointLimitShield needs a Box action space, got {type(env.action_space).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self,
            config=config,
            limits=limits,
            dt=dt,
            w_max=w_max,
            method=method,
            projection=projection,
            state_fn=state_fn,
            dq_max=dq_max,
            ddq_max=ddq_max,
            action_to_acc=action_to_acc,
            acc_to_action=acc_to_action,
            intervention_penalty=intervention_penalty,
            on_invalid_action=on_invalid_action,
            bound=bound,
            actions_are_accelerations=actions_are_accelerations,
            info=info,
            tau_max=tau_max,
            torque_box=torque_box,
        )
        gym.ActionWrapper.__init__(self, env)
        cfg = config_from(
            config, "JointLimitShield", w_max=w_max, method=method, projection=projection,
            bound=bound, on_invalid_action=on_invalid_action,
            intervention_penalty=intervention_penalty, info=info,
        )  # fmt: skip
        self.config: ShieldConfig = cfg
        refuse_unknown_actions(env, "JointLimitShield", bool(actions_are_accelerations))
        access = resolve_joint_access(
            env, limits=limits, dt=dt, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max
        )
        self.joint_limits: JointLimits = access.limits
        #: The torque certificate of ``ddq_max`` (``tau_max`` given), else None.
        self.torque_certificate: Any = None
        if torque_box not in TORQUE_BOXES:
            raise ValueError(f"Expected torque_box to be one of {TORQUE_BOXES}, got {torque_box!r}")
        if torque_box == "state" and tau_max is None:
            raise ValueError("torque_box='state' needs tau_max (the torque limits to certify)")
        #: ``"constant"`` or ``"state"``: how ``tau_max`` limits the box (see ``torque_box``).
        self.torque_box: TorqueBox = torque_box
        self._torque_cap = access.limits.ddq_max
        if tau_max is not None:
            # Lazy: the certificate needs the env's MuJoCo model (the envs extra).
            from safe_joint_env.envs.torque import (
                STATE_SPEED_LEVELS,
                TorqueCertificate,
                certified_limits,
                reuse_certificate,
            )

            if isinstance(tau_max, TorqueCertificate):
                self.joint_limits = reuse_certificate(tau_max, access.limits, w_max=cfg.w_max)
                self.torque_certificate = tau_max
            else:
                levels = STATE_SPEED_LEVELS if torque_box == "state" else ()
                self.joint_limits, self.torque_certificate = certified_limits(
                    env, access.limits, tau_max, w_max=cfg.w_max, speed_levels=levels
                )
        self.dt = access.dt
        n = self.joint_limits.n
        shape = env.action_space.shape
        if shape != (n,):
            raise ValueError(
                f"Expected the action space to have shape ({n},) (one acceleration per joint), "
                f"got {shape}"
            )
        self._read_state = access.state_1d(who="JointLimitShield")
        self._reference = access.reference
        self.bounds = AccelerationBounds(
            self.joint_limits, self.dt, cfg.w_max, cfg.method, bound=cfg.bound
        )
        self.projection: Projection = cfg.projection
        self.intervention_penalty = cfg.intervention_penalty
        self.on_invalid_action: InvalidActionMode = cfg.on_invalid_action
        self.info_mode: InfoMode = cfg.info
        self._lean = cfg.info == "lean"
        self._map = ActionMap(
            env.action_space, self.joint_limits, access.acc_scale,
            *env_action_maps(env, action_to_acc, acc_to_action), "JointLimitShield",
        )  # fmt: skip
        self._custom_map = self._map.custom
        self._projector = self.bounds.projector(
            self._map.center, self._map.half, scale=cfg.scale, brake=cfg.brake
        )
        self._brake = cfg.brake
        self._state_box = torque_box == "state"
        self._shape = (n,)
        self._budget = self.bounds.w_max + 1e-12 * self.joint_limits.ddq_max
        # An AccelerationDisturbance below whose bound fits the budget cannot exceed it:
        # then only a reported acc_error_max needs the per-step comparison.
        self._w_static_ok = find_disturbance_bound(env, self._budget)
        self._needs_reset = True
        self._check_command = True  # cross-check the env's acc_command (see _check_executed)
        self._check_state = self._reference is not None  # and a state_fn (_check_state_fn)

    @property
    def w_max(self) -> NDArray[np.float64]:
        """The disturbance bound the box is robust to, rad/s^2, (n,) read-only."""
        return self.bounds.w_max

    @property
    def method(self) -> str:
        """``"viability"`` or ``"naive"``."""
        return self.bounds.method

    @property
    def bound(self) -> str:
        """The disturbance bound ``w_max`` was checked against: ``"paper"`` or ``"multistep"``."""
        return self.bounds.bound

    # ----------------------------------------------------------------- gym API
    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env; ``info["shield_viable"]`` tells if the initial state is in the kernel."""
        obs, info = self.env.reset(**kwargs)
        self._needs_reset = False
        self._check_command = True
        self._check_state = self._reference is not None
        q, dq = self._read_state()
        info["shield_viable"] = bool(self.bounds.is_viable(q, dq).all())
        return obs, info

    def step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Project ``action`` into the safe box and step the env with the result."""
        if self._needs_reset:
            raise gym.error.ResetNeeded("Cannot call JointLimitShield.step before reset()")
        applied_action, r = self._project(action)
        extra = None if self._lean else self._full_info(applied_action, r)
        obs, reward, terminated, truncated, info = self.env.step(applied_action)
        _, corr, intervened, viable, recovery, invalid = r
        if extra is None:
            info["shield_action_applied"] = applied_action
            info["shield_intervened"] = intervened
            info["shield_correction"] = corr
            info["shield_viable"] = viable
            info["shield_recovery"] = recovery
            info["shield_invalid_action"] = invalid
        else:
            info.update(extra)
        k = self.intervention_penalty
        penalty = k * corr * corr if k else 0.0
        info["shield_penalty"] = penalty
        info[REWARD_TASK] = reward
        if self._check_state:
            self._check_state = False
            self._check_state_fn()
        if self._check_command and ACC_COMMAND in info:
            self._check_executed(info)
        has_w = DISTURBANCE_W in info
        if ACC_ERROR_MAX in info or (has_w and not self._w_static_ok):
            info[DISTURBANCE_OVER_BUDGET] = disturbance_over_budget(info, self._budget, self.dt)
        elif has_w:
            info[DISTURBANCE_OVER_BUDGET] = False
        return obs, float(reward) - penalty, terminated, truncated, info

    def _check_state_fn(self) -> None:
        """A given ``state_fn`` must return the env's current state, where the env has one.

        Checked after the first step of every episode (a ``state_fn`` that returns a
        stale or another env's state would make every box wrong, silently).

        Raises:
            ValueError: ``state_fn``'s state differs from the env's own ``joint_state()``
                by more than ``1e-9`` (relative).
        """
        q, dq = self._read_state()
        rq, rdq = (np.asarray(x, dtype=np.float64) for x in self._reference())  # type: ignore[misc]
        if rq.shape != q.shape or rdq.shape != dq.shape:
            return  # another layout (a subset of joints): nothing to compare
        for name, a, b in (("q", q, rq), ("dq", dq, rdq)):
            bad = ~(np.abs(a - b) <= 1e-9 * np.maximum(1.0, np.abs(b)))
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"JointLimitShield: state_fn returned {name}={float(a[j])!r} for "
                    f"{self.joint_limits.label(j)} after a step, but the env's own state is "
                    f"{float(b[j])!r}: state_fn must return the env's current state (q, dq)"
                )

    def _check_executed(self, info: dict[str, Any]) -> None:
        """The env must execute the acceleration the shield applied (plus a reported disturbance).

        Checked on the first step of every episode, and on every step with custom action
        maps: a map that disagrees with the env (or a transform of the action that is not a
        Gymnasium ``ActionWrapper``) would otherwise make the box meaningless, silently.

        Raises:
            ValueError: the env's ``info[ACC_COMMAND]`` minus ``info[DISTURBANCE_W]``
                differs from the applied acceleration by more than ``1e-9 ddq_max``.
        """
        self._check_command = self._custom_map  # custom maps: every step; else once per episode
        applied = self._projector.applied_view()
        executed = measurement(info, ACC_COMMAND)
        if DISTURBANCE_W in info:
            executed = executed - measurement(info, DISTURBANCE_W)
        if executed.shape != applied.shape:
            return  # an env whose acc_command has another layout: nothing to compare
        ddq_max = self.joint_limits.ddq_max
        bad = ~(np.abs(executed - applied) <= 1e-9 * ddq_max)  # NaN: not what was applied
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"JointLimitShield applied {float(applied[j])!r} rad/s^2 to {self.joint_limits.label(j)} "
                f"but the env executed acc_command={float(executed[j])!r}: the action maps "
                "(action_to_acc/acc_to_action) or a transform between the shield and the env "
                "do not match what the env does with the action"
            )

    def action(self, action: ArrayLike) -> NDArray[np.float64]:
        """The projection: the safe action (agent units, shape (n,)) for the current state.

        Same as ``shield(action)[0]``; see `shield` for the errors.
        """
        return self._project(action)[0]

    # ------------------------------------------------------------------ shield
    def shield(self, action: ArrayLike) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """The safe action for the current state, and the full ``shield_*`` info, without stepping.

        Raises:
            ValueError: wrong shape, a non-finite action with ``on_invalid_action="raise"``,
                or custom action maps that give a non-finite action or do not round-trip.
        """
        applied_action, r = self._project(action)
        return applied_action, self._full_info(applied_action, r)

    def _project(self, action: ArrayLike) -> tuple[NDArray[np.float64], ShieldStep]:
        """One `Projector.step`: the applied action (agent units) and the step's result."""
        a = action  # read only: the caller's array stays untouched
        if not (
            type(a) is np.ndarray
            and (a.dtype is _F64 or (a.dtype is _F32 and not self._custom_map))
            and a.shape == self._shape
            and a.flags.c_contiguous
        ):  # the usual agent action (float64 or SB3's float32, (n,)) is taken as is: the
            # kernel reads float32 entries as float64, exactly (no converted copy per step)
            a = self._as_action(a)
        q, dq = self._read_state()
        # a custom map gets a copy: the agent's array may be ``a`` itself
        acc = self._map.to_acc(a.copy()) if self._custom_map else a
        if self._state_box:
            # validated once: the env's limits, dt; a non-finite state is the box's to report
            clip = self.torque_certificate._limits_at(q, dq, self.dt, self._torque_cap)
            r = self._projector.step_widened(q, dq, acc, clip)
        else:
            r = self._projector.step(q, dq, acc)  # a non-finite state raises its StateError
        if r.invalid and not self._brake:
            self._raise_bad(a, acc)
        if self._custom_map:
            return self._map.to_action_checked(self._projector.last("applied")), r
        return r.action, r

    def _as_action(self, action: ArrayLike) -> NDArray[np.float64]:
        """``action`` as a C-contiguous float64 array of shape (n,), or TypeError/ValueError."""
        if type(action) is np.ndarray and action.dtype is _F32 and action.shape == self._shape:
            return action.astype(np.float64)  # SB3's action dtype: exact, a new array
        a = np.asarray(check_real(action, "JointLimitShield"), dtype=np.float64)
        if a.shape != self._shape:  # before a contiguous copy, which makes 0-d arrays (1,)
            raise ValueError(f"Expected action of shape {self._shape}, got {a.shape}")
        return np.ascontiguousarray(a)

    def _raise_bad(self, a: NDArray, acc: NDArray) -> None:
        j = int(np.flatnonzero(~np.isfinite(acc))[0])
        what = "" if acc is a else f" (action_to_acc gave {acc[j]})"
        raise ValueError(
            f"Expected a finite action, got {a[j]} for {self.joint_limits.label(j)}{what}"
        )

    def _full_info(self, applied_action: NDArray[np.float64], r: ShieldStep) -> dict[str, Any]:
        o = self._projector.last_all()
        return {
            "shield_acc_proposed": o.proposed,
            "shield_acc_applied": o.applied,
            "shield_lower": o.lower,
            "shield_upper": o.upper,
            "shield_action_applied": applied_action,
            "shield_active_lower": o.active_lower,
            "shield_active_upper": o.active_upper,
            "shield_intervened": r.intervened,
            "shield_correction": r.correction,
            "shield_viable": r.viable,
            "shield_recovery": r.recovery,
            "shield_invalid_action": r.invalid,
        }

    @staticmethod
    def constraint_names(codes: ArrayLike) -> list[str]:
        """Names of [`Constraint`][safe_joint_env.bounds.Constraint] codes, e.g. from ``shield_active_upper``."""
        return [Constraint(int(c)).name.lower() for c in np.asarray(codes).reshape(-1)]
