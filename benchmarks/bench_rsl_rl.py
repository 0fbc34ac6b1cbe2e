"""rsl_rl PPO throughput with and without the shield, interleaved in one run.

Two ``OnPolicyRunner``s on the batched torch Panda reach task (`make_env`, 4096 envs by
default): one with `TorchJointLimitShield` (compiled, float32 sound), one without.
After a warm-up iteration each (the shield's inductor compile), rounds alternate one
PPO iteration (24 steps per env of collection, then the update) of each; the figure is
env-steps per second of a whole iteration and the ratio shielded / unshielded per round.

Needs rsl-rl-lib (the mjlab venv: ``make install-mjlab``). Not a test.
Usage: ``.venv-mjlab/bin/python -m benchmarks.bench_rsl_rl [--out results/benchmarks/bench_rsl_rl.md]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch
from safe_joint_env.train.rsl_rl import RslRlVecEnv, make_env, runner_config

from benchmarks.bench_core import emit, machine
from benchmarks.bench_torch import git_state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from rsl_rl.runners import OnPolicyRunner

    runners = {}
    tmp = tempfile.mkdtemp()
    for shield in ("robust", "none"):
        torch.manual_seed(0)
        vec = RslRlVecEnv(make_env(args.envs, shield, 1.0, 0))
        runners[shield] = OnPolicyRunner(vec, runner_config(0, 1), f"{tmp}/{shield}", "cpu")
        runners[shield].learn(num_learning_iterations=1)  # warm-up (compile)
    steps = 24 * args.envs
    rate: dict[str, list[float]] = {"robust": [], "none": []}
    for r in range(args.rounds):
        order = ("robust", "none") if r % 2 == 0 else ("none", "robust")
        for shield in order:
            t0 = time.perf_counter()
            runners[shield].learn(num_learning_iterations=1)
            rate[shield].append(steps / (time.perf_counter() - t0))
    ratio = [a / b for a, b in zip(rate["robust"], rate["none"], strict=True)]
    emit(
        [
            "# rsl_rl PPO on the torch Panda reach: shielded vs unshielded throughput",
            "",
            f"`python -m benchmarks.bench_rsl_rl --envs {args.envs} --rounds {args.rounds}` at "
            f"{git_state()}; {machine()}; torch {torch.__version__}, "
            f"{torch.get_num_threads()} threads.",
            "",
            "One PPO iteration = 24 steps per env of collection + the update (5 epochs, 4 "
            "minibatches); rounds alternate the order.",
            "",
            "| shield | env-steps/s per iteration (median) | min | max |",
            "|---|---|---|---|",
            *(
                f"| {s} | {np.median(v):.0f} | {min(v):.0f} | {max(v):.0f} |"
                for s, v in rate.items()
            ),
            "",
            f"Shielded / unshielded per round: median {np.median(ratio):.3f} "
            f"(min {min(ratio):.3f}, max {max(ratio):.3f}).",
        ],
        args.out,
    )


if __name__ == "__main__":
    main()
