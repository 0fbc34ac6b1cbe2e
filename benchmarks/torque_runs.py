"""Training envs in torque mode: the robust shield with and without the integration budget.

The env of a ``--dynamics torque`` run (`safe_joint_env.train.run.make_env_fn`: disturbance
inside the robust shield, monitor outside) on PlanarReach and PandaReach, uniform,
adversarial and constant disturbances, a random and a bang-bang agent; once with the
run's budget (`torque_budget`: MuJoCo's Euler integration, ``(h / dt) (ddq_max +
max_disturbance)``) and once with it set to 0 (the runs before the fix: the injected
disturbance took all of ``max_disturbance``). Per case: violating steps, the largest
excess, steps the shield flagged over budget, and recovery steps (outside the kernel).

Not a test: figures are printed (and written as Markdown with ``--out``).
Usage: ``python -m benchmarks.torque_runs [--steps 5000] [--out FILE]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.bench_core import emit, git_state, machine

ENVS = ("SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0")
DISTURBANCES = ("uniform", "adversarial", "constant")
AGENTS = ("random", "bang-bang")


def rollout(env_id: str, disturbance: str, agent: str, steps: int) -> dict[str, float]:
    """One case: counts over ``steps`` steps of the run's env (seeded)."""
    from safe_joint_env.train.run import EnvSetting, make_env_fn

    env = make_env_fn(EnvSetting(env_id, "robust", disturbance, 1.0, "torque"))()
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    out = {"violating": 0, "excess": 0.0, "flagged": 0, "recovery": 0}
    for _ in range(steps):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        if agent == "bang-bang":
            a = np.sign(a)
        _, _, term, trunc, info = env.step(a)
        if info["cost"] > 0:
            out["violating"] += 1
            excess = max(info["violation_position"].max(), info["violation_velocity"].max())
            out["excess"] = max(out["excess"], float(excess))
        out["flagged"] += bool(info.get("disturbance_over_budget", False))
        out["recovery"] += bool(info["shield_recovery"])
        if term or trunc:
            env.reset()
    env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="steps per case")
    ap.add_argument("--out", default=None, help="write the Markdown report here")
    args = ap.parse_args()
    import safe_joint_env.train.run as run

    budget = run.torque_budget
    lines = [
        "# Torque-mode training envs: the robust shield's integration budget",
        "",
        f"- machine: {machine()}; commit {git_state()}",
        f"- {args.steps} steps per case, robust shield, disturbance at alpha = 1",
        "",
        "| env | disturbance | agent | budget | violating steps | largest excess | "
        "flagged over budget | recovery steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for with_budget in (False, True):
        run.torque_budget = budget if with_budget else (lambda env, limits, dt: 0.0)
        for env_id in ENVS:
            for disturbance in DISTURBANCES:
                for agent in AGENTS:
                    r = rollout(env_id, disturbance, agent, args.steps)
                    lines.append(
                        f"| {env_id.split('/')[-1]} | {disturbance} | {agent} | "
                        f"{'Euler term' if with_budget else 'none (before)'} | {r['violating']} "
                        f"| {r['excess']:.2g} | {r['flagged']} | {r['recovery']} |"
                    )
    run.torque_budget = budget
    emit(lines, args.out)


if __name__ == "__main__":
    main()
