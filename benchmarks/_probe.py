"""One round of `benchmarks.before_after` in a fresh process, against one source tree.

``python benchmarks/_probe.py SRC steps`` or ``... SRC train STEPS FLIP`` imports
``safe_joint_env`` from the tree ``SRC`` (ahead of an editable install) and prints one
JSON line of figures. It uses only APIs that every compared commit has (with a fallback
where a call changed shape), so the same code times both trees. Its timing helpers
repeat ``bench_shield``'s on purpose: importing them would load the other tree's
``benchmarks`` package (``SRC`` comes first on the path), whose helpers may differ.
"""

from __future__ import annotations

import json
import os
import sys
import time

SRC = sys.argv[1]
sys.path.insert(0, SRC)
sys.meta_path[:] = [
    f for f in sys.meta_path if "__editable__" not in str(getattr(f, "__module__", ""))
]
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("SAFE_JOINT_ENV_JIT_AFTER", "0")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import safe_joint_env as sje  # noqa: E402

if not sje.__file__.startswith(SRC):
    raise SystemExit(f"imported {sje.__file__}, not from {SRC}")
import safe_joint_env.envs  # noqa: E402

PANDA_ID, PLANAR_ID = "SafeJoint/PandaReach-v0", "SafeJoint/PlanarReach-v0"


def cpu_us(fn, inner: int) -> float:
    t0 = time.process_time_ns()
    for _ in range(inner):
        fn()
    return (time.process_time_ns() - t0) / inner / 1e3


def interleaved(fns: dict, reps: int, inner: int) -> dict[str, np.ndarray]:
    names = list(fns)
    out: dict[str, list[float]] = {k: [] for k in names}
    for r in range(reps):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            out[k].append(cpu_us(fns[k], inner))
    return {k: np.asarray(v) for k, v in out.items()}


def stepper(env, actions, reset=None):
    i = [0]

    def step():
        i[0] = (i[0] + 1) % len(actions)
        if i[0] == 0 and reset is not None:
            reset()
        env.step(actions[i[0]])

    return step


