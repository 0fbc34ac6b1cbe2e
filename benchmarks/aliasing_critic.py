"""What a shielded SAC critic believes about the actions its actor proposes.

The aliasing study (``compare --train-on-applied``) found that SAC storing the shield's
*applied* action in its replay buffer learns far worse than SAC storing the *proposed*
one. A possible cause: with applied actions the critic is only ever trained on actions
inside the safe box, so its values outside the box are extrapolations, and the actor,
which maximises them over the whole action space, can be drawn to proposals whose value
is an artefact (what the env executes is their projection onto the box).

This script measures that on trained runs. For each run folder (its ``config.yaml`` and
``model.zip``) it plays evaluation episodes under the run's own shield and disturbance
(deterministic policy, the run's evaluation seeds) and records, per step, the proposed
action ``a``, the applied one ``P(a)`` (``info["shield_action_applied"]``), the critic's
``Q(s, a)`` and ``Q(s, P(a))`` (the smaller of SAC's two heads) and the discounted return
that followed (``gamma`` of the run; an episode cut by the time limit is completed with
the critic's own ``Q`` of its last step). It reports, over the steps whose proposal was
outside the box: the share of such steps, the mean of ``Q(s, a) - Q(s, P(a))`` and how
far each of the two values lies above the return that actually followed.

Usage::

    python -m benchmarks.aliasing_critic RUN_DIR [RUN_DIR ...] [--episodes 20]
"""

from __future__ import annotations

import argparse
import os
import pathlib
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import yaml


