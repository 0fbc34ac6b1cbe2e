"""Torque limits inside the guarantee: certified ddq_max, and what MuJoCo records.

For each robot, torque mode (inverse dynamics per 2 ms substep, forces clipped to
``tau_max`` as actuator limits): the certified acceleration limits
(`certify_ddq_max`, along the env's own ``ddq_max``) against the env's limits and the
sampled minimum; then shielded rollouts (random, bang-bang and adversarial agents, one
disturbance kind per episode at the budget ``w_max``) with the certified shield
(``tau_max=``) and with the env's own ``ddq_max``, counting steps with a torque
saturation (``info["torque_saturated"]``: the inverse dynamics needed more than
``tau_max`` on some substep) and steps that left a limit (continuous-time excess from
MjData at every substep, `JointLimitMonitor`). Usage:
``python -m benchmarks.torque_limits [--steps 1000000] [--out results/torque/torque_limits.md]``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.bench_core import emit, git_state, machine
from safe_joint_env import (
    AccelerationDisturbance,
    JointLimitMonitor,
    JointLimits,
    JointLimitShield,
    envs,
    max_disturbance,
)

#: Franka Emika Panda datasheet joint torque limits, N m.
PANDA_TAU = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: JointLimitMonitor's tolerance: an excess above it counts as leaving the limit.
LIMIT_TOL = 1e-9
KINDS = [("uniform", 1.0), ("constant", 1.0), ("constant", -1.0), ("adversarial", 1.0)]
AGENTS = ["random", "bang_bang", "adversarial"]


def robots() -> dict[str, dict[str, Any]]:
    """Robot name -> env id, the shield's limits (None: the env's), tau_max, a note."""
    panda = envs.panda_limits()
    slow = JointLimits(
        panda.q_min, panda.q_max, 0.1 * panda.dq_max, panda.ddq_max, names=panda.names
    )
    return {
        "PlanarReach": {
            "id": "SafeJoint/PlanarReach-v0",
            "limits": None,
            "tau": np.array([6.0, 2.5, 0.6]),
            "note": "tau_max below what its ddq_max needs (8.5, 3.5, 0.8 N m sampled)",
            "state_cap": 1.0,
        },
        "PandaReach": {
            "id": "SafeJoint/PandaReach-v0",
            "limits": slow,
            "tau": PANDA_TAU,
            "note": "datasheet tau_max; dq_max = 0.1 x datasheet (see the certificate table)",
            # The state box's cap: its Euler term (h / dt) cap must stay below braking.
            "state_cap": 0.3,
        },
    }


def certificate(spec: dict[str, Any]) -> tuple[Any, Any, float, Any]:
    env = gym.make(spec["id"], dynamics="torque")
    lim = spec["limits"] or env.unwrapped.joint_limits
    t0 = time.perf_counter()
    _, cert = envs.certified_limits(env, lim, spec["tau"], w_max=0.0)
    wall = time.perf_counter() - t0
    est = envs.certify_ddq_max(
        env,
        tau_max=spec["tau"],
        dq_max=lim.dq_max,
        q_min=lim.q_min,
        q_max=lim.q_max,
        ddq_ref=lim.ddq_max,
        method="sample",
        samples=20000,
    )
    return lim, cert, wall, est


def limit_excess(info: dict[str, Any]) -> float:
    """The step's largest position, velocity or acceleration excess (the monitor's keys).

    `JointLimitMonitor`'s torque kind is the saturation, counted apart.
    """
    return max(
        float(np.max(info[f"violation_{k}"])) for k in ("position", "velocity", "acceleration")
    )


def agent_action(agent: str, rng: np.random.Generator, n: int, dq: np.ndarray, sign: np.ndarray):
    if agent == "random":
        return rng.uniform(-1.0, 1.0, n), sign
    if agent == "bang_bang":
        sign = np.where(rng.random(n) < 0.1, -sign, sign)
        return sign.copy(), sign
    return np.where(dq >= 0.0, 1.0, -1.0), sign  # push along the motion, into the limits


def rollouts(
    spec: dict[str, Any],
    certified: bool,
    w: np.ndarray,
    w_shield: np.ndarray,
    steps: int,
    seed: int,
    state: tuple[Any, Any] | None = None,
):
    """Shielded rollouts; ``state=(certificate, limits)``: the ``torque_box="state"`` shield."""
    rng = np.random.default_rng(seed)
    totals = {"steps": 0, "saturated": 0, "violating": 0, "episodes": 0, "beyond": 0}
    peak = 0.0
    episode = 0
    t0 = time.perf_counter()
    tau = spec["tau"]
    cert_limits = None  # the first certified shield's limits, reused (same certificate)
    while totals["steps"] < steps:
        kind, ksign = KINDS[episode % len(KINDS)]
        agent = AGENTS[(episode // len(KINDS)) % len(AGENTS)]
        base = gym.make(spec["id"], dynamics="torque", tau_max=tau)
        extra: dict[str, Any] = {"limits": spec["base_limits"]}
        if certified:
            own = {} if spec["limits"] is None else {"limits": spec["limits"]}
            extra = {"tau_max": tau, **own} if cert_limits is None else {"limits": cert_limits}
        if state is not None:
            extra = {"tau_max": state[0], "torque_box": "state", "limits": state[1]}
        sh = JointLimitShield(
            AccelerationDisturbance(base, w, kind, sign=ksign),
            w_max=w_shield,
            info="lean",
            **extra,
        )
        if certified and cert_limits is None:
            cert_limits = sh.joint_limits
        env = JointLimitMonitor(sh, spec["limits"] if certified or state else None)
        const = None if state is None else sh.joint_limits.ddq_max * (1.0 + 1e-9)
        u = base.unwrapped
        n = u.joint_limits.n
        env.reset(seed=seed + episode)
        sign = np.ones(n)
        for _ in range(10):  # 10 episodes per configuration
            term = trunc = False
            while not (term or trunc):
                _, dq = u.joint_state()
                a, sign = agent_action(agent, rng, n, dq, sign)
                _, _, term, trunc, info = env.step(a)
                sat = info["torque_saturated"]
                totals["saturated"] += int(sat.any())
                totals["violating"] += int(limit_excess(info) > LIMIT_TOL)
                if const is not None:
                    acc = info["shield_action_applied"] * u.joint_limits.ddq_max
                    totals["beyond"] += int((np.abs(acc) > const).any())
                peak = max(peak, float((info["torque_demand_abs_max"] / tau).max()))
                totals["steps"] += 1
                if totals["steps"] >= steps:
                    break
            totals["episodes"] += 1
            if totals["steps"] >= steps:
                break
            env.reset()
        episode += 1
    return totals, peak, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=1_000_000, help="certified-shield steps per robot")
    ap.add_argument(
        "--baseline-steps", type=int, default=100_000, help="steps of the uncertified shield"
    )
    ap.add_argument("--robot", action="append", help="PlanarReach and/or PandaReach")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--shields", nargs="+", default=["certified", "uncertified"],
        choices=["certified", "uncertified", "state"],
        help="state: torque_box='state' up to state_cap x the limits' ddq_max",
    )  # fmt: skip
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    specs = robots()
    names = args.robot or list(specs)
    lines = [
        "# Torque limits inside the guarantee",
        "",
        f"- machine: {machine()}; commit {git_state()}",
        "- torque mode: inverse dynamics per 2 ms substep, forces clipped to tau_max; "
        "dt = 0.05 s; injected disturbance w = max_disturbance of the certified limits / 4 "
        "(uniform / constant +- / adversarial, one kind per 10 episodes); the shields' "
        "w_max = w + (h / dt) ddq_max (torque_mode_w_max: semi-implicit Euler)",
        "",
    ]
    results = []
    for name in names:
        spec = specs[name]
        lim, cert, wall, est = certificate(spec)
        cert_lim = JointLimits(
            lim.q_min, lim.q_max, lim.dq_max, np.minimum(lim.ddq_max, cert.ddq_max)
        )
        u = gym.make(spec["id"], dynamics="torque").unwrapped
        dt, h = u.dt, u.model.opt.timestep
        w = 0.25 * max_disturbance(cert_lim, dt)
        # The shield's budget adds semi-implicit Euler's extra position (h / dt) a
        # (torque_mode_w_max) to the injected disturbance.
        # The uncertified shield: the env's own (datasheet) limits.
        base_lim = u.joint_limits
        budgets = {
            True: w + envs.torque_mode_w_max(0.0, h, dt, cert_lim.ddq_max),
            False: np.minimum(
                w + envs.torque_mode_w_max(0.0, h, dt, base_lim.ddq_max),
                max_disturbance(base_lim, dt),
            ),
        }
        spec = {**spec, "base_limits": base_lim}
        lines += [
            f"## {name}: certificate ({spec['note']})",
            "",
            f"Certified scale {cert.scale:.4f} of the env's ddq_max in {wall:.1f} s "
            f"({cert.boxes} sub-boxes); sampled minimum (20,000 states, not a certificate) "
            f"{est.scale:.4f}.",
            "",
            "| joint | tau_max N m | env ddq_max | certified ddq_max | sampled-scale ddq_max "
            "| certified torque bound N m |",
            "|---|---|---|---|---|---|",
        ]
        for j in range(lim.n):
            lines.append(
                f"| {lim.names[j]} | {spec['tau'][j]:g} | {lim.ddq_max[j]:g} | "
                f"{cert.ddq_max[j]:.4g} | {est.ddq_max[j]:.4g} | {cert.torque_bound[j]:.4g} |"
            )
        lines.append("")
        lines += [
            f"Uncertified shield: the env's own limits, dq_max "
            f"{np.round(base_lim.dq_max, 4).tolist()}, ddq_max "
            f"{np.round(base_lim.ddq_max, 4).tolist()}.",
            "",
        ]
        for certified, n_steps in ((True, args.steps), (False, args.baseline_steps)):
            if ("certified" if certified else "uncertified") not in args.shields:
                continue
            tot, peak, t = rollouts(spec, certified, w, budgets[certified], n_steps, args.seed)
            results.append((name, "certified (tau_max=)" if certified else "env ddq_max", tot,
                            peak, t))  # fmt: skip
            print(name, certified, tot, peak, f"{t:.0f} s", flush=True)
        if "state" in args.shields:
            cap = spec["state_cap"] * lim.ddq_max
            st_lim = JointLimits(lim.q_min, lim.q_max, lim.dq_max, cap, names=lim.names)
            w_st = w + envs.torque_mode_w_max(0.0, h, dt, cap)
            t0 = time.perf_counter()
            _, st_cert = envs.certified_limits(
                gym.make(spec["id"], dynamics="torque"), st_lim, spec["tau"], w_max=w_st,
                speed_levels=envs.STATE_SPEED_LEVELS,
            )  # fmt: skip
            st_wall = time.perf_counter() - t0
            sc = st_cert.cover_scale
            lines += [
                f'State box (`torque_box="state"`): cap {spec["state_cap"]:g} x ddq_max, '
                f"w_max {np.round(w_st, 4).tolist()}; certificate {st_wall:.0f} s, constant "
                f"scale {st_cert.scale:.4f}; sub-box scales (median, min) per speed level "
                + ", ".join(
                    f"{f:g} dq_max: {np.median(sc[k]):.3f}, {sc[k].min():.3f}"
                    for k, f in enumerate(st_cert.cover_speed)
                )
                + ".",
                "",
            ]
            tot, peak, t = rollouts(
                spec, False, w, w_st, args.steps, args.seed, state=(st_cert, st_lim)
            )
            frac = tot["beyond"] / max(tot["steps"], 1)
            results.append((name, f"state box ({frac:.0%} of steps beyond ddq_max)", tot, peak, t))
            print(name, "state", tot, peak, f"{t:.0f} s", flush=True)
    lines += [
        "## Rollouts",
        "",
        "| robot | shield | steps | episodes | steps with a torque saturation "
        "| steps leaving a limit | peak demand / tau_max | wall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, label, tot, peak, t in results:
        lines.append(
            f"| {name} | {label} | {tot['steps']:,} | {tot['episodes']:,} | "
            f"{tot['saturated']:,} | {tot['violating']:,} | {peak:.3f} | {t:.0f} s |"
        )
    emit(lines, args.out)


if __name__ == "__main__":
    main()
