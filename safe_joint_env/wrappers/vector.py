"""A batched shield for Gymnasium vector envs: all sub-envs' boxes in one call."""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import SyncVectorEnv, VectorActionWrapper, VectorEnv, VectorWrapper
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.bounds import (
    AccelerationBounds,
    DisturbanceBound,
    Method,
    Projector,
    ShieldResult,
)
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._action_map import ActionMap, check_real
from safe_joint_env.wrappers._budget import disturbance_over_budget
from safe_joint_env.wrappers._contract import (
    action_wrapper_between,
    check_dt_type,
    check_not_looser,
    find_contract,
    refuse_unknown_actions,
    resolve_joint_access,
    vector_levels,
)
from safe_joint_env.wrappers._mujoco import limits_from_model, unknown_actions_error
from safe_joint_env.wrappers.keys import (
    ACC_COMMAND,
    ACC_ERROR_MAX,
    ACC_REALISED_ABS_MAX,
    DISTURBANCE_OVER_BUDGET,
    DISTURBANCE_W,
    JOINT_DQ_ABS_MAX,
    JOINT_Q_MAX,
    JOINT_Q_MIN,
    Q_ZOH_ERROR,
    REWARD_TASK,
    TORQUE_SATURATED,
)
from safe_joint_env.wrappers.monitor import EPISODE_KEYS, EXCESS_KINDS, VIOLATION_KINDS, step_excess
from safe_joint_env.wrappers.settings import (
    InfoMode,
    InvalidActionMode,
    Projection,
    ShieldConfig,
    config_from,
)

__all__ = ["VectorJointLimitMonitor", "VectorJointLimitShield"]

VectorStateFn = Callable[[VectorEnv], tuple[ArrayLike, ArrayLike]]


def _refuse_state_dependent_maps(env: Any, who: str) -> None:
    """ValueError when the sub-envs map actions to accelerations through their state.

    (This project's PD and velocity action modes: the linear map would project the wrong
    quantity. A per-env `JointLimitShield` finds those maps itself.)
    """
    try:
        flags = env.get_attr("action_map_state_dependent")
    except (AttributeError, NotImplementedError):
        return
    if any(f is True for f in flags):
        mode = ""
        with contextlib.suppress(AttributeError, NotImplementedError):
            mode = f" (action_mode={env.get_attr('action_mode')[0]!r})"
        raise ValueError(
            f"{who}: the sub-envs' actions map to accelerations through their state{mode}; "
            "the vector shield has no per-state maps: use action_mode='acceleration', "
            "per-env JointLimitShield wrappers (they use the env's maps), or pass "
            "action_to_acc/acc_to_action for the whole batch"
        )


