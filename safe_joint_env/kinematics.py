"""Double-integrator step and its continuous-time extremes (Eq. 1 and 4).

Shared by the environments' kinematic mode, the violation monitor and the paper
reproductions, so that there is one definition of "what happened during a step".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import _kernel

__all__ = ["StepExtremes", "integrate", "step_extremes", "zoh_step"]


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
    q, dq, acc = np.broadcast_arrays(
        np.asarray(q, dtype=np.float64),
        np.asarray(dq, dtype=np.float64),
        np.asarray(acc, dtype=np.float64),
    )
    shape = q.shape
    flat = [np.ascontiguousarray(a).reshape(-1) for a in (q, dq, acc)]
    outs = [np.empty(flat[0].shape) for _ in range(5)]
    _kernel.zoh_loop(*flat, float(dt), *outs)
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
    """:func:`integrate` and :func:`step_extremes` in one pass: ``(q_next, dq_next, extremes)``."""
    q1, dq1, lo, hi, vmax = _zoh(q, dq, acc, dt)
    return q1, dq1, StepExtremes(lo, hi, vmax)
