"""Print the paper's tests (Sec. IV) as a table: violations per method.

Run: ``python -m safe_joint_env.demo``. The same table as ``violations.md`` of
``python -m safe_joint_env.reproduce``, without the figures.
"""

from __future__ import annotations

import argparse

from safe_joint_env.reproduce import violation_rows, violations_table


def main(argv: list[str] | None = None) -> int:
    """Run the single-joint and Baxter tests and print violations per method."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=10_000, help="single-joint steps (dt 0.1 s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print("Continuous-time limit violations, disturbance bound w_max = ddq_max/3 (Baxter 0.33)")
    print(violations_table(violation_rows(args.steps, args.seed)), end="")
    print("(a step counts as violating when the excess is above 1e-9, i.e. beyond rounding)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