class VectorJointLimitShield(VectorWrapper, gym.utils.RecordConstructorArgs):
    """`JointLimitShield` for a whole ``VectorEnv``, computing every box in one call.

    Gives exactly the per-env shield's applied actions (the same elementwise kernel on
    a ``(num_envs, n)`` batch). Takes the per-env shield's arguments. The sub-envs are
    found like the per-env shield finds its env: the joint contract (``joint_limits``,
    ``dt``, ``joint_state()``) on any level of each sub-env's stack, or a MuJoCo model
    with ``dq_max``/``ddq_max`` (and ``actions_are_accelerations=True``: MuJoCo envs
    without the contract are refused with a ``TypeError`` naming
    [`safe_joint_env.envs.AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl]), or explicit ``limits``, ``dt`` and
    a batched ``state_fn``. A ``SyncVectorEnv`` is read directly (live views where the
    envs offer them); other vector envs through ``get_attr``/``call("joint_state")``.

    ``infos`` get the same ``shield_*`` keys as the per-env shield, stacked over
    sub-envs (with Gymnasium's ``_key`` masks), plus ``reward_task`` and, when the
    sub-envs report a realised disturbance, ``disturbance_over_budget`` (num_envs,).

    Args:
        env: The vector env.
        config: As for `JointLimitShield`: the settings in one `ShieldConfig`.
        limits: As for `JointLimitShield`.
        dt: As for `JointLimitShield`.
        w_max: As for `JointLimitShield`.
        method: As for `JointLimitShield`.
        projection: As for `JointLimitShield`.
        dq_max: As for `JointLimitShield`.
        ddq_max: As for `JointLimitShield`.
        intervention_penalty: As for `JointLimitShield`.
        on_invalid_action: As for `JointLimitShield`.
        bound: As for `JointLimitShield`.
        actions_are_accelerations: As for `JointLimitShield`.
        info: As for `JointLimitShield`.
        state_fn: ``state_fn(vector_env) -> (q, dq)``, each of shape ``(num_envs, n)``,
            for sub-envs the shield cannot read (checked at reset).
        action_to_acc: As for `JointLimitShield`, applied to the
            whole batch ``(num_envs, n)`` (elementwise maps work unchanged).
        acc_to_action: As for `JointLimitShield`, applied to the
            whole batch ``(num_envs, n)`` (elementwise maps work unchanged).

    Raises:
        TypeError: not a Box action space; a MuJoCo sub-env without the contract.
        ValueError: as for `JointLimitShield`; sub-envs with different limits or dt.
    """

    def __init__(
        self,
        env: VectorEnv,
        config: ShieldConfig | None = None,
        *,
        limits: JointLimits | None = None,
        dt: float | None = None,
        w_max: ArrayLike = 0.0,
        method: Method = "viability",
        projection: Projection = "clip",
        state_fn: VectorStateFn | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
        action_to_acc: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        acc_to_action: Callable[[NDArray[np.float64]], ArrayLike] | None = None,
        intervention_penalty: float = 0.0,
        on_invalid_action: InvalidActionMode = "raise",
        bound: DisturbanceBound = "paper",
        actions_are_accelerations: bool = False,
        info: InfoMode = "full",
    ) -> None:
        if not isinstance(env.single_action_space, gym.spaces.Box):
            raise TypeError(
                "VectorJointLimitShield needs a Box action space, got "
                f"{type(env.single_action_space).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self, config=config, limits=limits, dt=dt, w_max=w_max, method=method, projection=projection,
            state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max, action_to_acc=action_to_acc,
            acc_to_action=acc_to_action, intervention_penalty=intervention_penalty,
            on_invalid_action=on_invalid_action, bound=bound,
            actions_are_accelerations=actions_are_accelerations, info=info,
        )  # fmt: skip
        VectorWrapper.__init__(self, env)
        cfg = config_from(
            config, "VectorJointLimitShield", w_max=w_max, method=method, projection=projection,
            bound=bound, on_invalid_action=on_invalid_action,
            intervention_penalty=intervention_penalty, info=info,
        )  # fmt: skip
        self.config: ShieldConfig = cfg
        if state_fn is not None and not callable(state_fn):
            raise TypeError(
                f"Expected state_fn to be callable state_fn(vector_env) -> (q, dq), got {state_fn!r}"
            )
        limits, self.dt, self.bounds, self._map, self._projector = bind_batch_shield(
            env, cfg, env.single_action_space, limits=limits, dt=dt, dq_max=dq_max,
            ddq_max=ddq_max, state_fn=state_fn, opt_in=bool(actions_are_accelerations),
            maps=(action_to_acc, acc_to_action), who="VectorJointLimitShield",
        )  # fmt: skip
        self.joint_limits = limits
        self.projection: Projection = cfg.projection
        self.intervention_penalty = cfg.intervention_penalty
        self.on_invalid_action: InvalidActionMode = cfg.on_invalid_action
        self.info_mode: InfoMode = cfg.info
        self._lean = cfg.info == "lean"
        self._ddq = limits.ddq_max
        self._budget = self.bounds.w_max + 1e-12 * self._ddq
        self._state_fn = state_fn
        self._read = self._make_reader()
        self._needs_reset = True
        # Gymnasium's default NEXT_STEP autoreset ignores the action of a sub-env whose
        # episode ended at the previous step (it resets instead): no shield on that step.
        self._next_step_reset = _next_step_autoreset(env)
        self._resetting = np.zeros(env.num_envs, dtype=bool)

    def _make_reader(self) -> Callable[[], tuple[Any, Any]]:
        return make_vector_reader(self.env, self.joint_limits.n, self._state_fn, self.joint_limits)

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
        check_state_shape(
            self._read, (self.num_envs, self.joint_limits.n), "VectorJointLimitShield"
        )
        return out

    def step(self, actions: ArrayLike) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Project every sub-env's action into its box, then step the vector env."""
        if self._needs_reset:
            raise gym.error.ResetNeeded("Cannot call VectorJointLimitShield.step before reset()")
        a = np.array(check_real(actions, "VectorJointLimitShield", "actions"), dtype=np.float64)
        shape = (self.num_envs, self.joint_limits.n)
        if a.shape != shape:
            raise ValueError(f"Expected actions of shape {shape}, got {a.shape}")
        r, applied_actions = project_batch(self._projector, self._map, self._read, a)
        obs, rewards, terminations, truncations, infos = self.env.step(applied_actions)
        active = ~self._resetting  # sub-envs whose action was really executed
        if self._next_step_reset:
            self._resetting = np.asarray(terminations, dtype=bool) | np.asarray(
                truncations, dtype=bool
            )
        k = self.intervention_penalty
        penalty = np.where(active, k * r.correction**2, 0.0) if k else np.zeros(self.num_envs)
        extra = {
            "shield_action_applied": applied_actions,
            "shield_intervened": r.intervened & active,
            "shield_correction": r.correction,
            "shield_viable": r.viable,
            "shield_recovery": r.recovery,
            "shield_invalid_action": r.invalid,
            "shield_penalty": penalty,
            REWARD_TASK: np.asarray(rewards, dtype=np.float64),
        }
        if not self._lean:
            extra.update(
                shield_acc_proposed=r.proposed,
                shield_acc_applied=r.applied,
                shield_lower=r.lower,
                shield_upper=r.upper,
                shield_active_lower=r.active_lower,
                shield_active_upper=r.active_upper,
            )
        for key, v in extra.items():
            infos[key] = v
            infos["_" + key] = active.copy()
        step_info, mask = step_rows(infos, (DISTURBANCE_W, ACC_ERROR_MAX, Q_ZOH_ERROR))
        if mask is not None:
            over = np.zeros(self.num_envs, dtype=bool)
            for i in np.flatnonzero(mask):
                row = {k: v[i] for k, v in step_info.items()}
                over[i] = bool(disturbance_over_budget(row, self._budget, self.dt))
            infos[DISTURBANCE_OVER_BUDGET] = over
            infos["_disturbance_over_budget"] = mask
        return (
            obs,
            np.asarray(rewards, dtype=np.float64) - penalty,
            terminations,
            truncations,
            infos,
        )


