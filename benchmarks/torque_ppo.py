"""What the torque guarantee costs a learner: PPO on PlanarReach in torque mode.

PlanarReach with its inverse-dynamics forces clipped to ``tau_max`` (below what its own
``ddq_max`` needs), trained with SB3 PPO (the package's PlanarReach hyperparameters:
16 envs x 128 steps, lr 1e-3, gamma 0.98, the shield scaling the action range, penalty
0.2) behind two shields: ``certified`` (``ddq_max`` from `certify_ddq_max`, the same
certificate for every env) and ``uncertified`` (the env's own ``ddq_max``). Both
shields' ``w_max`` is torque mode's Euler term (``torque_mode_w_max``), no injected
disturbance. Reports training and evaluation torque saturations and limit violations
(read from MjData every substep) and the evaluation success rate and reaching time.
Usage: ``python -m benchmarks.torque_ppo [--steps 400000] [--seeds 0] [--out ...]``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.bench_core import emit, git_state, machine
from benchmarks.torque_limits import LIMIT_TOL, limit_excess
from safe_joint_env import JointLimitMonitor, JointLimitShield, envs

ENV_ID = "SafeJoint/PlanarReach-v0"
TAU = np.array([6.0, 2.5, 0.6])
ENV_KWARGS = {"dynamics": "torque", "tau_max": TAU, "terminate_on_success": True,
              "distance_scale": 0.1}  # fmt: skip


def shield_limits() -> dict[str, Any]:
    """Shield name -> (limits, w_max): certified and the env's own."""
    env = gym.make(ENV_ID, **ENV_KWARGS)
    u = env.unwrapped
    lim = u.joint_limits
    h, dt = u.model.opt.timestep, u.dt
    out = {}
    w_own = envs.torque_mode_w_max(0.0, h, dt, lim.ddq_max)
    t0 = time.perf_counter()
    cert_lim, cert = envs.certified_limits(env, lim, TAU, w_max=w_own)
    wall = time.perf_counter() - t0
    out["certified"] = (cert_lim, envs.torque_mode_w_max(0.0, h, dt, cert_lim.ddq_max))
    out["uncertified"] = (lim, w_own)
    out["_cert"] = (cert, wall)
    return out


def make_env(limits: Any, w: np.ndarray):
    def thunk() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        env = gym.make(ENV_ID, **ENV_KWARGS)
        env = JointLimitShield(
            env, w_max=w, limits=limits, projection="scale", intervention_penalty=0.2,
            info="lean",
        )  # fmt: skip
        env = JointLimitMonitor(env)
        return Monitor(env, info_keywords=("is_success",))

    return thunk


def run(name: str, limits: Any, w: np.ndarray, steps: int, seed: int, episodes: int):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    class Count(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.sat = 0
            self.viol = 0

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                self.sat += int(np.any(info["torque_saturated"]))
                self.viol += int(limit_excess(info) > LIMIT_TOL)
            return True

    vec = DummyVecEnv([make_env(limits, w) for _ in range(16)])
    vec.seed(seed)
    model = PPO(
        "MlpPolicy", vec, n_steps=128, batch_size=256, n_epochs=10, gamma=0.98,
        gae_lambda=0.95, learning_rate=1e-3, clip_range=0.2, max_grad_norm=10.0,
        policy_kwargs={"net_arch": [64, 64]}, seed=seed, device="cpu", verbose=0,
    )  # fmt: skip
    cb = Count()
    t0 = time.perf_counter()
    model.learn(steps, callback=cb)
    train_wall = time.perf_counter() - t0
    env = make_env(limits, w)()
    succ, lengths, sat_eval, viol_eval = 0, [], 0, 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + ep)
        done = False
        t = 0
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(a)
            sat_eval += int(np.any(info["torque_saturated"]))
            viol_eval += int(limit_excess(info) > LIMIT_TOL)
            t += 1
            done = term or trunc
        if info.get("is_success", False):
            succ += 1
            lengths.append(t)
    return {
        "shield": name,
        "seed": seed,
        "train_saturated": cb.sat,
        "train_violations": cb.viol,
        "eval_success": succ / episodes,
        "eval_steps_to_success": float(np.median(lengths)) if lengths else float("nan"),
        "eval_saturated": sat_eval,
        "eval_violation_steps": viol_eval,
        "train_wall": train_wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=400_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    shields = shield_limits()
    cert, wall = shields.pop("_cert")
    rows = []
    for seed in args.seeds:
        for name, (limits, w) in shields.items():
            r = run(name, limits, w, args.steps, seed, args.episodes)
            rows.append(r)
            print(r, flush=True)
    lines = [
        "# PPO on PlanarReach in torque mode, with and without the torque certificate",
        "",
        f"- machine: {machine()}; commit {git_state()}",
        f"- tau_max {TAU.tolist()} N m (the env's ddq_max needs 8.5, 3.5, 0.8 sampled); "
        f"certified ddq_max {np.round(cert.ddq_max, 3).tolist()} (scale {cert.scale:.3f} "
        f"of the env's, {wall:.0f} s); {args.steps:,} PPO steps per run, "
        f"{args.episodes} deterministic evaluation episodes",
        "",
        "| shield | seed | train steps with a torque saturation | train violation steps "
        "| eval success | eval median steps to success | eval saturated steps "
        "| eval violation steps | train wall |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['shield']} | {r['seed']} | {r['train_saturated']:,} | "
            f"{r['train_violations']:,} | {r['eval_success']:.2f} | "
            f"{r['eval_steps_to_success']:.0f} | {r['eval_saturated']} | "
            f"{r['eval_violation_steps']} | {r['train_wall']:.0f} s |"
        )
    emit(lines, args.out)


if __name__ == "__main__":
    main()
