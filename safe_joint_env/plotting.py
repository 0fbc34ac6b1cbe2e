"""Plots of one joint's robust viability kernel and bound regions (matplotlib, optional).

``pip install matplotlib`` (the ``train`` extra has it). Everything here works on one
joint of a :class:`JointLimits`; the numbers come from the library's own functions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safe_joint_env.bounds import Constraint, acc_bounds_detail
from safe_joint_env.limits import JointLimits

__all__ = [
    "REGION_NAMES",
    "kernel_boundary",
    "plot_kernel",
    "plot_regions",
    "plot_rollout",
    "region_map",
]

#: Fig. 2's regions: which upper bound dominates (0 and 1: outside the kernel).
REGION_NAMES = ("unreachable", "not viable", "position", "velocity", "acceleration", "viability")
_REGION_OF = {
    int(Constraint.POSITION): 2,
    int(Constraint.VELOCITY): 3,
    int(Constraint.ACCELERATION): 4,
    int(Constraint.VIABILITY): 5,
}


def _one(limits: JointLimits, joint: int) -> JointLimits:
    if not 0 <= joint < limits.n:
        raise ValueError(f"Expected joint in [0, {limits.n}), got {joint}")
    lim = limits.select([joint])
    if not (np.isfinite(lim.q_min[0]) and np.isfinite(lim.q_max[0])):
        raise ValueError(f"Plots need finite position limits; {limits.label(joint)} has none")
    return lim


def kernel_boundary(
    limits: JointLimits, w_max: float = 0.0, joint: int = 0, points: int = 400
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The robust kernel's edge for one joint: ``(q, dq_low, dq_high)``, Eq. (9)-(11).

    ``dq_high = min(dq_max, sqrt(2 (ddq_max - w_max) (q_max - q)))`` and symmetrically.
    """
    lim = _one(limits, joint)
    q = np.linspace(lim.q_min[0], lim.q_max[0], points)
    brake = lim.ddq_max[0] - w_max
    hi = np.minimum(lim.dq_max[0], np.sqrt(2 * brake * np.maximum(lim.q_max[0] - q, 0)))
    lo = np.maximum(-lim.dq_max[0], -np.sqrt(2 * brake * np.maximum(q - lim.q_min[0], 0)))
    return q, lo, hi


def region_map(
    limits: JointLimits, dt: float, w_max: float = 0.0, joint: int = 0, resolution: int = 300
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int8]]:
    """Fig. 2: the (q, dq) plane split by which upper bound dominates.

    Returns ``(q, dq, region)`` on a grid covering 1.2x the feasible box; ``region``
    indexes :data:`REGION_NAMES` (0 outside the feasible set, 1 feasible but not
    viable, 2-5 the dominating upper bound: position, velocity, acceleration, viability).
    """
    lim = _one(limits, joint)
    q_r = lim.q_max[0] - lim.q_min[0]
    qs = np.linspace(lim.q_min[0] - 0.1 * q_r, lim.q_max[0] + 0.1 * q_r, resolution)
    dqs = np.linspace(-1.2 * lim.dq_max[0], 1.2 * lim.dq_max[0], resolution)
    q, dq = np.meshgrid(qs, dqs)
    d = acc_bounds_detail(q[..., None], dq[..., None], lim, dt, w_max)
    feasible = (q >= lim.q_min[0]) & (q <= lim.q_max[0]) & (np.abs(dq) <= lim.dq_max[0])
    region = np.vectorize(_REGION_OF.get, otypes=[np.int8])(d.active_upper[..., 0].astype(int), 1)
    region = np.where(d.viable[..., 0], region, 1).astype(np.int8)
    region = np.where(feasible, region, 0).astype(np.int8)
    return q, dq, region