def critic_q(model, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``min_i Q_i(s, a)`` of an SB3 SAC model for rows of observations and actions (in [-1, 1])."""
    import torch

    dtype = next(model.critic.parameters()).dtype  # float32 as trained
    with torch.no_grad():
        o = torch.as_tensor(obs, dtype=dtype)
        a = torch.as_tensor(actions, dtype=dtype)
        qs = model.critic(o, a)
        return torch.min(torch.cat(qs, dim=1), dim=1).values.numpy().astype(np.float64)


def discounted_returns(rewards: np.ndarray, gamma: float, tail: float) -> np.ndarray:
    """``G_t = r_t + gamma r_{t+1} + ... + gamma^(T-t) tail`` for one episode."""
    g = np.empty(len(rewards))
    acc = tail
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        g[t] = acc
    return g


def load_run(run: pathlib.Path) -> tuple[dict[str, Any], Any, Any]:
    """A run folder's config, an env of its setting and its model (loaded without unpickling).

    The env is the run's own stack (`make_env_fn` of its shield, disturbance and env
    keywords, the shields' lean info); the model comes from ``model.zip`` by `load_model`.
    """
    from safe_joint_env.train.config import (
        DEFAULT_INTERVENTION_PENALTY,
        DEFAULT_SHIELD_PROJECTION,
        shield_settings,
    )
    from safe_joint_env.train.model_io import load_model
    from safe_joint_env.train.run import EnvSetting, make_env_fn

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    settings = shield_settings(
        cfg.get("shield_projection", DEFAULT_SHIELD_PROJECTION),
        cfg.get("shield_intervention_penalty", DEFAULT_INTERVENTION_PENALTY),
    )
    box = bool(cfg.get("shield_box_critic", False))
    env = make_env_fn(EnvSetting(cfg["env_id"], cfg["shield"], cfg["disturbance"], cfg["alpha"],
                                 cfg["dynamics"], env_kwargs=cfg.get("env_kwargs") or {},
                                 settings=settings, observe_box=box))()  # fmt: skip
    model = load_model(run / "model.zip", cfg["algo"], env, env_id=cfg["env_id"],
                       policy=cfg["policy"], train_on_applied=cfg["train_on_applied"],
                       box_critic=box,
                       policy_kwargs=cfg["algo_kwargs"].get("policy_kwargs"))  # fmt: skip
    return cfg, env, model


def analyse(run: pathlib.Path, episodes: int) -> dict[str, float]:
    from safe_joint_env.train.run import eval_seed

    cfg = yaml.safe_load((run / "config.yaml").read_text())
    if cfg["algo"] != "sac":
        raise SystemExit(f"{run}: not a SAC run (algo {cfg['algo']!r})")
    cfg, env, model = load_run(run)
    gamma = float(cfg["algo_kwargs"]["gamma"])
    obs_l, prop_l, app_l, ret_l = [], [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=eval_seed(cfg["seed"]) + ep)
        o_ep, p_ep, a_ep, r_ep = [], [], [], []
        while True:
            a, _ = model.predict(obs, deterministic=True)
            nxt, r, term, trunc, info = env.step(a)
            o_ep.append(obs)
            p_ep.append(np.asarray(a, dtype=np.float64))
            a_ep.append(np.asarray(info["shield_action_applied"], dtype=np.float64))
            r_ep.append(float(info.get("reward_task", r)))
            obs = nxt
            if term or trunc:
                break
        o_ep, p_ep, a_ep = np.asarray(o_ep), np.asarray(p_ep), np.asarray(a_ep)
        # a time-limit cut: complete the return with the critic's value of the last step
        tail = 0.0 if term else float(critic_q(model, o_ep[-1:], a_ep[-1:])[0])
        obs_l.append(o_ep)
        prop_l.append(p_ep)
        app_l.append(a_ep)
        ret_l.append(discounted_returns(np.asarray(r_ep), gamma, tail))
    obs_a, prop, app, ret = map(np.concatenate, (obs_l, prop_l, app_l, ret_l))
    q_prop = critic_q(model, obs_a, prop)
    q_app = critic_q(model, obs_a, app)
    out = np.abs(prop - app).max(axis=1) > 1e-9

    def mean(x: np.ndarray) -> float:  # over the out-of-box steps (NaN if there are none)
        return float(np.mean(x[out])) if out.any() else float("nan")

    return {
        "steps": len(out),
        "out_of_box": float(out.mean()),
        "gap": mean(q_prop - q_app),
        "over_prop": mean(q_prop - ret),
        "over_app": mean(q_app - ret),
        "over_app_all": float(np.mean(q_app - ret)),
    }


def critic_loss_curve(run: pathlib.Path, points: int = 5) -> list[tuple[int, float]]:
    """``(steps, train/critic_loss)`` at evenly spaced rows of the run's ``progress.csv``."""
    import csv

    with open(run / "progress.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("train/critic_loss")]
    if not rows:
        return []
    idx = np.linspace(0, len(rows) - 1, points).round().astype(int)
    return [
        (int(rows[i]["time/total_timesteps"]), float(rows[i]["train/critic_loss"])) for i in idx
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("runs", nargs="+", type=pathlib.Path, help="SAC run folders")
    ap.add_argument("--episodes", type=int, default=20, help="evaluation episodes per run")
    args = ap.parse_args()
    print(f"# SAC critic on proposed vs applied actions ({args.episodes} episodes per run)")
    print()
    print("Steps with the proposal outside the box: their share; the mean of Q(s, a) - Q(s, P(a));")
    print("the mean of Q(s, a) - G and Q(s, P(a)) - G, with G the return that followed.")
    print("Last column: Q(s, P(a)) - G over all steps.")
    print()
    print(
        "| run | steps | out of box | Q(a) - Q(P(a)) | Q(a) - G | Q(P(a)) - G | Q(P(a)) - G, all |"
    )
    print("|---|---|---|---|---|---|---|")
    for run in args.runs:
        r = analyse(run, args.episodes)
        print(f"| {run.name} | {r['steps']} | {r['out_of_box']:.0%} | {r['gap']:+.2f} | "
              f"{r['over_prop']:+.2f} | {r['over_app']:+.2f} | {r['over_app_all']:+.2f} |")  # fmt: skip
    print()
    print("Critic loss during training (progress.csv, evenly spaced logs: steps loss):")
    print()
    for run in args.runs:
        curve = ", ".join(f"{t}: {c:.3g}" for t, c in critic_loss_curve(run))
        print(f"- {run.name}: {curve}")


if __name__ == "__main__":
    main()