# ------------------------------------------------------------------------------ helpers
def _next_step_autoreset(env: VectorEnv) -> bool:
    mode = getattr(env, "metadata", {}).get("autoreset_mode")
    return mode is None or getattr(mode, "name", str(mode)).upper().endswith("NEXT_STEP")


def _refuse_vector_action_wrappers(env: VectorEnv, who: str) -> None:
    """Vector action wrappers between the vector shield and the vector env (as for one env).

    Raises:
        TypeError: a ``VectorActionWrapper`` other than ``RescaleAction`` in the stack.
    """
    from gymnasium.wrappers.vector import RescaleAction

    e = action_wrapper_between(
        vector_levels(env), wrapper_type=VectorActionWrapper, allowed=(RescaleAction,)
    )
    if e is not None:
        raise TypeError(
            f"{who}: {type(e).__name__} sits between the {who} and the vector env and "
            "changes the actions on their way down, so the sub-envs would apply other "
            f"accelerations than the ones the {who} computed. Put {type(e).__name__} "
            f"outside (wrap the {who} with it); only RescaleAction may sit in between"
        )


class SubEnvs:
    """The sub-envs of a Gymnasium ``VectorEnv`` or an SB3 ``VecEnv``, as the adapters see them.

    ``local``: the sub-env objects when they live in this process (``SyncVectorEnv``,
    SB3's ``DummyVecEnv``), else None; `call` and `get_attr` reach every sub-env (its
    outermost wrapper; ``get_attr`` with ``get_wrapper_attr`` semantics).
    """

    def __init__(self, env: Any) -> None:
        self.num_envs = int(env.num_envs)
        if isinstance(env, VectorEnv):
            base = env.unwrapped  # vector wrappers do not forward get_attr or call
            self.local = list(base.envs) if isinstance(base, SyncVectorEnv) else None
            self.call: Callable[..., list[Any]] = lambda name, *a: list(base.call(name, *a))
            self.get_attr: Callable[[str], list[Any]] = lambda name: list(base.get_attr(name))
            self.spec = getattr(base, "spec", None)
            return
        from stable_baselines3.common.vec_env import DummyVecEnv

        base = env.unwrapped  # the innermost SB3 VecEnv
        self.local = list(base.envs) if isinstance(base, DummyVecEnv) else None
        self.call = lambda name, *a: list(base.env_method(name, *a))
        self.get_attr = lambda name: list(base.get_attr(name))
        self.spec = None


