"""Double-integrator step and its continuous-time extremes (Eq. 1 and 4).

The checked entry points of the compiled step (``_kernel.zoh_loop``, which the
environments' kinematic mode calls directly), used by the paper reproductions, so that
there is one definition of "what happened during a step".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import _kernel
from safe_joint_env.bounds import _as_float_array, _check_dt
from safe_joint_env.errors import StateError
from safe_joint_env.limits import JointLimits

__all__ = [
    "ACC_APPLIED",
    "ACC_COMMAND",
    "ACC_NONE",
    "ACC_REALISED",
    "StepExtremes",
    "excess_into",
    "integrate",
    "limit_rows",
    "step_extremes",
    "zoh_into",
    "zoh_step",
]

#: Which acceleration `excess_into` holds against ``ddq_max``: the realised peak, the
#: executed command less the disturbance, the shield's applied command, or none.
ACC_REALISED, ACC_COMMAND, ACC_APPLIED, ACC_NONE = (
    _kernel.ACC_REALISED,
    _kernel.ACC_COMMAND,
    _kernel.ACC_APPLIED,
    _kernel.ACC_NONE,
)


class StepExtremes(NamedTuple):
    """Extremes of the continuous trajectory over one step, arrays of the state's shape.

    Attributes:
        q_min: Smallest position reached on [0, dt], rad.
        q_max: Largest position reached on [0, dt], rad.
        dq_abs_max: Largest |velocity| on [0, dt], rad/s (at an end: velocity is linear).
    """

    q_min: NDArray[np.float64]
    q_max: NDArray[np.float64]
    dq_abs_max: NDArray[np.float64]


def _zoh(q: ArrayLike, dq: ArrayLike, acc: ArrayLike, dt: float) -> tuple[NDArray, ...]:
    """The step's kernel call on validated input (real, finite, broadcastable; dt > 0)."""
    dt = _check_dt(dt)
    names = ("q", "dq", "acc")
    arrs = [_as_float_array(x, name) for x, name in zip((q, dq, acc), names, strict=True)]
    for name, a in zip(names, arrs, strict=True):
        if not np.isfinite(a).all():
            idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0]) if a.ndim else ()
            where = f"[{', '.join(map(str, idx))}] (joint {idx[-1]})" if idx else ""
            raise StateError(f"Expected finite {name}, got {name}{where}={a[idx]}")
    try:
        q, dq, acc = np.broadcast_arrays(*arrs)
    except ValueError:
        shapes = ", ".join(f"{n} {a.shape}" for n, a in zip(names, arrs, strict=True))
        raise StateError(f"Expected q, dq and acc to broadcast together, got {shapes}") from None
    shape = q.shape
    flat = [np.ascontiguousarray(a).reshape(-1) for a in (q, dq, acc)]
    outs = [np.empty(flat[0].shape) for _ in range(5)]
    _kernel.zoh_loop(*flat, dt, *outs)
    return tuple(o.reshape(shape) for o in outs)


def integrate(
    q: ArrayLike, dq: ArrayLike, acc: ArrayLike, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact zero-order hold of the double integrator for one step, Eq. (4).

    Args:
        q: Positions, rad, shape (..., n).
        dq: Velocities, rad/s, same shape.
        acc: Acceleration actually applied (command plus disturbance), rad/s^2.
        dt: Step duration, s.

    Returns:
        ``(q_next, dq_next)``: ``q + dt dq + dt^2/2 acc`` and ``dq + dt acc``.

    Raises:
        TypeError: non-real input (complex, object, strings, bool), or ``dt`` not a number.
        StateError: (a ``ValueError``) non-finite ``q``, ``dq`` or ``acc`` (the index in
            that argument and its joint named), or shapes that do not broadcast.
        SafeJointError: (a ``ValueError``, StateError's parent) ``dt`` not finite and > 0.

    `step_extremes` and `zoh_step` check the same.

    Example:
        >>> q1, dq1 = integrate([0.0], [1.0], [2.0], 0.5)
        >>> q1, dq1
        (array([0.75]), array([2.]))
    """
    q1, dq1, *_ = _zoh(q, dq, acc, dt)
    return q1, dq1


def step_extremes(q: ArrayLike, dq: ArrayLike, acc: ArrayLike, dt: float) -> StepExtremes:
    """Position range and peak speed of one constant-acceleration step, analytically.

    The position is a parabola in t; its vertex ``t* = -dq / acc`` counts when it
    lies inside (0, dt), so a limit crossed and re-crossed within the step is seen.

    Example:
        >>> ext = step_extremes([0.0], [1.0], [-10.0], 0.25)  # turns at t = 0.1 s
        >>> ext.q_max, ext.q_min, ext.dq_abs_max
        (array([0.05]), array([-0.0625]), array([1.5]))
    """
    _, _, lo, hi, vmax = _zoh(q, dq, acc, dt)
    return StepExtremes(lo, hi, vmax)


def zoh_step(
    q: ArrayLike, dq: ArrayLike, acc: ArrayLike, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], StepExtremes]:
    """`integrate` and `step_extremes` in one pass: ``(q_next, dq_next, extremes)``."""
    q1, dq1, lo, hi, vmax = _zoh(q, dq, acc, dt)
    return q1, dq1, StepExtremes(lo, hi, vmax)


def zoh_into(
    q: NDArray[np.float64],
    dq: NDArray[np.float64],
    acc: NDArray[np.float64],
    dt: float,
    q1: NDArray[np.float64],
    dq1: NDArray[np.float64],
    q_min: NDArray[np.float64],
    q_max: NDArray[np.float64],
    dq_abs_max: NDArray[np.float64],
) -> None:
    """`zoh_step` and `step_extremes` of one state into given arrays: the envs' fast path.

    Unchecked: every array is C-contiguous float64 of one shape (n,), ``dt > 0``, and the
    caller has checked the inputs (the envs check the action; their state is finite).
    Writes the state after ``dt`` (``q1``, ``dq1``) and the step's extremes.
    """
    _kernel.zoh_loop(q, dq, acc, dt, q1, dq1, q_min, q_max, dq_abs_max)


def limit_rows(limits: JointLimits) -> NDArray[np.float64]:
    """The (4, n) rows ``q_min, q_max, dq_max, ddq_max`` that `excess_into` takes."""
    rows = np.empty((4, limits.n))
    rows[_kernel.L_QMIN] = limits.q_min
    rows[_kernel.L_QMAX] = limits.q_max
    rows[_kernel.L_DQMAX] = limits.dq_max
    rows[_kernel.L_DDQMAX] = limits.ddq_max
    return rows


def excess_into(
    q_lo: NDArray[np.float64],
    q_hi: NDArray[np.float64],
    dq_abs: NDArray[np.float64],
    acc: NDArray[np.float64],
    w: NDArray[np.float64],
    saturated: NDArray[np.bool_],
    rows: NDArray[np.float64],
    mode: int,
    out: NDArray[np.float64],
) -> tuple[float, float, float, float]:
    """Each joint's excess over its limits in one step, into ``out`` (4, n): the monitor's path.

    Rows of ``out``: position (rad), velocity (rad/s), acceleration (rad/s^2; which one:
    ``mode``, one of ``ACC_*``, with ``w`` the injected disturbance taken off), torque
    (1.0 where ``saturated``). A NaN extreme counts as an infinite excess. Unchecked:
    (n,) float64 arrays (``saturated`` bool), ``rows`` from `limit_rows`.

    Returns:
        The largest entry of each row.
    """
    return _kernel.excess_loop(q_lo, q_hi, dq_abs, acc, w, saturated, rows, mode, out)
