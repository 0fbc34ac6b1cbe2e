"""Whether a step's realised disturbance stayed within a shield's budget (from ``info``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from safe_joint_env.wrappers._contract import stack
from safe_joint_env.wrappers.keys import (
    ACC_ERROR_MAX,
    DISTURBANCE_OVER_BUDGET,
    DISTURBANCE_W,
    Q_ZOH_ERROR,
)

__all__ = [DISTURBANCE_OVER_BUDGET, "find_disturbance_bound", "measurement"]


def disturbance_over_budget(
    info: dict[str, Any], budget: NDArray[np.float64], dt: float | None = None
) -> bool | None:
    """Whether a step's realised disturbance exceeded the shield's budget, if it is reported.

    The realised disturbance of the step is bounded by ``|disturbance_w|`` (the
    `AccelerationDisturbance` wrapper's ``w``) plus ``acc_error_max`` (the env's
    largest |realised - commanded| acceleration, torque-driven envs) plus, with the
    control period ``dt``, ``2 |q_zoh_error| / dt^2`` (the integrator's position error
    over the step as the acceleration held over the step that moves as far; MuJoCo's
    Euler substeps: ``(h / dt) a``); ``budget`` is the shield's ``w_max`` (+ rounding
    slack), rad/s^2, shape (..., n).

    Returns:
        None when neither ``disturbance_w`` nor ``acc_error_max`` is in ``info``; else
        True when some joint exceeds ``budget`` or a measurement cannot be trusted
        (fails closed): a non-finite ``disturbance_w`` or ``q_zoh_error``, a non-finite
        or negative ``acc_error_max``.

    Raises:
        ValueError: a key holds something other than numbers, or a shape that does not
            broadcast to the budget's (both named).
    """
    w = info.get(DISTURBANCE_W)
    e = info.get(ACC_ERROR_MAX)
    if w is None and e is None:
        return None
    r = np.zeros(np.shape(budget))
    bad = False
    for key, value in ((DISTURBANCE_W, w), (ACC_ERROR_MAX, e)):
        if value is None:
            continue
        a = measurement(info, key, np.shape(budget))
        bad = bad or not np.isfinite(a).all() or (key == ACC_ERROR_MAX and bool((a < 0).any()))
        r = r + (np.abs(a) if key == DISTURBANCE_W else a)
    if dt is not None and info.get(Q_ZOH_ERROR) is not None:
        z = measurement(info, Q_ZOH_ERROR, np.shape(budget))
        bad = bad or not np.isfinite(z).all()
        r = r + 2.0 * np.abs(z) / (dt * dt)
    return bool(bad or np.any(r > budget))


def measurement(
    info: dict[str, Any], key: str, shape: tuple[int, ...] | None = None
) -> NDArray[np.float64]:
    """``info[key]`` as float64 (broadcastable to ``shape`` if given), or a ValueError naming the key."""
    value = info[key]
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf":  # strings, objects, None: not a measurement
            raise TypeError(raw.dtype)
        a = raw.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected info[{key!r}] to be numbers, got {value!r}") from exc
    if shape is None:
        return a
    try:
        if a.size == 0:
            raise ValueError
        np.broadcast_to(a, shape)  # one way: a scalar or (n,) for (n,), never wider
    except ValueError:
        raise ValueError(
            f"Expected info[{key!r}] to have shape {shape} (or broadcast to it), got {a.shape}"
        ) from None
    return a


def find_disturbance_bound(env: Any, budget: NDArray[np.float64]) -> bool:
    """True when the `AccelerationDisturbance` wrappers below bound ``|w|`` within ``budget``.

    (Each one's ``w`` is checked against its own ``w_max`` every step; stacked ones add
    up, so the sum of their ``w_max`` is compared. The shield then needs no per-step
    comparison of ``disturbance_w``.)
    """
    total = None
    for level in stack(env):
        w_max = getattr(level, "w_max", None)
        if type(level).__name__ == "AccelerationDisturbance" and w_max is not None:
            w = np.asarray(w_max, dtype=np.float64)
            total = w if total is None else total + w
    return total is not None and bool(np.all(total <= budget))