def _try_get_attr(subs: SubEnvs, name: str) -> tuple[Any, ...] | None:
    """``get_attr(name)`` of every sub-env, or None when some sub-env lacks it.

    Asks ``has_wrapper_attr`` first: an AttributeError in an AsyncVectorEnv worker
    would close the vector env.
    """
    try:
        if not all(subs.call("has_wrapper_attr", name)):
            return None
        return tuple(subs.get_attr(name))
    except (AttributeError, TypeError):
        return None


def _resolve_vector(
    env: VectorEnv,
    limits: JointLimits | None,
    dt: float | None,
    dq_max: ArrayLike | None,
    ddq_max: ArrayLike | None,
    state_fn: Any,
    opt_in: bool,
    who: str,
    require_dt: bool = True,
    check_actions: bool = True,
) -> tuple[JointLimits, float, NDArray[np.float64]]:
    """Limits, dt and the env's action scale (rad/s^2) shared by every sub-env.

    ``env`` is a Gymnasium ``VectorEnv`` or an SB3 ``VecEnv`` (`SubEnvs`).
    """
    if check_actions and isinstance(env, VectorEnv):
        _refuse_vector_action_wrappers(env, who)
    subs = SubEnvs(env)
    if limits is not None and not isinstance(limits, JointLimits):
        raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
    if subs.local is not None:
        dummy = (lambda e: (None, None)) if state_fn is not None else None
        found = []
        for sub in subs.local:
            refuse_unknown_actions(sub, who, opt_in)
            found.append(
                resolve_joint_access(
                    sub,
                    limits=limits,
                    dt=dt,
                    state_fn=dummy,
                    dq_max=dq_max,
                    ddq_max=ddq_max,
                    who=who,
                    require_dt=require_dt,
                    check_actions=check_actions,
                )
            )
        first = found[0]
        if any(x.limits != first.limits for x in found):
            raise ValueError(f"{who}: sub-envs have different joint_limits")
        if any(not (x.dt == first.dt or (np.isnan(x.dt) and np.isnan(first.dt))) for x in found):
            raise ValueError(f"{who}: sub-envs' dt differ ({[x.dt for x in found]}): pass dt=")
        return first.limits, first.dt, first.acc_scale
    # Other vector envs (e.g. AsyncVectorEnv): ask the sub-envs (get_wrapper_attr semantics).
    own = _try_get_attr(subs, "joint_limits")
    has_contract = own is not None and all(isinstance(x, JointLimits) for x in own)
    if has_contract and any(x != own[0] for x in own):  # type: ignore[index]
        raise ValueError(f"{who}: sub-envs have different joint_limits")
    if not has_contract:
        models = _try_get_attr(subs, "model")
        model = models[0] if models else None
        if model is not None and type(model).__name__ == "MjModel":
            if not opt_in:
                spec = subs.spec
                name = f"the sub-envs ({spec.id})" if spec is not None else "the sub-envs"
                raise unknown_actions_error(who, name, model)
            if limits is None:
                limits = limits_from_model(model, dq_max, ddq_max, who)[0]
    if limits is None:
        if not has_contract:
            raise ValueError(f"{who}: sub-envs have no joint_limits: pass limits=")
        limits = own[0]  # type: ignore[index]
    elif has_contract:
        check_not_looser(limits, own[0], who)  # type: ignore[index]
    check_dt_type(dt, who)
    dts = _try_get_attr(subs, "dt")
    own_dt = None
    if dts and all(x is not None for x in dts):
        if any(x != dts[0] for x in dts):
            raise ValueError(f"{who}: sub-envs' dt differ ({dts}): pass dt=")
        own_dt = float(dts[0])
    if dt is None:
        if own_dt is None and require_dt:
            raise ValueError(f"{who}: sub-envs' dt is missing: pass dt=")
        dt = own_dt if own_dt is not None else float("nan")
    elif own_dt is not None and abs(float(dt) - own_dt) > 1e-9 * own_dt:
        raise ValueError(
            f"{who}: dt={dt} s differs from the sub-envs' control period {own_dt} s "
            f"(leave dt=None, or pass dt={own_dt})"
        )
    acc_scale = own[0].ddq_max if has_contract else limits.ddq_max  # type: ignore[index]
    return limits, float(dt), acc_scale


