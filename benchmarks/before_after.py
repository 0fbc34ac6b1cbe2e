"""Two source trees timed in one run: per-step, adapter, core and training figures.

``python -m benchmarks.before_after --before DIR --after DIR [--rounds 5]
[--train-steps 16384] [--out FILE]``. Each tree is a checkout of a commit with
``safe_joint_env/envs`` and ``safe_joint_env/train`` linked to its ``envs/`` and
``train/`` (the package layout), e.g.::

    git worktree add --detach /tmp/before 7976c4e
    ln -s ../envs /tmp/before/safe_joint_env/envs; ln -s ../train /tmp/before/safe_joint_env/train

Every round runs `benchmarks/_probe.py` once per tree in a fresh process, the order
alternating between rounds; each probe interleaves its own baseline (the bare env) with
the shielded variants. The figures are CPU time of the probe process
(``time.process_time``), so other load on a shared machine enters less; each row is the
median over rounds. The PPO rows are env steps per CPU-second, none and robust in the
same process after a warm-up run, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys

PROBE = pathlib.Path(__file__).with_name("_probe.py")

ROWS = (
    ("core_acc_bounds_ns", "core: `acc_bounds(q, dq, ...)`, 2e5 x 7 states", "ns/joint"),
    ("core_object_ns", "core: `AccelerationBounds(...)(q, dq)`", "ns/joint"),
    ("core_object_out_ns", "core: the same into `out=`", "ns/joint"),
    ("env_step_us", "PandaReach env step (kinematic), bare", "us"),
    ("torque_step_us", "PlanarReach env step (torque), bare", "us"),
    ("shield_full_us", "JointLimitShield extra per step, info='full'", "us"),
    ("shield_lean_us", "JointLimitShield extra per step, info='lean'", "us"),
    ("gym_vec_bare_us", "SyncVectorEnv x 16 PlanarReach, bare, per sub-env", "us"),
    ("gym_vec_extra_us", "VectorJointLimitShield extra per sub-env (lean)", "us"),
    ("sb3_vec_bare_us", "SB3 DummyVecEnv x 16 PlanarReach, bare, per sub-env", "us"),
    ("sb3_vec_extra_us", "VecJointLimitShield extra per sub-env", "us"),
    ("ppo_none_sps", "PPO PlanarReach x 4, no shield", "steps/CPU-s"),
    ("ppo_robust_sps", "PPO PlanarReach x 4, robust shield", "steps/CPU-s"),
    ("ppo_ratio", "PPO throughput robust / none", ""),
)


def probe(src: str, argv: list[str]) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, str(PROBE), src, *argv], check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def git_rev(src: str) -> str:
    out = subprocess.run(
        ["git", "-C", src, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip() or "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--before", required=True, help="source tree of the earlier commit")
    ap.add_argument("--after", required=True, help="source tree of the later commit")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of the per-step probe")
    ap.add_argument("--train-rounds", type=int, default=3, help="rounds of the PPO probe")
    ap.add_argument("--train-steps", type=int, default=16384, help="PPO steps per run (0: skip)")
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    args = ap.parse_args()
    trees = {"before": str(pathlib.Path(args.before).resolve()),
             "after": str(pathlib.Path(args.after).resolve())}  # fmt: skip
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    for src in trees.values():  # warm numba's caches of both trees (not counted)
        probe(src, ["steps"])
    for r in range(args.rounds):
        for k in list(trees)[:: 1 if r % 2 == 0 else -1]:
            runs[k].append(probe(trees[k], ["steps"]))
    for r in range(args.train_rounds if args.train_steps > 0 else 0):
        for k in list(trees)[:: 1 if r % 2 == 0 else -1]:
            runs[k].append(probe(trees[k], ["train", str(args.train_steps), str(r % 2)]))

    def med(k: str, key: str) -> float | None:
        vals = [x[key] for x in runs[k] if key in x]
        return statistics.median(vals) if vals else None

    revs = {k: git_rev(src) for k, src in trees.items()}
    lines = [
        f"# Before / after: {revs['before']} -> {revs['after']}",
        "",
        f"`python -m benchmarks.before_after` ({args.rounds} per-step rounds, "
        f"{args.train_rounds} PPO rounds of {args.train_steps} steps, fresh processes, "
        "the order alternating; medians over rounds; CPU time)",
        "",
        f"| measure | unit | before ({revs['before']}) | after ({revs['after']}) | after / before |",
        "|---|---|---|---|---|",
    ]
    for key, label, unit in ROWS:
        b, a = med("before", key), med("after", key)
        if a is None and b is None:
            continue
        fmt = (lambda x: f"{x:.3f}") if key == "ppo_ratio" else (lambda x: f"{x:.2f}")
        bs = "n/a" if b is None else fmt(b)
        as_ = "n/a" if a is None else fmt(a)
        ratio = f"{a / b:.2f}" if a is not None and b not in (None, 0.0) else ""
        lines.append(f"| {label} | {unit} | {bs} | {as_} | {ratio} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        pathlib.Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
