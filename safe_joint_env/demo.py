"""Print the paper's tests (Sec. IV) as a table: violations per method.

Run: ``python -m safe_joint_env.demo``.
"""

from __future__ import annotations

import argparse

from safe_joint_env.paper import SHIELD_METHODS, baxter_test, single_joint_test


def main(argv: list[str] | None = None) -> int:
    """Run the single-joint and Baxter tests and print violations per method."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=10_000, help="single-joint steps (dt 0.1 s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    rows = []
    for dist in ("uniform", "constant"):
        for method in SHIELD_METHODS:
            s = single_joint_test(method, dist, steps=args.steps, seed=args.seed).summary()
            rows.append((f"single joint, {dist} w", method, s))
    for method in SHIELD_METHODS:
        rows.append(("Baxter 7-DoF, w = +0.33 ddq_max", method, baxter_test(method).summary()))

    head = (
        "test",
        "method",
        "steps",
        "pos. viol. steps",
        "vel. viol. steps",
        "max pos. excess [rad]",
        "max vel. excess [rad/s]",
    )
    print("Continuous-time limit violations, disturbance bound w_max = ddq_max/3 (Baxter 0.33)")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for test, method, s in rows:
        print(
            f"| {test} | {method} | {s['steps']} | {s['position_violation_steps']} | "
            f"{s['velocity_violation_steps']} | {s['max_position_excess']:.3g} | "
            f"{s['max_velocity_excess']:.3g} |"
        )
    print("(a step counts as violating when the excess is above 1e-9, i.e. beyond rounding)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