def make_vector_reader(
    env: VectorEnv, n: int, state_fn: VectorStateFn | None, limits: JointLimits | None = None
) -> Callable[[], tuple[Any, Any]]:
    """How to read every sub-env's (q, dq) as (num_envs, n) arrays.

    ``env`` is a Gymnasium ``VectorEnv`` or an SB3 ``VecEnv`` (`SubEnvs`).
    """
    if state_fn is not None:
        return lambda: state_fn(env)
    subs = SubEnvs(env)
    if subs.local is None:

        def read_call() -> tuple[NDArray, NDArray]:
            states = subs.call("joint_state")
            return np.stack([s[0] for s in states]), np.stack([s[1] for s in states])

        return read_call
    q_buf = np.empty((subs.num_envs, n))
    dq_buf = np.empty((subs.num_envs, n))
    holders = [find_contract(e) for e in subs.local]
    views_fn = [getattr(h, "joint_state_views", None) for h in holders]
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
    if all(h is not None for h in holders):
        readers = [h.joint_state for h in holders]
    else:  # MuJoCo sub-envs without the contract (opt-in): read the model's joints
        readers = [
            resolve_joint_access(
                e,
                limits=limits,
                dt=None,
                state_fn=None,
                who="vector reader",
                require_dt=False,
                check_actions=False,
            ).state
            for e in subs.local
        ]

    def read_copies() -> tuple[NDArray, NDArray]:
        for i, r in enumerate(readers):
            q_buf[i], dq_buf[i] = r()
        return q_buf, dq_buf

    return read_copies


def bind_batch_shield(
    env: Any,
    cfg: ShieldConfig,
    action_space: gym.spaces.Box,
    *,
    limits: JointLimits | None,
    dt: float | None,
    dq_max: ArrayLike | None,
    ddq_max: ArrayLike | None,
    state_fn: Any,
    opt_in: bool,
    maps: tuple[Any, Any],
    who: str,
) -> tuple[JointLimits, float, AccelerationBounds, ActionMap, Projector]:
    """What both vector adapters bind at construction: limits, dt, box, action map, projector.

    ``env`` is a Gymnasium ``VectorEnv`` or an SB3 ``VecEnv``; ``action_space`` one
    sub-env's Box; ``maps`` the user's ``(action_to_acc, acc_to_action)`` for the batch.
    """
    lim, step, acc_scale = _resolve_vector(env, limits, dt, dq_max, ddq_max, state_fn, opt_in, who)
    n = lim.n
    if action_space.shape != (n,):
        raise ValueError(
            f"Expected the action space to have shape ({n},), got {action_space.shape}"
        )
    bounds = AccelerationBounds(lim, float(step), cfg.w_max, cfg.method, bound=cfg.bound)
    if maps == (None, None):
        _refuse_state_dependent_maps(env, who)
    amap = ActionMap(action_space, lim, acc_scale, *maps, who, batch=env.num_envs)
    projector = bounds.projector(amap.center, amap.half, scale=cfg.scale, brake=cfg.brake)
    return lim, float(step), bounds, amap, projector


def project_batch(
    projector: Projector,
    amap: ActionMap,
    read: Callable[[], tuple[Any, Any]],
    a: NDArray[np.float64],
) -> tuple[ShieldResult, NDArray[np.float64]]:
    """One vector step's projection: the shield's result and the actions to send down.

    ``a`` (num_envs, n) float64, checked. Raises the `StateError` of a non-finite state
    and a ``ValueError`` naming the sub-env and joint of a non-finite action that is not
    braked.
    """
    q, dq = read()
    acc = amap.to_acc(a) if amap.custom else a
    r = projector(q, dq, acc)
    if r.unbraked:
        i, j = np.argwhere(~np.isfinite(acc))[0]
        what = "" if acc is a else f" (action_to_acc gave {acc[i, j]})"
        raise ValueError(
            f"Expected finite actions, got {a[i, j]} for sub-env {i}, "
            f"{projector.bounds.limits.label(int(j))}{what}"
        )
    return r, (amap.to_action_checked(r.applied) if amap.custom else r.action)


def check_state_shape(
    read: Callable[[], tuple[Any, Any]], shape: tuple[int, int], who: str
) -> None:
    """The reader's ``(q, dq)`` must have ``shape`` (num_envs, n) each (checked at reset)."""
    q, dq = read()
    if np.shape(q) != shape or np.shape(dq) != shape:
        raise ValueError(
            f"{who}: expected the joint state (q, dq) to have shape {shape} "
            f"each, got {np.shape(q)} and {np.shape(dq)}"
        )


