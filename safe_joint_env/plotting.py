"""Plots of one joint's robust viability kernel and bound regions (matplotlib, optional).

``pip install matplotlib`` (the ``train`` extra has it). Everything here works on one
joint of a `JointLimits`; the numbers come from the library's own functions.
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
    "SHIELD_COLORS",
    "bar_chart",
    "kernel_boundary",
    "plot_kernel",
    "plot_regions",
    "plot_rollout",
    "region_map",
    "shield_color",
]

#: One colour per shield setting, the same in every figure of the project (mostly the
#: colour-blind-safe Okabe-Ito palette). Unknown names get a fixed colour from
#: `shield_color`; a new setting gets its entry here.
SHIELD_COLORS: dict[str, str] = {
    "none": "#D55E00",  # vermillion: unshielded
    "naive": "#E69F00",  # orange
    "nominal": "#009E73",  # bluish green
    "robust": "#0072B2",  # blue
    "endstops": "#CC79A7",  # reddish purple
    "penalty": "#56B4E9",  # sky blue
    "lagrangian": "#7F3C8D",  # dark purple
}
_EXTRA_COLORS = ("#000000", "#999999", "#8C564B", "#BCBD22", "#17BECF", "#F0E442")

#: Fig. 2's regions: which upper bound dominates (0 and 1: outside the kernel).
REGION_NAMES = ("unreachable", "not viable", "position", "velocity", "acceleration", "viability")
_REGION_OF = {
    int(Constraint.POSITION): 2,
    int(Constraint.VELOCITY): 3,
    int(Constraint.ACCELERATION): 4,
    int(Constraint.VIABILITY): 5,
}


def shield_color(name: str) -> str:
    """The colour of a shield setting: `SHIELD_COLORS`, else a fixed one per name.

    The fallback depends on the name only (a CRC of it), never on plotting order, so a
    new setting keeps its colour across figures until it gets an entry of its own.
    """
    import zlib

    if name in SHIELD_COLORS:
        return SHIELD_COLORS[name]
    return _EXTRA_COLORS[zlib.crc32(name.encode()) % len(_EXTRA_COLORS)]


def bar_chart(
    ax: Any,
    labels: Sequence[str],
    means: Sequence[float],
    stds: Sequence[float] | None = None,
    *,
    fraction: bool = False,
    ylabel: str = "",
    title: str = "",
    fmt: str = ".2f",
) -> Any:
    """Bars of one metric per shield setting, each in its `shield_color`.

    Error bars are ``+-std`` (NaN std, e.g. one seed: none), clipped to ``[0, 1]`` when
    ``fraction``. Every bar is labelled with its value, so a zero bar is visible; x tick
    labels are rotated when there are many.
    """
    means_a = np.asarray(means, dtype=np.float64)
    x = np.arange(len(labels))
    colors = [shield_color(lab) for lab in labels]
    yerr = None
    if stds is not None:
        std = np.nan_to_num(np.asarray(stds, dtype=np.float64), nan=0.0)
        lower, upper = std.copy(), std.copy()
        if fraction:
            lower = np.minimum(std, np.clip(means_a, 0.0, 1.0))
            upper = np.minimum(std, 1.0 - np.clip(means_a, 0.0, 1.0))
        yerr = np.vstack([lower, upper])
    ax.bar(x, np.nan_to_num(means_a), color=colors, edgecolor="black", linewidth=0.6,
           yerr=yerr, capsize=4, error_kw={"elinewidth": 1})  # fmt: skip
    up = yerr[1] if yerr is not None else np.zeros(len(x))
    down = yerr[0] if yerr is not None else np.zeros(len(x))
    finite = np.isfinite(means_a)
    hi = float(np.max(np.where(finite, means_a + up, 0.0), initial=0.0))
    lo = float(np.min(np.where(finite, means_a - down, 0.0), initial=0.0))
    for xi, m, u, d in zip(x, means_a, up, down, strict=True):
        text = "n/a" if not np.isfinite(m) else f"{m:{fmt}}"
        if np.isfinite(m) and m < 0:  # below the bar's end and its error bar
            ax.annotate(text, (xi, m - d), xytext=(0, -3), textcoords="offset points",
                        ha="center", va="top", fontsize=8)  # fmt: skip
        else:
            ax.annotate(text, (xi, (m if np.isfinite(m) else 0.0) + u), xytext=(0, 3),
                        textcoords="offset points", ha="center", va="bottom", fontsize=8)  # fmt: skip
    ax.set_xticks(x, labels, rotation=30 if len(labels) > 4 else 0,
                  ha="right" if len(labels) > 4 else "center")  # fmt: skip
    if fraction:
        ax.set_ylim(0.0, 1.12)
    else:
        span = (hi - lo) or 1.0
        ax.set_ylim(lo - 0.15 * span if lo < 0 else 0.0, hi + 0.15 * span if hi > 0 else 0.0)
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    return ax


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
    indexes `REGION_NAMES` (0 outside the feasible set, 1 feasible but not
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
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8)  # below
    return ax


def plot_regions(
    limits: JointLimits,
    dt: float,
    w_max: float = 0.0,
    joint: int = 0,
    ax: Any = None,
    resolution: int = 300,
) -> Any:
    """Fig. 2: regions of the (q, dq) plane by dominating upper bound (see `region_map`)."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    ax = ax or plt.gca()
    q, dq, region = region_map(limits, dt, w_max, joint, resolution)
    colors = ["#dddddd", "#888888", "#1f77b4", "#2ca02c", "#ff7f0e", "#d62728"]
    ax.pcolormesh(q, dq, region, cmap=ListedColormap(colors), vmin=-0.5, vmax=5.5, shading="auto")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colors]
    ax.legend(
        handles,
        [f"{i}: {n}" for i, n in enumerate(REGION_NAMES)],
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        fontsize=8,
        borderaxespad=0.0,
    )
    ax.set(xlabel="q [rad]", ylabel="dq [rad/s]")
    return ax


