"""Env step benchmark: each env in both dynamics modes next to bare MuJoCo calls.

For every env: median time of ``env.unwrapped.step(action)`` in kinematic and
torque mode, of ``env.reset(seed=k)`` (a new target and initial state each time; the
Panda's target draw queries self-collision), and, on the same compiled model, a bare
``mj_kinematics`` and the bare physics the torque mode runs (``frame_skip`` x
``mj_step``). Usage:
``MUJOCO_GL=egl python -m benchmarks.bench_envs``.
"""

from __future__ import annotations

import itertools
import time

import gymnasium as gym
import mujoco
import numpy as np

from benchmarks.bench_core import machine
from safe_joint_env import envs


def median_us(fn, reps: int = 30, inner: int = 200) -> float:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter_ns() - t0) / inner / 1e3)
    return float(np.median(out))


def bench_env(env_id: str, dynamics: str) -> tuple[float, object]:
    env = gym.make(env_id, dynamics=dynamics).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.2, 0.2, (64, env.n_joints))
    i = [0]

    def step():
        i[0] = (i[0] + 1) % 64
        if i[0] == 0:
            env.reset(seed=0)
        env.step(actions[i[0]])

    inner = 200 if dynamics == "kinematic" else 20
    return median_us(step, inner=inner), env


def main() -> None:
    rows = []
    for env_id in envs.ENV_IDS:
        t_kin, env = bench_env(env_id, "kinematic")
        t_tor, _ = bench_env(env_id, "torque")
        m, d = env.model, mujoco.MjData(env.model)
        mujoco.mj_forward(m, d)
        t_k = median_us(lambda m=m, d=d: mujoco.mj_kinematics(m, d))
        fs = env.frame_skip
        q0 = d.qpos.copy()

        def physics(m=m, d=d, fs=fs, q0=q0):
            d.qpos[:] = q0  # restart from rest so the unactuated arm never blows up
            d.qvel[:] = 0.0
            mujoco.mj_step(m, d, fs)

        t_s = median_us(physics, inner=20)
        seeds = itertools.count()  # a new target and initial state every reset
        t_r = median_us(lambda env=env, s=seeds: env.reset(seed=next(s)), reps=15, inner=20)
        rows.append((env_id, env.dt, fs, t_kin, t_k, t_tor, t_s, t_r))
    print("# Env step benchmark (env.unwrapped.step, medians)")
    print(f"machine: {machine()}; mujoco {mujoco.__version__}")
    print()
    print("| env | dt [s] | substeps | kinematic step | bare mj_kinematics | torque step "
          "| bare physics (substeps x mj_step) | torque / physics | reset |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for env_id, dt, fs, t_kin, t_k, t_tor, t_s, t_r in rows:
        print(f"| {env_id} | {dt:g} | {fs} | {t_kin:.1f} us | {t_k:.2f} us | {t_tor:.0f} us "
              f"| {t_s:.0f} us | {t_tor / t_s:.2f}x | {t_r:.0f} us |")  # fmt: skip
    print()
    print("targets: kinematic PandaReach step <= 40 us; torque <= 2x bare physics")


if __name__ == "__main__":
    main()