def step_rows(
    infos: dict[str, Any], keys: tuple[str, ...]
) -> tuple[dict[str, NDArray], NDArray[np.bool_] | None]:
    """The step's values of ``keys`` per sub-env from stacked vector ``infos``.

    With ``SAME_STEP`` autoreset, a sub-env that ended this step has its step info in
    ``infos["final_info"]``; those rows are taken from there. Returns the arrays
    (num_envs, ...) of the keys present and the mask of sub-envs that reported any of
    them (None when none did).
    """
    final = infos.get("final_info")
    fmask = infos.get("_final_info")
    rows: dict[str, NDArray] = {}
    mask: NDArray[np.bool_] | None = None
    for k in keys:
        v = m = None
        if k in infos:
            v = np.array(infos[k])
            m = np.asarray(infos.get("_" + k, np.ones(len(v), dtype=bool)), dtype=bool).copy()
        if isinstance(final, dict) and fmask is not None and k in final:
            fv = np.asarray(final[k])
            fm = np.asarray(final.get("_" + k, fmask), dtype=bool) & np.asarray(fmask, dtype=bool)
            if v is None:
                v, m = np.zeros_like(fv), np.zeros(len(fv), dtype=bool)
            v[fm] = fv[fm]
            m = m | fm
        if v is not None:
            rows[k] = v
            mask = m if mask is None else mask | m
    return rows, mask


_MONITOR_KEYS: tuple[str, ...] = (
    JOINT_Q_MIN, JOINT_Q_MAX, JOINT_DQ_ABS_MAX, ACC_COMMAND, ACC_ERROR_MAX,
    ACC_REALISED_ABS_MAX, DISTURBANCE_W, TORQUE_SATURATED, "shield_acc_applied",
    "shield_intervened", "shield_recovery", DISTURBANCE_OVER_BUDGET,
)  # fmt: skip


