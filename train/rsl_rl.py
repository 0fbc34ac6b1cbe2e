"""rsl_rl PPO on the batched torch Panda reach task, with and without the shield.

GPU-style training on this CPU: `make_torch_panda_reach` (4096 envs by default, float32,
torch forward kinematics), optionally wrapped in `TorchJointLimitShield`, handed to
rsl_rl's ``OnPolicyRunner`` through `RslRlVecEnv`. A run folder keeps ``config.json``,
``command.txt``, the rsl_rl logs and ``metrics.json`` (violations in training and in a
deterministic evaluation, success rate, env-steps per second).

Usage (rsl-rl-lib comes with the ``mjlab`` extra; ``make install-mjlab``)::

    .venv-mjlab/bin/python -m safe_joint_env.train.rsl_rl --shield robust --out runs/rsl_rl/robust

`RslRlVecEnv` does not import rsl_rl (it follows ``rsl_rl.env.VecEnv``'s protocol);
tensordict and rsl_rl are imported when used.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import sys
import time
from typing import Any

import torch

__all__ = ["RslRlVecEnv", "evaluate", "main", "runner_config", "train"]

SHIELDS = ("none", "robust")


class RslRlVecEnv:
    """A torch vector env (``TorchReachEnv``, shielded or not) as an rsl_rl ``VecEnv``.

    Observations go to both the ``actor`` and the ``critic`` group. ``extras["log"]``
    carries ``/shield/violations`` (steps with a violation, cumulative over all envs),
    ``/task/success`` (share of the episodes that ended this step that ended within the
    success radius, when some did) and ``/shield/intervened`` (share of envs whose
    action the shield changed, when shielded).

    Attributes:
        violations: Cumulative steps with a violation over all envs (int).
        episodes, successes: Finished episodes and those that ended in success.
    """

    def __init__(self, env: Any) -> None:
        self.env = env
        base = env.unwrapped
        self.base = base
        self.num_envs = int(base.num_envs)
        self.num_actions = int(base.single_action_space.shape[0])
        self.max_episode_length = int(base.max_episode_steps)
        self.device = base.device
        self.cfg: dict[str, Any] = {}
        self.violations = 0
        self.episodes = 0
        self.successes = 0
        self._obs, _ = env.reset(seed=0)
        self.last_infos: dict[str, Any] = {}

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Steps taken in the current episode, per env (the base env's counter)."""
        return self.base.steps

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.base.steps = value.to(torch.int64)

    def _group(self, obs: torch.Tensor) -> Any:
        from tensordict import TensorDict

        return TensorDict({"actor": obs, "critic": obs}, batch_size=[self.num_envs])

    def get_observations(self) -> Any:
        """The current observations as rsl_rl's TensorDict (groups actor and critic)."""
        return self._group(self._obs)

    def step(self, actions: torch.Tensor) -> tuple[Any, torch.Tensor, torch.Tensor, dict]:
        """One step of every env: ``(obs, rewards, dones, extras)`` as rsl_rl expects."""
        obs, rew, term, trunc, infos = self.env.step(actions)
        self._obs = obs
        self.last_infos = infos
        done = term | trunc
        viol = int(infos["violation"].sum())
        self.violations += viol
        log: dict[str, Any] = {"/shield/violations": float(self.violations)}
        # rsl_rl bootstraps time-outs only; a success is a true termination.
        if "shield_intervened" in infos:
            log["/shield/intervened"] = infos["shield_intervened"].float().mean()
        ended = int(done.sum())
        if ended:
            ok = int((infos["is_success"] & done).sum())
            self.episodes += ended
            self.successes += ok
            log["/task/success"] = ok / ended
        return self._group(obs), rew, done, {"time_outs": trunc, "log": log}


def make_env(num_envs: int, shield: str, w_max: float, seed: int, compile: bool = True) -> Any:
    """The Panda reach env (uniform disturbance of ``w_max``), shielded for ``robust``.

    ``compile``: the shield's box and projection as one inductor graph.
    """
    from safe_joint_env.envs.torch_reach import make_torch_panda_reach

    from safe_joint_env.torch import TorchJointLimitShield

    if shield not in SHIELDS:
        raise ValueError(f"Expected shield to be one of {SHIELDS}, got {shield!r}")
    dist = "uniform" if w_max > 0 else "none"
    env = make_torch_panda_reach(num_envs, w_max=w_max, disturbance=dist, seed=seed, tol=0.0)
    if shield == "robust":
        env = TorchJointLimitShield(env, w_max=w_max, compile=compile)
    return env