def plot_rollout(
    rollout: Any, joint: int = 0, axes: Any = None, title: str = "", acceleration: bool = False
) -> Any:
    """Position and velocity (and optionally acceleration) of one joint against time, limits drawn.

    ``rollout`` is a `safe_joint_env.paper.Rollout`. The position band shows the
    continuous-time range within each step, so violations between steps are visible.
    """
    import matplotlib.pyplot as plt

    rows = 3 if acceleration else 2
    if axes is None:
        _, axes = plt.subplots(rows, 1, figsize=(8, 2.3 * rows), sharex=True)
    lim = rollout.limits
    t = rollout.t
    limit_style = {"color": "#D55E00", "ls": "--", "lw": 1.2, "zorder": 2}
    legend = {
        "loc": "upper left",
        "bbox_to_anchor": (1.01, 1.0),
        "fontsize": 8,
        "borderaxespad": 0.0,
    }
    ax = axes[0]
    ax.fill_between(t, rollout.q_lo[:, joint], rollout.q_hi[:, joint], step="post",
                    color="#0072B2", alpha=0.25, lw=0, label="range within step")  # fmt: skip
    ax.plot(t, rollout.q[:, joint], color="#0072B2", lw=1.2, label="q at steps")
    ax.axhline(lim.q_min[joint], label="limits", **limit_style)
    ax.axhline(lim.q_max[joint], **limit_style)
    ax.set_ylabel("q [rad]")
    ax.legend(**legend)
    ax.set_title(title)
    ax = axes[1]
    ax.plot(t, rollout.dq[:, joint], color="#0072B2", lw=1.2, label="dq")
    ax.axhline(-lim.dq_max[joint], label="limits", **limit_style)
    ax.axhline(lim.dq_max[joint], **limit_style)
    ax.set_ylabel("dq [rad/s]")
    ax.legend(**legend)
    if acceleration:
        ax = axes[2]
        # The command often sits on a bound: bounds as lines, the command as dots on them.
        ax.step(t, rollout.lower[:, joint], where="post", color="#009E73", lw=1.4,
                label="lower bound", zorder=3)  # fmt: skip
        ax.step(t, rollout.upper[:, joint], where="post", color="#CC79A7", lw=1.4,
                label="upper bound", zorder=3)  # fmt: skip
        ax.plot(t, rollout.acc[:, joint], "o", color="#000000", ms=2.8, label="command",
                zorder=4)  # fmt: skip
        ax.axhline(-lim.ddq_max[joint], label="limits", **limit_style)
        ax.axhline(lim.ddq_max[joint], **limit_style)
        ax.set_ylabel("ddq [rad/s²]")
        ax.legend(**legend)
    axes[-1].set_xlabel("t [s]")
    return axes
