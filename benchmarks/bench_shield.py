"""Shield overhead and training throughput, as ratios against baselines measured in the same run.

1. Per-env step on PandaReach (kinematic, ``w_max = max_disturbance``): the bare env
   step, the shielded step with ``info="full"`` and with ``info="lean"``, interleaved
   (``--reps`` rounds, each variant timed in every round, the order rotating); the
   overhead is the median over rounds of (shielded - bare) of the same round, in us and
   as a fraction of the bare kinematic step (targets: lean <= 3 us and <= 15 %).
2. A SyncVectorEnv of 64 PandaReach envs, bare and with VectorJointLimitShield, per sub-env;
   and the two vector adapters at 16 PlanarReach sub-envs (Gymnasium's SyncVectorEnv with
   VectorJointLimitShield, SB3's DummyVecEnv with VecJointLimitShield), bare and shielded,
   interleaved (target: <= 0.5 us per sub-env on top of the bare step); PPO's throughput
   through the SB3 adapter against the bare DummyVecEnv (target >= 0.99).
3. Training throughput (PPO, PlanarReach, 4 envs, uniform disturbance at
   max_disturbance): the training pipeline's env stack
   (``safe_joint_env.train.run.make_env_fn``: the robust shield with ``info="lean"``)
   against the same stack without the shield, interleaved after one uncounted warm-up
   run each; ratio of median env steps per CPU-second (target robust / none >= 0.97)
   and the median of the rounds' ratios (a round's two runs are adjacent in time); and
   the same ratio from its parts: the
   env stack's extra CPU time per step with the shield (timed alone, interleaved) over
   PPO's time per step without it; and the ratio from the same runs split into the env
   stack's CPU time (timed inside each run) and the rest. ``--train-steps 0`` skips it.
4. The first shielded step of a fresh process (numba's cache warm), float64 and float32.
5. The robust training env level by level (base env, TimeLimit ..., the disturbance, the
   shield, the monitor, SB3's Monitor): each wrapper's own CPU time per step.

All times are CPU time of the benchmark process (``time.process_time``; one process,
one torch thread), so other load on a shared machine does not enter the ratios.

Usage: ``python -m benchmarks.bench_shield [--reps 101] [--train-steps 16384 --repeats 15]``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

from benchmarks.bench_core import machine
from safe_joint_env import (
    JointLimitShield,
    VectorJointLimitShield,
    envs,  # noqa: F401
    max_disturbance,
)

ENV = "SafeJoint/PandaReach-v0"
TRAIN_ENV = "SafeJoint/PlanarReach-v0"


def stepper(env, actions, reset):
    i = [0]

    def step():
        i[0] = (i[0] + 1) % len(actions)
        if i[0] == 0:
            reset()
        env.step(actions[i[0]])

    return step


def timed_us(fn, inner: int) -> float:
    """CPU time of this process per call, us (robust to other load on a shared machine)."""
    t0 = time.process_time_ns()
    for _ in range(inner):
        fn()
    return (time.process_time_ns() - t0) / inner / 1e3


def interleaved(fns: dict[str, object], reps: int, inner: int) -> dict[str, np.ndarray]:
    """Per-round times (us) of each function, the order rotating every round."""
    names = list(fns)
    out: dict[str, list[float]] = {k: [] for k in names}
    for r in range(reps):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            out[k].append(timed_us(fns[k], inner))
    return {k: np.asarray(v) for k, v in out.items()}


def per_env(reps: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (90, 7))
    bare = gym.make(ENV).unwrapped
    w = max_disturbance(bare.joint_limits, bare.dt)
    full = JointLimitShield(gym.make(ENV).unwrapped, w_max=w)
    lean = JointLimitShield(gym.make(ENV).unwrapped, w_max=w, info="lean")
    fns = {}
    for name, env in (("bare", bare), ("full", full), ("lean", lean)):
        env.reset(seed=0)
        fns[name] = stepper(env, actions, lambda env=env: env.reset(seed=0))
        for _ in range(200):  # warm up (compiles, caches)
            fns[name]()
    return interleaved(fns, reps, inner=300)


def vector(reps: int, n_envs: int = 64) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    u = gym.make(ENV).unwrapped
    w = max_disturbance(u.joint_limits, u.dt)
    vacts = rng.uniform(-1, 1, (20, n_envs, 7))
    fns = {}
    for name in ("bare", "full", "lean"):
        vec = gym.make_vec(ENV, num_envs=n_envs, vectorization_mode="sync")
        if name != "bare":
            vec = VectorJointLimitShield(vec, w_max=w, info=name)
        vec.reset(seed=0)
        fns[name] = stepper(vec, vacts, lambda: None)
        for _ in range(20):
            fns[name]()
    return {k: v / n_envs for k, v in interleaved(fns, reps, inner=20).items()}


ADAPTER_ENVS = 16


def adapter_vecs(kind: str, shielded: bool, n_envs: int = ADAPTER_ENVS):  # type: ignore[no-untyped-def]
    """PlanarReach x ``n_envs``, bare or under its shield adapter (lean info, robust).

    ``kind="gym"``: a Gymnasium SyncVectorEnv; ``"sb3"``: SB3's DummyVecEnv.
    """
    u = gym.make(TRAIN_ENV).unwrapped
    w = max_disturbance(u.joint_limits, u.dt)
    if kind == "gym":
        vec = gym.make_vec(TRAIN_ENV, num_envs=n_envs, vectorization_mode="sync")
        return VectorJointLimitShield(vec, w_max=w, info="lean") if shielded else vec
    from stable_baselines3.common.vec_env import DummyVecEnv

    from safe_joint_env.wrappers.sb3 import VecJointLimitShield

    vec = DummyVecEnv([lambda: gym.make(TRAIN_ENV)] * n_envs)
    return VecJointLimitShield(vec, w_max=w) if shielded else vec


def adapters(reps: int, n_envs: int = ADAPTER_ENVS) -> dict[str, np.ndarray]:
    """Per sub-env CPU us of a vector step: both adapters, bare and shielded, interleaved."""
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (50, n_envs, 3)).astype(np.float32)
    fns = {}
    for kind in ("gym", "sb3"):
        for shielded in (False, True):
            vec = adapter_vecs(kind, shielded, n_envs)
            if kind == "gym":
                vec.reset(seed=0)
            else:
                vec.seed(0)
                vec.reset()
            fns[f"{kind}_{'shield' if shielded else 'bare'}"] = stepper(vec, acts, lambda: None)
            for _ in range(50):
                fns[f"{kind}_{'shield' if shielded else 'bare'}"]()
    return {k: v / n_envs for k, v in interleaved(fns, reps, inner=50).items()}


def sb3_train_steps_per_second(shielded: bool, steps: int, seed: int) -> float:
    """One PPO run on PlanarReach x 16 through SB3's DummyVecEnv: env steps per CPU-second.

    With or without the `VecJointLimitShield` adapter.
    """
    from stable_baselines3 import PPO

    venv = adapter_vecs("sb3", shielded)
    venv.seed(seed)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=10, seed=seed,
                device="cpu", verbose=0)  # fmt: skip
    t0 = time.process_time_ns()
    model.learn(steps)
    cpu = time.process_time_ns() - t0
    venv.close()
    return model.num_timesteps / cpu * 1e9


def training_venv(shield: str):  # type: ignore[no-untyped-def]
    """The training pipeline's env stack: a DummyVecEnv of 4 ``make_env_fn`` envs.

    With the shield options of ``configs/ppo.yml`` for the env (``shield_projection``,
    ``shield_intervention_penalty``).
    """
    from safe_joint_env.train.run import make_env_fn
    from stable_baselines3.common.vec_env import DummyVecEnv

    setting = _training_setting(shield)
    return DummyVecEnv([make_env_fn(setting) for _ in range(4)])


def train_steps_per_second(shield: str, steps: int, seed: int) -> tuple[float, float, float]:
    """One PPO run: env steps per CPU-second, and CPU us per env step in and out of the env stack.

    The env stack's share is timed inside the run (``step_wait`` of the ``DummyVecEnv``,
    which steps and resets the 4 envs), so it includes what training does to the caches.
    """
    from stable_baselines3 import PPO

    venv = training_venv(shield)
    venv.seed(seed)
    env_ns = [0]
    step_wait = venv.step_wait

    def timed_step_wait():  # type: ignore[no-untyped-def]
        t = time.process_time_ns()
        out = step_wait()
        env_ns[0] += time.process_time_ns() - t
        return out

    venv.step_wait = timed_step_wait  # type: ignore[method-assign]
    model = PPO(
        "MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=10, seed=seed, device="cpu",
        verbose=0,
    )  # fmt: skip
    t0 = time.process_time_ns()
    model.learn(steps)
    cpu = time.process_time_ns() - t0
    venv.close()
    n = model.num_timesteps
    return n / cpu * 1e9, env_ns[0] / n / 1e3, (cpu - env_ns[0]) / n / 1e3


def stack_us(reps: int, steps: int = 500) -> dict[str, np.ndarray]:
    """CPU us per env step of the training env stack (4 envs), none vs robust, interleaved.

    The ``DummyVecEnv`` of :func:`train_steps_per_second` stepped with random float32
    actions (SB3's action dtype), without the agent: the part of a training step that the
    shield changes.
    """
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, 4, 3)).astype(np.float32)
    fns = {}
    for k in ("none", "robust"):
        venv = training_venv(k)
        venv.seed(0)
        venv.reset()
        i = [0]

        def step(venv=venv, i=i) -> None:
            i[0] = (i[0] + 1) % steps
            venv.step(acts[i[0]])

        for _ in range(steps):  # warm up (compiles, caches)
            step()
        fns[k] = step
    return {k: v / 4 for k, v in interleaved(fns, reps, inner=steps).items()}


def layers(reps: int, episode: int = 100) -> tuple[list[str], dict[str, np.ndarray]]:
    """CPU us per step of each level of one robust training env, from the base env outward.

    Every level is stepped with the same float32 actions and reset every ``episode``
    steps (so each includes the same resets), interleaved; a wrapper's own cost is the
    difference to the level below it.
    """
    from safe_joint_env.train.run import make_env_fn

    from safe_joint_env.wrappers._contract import stack

    env = make_env_fn(_training_setting("robust"))()
    levels = stack(env)[::-1]  # base env first
    names = [type(level).__name__ for level in levels]
    acts = np.random.default_rng(0).uniform(-1, 1, (episode, 3)).astype(np.float32)
    fns = {}
    for name, level in zip(names, levels, strict=True):
        seed = iter(range(10**9))

        def run(level=level, seed=seed) -> None:
            level.reset(seed=next(seed))
            for a in acts:
                level.step(a)

        run()  # warm up
        fns[name] = run
    times = interleaved(fns, reps, inner=1)
    return names, {k: v / episode for k, v in times.items()}


def _training_setting(shield: str):  # type: ignore[no-untyped-def]
    """The training env of ``configs/ppo.yml`` (its projection and intervention penalty)."""
    from safe_joint_env.train.config import RunConfig
    from safe_joint_env.train.run import EnvSetting

    r = RunConfig(algo="ppo", env_id=TRAIN_ENV, shield=shield).resolved()
    return EnvSetting.of_run(r, None).replace(env_kwargs={})


_FIRST_STEP = """
import time, numpy as np, gymnasium as gym
from safe_joint_env import JointLimitShield, envs
env = JointLimitShield(gym.make({env!r}), w_max=0.5, info="lean")
env.reset(seed=0)
n = env.action_space.shape[0]
for dtype in (np.float64, np.float32):
    t = time.process_time()
    env.step(np.zeros(n, dtype))
    print(time.process_time() - t)
"""


def first_steps() -> tuple[float, float]:
    """CPU seconds of a fresh process's first shielded step, float64 then float32 actions.

    What a new training process pays before its first step (the compiled kernels load from
    numba's disk cache; ``row_step`` itself compiles in the process). Run once before, so
    the cache is warm.
    """
    import subprocess
    import sys

    code = _FIRST_STEP.format(env=TRAIN_ENV)
    for _ in range(2):  # the first run may fill the cache
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True).stdout.split()  # fmt: skip
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--reps", type=int, default=101, help="interleaved rounds of the step timing")
    ap.add_argument("--train-steps", type=int, default=16384, help="PPO steps per run (0: skip)")
    ap.add_argument("--repeats", type=int, default=15, help="interleaved PPO runs per setting")
    args = ap.parse_args()

    t = per_env(args.reps)
    med = {k: float(np.median(v)) for k, v in t.items()}
    over = {k: float(np.median(t[k] - t["bare"])) for k in ("full", "lean")}
    tv = vector(max(5, args.reps // 3))
    vmed = {k: float(np.median(v)) for k, v in tv.items()}
    vover = {k: float(np.median(tv[k] - tv["bare"])) for k in ("full", "lean")}

    print(f"# Shield overhead ({ENV}, kinematic, w_max = max_disturbance, medians)")
    print(f"machine: {machine()}; {args.reps} interleaved rounds; CPU time of this process")
    print()
    print("| measure | bare | shielded | overhead | overhead / bare step |")
    print("|---|---|---|---|---|")
    for k in ("full", "lean"):
        print(f"| one env step, info={k!r} | {med['bare']:.1f} us | {med[k]:.1f} us | "
              f"{over[k]:.2f} us | {over[k] / med['bare']:.1%} |")  # fmt: skip
    for k in ("full", "lean"):
        print(f"| SyncVectorEnv x 64 per sub-env, info={k!r} | {vmed['bare']:.1f} us | "
              f"{vmed[k]:.1f} us | {vover[k]:.2f} us | {vover[k] / vmed['bare']:.1%} |")  # fmt: skip
    ta = adapters(max(7, args.reps // 3))
    amed = {k: float(np.median(v)) for k, v in ta.items()}
    for kind, label in (("gym", "Gymnasium SyncVectorEnv"), ("sb3", "SB3 DummyVecEnv")):
        extra = float(np.median(ta[f"{kind}_shield"] - ta[f"{kind}_bare"]))
        print(f"| {label} x {ADAPTER_ENVS} ({TRAIN_ENV}) per sub-env, lean | "
              f"{amed[kind + '_bare']:.1f} us | {amed[kind + '_shield']:.1f} us | {extra:.2f} us | "
              f"{extra / amed[kind + '_bare']:.1%} |")  # fmt: skip
    print()
    print("targets: lean <= 3 us and <= 15 % of the kinematic step; vector <= 2 us per sub-env;"
          f" the adapters at {ADAPTER_ENVS} sub-envs <= 0.5 us per sub-env")  # fmt: skip
    f64, f32 = first_steps()
    print()
    print(f"first shielded step of a fresh process ({TRAIN_ENV}, lean, disk cache warm): "
          f"{f64:.2f} s CPU with float64 actions, then {f32:.2f} s with float32")  # fmt: skip

    if args.train_steps > 0:
        import torch

        torch.set_num_threads(1)
        settings = ("none", "robust")
        res: dict[str, list[float]] = {k: [] for k in settings}
        env_us: dict[str, list[float]] = {k: [] for k in settings}
        rest_us: list[float] = []
        for k in settings:  # a warm-up run each, not counted (first-run effects)
            train_steps_per_second(k, args.train_steps, seed=10**6)
        for r in range(args.repeats):
            for k in settings[r % 2 :] + settings[: r % 2]:
                sps, e_us, o_us = train_steps_per_second(k, args.train_steps, seed=r)
                res[k].append(sps)
                env_us[k].append(e_us)
                rest_us.append(o_us)
        tm = {k: float(np.median(v)) for k, v in res.items()}
        # each round's two runs, next to each other in time: their ratio cancels slow drift
        paired = float(np.median(np.asarray(res["robust"]) / np.asarray(res["none"])))
        print()
        print(f"# Training throughput with the shield (PPO, {TRAIN_ENV}, 4 envs, "
              f"{args.train_steps} steps x {args.repeats} after a warm-up run, interleaved, "
              "medians)")  # fmt: skip
        print()
        print("| shield | env steps per CPU-second | runs | ratio to none |")
        print("|---|---|---|---|")
        for k in settings:
            runs = ", ".join(f"{x:.0f}" for x in res[k])
            print(f"| {k} | {tm[k]:.0f} | {runs} | {tm[k] / tm['none']:.3f} |")
        print()
        print(f"ratio robust / none: {tm['robust'] / tm['none']:.3f} (target >= 0.97); "
              f"median of the {args.repeats} rounds' ratios: {paired:.3f}")  # fmt: skip

        # The same runs split in two: the env stack (timed inside each run) and the rest
        # (PPO's rollouts and updates, the same work in both settings: one median over all
        # runs). The ratio from the medians of the parts is steadier than that of the totals.
        em = {k: float(np.median(v)) for k, v in env_us.items()}
        om = float(np.median(rest_us))
        print()
        print("| inside the PPO runs, CPU us per env step | none | robust | extra |")
        print("|---|---|---|---|")
        print(f"| env stack (DummyVecEnv.step_wait) | {em['none']:.1f} | {em['robust']:.1f} | "
              f"{em['robust'] - em['none']:.2f} |")  # fmt: skip
        print(f"| the rest (PPO), median of all {len(rest_us)} runs | {om:.1f} | {om:.1f} | |")
        print()
        print(f"ratio robust / none from the parts: "
              f"{(om + em['none']) / (om + em['robust']):.3f}")  # fmt: skip

        # The same ratio from its parts: the agent's compute per env step is the same with
        # and without the shield (same network and batches), so the ratio is fixed by the
        # env stack's extra cost; that is timed without the agent's noise.
        ts = stack_us(max(7, args.reps // 3))
        st = {k: float(np.median(v)) for k, v in ts.items()}
        extra = float(np.median(ts["robust"] - ts["none"]))
        per_step = 1e6 / tm["none"]
        print()
        print("| training env stack (4 envs, random actions) | none | robust | extra |")
        print("|---|---|---|---|")
        print(f"| CPU us per env step | {st['none']:.1f} | {st['robust']:.1f} | {extra:.2f} |")
        print()
        print(f"PPO with no shield: {per_step:.0f} us per env step, so the stack's extra cost "
              f"gives robust / none = {per_step / (per_step + extra):.3f}")  # fmt: skip

    if args.train_steps > 0:
        res3: dict[bool, list[float]] = {False: [], True: []}
        for k in (False, True):  # warm-up, not counted
            sb3_train_steps_per_second(k, args.train_steps, seed=10**6)
        for r in range(args.repeats):
            for k in (False, True) if r % 2 == 0 else (True, False):
                res3[k].append(sb3_train_steps_per_second(k, args.train_steps, seed=r))
        m3 = {k: float(np.median(v)) for k, v in res3.items()}
        paired3 = float(np.median(np.asarray(res3[True]) / np.asarray(res3[False])))
        print()
        print(f"# PPO through the SB3 adapter ({TRAIN_ENV} x {ADAPTER_ENVS}, DummyVecEnv, "
              f"{args.train_steps} steps x {args.repeats}, interleaved, medians)")  # fmt: skip
        print()
        print("| VecEnv | env steps per CPU-second | ratio |")
        print("|---|---|---|")
        print(f"| bare | {m3[False]:.0f} | 1.000 |")
        print(
            f"| VecJointLimitShield (robust, lean) | {m3[True]:.0f} | {m3[True] / m3[False]:.3f} |"
        )
        print()
        print(f"ratio shielded / bare: {m3[True] / m3[False]:.3f} (target >= 0.99); median of "
              f"the rounds' ratios: {paired3:.3f}")  # fmt: skip

    names, lt = layers(max(7, args.reps // 3))
    print()
    print(f"# The robust training env, level by level ({TRAIN_ENV}, one env, medians)")
    print()
    print("| level (base env first) | CPU us per step | its own cost |")
    print("|---|---|---|")
    for i, name in enumerate(names):
        own = "" if i == 0 else f"{float(np.median(lt[name] - lt[names[i - 1]])):.2f}"
        print(f"| {name} | {float(np.median(lt[name])):.1f} | {own} |")


if __name__ == "__main__":
    main()