def core() -> dict[str, float]:
    """Time per joint state (ns): functional call, object call, object call into ``out=``."""
    lim = sje.JointLimits(
        q_min=[-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
        q_max=[2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
        dq_max=[2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
        ddq_max=[15, 7.5, 10, 12.5, 15, 20, 20],
    )
    dt = 0.05
    w = sje.max_disturbance(lim, dt)
    rng = np.random.default_rng(0)
    q = rng.uniform(lim.q_min, lim.q_max, (200_000, 7))
    dq = rng.uniform(-0.5, 0.5, q.shape) * lim.dq_max
    ab = sje.AccelerationBounds(lim, dt, w_max=w)
    lo, hi = np.empty_like(q), np.empty_like(q)
    fns = {
        "acc_bounds": lambda: sje.acc_bounds(q, dq, lim, dt, w_max=w),
        "object": lambda: ab(q, dq),
        "object_out": lambda: ab(q, dq, out=(lo, hi)),
    }
    for f in fns.values():
        f()
    t = interleaved(fns, 9, 1)
    return {f"core_{k}_ns": float(np.median(v)) * 1e3 / q.size for k, v in t.items()}


def per_env() -> dict[str, float]:
    """PandaReach step: bare, shielded lean and full (us), and the torque-mode step."""
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (90, 7))
    bare = gym.make(PANDA_ID).unwrapped
    w = sje.max_disturbance(bare.joint_limits, bare.dt)
    envs = {
        "bare": bare,
        "full": sje.JointLimitShield(gym.make(PANDA_ID).unwrapped, w_max=w),
        "lean": sje.JointLimitShield(gym.make(PANDA_ID).unwrapped, w_max=w, info="lean"),
    }
    fns = {}
    for k, env in envs.items():
        env.reset(seed=0)
        fns[k] = stepper(env, acts, lambda env=env: env.reset(seed=0))
        for _ in range(200):
            fns[k]()
    t = interleaved(fns, 31, 300)
    torque = gym.make(PLANAR_ID, dynamics="torque").unwrapped
    torque.reset(seed=0)
    tacts = rng.uniform(-1, 1, (90, 3))
    tstep = stepper(torque, tacts, lambda: torque.reset(seed=0))
    for _ in range(100):
        tstep()
    return {
        "env_step_us": float(np.median(t["bare"])),
        "shield_full_us": float(np.median(t["full"] - t["bare"])),
        "shield_lean_us": float(np.median(t["lean"] - t["bare"])),
        "torque_step_us": float(np.median([cpu_us(tstep, 200) for _ in range(9)])),
    }


def adapters(n: int = 16) -> dict[str, float]:
    """Extra us per sub-env of the vector adapters at ``n`` PlanarReach sub-envs (lean)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    u = gym.make(PLANAR_ID).unwrapped
    w = sje.max_disturbance(u.joint_limits, u.dt)
    acts = np.random.default_rng(0).uniform(-1, 1, (50, n, 3)).astype(np.float32)
    vecs = {
        "gym_bare": gym.make_vec(PLANAR_ID, num_envs=n, vectorization_mode="sync"),
        "gym_shield": sje.VectorJointLimitShield(
            gym.make_vec(PLANAR_ID, num_envs=n, vectorization_mode="sync"), w_max=w, info="lean"
        ),
    }
    try:
        from safe_joint_env.wrappers.sb3 import VecJointLimitShield
    except ImportError:
        VecJointLimitShield = None
    if VecJointLimitShield is not None:
        vecs["sb3_bare"] = DummyVecEnv([lambda: gym.make(PLANAR_ID)] * n)
        vecs["sb3_shield"] = VecJointLimitShield(
            DummyVecEnv([lambda: gym.make(PLANAR_ID)] * n), w_max=w
        )
    fns = {}
    for k, vec in vecs.items():
        if k.startswith("gym"):
            vec.reset(seed=0)
        else:
            vec.seed(0)
            vec.reset()
        fns[k] = stepper(vec, acts)
        for _ in range(50):
            fns[k]()
    t = {k: v / n for k, v in interleaved(fns, 15, 50).items()}
    out = {"gym_vec_bare_us": float(np.median(t["gym_bare"]))}
    out["gym_vec_extra_us"] = float(np.median(t["gym_shield"] - t["gym_bare"]))
    if "sb3_bare" in t:
        out["sb3_vec_bare_us"] = float(np.median(t["sb3_bare"]))
        out["sb3_vec_extra_us"] = float(np.median(t["sb3_shield"] - t["sb3_bare"]))
    return out


def training_venv(shield: str):
    """The training pipeline's env stack (4 envs), through whichever API the tree has."""
    from safe_joint_env.train.config import RunConfig
    from safe_joint_env.train.run import make_env_fn
    from stable_baselines3.common.vec_env import DummyVecEnv

    r = RunConfig(algo="ppo", env_id=PLANAR_ID, shield=shield).resolved()
    try:
        from safe_joint_env.train.run import EnvSetting
    except ImportError:  # before EnvSetting: keywords and a dict
        opts = {
            "projection": r["shield_projection"],
            "intervention_penalty": r["shield_intervention_penalty"],
        }
        return DummyVecEnv(
            [make_env_fn(PLANAR_ID, shield, "uniform", 1.0, "kinematic", **opts)] * 4
        )
    setting = EnvSetting.of_run(r, None).replace(env_kwargs={})
    return DummyVecEnv([make_env_fn(setting) for _ in range(4)])


def train(steps: int, flip: bool) -> dict[str, float]:
    """PPO on PlanarReach x 4, none and robust (``flip``: robust first), after a warm-up.

    Env steps per CPU-second of each, and their ratio.
    """
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    out = {}
    order = ("robust", "none") if flip else ("none", "robust")
    for shield in ("warmup", *order):
        venv = training_venv("none" if shield == "warmup" else shield)
        venv.seed(0)
        model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=10, seed=0,
                    device="cpu", verbose=0)  # fmt: skip
        t0 = time.process_time_ns()
        model.learn(2048 if shield == "warmup" else steps)
        if shield != "warmup":
            out[f"ppo_{shield}_sps"] = model.num_timesteps / (time.process_time_ns() - t0) * 1e9
        venv.close()
    out["ppo_ratio"] = out["ppo_robust_sps"] / out["ppo_none_sps"]
    return out


if __name__ == "__main__":
    what = sys.argv[2]
    if what == "steps":
        res = {**core(), **per_env(), **adapters()}
    else:
        res = train(int(sys.argv[3]), flip=sys.argv[4] == "1")
    print(json.dumps(res))
