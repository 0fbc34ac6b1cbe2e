"""Regenerate the paper's figures and tables: ``python -m safe_joint_env.reproduce --out DIR``.

Writes ``fig1_kernel.png``, ``fig2_regions.png``, ``fig3..6_single_joint_*.png``,
``fig7..9_baxter_*.png``, ``violations.md`` (per test and method: steps with a
position or velocity violation and the largest excess, in continuous time) and
``max_disturbance.md`` (the paper's and the multistep admissible bounds).
"""

from __future__ import annotations

import argparse
import pathlib

from safe_joint_env.bounds import max_disturbance
from safe_joint_env.limits import JointLimits
from safe_joint_env.paper import (
    BAXTER_DT,
    BAXTER_LIMITS,
    SHIELD_METHODS,
    SINGLE_JOINT_DT,
    SINGLE_JOINT_LIMITS,
    Rollout,
    baxter_test,
    single_joint_test,
)

#: Fig. 2's caption: q in [-0.5, 0.5] rad, dq_max 2 rad/s, ddq_max 10 rad/s^2, dt 0.1 s.
FIG2_LIMITS = JointLimits(q_min=-0.5, q_max=0.5, dq_max=2.0, ddq_max=10.0)
FIG2_DT = 0.1
PANDA_LIMITS = JointLimits(
    q_min=[-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    q_max=[2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    dq_max=[2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
    ddq_max=[15, 7.5, 10, 12.5, 15, 20, 20],
)


def violation_rows(steps: int = 10_000, seed: int = 0) -> list[tuple[str, str, Rollout]]:
    """The rollouts of Sec. IV: single joint (uniform and constant worst case) and Baxter."""
    rows = []
    for dist in ("uniform", "constant"):
        for m in SHIELD_METHODS:
            rows.append(
                (f"single joint, {dist} w", m, single_joint_test(m, dist, steps=steps, seed=seed))
            )
    for m in SHIELD_METHODS:
        rows.append(("Baxter, w = +0.33 ddq_max", m, baxter_test(m)))
    return rows


def violations_table(rows: list[tuple[str, str, Rollout]]) -> str:
    """Markdown table: steps with a position/velocity violation and the largest excess."""
    out = [
        "| test | method | steps | steps with position violation | steps with velocity violation "
        "| max position excess [rad] | max velocity excess [rad/s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for test, m, r in rows:
        s = r.summary()
        out.append(
            f"| {test} | {m} | {s['steps']} | {s['position_violation_steps']} | {s['velocity_violation_steps']} "
            f"| {s['max_position_excess']:.3g} | {s['max_velocity_excess']:.3g} |"
        )
    return "\n".join(out) + "\n"


def bounds_table() -> str:
    """Markdown table of max_disturbance / ddq_max, paper vs multistep, for the paper's and the Panda's limits."""
    cases = [
        ("single joint (Sec. IV-A)", SINGLE_JOINT_LIMITS, SINGLE_JOINT_DT),
        ("Fig. 2", FIG2_LIMITS, FIG2_DT),
        ("Baxter (Sec. IV-B)", BAXTER_LIMITS, BAXTER_DT),
        ("Panda", PANDA_LIMITS, 0.05),
        ("Panda", PANDA_LIMITS, 0.1),
    ]
    out = [
        "| limits | dt [s] | paper: min(a1, a2, 1/3) per joint | multistep: min(a1, a2) per joint |",
        "|---|---|---|---|",
    ]
    for name, lim, dt in cases:
        p = max_disturbance(lim, dt) / lim.ddq_max
        m = max_disturbance(lim, dt, bound="multistep") / lim.ddq_max
        out.append(
            f"| {name} | {dt} | {', '.join(f'{x:.3f}' for x in p)} | {', '.join(f'{x:.3f}' for x in m)} |"
        )
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write every figure and table into ``--out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safe_joint_env.plotting import plot_kernel, plot_regions, plot_rollout

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="results/paper")
    ap.add_argument("--steps", type=int, default=10_000, help="single-joint steps for the table")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    lim = SINGLE_JOINT_LIMITS
    fig, ax = plt.subplots(figsize=(6, 4))
    plot_kernel(lim, (0.0, float(lim.ddq_max[0]) / 3), ax=ax)
    ax.set_title("Fig. 1: robust viability kernel, w = 0 and w = ddq_max/3")
    fig.tight_layout()
    fig.savefig(out / "fig1_kernel.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    plot_regions(FIG2_LIMITS, FIG2_DT, float(FIG2_LIMITS.ddq_max[0]) / 3, ax=ax, resolution=400)
    ax.set_title("Fig. 2: dominating upper bound (w = ddq_max/3)")
    fig.tight_layout()
    fig.savefig(out / "fig2_regions.png", dpi=120)
    plt.close(fig)

    figs = [
        ("fig3_single_joint_nominal_uniform.png", "nominal", "uniform"),
        ("fig4_single_joint_robust_uniform.png", "robust", "uniform"),
        ("fig5_single_joint_nominal_worst_case.png", "nominal", "constant"),
        ("fig6_single_joint_robust_worst_case.png", "robust", "constant"),
    ]
    for name, m, dist in figs:
        r = single_joint_test(m, dist, steps=100, seed=0)
        axes = plot_rollout(
            r, title=f"single joint, {m}, {'random' if dist == 'uniform' else 'worst-case'} w"
        )
        axes[0].figure.tight_layout()
        axes[0].figure.savefig(out / name, dpi=120)
        plt.close(axes[0].figure)
    for i, m in enumerate(SHIELD_METHODS):
        r = baxter_test(m)
        axes = plot_rollout(r, joint=0, title=f"Baxter joint 0, {m}", acceleration=True)
        axes[0].figure.tight_layout()
        axes[0].figure.savefig(out / f"fig{7 + i}_baxter_{m}.png", dpi=120)
        plt.close(axes[0].figure)

    table = violations_table(violation_rows(args.steps))
    (out / "violations.md").write_text(table)
    bounds = bounds_table()
    (out / "max_disturbance.md").write_text(bounds)
    print(table)
    print(bounds)
    print(f"figures and tables in {out}: {', '.join(sorted(p.name for p in out.iterdir()))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["bounds_table", "main", "violation_rows", "violations_table"]
