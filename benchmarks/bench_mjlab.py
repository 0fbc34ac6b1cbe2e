"""mjlab benchmark: the shielded Panda reach task on MuJoCo Warp, violations and speed.

In one run (CPU worlds unless CUDA is present), for ``SafeJoint-Mjlab-PandaReach``:

(a) violations counted from MuJoCo Warp's ``qpos``/``qvel`` after every physics substep
    (float32 state against the Panda's limits, zero tolerance), shielded and unshielded,
    for random, bang-bang and adversarial agents;
(b) env-steps per second, shielded and unshielded, rounds interleaved, median and the
    ratio shielded / unshielded of each round.

Needs the mjlab extra (``make install-mjlab``); not a test: figures are printed (and
written as Markdown with ``--out``).
Usage: ``.venv-mjlab/bin/python -m benchmarks.bench_mjlab [--out results/benchmarks/bench_mjlab.md]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from mjlab.envs import ManagerBasedRlEnv

from benchmarks.bench_core import emit, machine
from benchmarks.bench_torch import git_state
from safe_joint_env.mjlab import panda_reach_env_cfg


def _counter(env: ManagerBasedRlEnv) -> dict[str, int]:
    """Count (substep, env) pairs whose state breaks a limit, from the simulator."""
    term = env.action_manager.get_term("joint_acc")
    ent = env.scene["robot"]
    qa = ent.indexing.joint_q_adr[term._target_ids].cpu().numpy()
    va = ent.indexing.joint_v_adr[term._target_ids].cpu().numpy()
    lim = term.limits
    out = {"violations": 0, "substeps": 0}
    sim = env.sim
    orig = sim.step

    def step() -> None:
        orig()
        q = sim.data.qpos.cpu().numpy()[:, qa].astype(np.float64)
        dq = sim.data.qvel.cpu().numpy()[:, va].astype(np.float64)
        e = np.maximum(np.maximum(q - lim.q_max, lim.q_min - q), np.abs(dq) - lim.dq_max)
        out["violations"] += int((e.max(axis=1) > 0).sum())
        out["substeps"] += q.shape[0]

    sim.step = step
    return out


def _action(kind: str, env: ManagerBasedRlEnv, gen: torch.Generator) -> torch.Tensor:
    term = env.action_manager.get_term("joint_acc")
    n = (env.num_envs, term.action_dim)
    if kind == "random":
        return torch.rand(n, generator=gen) * 2 - 1
    if kind == "bang":
        return torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    q, _ = term._state()
    mid = torch.as_tensor((term.limits.q_min + term.limits.q_max) / 2, dtype=q.dtype)
    return torch.where(q >= mid, 1.0, -1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200, help="policy steps per rollout")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    device = "cuda:0" if torch.cuda.is_available() else "cpu"
    envs = {
        s: ManagerBasedRlEnv(panda_reach_env_cfg(num_envs=args.envs, shield=s), device=device)
        for s in (True, False)
    }
    lines = [
        "# mjlab: shielded Panda reach on MuJoCo Warp",
        "",
        f"`python -m benchmarks.bench_mjlab --envs {args.envs} --steps {args.steps}` at "
        f"{git_state()}; {machine()}; device {device}; control dt 0.05 s, 10 substeps.",
        "",
        "## Violations from the simulator's state after every substep",
        "",
        "| agent | shield | substep x env states | violating | share |",
        "|---|---|---|---|---|",
    ]
    for agent in ("random", "bang", "adversarial"):
        for s, env in envs.items():
            gen = torch.Generator().manual_seed(0)
            env.reset(seed=0)
            cnt = _counter(env)
            for _ in range(args.steps):
                env.step(_action(agent, env, gen))
            share = cnt["violations"] / cnt["substeps"]
            lines.append(
                f"| {agent} | {'robust' if s else 'none'} | {cnt['substeps']} | "
                f"{cnt['violations']} | {share:.1%} |"
            )
            print(lines[-1], flush=True)
    rates: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(args.rounds):
        for s, env in envs.items():
            gen = torch.Generator().manual_seed(1)
            env.reset(seed=1)
            t0 = time.perf_counter()
            for _ in range(50):
                env.step(_action("random", env, gen))
            rates[s].append(50 * env.num_envs / (time.perf_counter() - t0))
    ratio = [a / b for a, b in zip(rates[True], rates[False], strict=True)]
    lines += [
        "",
        f"## Speed ({args.rounds} interleaved rounds of 50 steps, random actions)",
        "",
        "| shield | env-steps/s (median) |",
        "|---|---|",
        f"| robust | {np.median(rates[True]):.0f} |",
        f"| none | {np.median(rates[False]):.0f} |",
        "",
        f"Shielded / unshielded per round: median {np.median(ratio):.3f} "
        f"(min {min(ratio):.3f}, max {max(ratio):.3f}). The shielded term calls MuJoCo "
        "Warp's inverse dynamics once per substep; the unshielded baseline uses the same "
        "term without the projection.",
    ]
    emit(lines, args.out)


if __name__ == "__main__":
    main()
