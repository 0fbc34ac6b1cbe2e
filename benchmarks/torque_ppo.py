"""What the torque guarantee costs a learner: PPO in torque mode, with and without it.

The robot's inverse-dynamics forces are clipped to ``tau_max``, and SB3 PPO (the
package's hyperparameters for the env, ``train/configs/ppo.yml``) learns behind the
robust shield with different limits:

- ``PlanarReach`` (tau 6, 2.5, 0.6 N m, below what its own ``ddq_max`` needs):
  ``certified`` (``ddq_max`` from `certify_ddq_max`), ``state`` (the same certificate,
  ``torque_box="state"``: each step's box from the accelerations the torques realise
  from the current state, braking planned with the certified limits) and
  ``uncertified`` (the env's own ``ddq_max``).
- ``PandaReach`` (the Franka datasheet torques 87 x 4, 12 x 3 N m): ``certified`` (the
  speeds 0.1 x datasheet, where a constant certificate exists, and the certified
  accelerations, given to the env as its limits: the action range is the certified
  box) against ``uncertified`` (the datasheet limits). (The slow speeds with the
  datasheet accelerations admit no guarantee at dt 0.05 s: ``dt ddq_max > dq_max``.)
  Episodes last 400 steps (20 s) instead of 100, so that the slow arms can arrive.

Every shield's ``w_max`` is torque mode's Euler term (``torque_mode_w_max``) for the
largest acceleration it can command, no injected disturbance. Reports training and
evaluation torque saturations and limit violations (read from MjData every substep),
the evaluation success rate and the median steps to success.
Usage: ``python -m benchmarks.torque_ppo [--robot PandaReach] [--steps N] [--seeds 0]
[--out ...]``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.bench_core import emit, git_state, machine
from benchmarks.torque_limits import LIMIT_TOL, PANDA_TAU, limit_excess
from safe_joint_env import JointLimitMonitor, JointLimits, JointLimitShield, envs
from train.config import load_hyperparams

#: Robot -> env id, tau_max, extra env kwargs, episode length (None: the registered one).
ROBOTS: dict[str, dict[str, Any]] = {
    "PlanarReach": {
        "id": "SafeJoint/PlanarReach-v0",
        "tau": np.array([6.0, 2.5, 0.6]),
        "max_episode_steps": None,
        "note": "the env's ddq_max needs 8.5, 3.5, 0.8 N m sampled",
    },
    "PandaReach": {
        "id": "SafeJoint/PandaReach-v0",
        "tau": PANDA_TAU,
        "max_episode_steps": 400,
        "note": "Franka datasheet torques; 400-step (20 s) episodes",
    },
}


def _env_kwargs(robot: str, hp: dict[str, Any]) -> dict[str, Any]:
    spec = ROBOTS[robot]
    kw = {**hp.get("env_kwargs", {}), "dynamics": "torque", "tau_max": spec["tau"]}
    if spec["max_episode_steps"] is not None:
        kw["max_episode_steps"] = spec["max_episode_steps"]
    return kw


def shield_limits(robot: str, hp: dict[str, Any]) -> dict[str, Any]:
    """Shield name -> (env limits, shield limits, w_max, more shield kwargs).

    ``None`` limits: the env's own. ``_cert``: (the certificate, its wall time).
    """
    spec = ROBOTS[robot]
    env = gym.make(spec["id"], **_env_kwargs(robot, hp))
    u = env.unwrapped
    lim = u.joint_limits
    h, dt = u.model.opt.timestep, u.dt
    out: dict[str, Any] = {}
    if robot == "PlanarReach":
        w_own = envs.torque_mode_w_max(0.0, h, dt, lim.ddq_max)
        t0 = time.perf_counter()
        cert_lim, cert = envs.certified_limits(
            env, lim, spec["tau"], w_max=w_own, speed_levels=envs.STATE_SPEED_LEVELS
        )
        wall = time.perf_counter() - t0
        out["certified"] = (
            None, cert_lim, envs.torque_mode_w_max(0.0, h, dt, cert_lim.ddq_max), {}
        )  # fmt: skip
        out["uncertified"] = (None, None, w_own, {})
        # The env's action range, each step's box from the state's torque (item 3 of #25).
        out["state"] = (None, None, w_own, {"tau_max": cert, "torque_box": "state"})
    else:
        slow = JointLimits(lim.q_min, lim.q_max, 0.1 * lim.dq_max, lim.ddq_max, names=lim.names)
        t0 = time.perf_counter()
        # The Euler term of the certified limits is below that of the zero-w certificate.
        _, first = envs.certified_limits(env, slow, spec["tau"], w_max=0.0)
        w_cert = envs.torque_mode_w_max(0.0, h, dt, first.ddq_max)
        cert_lim, cert = envs.certified_limits(env, slow, spec["tau"], w_max=w_cert)
        wall = time.perf_counter() - t0
        out["certified"] = (
            cert_lim, None, envs.torque_mode_w_max(0.0, h, dt, cert_lim.ddq_max), {}
        )  # fmt: skip
        out["uncertified"] = (None, None, envs.torque_mode_w_max(0.0, h, dt, lim.ddq_max), {})
    out["_cert"] = (cert, wall)
    return out


def make_env(
    robot: str, hp: dict[str, Any], env_limits: Any, limits: Any, w: np.ndarray, extra: dict
):
    def thunk() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        kw = _env_kwargs(robot, hp)
        if env_limits is not None:
            kw["limits"] = env_limits
        env = gym.make(ROBOTS[robot]["id"], **kw)
        env = JointLimitShield(
            env, w_max=w, limits=limits, projection=hp.get("shield_projection", "clip"),
            intervention_penalty=hp.get("shield_intervention_penalty", 0.0), info="lean",
            **extra,
        )  # fmt: skip
        env = JointLimitMonitor(env)
        return Monitor(env, info_keywords=("is_success",))

    return thunk


PPO_KEYS = ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "learning_rate",
            "ent_coef", "clip_range", "max_grad_norm", "policy_kwargs")  # fmt: skip


def run(robot: str, hp: dict[str, Any], name: str, spec: tuple, steps: int, seed: int,
        episodes: int) -> dict[str, Any]:  # fmt: skip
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

    vec = DummyVecEnv([make_env(robot, hp, *spec) for _ in range(hp["n_envs"])])
    vec.seed(seed)
    kwargs = {k: hp[k] for k in PPO_KEYS if k in hp}
    model = PPO("MlpPolicy", vec, seed=seed, device="cpu", verbose=0, **kwargs)
    cb = Count()
    t0 = time.perf_counter()
    model.learn(steps, callback=cb)
    train_wall = time.perf_counter() - t0
    env = make_env(robot, hp, *spec)()
    limits = spec[1]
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
    u = env.unwrapped
    return {
        "shield": name,
        "seed": seed,
        "dq_max": np.round(u.joint_limits.dq_max if limits is None else limits.dq_max, 3),
        "ddq_max": np.round(u.joint_limits.ddq_max if limits is None else limits.ddq_max, 3),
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
    ap.add_argument("--robot", choices=tuple(ROBOTS), default="PlanarReach")
    ap.add_argument("--steps", type=int, default=None, help="default: the config's n_timesteps")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--shields", nargs="+", default=None, help="default: all of the robot's")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    git_state()  # the commit the code came from, before hours of training
    spec = ROBOTS[args.robot]
    hp = load_hyperparams("ppo", spec["id"])
    steps = args.steps or int(hp["n_timesteps"])
    shields = shield_limits(args.robot, hp)
    cert, wall = shields.pop("_cert")
    rows = []
    for seed in args.seeds:
        for name, limits in shields.items():
            if args.shields and name not in args.shields:
                continue
            r = run(args.robot, hp, name, limits, steps, seed, args.episodes)
            rows.append(r)
            print(r, flush=True)
    lines = [
        f"# PPO on {args.robot} in torque mode, with and without the torque certificate",
        "",
        f"- machine: {machine()}; commit {git_state()}",
        f"- tau_max {spec['tau'].tolist()} N m ({spec['note']}); certificate scale "
        f"{cert.scale:.3f} of its reference accelerations ({wall:.0f} s, {cert.boxes} "
        f"sub-boxes); {steps:,} PPO steps per run ({hp['n_envs']} envs, the package's "
        f"hyperparameters), {args.episodes} deterministic evaluation episodes",
        "",
        "| shield | seed | dq_max | ddq_max | train steps with a torque saturation "
        "| train violation steps | eval success | eval median steps to success "
        "| eval saturated steps | eval violation steps | train wall |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['shield']} | {r['seed']} | {r['dq_max'].tolist()} | {r['ddq_max'].tolist()} "
            f"| {r['train_saturated']:,} | {r['train_violations']:,} | {r['eval_success']:.2f} "
            f"| {r['eval_steps_to_success']:.0f} | {r['eval_saturated']} "
            f"| {r['eval_violation_steps']} | {r['train_wall']:.0f} s |"
        )
    emit(lines, args.out)


if __name__ == "__main__":
    main()