class VectorJointLimitMonitor(VectorWrapper, gym.utils.RecordConstructorArgs):
    """`JointLimitMonitor` for a ``VectorEnv``: the same counts, per sub-env.

    Put it outermost: ``VectorJointLimitMonitor(VectorJointLimitShield(vec_env))``. Each
    step's ``infos`` get ``cost`` (num_envs,) and ``violation_<kind>`` (num_envs, n)
    for the sub-envs that really stepped (Gymnasium's ``_key`` masks; the reset step of
    ``NEXT_STEP`` autoreset is not a step). When a sub-env's episode ends, the keys of
    `EPISODE_KEYS` hold its episode summary (masked to the sub-envs that ended).
    ``SAME_STEP`` autoreset is handled (the ended sub-envs' step info is read from
    ``final_info``).

    Attributes:
        totals: Running counts summed over sub-envs, as `JointLimitMonitor.totals`.
        max_excess: Largest excess per kind of `EXCESS_KINDS`.

    Args:
        env: The vector env.
        limits: Joint limits; found like the vector shield's when None.
        tol: Excess counted as a violation, same units.
        state_fn: ``state_fn(vector_env) -> (q, dq)`` (num_envs, n) for sub-envs that
            report no per-step extremes (then step ends are checked, with a warning).
        dq_max: For MuJoCo sub-envs without ``joint_limits``.
        ddq_max: For MuJoCo sub-envs without ``joint_limits``.
    """

    def __init__(
        self,
        env: VectorEnv,
        limits: JointLimits | None = None,
        *,
        tol: float = 1e-9,
        state_fn: VectorStateFn | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, limits=limits, tol=tol, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max
        )
        VectorWrapper.__init__(self, env)
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"Expected tol >= 0, got {tol}")
        self.joint_limits, _, _ = _resolve_vector(
            env, limits, None, dq_max, ddq_max, state_fn, True, "VectorJointLimitMonitor",
            require_dt=False, check_actions=False,
        )  # fmt: skip
        self.tol = float(tol)
        self._state_fn = state_fn
        self._reader: Callable[[], tuple[Any, Any]] | None = None
        self._warned = False
        self._next_step_reset = _next_step_autoreset(env)
        self._resetting = np.zeros(env.num_envs, dtype=bool)
        self.totals: dict[str, int] = dict.fromkeys(
            ("steps", "violation_steps", "episodes", "episodes_with_violation", *VIOLATION_KINDS,
             "recovery_steps", DISTURBANCE_OVER_BUDGET),
            0,
        )  # fmt: skip
        self.max_excess: dict[str, float] = dict.fromkeys(EXCESS_KINDS, 0.0)
        self._ep = {k: np.zeros(env.num_envs) for k in EPISODE_KEYS}

    def __deepcopy__(self, memo: dict[int, Any]) -> VectorJointLimitMonitor:
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            new.__dict__[key] = None if key == "_reader" else copy.deepcopy(value, memo)
        return new

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset all sub-envs and their episode counters.

        Episodes cut short by the reset still count in `totals` (``episodes``,
        ``episodes_with_violation``), as in `JointLimitMonitor`.
        """
        cut = self._ep["episode_steps"] > 0
        self.totals["episodes"] += int(cut.sum())
        self.totals["episodes_with_violation"] += int(
            (cut & (self._ep["episode_violation_steps"] > 0)).sum()
        )
        out = self.env.reset(**kwargs)
        for v in self._ep.values():
            v[:] = 0
        self._resetting[:] = False
        return out

    def _state(self) -> tuple[Any, Any]:
        if self._reader is None:
            self._reader = make_vector_reader(
                self.env, self.joint_limits.n, self._state_fn, self.joint_limits
            )
        return self._reader()

    def step(self, actions: ArrayLike) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Step and account every sub-env's violations."""
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        rows, _ = step_rows(infos, _MONITOR_KEYS)
        if JOINT_Q_MAX in rows:
            active = step_rows(infos, (JOINT_Q_MAX,))[1]
            assert active is not None
        else:
            active = ~self._resetting
            if active.any() and not self._warned:
                warnings.warn(
                    "VectorJointLimitMonitor: the sub-envs report no per-step extremes "
                    "(info['joint_q_max'] ...); counting violations at step ends only",
                    stacklevel=2,
                )
                self._warned = True
        done = np.asarray(terminations, dtype=bool) | np.asarray(truncations, dtype=bool)
        if self._next_step_reset:
            self._resetting = done.copy()
        done &= active
        if not active.any():  # every sub-env is in NEXT_STEP's reset step
            return obs, rewards, terminations, truncations, infos
        ex = step_excess(rows, self.joint_limits, self._state)
        ep, tot = self._ep, self.totals
        any_v = np.zeros(self.num_envs, dtype=bool)
        for kind in VIOLATION_KINDS:
            e = np.nan_to_num(np.asarray(ex[kind], dtype=np.float64), nan=np.inf)
            e = np.where(active[:, None], e, 0.0)
            infos[f"violation_{kind}"] = e
            infos[f"_violation_{kind}"] = active.copy()
            m = e.max(axis=1)
            v = ~(m <= self.tol) & active
            any_v |= v
            ep[f"episode_violations_{kind}"] += v
            tot[kind] += int(v.sum())
            if kind in self.max_excess:
                key = f"episode_max_{kind}_excess"
                ep[key] = np.where(active, np.maximum(ep[key], m), ep[key])
                self.max_excess[kind] = max(
                    self.max_excess[kind], float(m[active].max(initial=0.0))
                )
        cost = any_v.astype(np.float64)
        infos["cost"] = cost
        infos["_cost"] = active.copy()

        def flag(key: str) -> NDArray[np.bool_]:
            val = rows.get(key)
            return np.zeros(self.num_envs, dtype=bool) if val is None else val.astype(bool) & active

        ep["episode_steps"] += active
        ep["episode_cost"] += cost
        ep["episode_violation_steps"] += any_v
        ep["episode_shield_interventions"] += flag("shield_intervened")
        recovery, over = flag("shield_recovery"), flag(DISTURBANCE_OVER_BUDGET)
        ep["episode_recovery_steps"] += recovery
        ep["episode_disturbance_over_budget"] += over
        tot["steps"] += int(active.sum())
        tot["violation_steps"] += int(any_v.sum())
        tot["recovery_steps"] += int(recovery.sum())
        tot[DISTURBANCE_OVER_BUDGET] += int(over.sum())
        if done.any():
            tot["episodes"] += int(done.sum())
            tot["episodes_with_violation"] += int(
                (done & (ep["episode_violation_steps"] > 0)).sum()
            )
            for key, v in ep.items():
                infos[key] = v.copy()
                infos["_" + key] = done.copy()
                v[done] = 0
        return obs, rewards, terminations, truncations, infos