def plot_kernel(
    limits: JointLimits, w_max: Sequence[float] = (0.0,), joint: int = 0, ax: Any = None
) -> Any:
    """Fig. 1: the feasible box and the robust kernel's edge for each ``w_max``."""
    import matplotlib.pyplot as plt

    lim = _one(limits, joint)
    ax = ax or plt.gca()
    qn, qx, vx = lim.q_min[0], lim.q_max[0], lim.dq_max[0]
    ax.plot([qn, qx, qx, qn, qn], [-vx, -vx, vx, vx, -vx], "k-", lw=1, label="feasible set")
    for w in w_max:
        q, lo, hi = kernel_boundary(limits, w, joint)
        (line,) = ax.plot(q, hi, label=f"kernel, w_max = {w:.3g} rad/s²")
        ax.plot(q, lo, color=line.get_color())
        ax.fill_between(q, lo, hi, color=line.get_color(), alpha=0.12)
    ax.set(xlabel="q [rad]", ylabel="dq [rad/s]")
    ax.legend(loc="lower left", fontsize=8)
    return ax


def plot_regions(
    limits: JointLimits,
    dt: float,
    w_max: float = 0.0,
    joint: int = 0,
    ax: Any = None,
    resolution: int = 300,
) -> Any:
    """Fig. 2: regions of the (q, dq) plane by dominating upper bound (see :func:`region_map`)."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    ax = ax or plt.gca()
    q, dq, region = region_map(limits, dt, w_max, joint, resolution)
    colors = ["#dddddd", "#888888", "#1f77b4", "#2ca02c", "#ff7f0e", "#d62728"]
    ax.pcolormesh(q, dq, region, cmap=ListedColormap(colors), vmin=-0.5, vmax=5.5, shading="auto")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colors]
    ax.legend(
        handles, [f"{i}: {n}" for i, n in enumerate(REGION_NAMES)], loc="lower left", fontsize=7
    )
    ax.set(xlabel="q [rad]", ylabel="dq [rad/s]")
    return ax


def plot_rollout(
    rollout: Any, joint: int = 0, axes: Any = None, title: str = "", acceleration: bool = False
) -> Any:
    """Position and velocity (and optionally acceleration) of one joint against time, limits drawn.

    ``rollout`` is a :class:`safe_joint_env.paper.Rollout`. The position band shows the
    continuous-time range within each step, so violations between steps are visible.
    """
    import matplotlib.pyplot as plt

    rows = 3 if acceleration else 2
    if axes is None:
        _, axes = plt.subplots(rows, 1, figsize=(7, 2.2 * rows), sharex=True)
    lim = rollout.limits
    t = rollout.t
    ax = axes[0]
    ax.fill_between(
        t,
        rollout.q_lo[:, joint],
        rollout.q_hi[:, joint],
        step="post",
        alpha=0.3,
        label="within step",
    )
    ax.plot(t, rollout.q[:, joint], lw=1, label="q")
    for v in (lim.q_min[joint], lim.q_max[joint]):
        ax.axhline(v, color="r", ls="--", lw=1)
    ax.set_ylabel("q [rad]")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(title)
    ax = axes[1]
    ax.plot(t, rollout.dq[:, joint], lw=1)
    for v in (-lim.dq_max[joint], lim.dq_max[joint]):
        ax.axhline(v, color="r", ls="--", lw=1)
    ax.set_ylabel("dq [rad/s]")
    if acceleration:
        ax = axes[2]
        ax.step(t, rollout.acc[:, joint], where="post", lw=1, label="command")
        ax.step(t, rollout.lower[:, joint], where="post", lw=0.8, ls=":", label="lower")
        ax.step(t, rollout.upper[:, joint], where="post", lw=0.8, ls=":", label="upper")
        for v in (-lim.ddq_max[joint], lim.ddq_max[joint]):
            ax.axhline(v, color="r", ls="--", lw=1)
        ax.set_ylabel("ddq [rad/s²]")
        ax.legend(loc="lower right", fontsize=7)
    axes[-1].set_xlabel("t [s]")
    return axes
