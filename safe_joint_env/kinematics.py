"""Double-integrator step and its continuous-time extremes (Eq. 1 and 4).

Shared by the environments' kinematic mode, the violation monitor and the paper
reproductions, so that there is one definition of "what happened during a step".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["StepExtremes", "integrate", "step_extremes"]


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
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    acc = np.asarray(acc, dtype=np.float64)
    return q + dt * dq + (0.5 * dt * dt) * acc, dq + dt * acc


def step_extremes(q: ArrayLike, dq: ArrayLike, acc: ArrayLike, dt: float) -> StepExtremes:
    """Position range and peak speed of one constant-acceleration step, analytically.

    The position is a parabola in t; its vertex ``t* = -dq / acc`` counts when it
    lies inside (0, dt), so a limit crossed and re-crossed within the step is seen.

    Example:
        >>> ext = step_extremes([0.0], [1.0], [-10.0], 0.25)  # turns at t = 0.1 s
        >>> ext.q_max, ext.q_min, ext.dq_abs_max
        (array([0.05]), array([-0.0625]), array([1.5]))
    """
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    acc = np.asarray(acc, dtype=np.float64)
    q1, dq1 = integrate(q, dq, acc, dt)
    lo = np.minimum(q, q1)
    hi = np.maximum(q, q1)
    turning = dq * acc < 0.0  # velocity sign changes if the vertex comes before dt
    safe_acc = np.where(turning, acc, 1.0)
    t_star = np.where(turning, -dq / safe_acc, 0.0)
    inside = turning & (t_star < dt)
    q_star = q - 0.5 * dq * dq / safe_acc
    lo = np.where(inside, np.minimum(lo, q_star), lo)
    hi = np.where(inside, np.maximum(hi, q_star), hi)
    return StepExtremes(lo, hi, np.maximum(np.abs(dq), np.abs(dq1)))