def runner_config(seed: int, iterations: int) -> dict[str, Any]:
    """rsl_rl 5.4 ``OnPolicyRunner`` settings (PPO, MLP 256-128, 24 steps per env)."""
    mlp = {"class_name": "MLPModel", "hidden_dims": [256, 128], "activation": "elu"}
    return {
        "seed": seed,
        "num_steps_per_env": 24,
        "max_iterations": iterations,
        "save_interval": iterations,
        "obs_groups": {"actor": ["actor"], "critic": ["critic"]},
        "logger": "tensorboard",
        "experiment_name": "torch_panda_reach",
        "actor": {
            **mlp,
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5},
        },
        "critic": {**mlp, "obs_normalization": True},
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "learning_rate": 1.0e-3,
            "schedule": "adaptive",
            "gamma": 0.99,
            "lam": 0.95,
            "entropy_coef": 0.001,
            "desired_kl": 0.01,
            "max_grad_norm": 1.0,
            "value_loss_coef": 1.0,
            "use_clipped_value_loss": True,
            "clip_param": 0.2,
        },
    }


def evaluate(policy: Any, env: Any) -> dict[str, float]:
    """One deterministic episode per env: success at its end, violations, steps."""
    vec = RslRlVecEnv(env)
    obs = vec.get_observations()
    ok = torch.zeros(vec.num_envs, dtype=torch.bool)
    done_once = torch.zeros(vec.num_envs, dtype=torch.bool)
    dist = torch.zeros(vec.num_envs)
    with torch.inference_mode():
        for _ in range(vec.max_episode_length):
            act = policy(obs)
            obs, _, d, _ = vec.step(act)
            first = d & ~done_once
            ok |= first & vec.last_infos["is_success"]
            dist = torch.where(first, vec.last_infos["distance"], dist)
            done_once |= d
    return {
        "eval_episodes": int(done_once.sum()),
        "eval_success_rate": float(ok.float().mean()),
        "eval_final_distance_median_m": float(dist.median()),
        "eval_violations": int(vec.violations),
    }


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Train, evaluate, write the run folder; returns the metrics."""
    from rsl_rl.runners import OnPolicyRunner

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    module = __spec__.name if __spec__ is not None else __name__  # not "__main__" under -m
    (out / "command.txt").write_text(shlex.join([sys.executable, "-m", module, *sys.argv[1:]]))
    (out / "config.json").write_text(
        json.dumps(
            {"args": vars(args), "runner": runner_config(args.seed, args.iterations)}, indent=1
        )
    )
    torch.manual_seed(args.seed)
    compile = getattr(args, "compile", True)
    env = make_env(args.envs, args.shield, args.w_max, args.seed, compile)
    vec = RslRlVecEnv(env)
    runner = OnPolicyRunner(vec, runner_config(args.seed, args.iterations), str(out), "cpu")
    t0 = time.perf_counter()
    runner.learn(num_learning_iterations=args.iterations)
    wall = time.perf_counter() - t0
    steps = args.iterations * 24 * args.envs
    policy = runner.get_inference_policy(device="cpu")
    eval_env = make_env(args.envs, args.shield, args.w_max, args.seed + 10_000, compile)
    metrics = {
        "shield": args.shield,
        "envs": args.envs,
        "iterations": args.iterations,
        "env_steps": steps,
        "train_wall_s": wall,
        "train_env_steps_per_s": steps / wall,
        "train_violations": int(vec.violations),
        "train_episodes": vec.episodes,
        "train_success_rate": vec.successes / max(vec.episodes, 1),
        **evaluate(policy, eval_env),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return metrics


def main(argv: list[str] | None = None) -> None:
    """Command line: ``python -m safe_joint_env.train.rsl_rl --shield robust --out DIR``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shield", choices=SHIELDS, default="robust")
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--w-max", type=float, default=1.0, help="uniform disturbance, rad/s^2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--no-compile", dest="compile", action="store_false", help="eager shield (no inductor)"
    )
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    print(json.dumps(train(args), indent=1))


if __name__ == "__main__":
    main()
