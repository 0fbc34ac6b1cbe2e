"""Count joint-limit violations in continuous time."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import kinematics
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._budget import measurement
from safe_joint_env.wrappers._contract import PassesContractThrough, StateFn, resolve_joint_access
from safe_joint_env.wrappers.keys import (
    ACC_COMMAND,
    ACC_ERROR_MAX,
    ACC_REALISED_ABS_MAX,
    DISTURBANCE_OVER_BUDGET,
    DISTURBANCE_W,
    ENDSTOP_HIT,
    ENDSTOP_IMPACT_SPEED,
    EPISODE_KEYS,
    JOINT_DQ_ABS_MAX,
    JOINT_Q_MAX,
    JOINT_Q_MIN,
    TORQUE_SATURATED,
    VELOCITY_SATURATED,
)

__all__ = ["EPISODE_KEYS", "EXCESS_KINDS", "VIOLATION_KINDS", "JointLimitMonitor", "step_excess"]

#: Kinds of violation counted per step. ``torque``: the env reported a saturated actuator
#: (``info[TORQUE_SATURATED]``), so the commanded acceleration was not realised.
VIOLATION_KINDS: tuple[str, ...] = ("position", "velocity", "acceleration", "torque")
#: Kinds with a continuous excess (rad, rad/s, rad/s^2) and an ``episode_max_*_excess`` key.
EXCESS_KINDS: tuple[str, ...] = ("position", "velocity", "acceleration")


_VIOLATION_KEYS = tuple(f"violation_{k}" for k in VIOLATION_KINDS)
_EPISODE_COUNT_KEYS = tuple(f"episode_violations_{k}" for k in VIOLATION_KINDS)
_EPISODE_MAX_KEYS = tuple(
    f"episode_max_{k}_excess" if k in EXCESS_KINDS else None for k in VIOLATION_KINDS
)
_F64 = np.dtype(np.float64)

#: Excess recorded for a violation whose size the env does not report (an end-stop hit at
#: zero speed, a saturated drive): above any monitor tolerance below 1e-6.
_MARK = 1e-6


#: The info keys the monitor reads as numbers (checked by name when one is malformed).
_NUMERIC_KEYS = (
    JOINT_Q_MIN, JOINT_Q_MAX, JOINT_DQ_ABS_MAX, ACC_REALISED_ABS_MAX, ACC_COMMAND,
    "shield_acc_applied", DISTURBANCE_W, ACC_ERROR_MAX, ENDSTOP_IMPACT_SPEED,
)  # fmt: skip


def _floats(info: dict[str, Any], key: str) -> NDArray[np.float64]:
    """``info[key]`` as float64: a float64 array as it is, anything else checked (named)."""
    x = info[key]
    return x if type(x) is np.ndarray and x.dtype is _F64 else measurement(info, key)


def _name_bad_key(info: dict[str, Any], n: int) -> None:
    """Raise a ValueError naming the first malformed numeric info key (strings, shapes)."""
    for key in _NUMERIC_KEYS:
        if key in info:
            measurement(info, key, (n,))


def _check_no_monitor_below(env: gym.Env) -> None:
    """Refuse an SB3 ``Monitor`` below that would read this monitor's keys (it cannot see them).

    ``make_vec_env(..., wrapper_class=JointLimitMonitor, monitor_kwargs=dict(info_keywords=
    EPISODE_KEYS))`` puts SB3's Monitor *inside* this one, where the keys never appear (SB3
    then fails at the episode's end with a bare ``KeyError``).
    """
    from safe_joint_env.wrappers._contract import stack

    for level in stack(env):
        keys = getattr(level, "info_keywords", None)
        if type(level).__name__ == "Monitor" and keys:
            ours = [k for k in keys if k in EPISODE_KEYS]
            if ours:
                raise ValueError(
                    f"SB3's Monitor (info_keywords {list(ours)}) is below JointLimitMonitor and "
                    "cannot see the keys it adds: build the monitor inside the env factory, e.g. "
                    "make_vec_env(lambda: JointLimitMonitor(JointLimitShield(gym.make(env_id))), "
                    "n_envs, monitor_kwargs=dict(info_keywords=EPISODE_KEYS)), not as wrapper_class"
                )


def step_excess(
    info: dict[str, Any],
    limits: JointLimits,
    state: Callable[[], tuple[ArrayLike, ArrayLike]] | None,
) -> dict[str, NDArray[np.float64]]:
    """Per-joint excess of each kind of `VIOLATION_KINDS` for one step (>= 0).

    Works on one env's ``info`` (arrays (n,)) or a vector env's stacked ``infos``
    ((num_envs, n)). Position and velocity: the step's continuous-time extremes
    ``joint_q_min``/``joint_q_max``/``joint_dq_abs_max`` when reported, else the state
    that ``state()`` reads (step end; ``state`` None then raises KeyError).
    Acceleration: the realised peak ``acc_realised_abs_max`` when reported (less the
    injected ``|disturbance_w|``, which is not the controller's doing), else the
    command ``acc_command - disturbance_w``, else ``shield_acc_applied``. Torque:
    1.0 where ``torque_saturated``. End stops (envs with ``endstops=True``, whose positions
    and speeds never pass the limits because the stops and the drive hold them): a joint
    with ``endstop_hit`` is a position violation whose excess is the distance it would have
    needed to stop from its impact speed at full deceleration,
    ``endstop_impact_speed^2 / (2 ddq_max)``; a joint with ``velocity_saturated`` is a
    velocity violation (excess not measured: recorded as ``_MARK``).
    """
    if JOINT_Q_MAX in info:
        q_lo = np.asarray(info[JOINT_Q_MIN], dtype=np.float64)
        q_hi = np.asarray(info[JOINT_Q_MAX], dtype=np.float64)
        v = np.asarray(info[JOINT_DQ_ABS_MAX], dtype=np.float64)
    else:
        if state is None:
            raise KeyError(JOINT_Q_MAX)
        q, dq = (np.asarray(x, dtype=np.float64) for x in state())
        q_lo = q_hi = q
        v = np.abs(dq)
    w = info.get(DISTURBANCE_W)
    w_ok: Any = True
    if ACC_REALISED_ABS_MAX in info:
        acc = raw = np.asarray(info[ACC_REALISED_ABS_MAX], dtype=np.float64)
        if w is not None:
            w = np.asarray(w, dtype=np.float64)
            acc, w_ok = acc - np.abs(w), np.isfinite(w)
    elif ACC_COMMAND in info:
        acc = raw = np.asarray(info[ACC_COMMAND], dtype=np.float64)
        if w is not None:
            w = np.asarray(w, dtype=np.float64)
            acc, w_ok = acc - w, np.isfinite(w)
        acc = np.abs(acc)
    elif "shield_acc_applied" in info:
        acc = np.abs(raw := np.asarray(info["shield_acc_applied"], dtype=np.float64))
    else:
        acc = raw = np.zeros_like(q_hi)
    sat = info.get(TORQUE_SATURATED)
    torque = np.zeros_like(q_hi) if sat is None else np.asarray(sat, dtype=bool).astype(np.float64)
    zero = 0.0
    position = np.maximum(np.maximum(q_hi - limits.q_max, limits.q_min - q_lo), zero)
    velocity = np.maximum(v - limits.dq_max, zero)
    hit = info.get(ENDSTOP_HIT)
    if hit is not None:
        speed = np.asarray(info.get(ENDSTOP_IMPACT_SPEED, 0.0), dtype=np.float64)
        stop = np.maximum(speed * speed / (2.0 * limits.ddq_max), _MARK)
        position = np.where(np.asarray(hit, dtype=bool), np.maximum(position, stop), position)
    saturated = info.get(VELOCITY_SATURATED)
    if saturated is not None:
        velocity = np.where(
            np.asarray(saturated, dtype=bool), np.maximum(velocity, _MARK), velocity
        )
    # An infinite (or NaN) report is not a measurement of a safe step: +inf excess
    inf = np.inf
    position = np.where(np.isfinite(q_lo) & np.isfinite(q_hi), position, inf)
    velocity = np.where(np.isfinite(v), velocity, inf)
    acceleration = np.maximum(acc - limits.ddq_max, zero)
    acceleration = np.where(np.isfinite(raw) & w_ok, acceleration, inf)
    return {
        "position": position,
        "velocity": velocity,
        "acceleration": acceleration,
        "torque": torque,
    }


class JointLimitMonitor(gym.Wrapper, gym.utils.RecordConstructorArgs, PassesContractThrough):
    """Measure position, velocity, acceleration and torque-limit violations of every step.

    Uses the per-step extremes the env reports in ``info`` (``joint_q_min``,
    ``joint_q_max``, ``joint_dq_abs_max``: this project's envs and
    [`safe_joint_env.envs.AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl]), so a limit crossed between
    control steps is counted. For envs that don't report them it falls back to the
    step-end state (with a one-time warning). The acceleration checked is the
    realised one where the env reports it (``acc_realised_abs_max``), else the
    command (``acc_command`` minus ``disturbance_w``, or ``shield_acc_applied``); an
    injected ``disturbance_w`` is not counted. A step on which the env reports a
    saturated actuator (``torque_saturated``) is a ``torque`` violation: the commanded
    acceleration was not realised. See `step_excess`.

    Put it outermost: ``JointLimitMonitor(JointLimitShield(AccelerationDisturbance(env, ...)))``.

    Per step, ``info`` gets ``cost`` (1.0 if any limit is exceeded by more than
    ``tol`` or a torque saturated, else 0.0: the Safety-Gymnasium convention) and
    per-joint ``violation_position``, ``violation_velocity``,
    ``violation_acceleration`` (excess in rad, rad/s, rad/s^2; 0 when inside) and
    ``violation_torque`` (1.0 where saturated). At the episode's last step it gets the
    flat scalars of `EPISODE_KEYS`: steps, steps with any violation, steps per
    kind (``episode_violations_<kind>``), largest excess per kind of
    `EXCESS_KINDS`, shield interventions, the summed cost, the recovery steps
    (``episode_recovery_steps``: steps on which the shield found some joint outside the
    kernel and used the recovery box, ``info["shield_recovery"]``) and the steps whose
    realised disturbance exceeded the shield's budget
    (``episode_disturbance_over_budget``, ``info[DISTURBANCE_OVER_BUDGET]``).

    Attributes:
        totals: Running counts across episodes: ``steps``, ``violation_steps``,
            ``episodes`` (ended ones, and ones cut short by a reset),
            ``episodes_with_violation``, violating steps per kind of
            `VIOLATION_KINDS`, ``recovery_steps`` and ``disturbance_over_budget``.
        max_excess: Largest excess per kind of `EXCESS_KINDS` across episodes.

    Args:
        env: The env to monitor.
        limits: Joint limits; found like the shield's when None.
        tol: Excess counted as a violation (float rounding is ignored), same units.
        state_fn: ``state_fn(env) -> (q, dq)`` for the fallback, if needed.
        dq_max: Velocity limits for a MuJoCo env without ``joint_limits``.
        ddq_max: Acceleration limits, likewise.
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
        _check_no_monitor_below(env)
        access = resolve_joint_access(
            env, limits=limits, dt=None, state_fn=state_fn, dq_max=dq_max, ddq_max=ddq_max,
            who="JointLimitMonitor", require_dt=False, check_actions=False,
        )  # fmt: skip
        self.joint_limits = access.limits
        self._read_state = access.state
        self.tol = float(tol)
        self._warned = False
        self.totals: dict[str, int] = dict.fromkeys(
            ("steps", "violation_steps", "episodes", "episodes_with_violation", *VIOLATION_KINDS,
             "recovery_steps", DISTURBANCE_OVER_BUDGET),
            0,
        )  # fmt: skip
        self.max_excess: dict[str, float] = dict.fromkeys(EXCESS_KINDS, 0.0)
        self._episode = self._new_episode()
        self._closed = True  # the current episode is accounted in totals (or empty)
        lim = self.joint_limits
        # The compiled per-step path (_rows): the limits as one private (4, n) array, and
        # the zeros / no-saturation rows for keys a step does not report (read only).
        self._lim_rows = kinematics.limit_rows(lim)
        self._zeros = np.zeros(lim.n)
        self._no_sat = np.zeros(lim.n, dtype=bool)

    @staticmethod
    def _new_episode() -> dict[str, float]:
        ep: dict[str, float] = dict.fromkeys(EPISODE_KEYS, 0)
        for k in EXCESS_KINDS:
            ep[f"episode_max_{k}_excess"] = 0.0
        ep["episode_cost"] = 0.0
        return ep

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the episode counters.

        An episode that did not end (a reset before ``terminated``/``truncated``, e.g. by
        a ``TimeLimit`` put outside the monitor) still counts in `totals`
        (``episodes``, ``episodes_with_violation``).
        """
        self._close_episode()
        self._episode = self._new_episode()
        return self.env.reset(**kwargs)

    def _close_episode(self) -> None:
        ep = self._episode
        if ep["episode_steps"] > 0 and not self._closed:
            self.totals["episodes"] += 1
            self.totals["episodes_with_violation"] += int(ep["episode_violation_steps"] > 0)
        self._closed = True

    def excess(self, info: dict[str, Any]) -> dict[str, NDArray[np.float64]]:
        """Per-joint excess of each kind of `VIOLATION_KINDS` for a step's ``info`` (>= 0)."""
        self._warn_without_extremes(info)
        return step_excess(info, self.joint_limits, self._read_state)

    def _warn_without_extremes(self, info: dict[str, Any]) -> None:
        if JOINT_Q_MAX not in info and not self._warned:
            warnings.warn(
                "JointLimitMonitor: the env reports no per-step extremes (info['joint_q_max'] ...);"
                " counting violations at step ends only: crossings between steps are missed",
                stacklevel=3,
            )
            self._warned = True

    def _rows(self, info: dict[str, Any]) -> tuple[Any, Any]:
        """The step's excess rows in `VIOLATION_KINDS` order, and each row's largest entry.

        A NaN excess is +inf (a NaN state is not a safe state). The usual step (per-step
        extremes of shape (n,), no end stops) takes one compiled call,
        `safe_joint_env.kinematics.excess_into`; anything else `step_excess`, with the same numbers (the
        twin is kept for speed: the monitor's own cost per step in
        ``benchmarks/bench_shield.py``'s level-by-level table; tests/wrappers/test_monitor_kernel.py
        compares the two).
        """
        n = self.joint_limits.n
        if JOINT_Q_MAX in info and ENDSTOP_HIT not in info and VELOCITY_SATURATED not in info:
            q_lo = _floats(info, JOINT_Q_MIN)
            q_hi = _floats(info, JOINT_Q_MAX)
            v = _floats(info, JOINT_DQ_ABS_MAX)
            w = self._zeros if info.get(DISTURBANCE_W) is None else _floats(info, DISTURBANCE_W)
            if ACC_REALISED_ABS_MAX in info:
                mode, acc = kinematics.ACC_REALISED, _floats(info, ACC_REALISED_ABS_MAX)
            elif ACC_COMMAND in info:
                mode, acc = kinematics.ACC_COMMAND, _floats(info, ACC_COMMAND)
            elif "shield_acc_applied" in info:
                mode, acc = kinematics.ACC_APPLIED, _floats(info, "shield_acc_applied")
            else:
                mode, acc = kinematics.ACC_NONE, self._zeros
            sat = info.get(TORQUE_SATURATED)
            sat = self._no_sat if sat is None else np.asarray(sat, dtype=bool)
            shape = (n,)
            if (
                q_lo.shape == shape and q_hi.shape == shape and v.shape == shape
                and acc.shape == shape and w.shape == shape and sat.shape == shape
            ):  # fmt: skip
                out = np.empty((4, n))
                peaks = kinematics.excess_into(
                    q_lo, q_hi, v, acc, w, sat, self._lim_rows, mode, out
                )
                return out, peaks
        ex = step_excess(info, self.joint_limits, self._read_state)
        rows, peaks = [], []
        for kind in VIOLATION_KINDS:
            e = ex[kind]
            m = float(e.max())
            if m != m:
                e = np.where(np.isnan(e), np.inf, e)
                m = float("inf")
            rows.append(e)
            peaks.append(m)
        return rows, peaks

    def _unverified(self, info: dict[str, Any], rows: Any, peaks: Any) -> tuple[Any, Any]:
        """Rows with an untrustworthy ``acc_error_max`` counted as acceleration violations.

        A non-finite or negative ``acc_error_max`` (the env's own model-error measure)
        leaves the step's acceleration unverified: its joints get an acceleration excess
        of +inf, never a clean step.
        """
        e = measurement(info, ACC_ERROR_MAX, (self.joint_limits.n,))
        bad = np.broadcast_to(~(e >= 0.0) | ~np.isfinite(e), (self.joint_limits.n,))
        if not bad.any():
            return rows, peaks
        rows = [np.asarray(r, dtype=np.float64).copy() for r in rows]
        rows[2] = np.where(bad, np.inf, rows[2])
        peaks = list(peaks)
        peaks[2] = float("inf")
        return rows, peaks

    def step(self, action: ArrayLike) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step and account the step's violations."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._warn_without_extremes(info)
        try:
            rows, peaks = self._rows(info)
        except (TypeError, ValueError):
            _name_bad_key(info, self.joint_limits.n)  # raises the error naming the key
            raise
        if ACC_ERROR_MAX in info:
            rows, peaks = self._unverified(info, rows, peaks)
        ep, tot, top = self._episode, self.totals, self.max_excess
        tol = self.tol
        any_v = False
        for kind, key, count_key, max_key, e, m in zip(
            VIOLATION_KINDS, _VIOLATION_KEYS, _EPISODE_COUNT_KEYS, _EPISODE_MAX_KEYS, rows, peaks,
            strict=True,
        ):  # fmt: skip
            info[key] = e
            if not m <= tol:
                any_v = True
                ep[count_key] += 1
                tot[kind] += 1
            if max_key is not None and m > 0.0:  # the maxima start at 0
                if m > ep[max_key]:
                    ep[max_key] = m
                if m > top[kind]:
                    top[kind] = m
        v = 1 if any_v else 0
        info["cost"] = float(v)
        ep["episode_steps"] += 1
        ep["episode_cost"] += info["cost"]
        ep["episode_violation_steps"] += v
        tot["steps"] += 1
        tot["violation_steps"] += v
        if info.get("shield_intervened", False):
            ep["episode_shield_interventions"] += 1
        if info.get("shield_recovery", False):
            ep["episode_recovery_steps"] += 1
            tot["recovery_steps"] += 1
        if info.get(DISTURBANCE_OVER_BUDGET, False):
            ep["episode_disturbance_over_budget"] += 1
            tot[DISTURBANCE_OVER_BUDGET] += 1
        self._closed = False
        if terminated or truncated:
            self._close_episode()
            info.update(ep)
        return obs, reward, terminated, truncated, info
