"""Why a shielded agent fails: does it press a joint into its limit, and what its critic thinks.

For each run folder (its ``config.yaml`` and ``model.zip``, loaded without unpickling)
this plays the run's evaluation episodes (deterministic policy, its evaluation seeds, its
shield and disturbance, episodes ending as in training) and, per failed episode, counts
the *pressed* steps: a joint within ``--near`` of an end of its range (as a share of the
range) while the shield changed that joint's action (with ``shield_projection: clip``:
the proposal lay outside the box; an unshielded run has no pressed steps).
A failure with at least ``--min-pressed`` such steps is a *pressed failure*.

For a SAC run it also evaluates the critic on the pressed steps of the pressed failures:
``Q(s, a) - Q(s, P(a))`` (the smaller of the two heads; ``a`` the proposal, ``P(a)`` the
action the shield applied: the two give the same transition) and the sign of
``dQ/da`` on the pressed joint (one row per pressed joint and step; into the limit:
positive at the upper end, negative at the lower end). docs/tasks.md ("A weak seed") quotes this script's output.

Usage::

    python -m benchmarks.diagnose_pressed RUN_DIR [RUN_DIR ...] [--episodes 50]
"""

from __future__ import annotations

import argparse
import os
import pathlib
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from benchmarks.aliasing_critic import critic_q, load_run


def critic_grad(model: Any, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``d min_i Q_i(s, a) / da`` of an SB3 SAC model, one row per (observation, action) row."""
    import torch

    dtype = next(model.critic.parameters()).dtype  # float32 as trained
    o = torch.as_tensor(obs, dtype=dtype)
    a = torch.as_tensor(actions, dtype=dtype).requires_grad_(True)
    q = torch.min(torch.cat(model.critic(o, a), dim=1), dim=1).values
    (grad,) = torch.autograd.grad(q.sum(), a)
    return grad.numpy().astype(np.float64)


def analyse(run: pathlib.Path, episodes: int, near: float, min_pressed: int) -> dict[str, Any]:
    """Play ``episodes`` evaluation episodes of ``run``; the figures `main` prints."""
    from safe_joint_env.train.run import eval_seed

    cfg, env, model = load_run(run)
    u = env.unwrapped
    lim = u.joint_limits
    span = lim.q_max - lim.q_min
    failures, pressed_fail = [], []
    obs_l, prop_l, app_l, upper_l, joint_l = [], [], [], [], []
    for ep in range(episodes):
        obs, info0 = env.reset(seed=eval_seed(cfg["seed"]) + ep)
        target = (np.asarray(info0["target_q"]) - lim.q_min) / span
        pressed = np.zeros(len(span), dtype=int)
        at_end_steps = np.zeros(len(span), dtype=int)
        steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        while True:
            a, _ = model.predict(obs, deterministic=True)
            prev = obs
            obs, _, term, trunc, info = env.step(a)
            frac = (u.joint_state()[0] - lim.q_min) / span
            applied = np.asarray(info.get("shield_action_applied", a), dtype=np.float64)
            changed = np.abs(np.asarray(a, dtype=np.float64) - applied) > 1e-9
            at_end = (frac < near) | (frac > 1 - near)
            p = at_end & changed
            pressed += p
            at_end_steps += at_end
            if p.any():
                steps.append((prev, np.asarray(a, dtype=np.float64), applied, p, frac > 0.5))
            if term or trunc:
                break
        if info.get("is_success", False):
            continue
        failures.append(ep)
        if pressed.max() < min_pressed:
            continue
        j = int(np.argmax(pressed))
        upper = any(pj[j] and up[j] for *_, pj, up in steps)  # the end joint j was pressed against
        gap_to_end = float(1 - target[j] if upper else target[j])
        pressed_fail.append((ep, int(pressed.max()), float(info["distance"]), gap_to_end,
                             int(at_end_steps[j]), int(pressed.sum())))  # fmt: skip
        for o, a, ap, pj, up in steps:
            for k in np.flatnonzero(pj):  # the pressed joints only, not every changed one
                obs_l.append(o)
                prop_l.append(a)
                app_l.append(ap)
                upper_l.append(bool(up[k]))
                joint_l.append(k)
    out: dict[str, Any] = {
        "run": run.name,
        "episodes": episodes,
        "failures": failures,
        "pressed_failures": pressed_fail,
    }
    if cfg["algo"] == "sac" and obs_l:
        o, a, ap = np.asarray(obs_l), np.asarray(prop_l), np.asarray(app_l)
        gap = critic_q(model, o, a) - critic_q(model, o, ap)
        g = critic_grad(model, o, a)[np.arange(len(joint_l)), joint_l]
        into = np.where(np.asarray(upper_l), g > 0, g < 0)
        out.update(pressed_steps=len(gap), gap_median=float(np.median(gap)),
                   gap_positive=float((gap > 0).mean()), grad_into=float(into.mean()))  # fmt: skip
    return out


def _span(rows: list[tuple], i: int, fmt: str) -> str:
    """``"min-max"`` of column ``i`` of ``rows`` (``"-"`` for none)."""
    if not rows:
        return "-"
    v = [row[i] for row in rows]
    return f"{min(v):{fmt}}-{max(v):{fmt}}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders")
    ap.add_argument("--episodes", type=int, default=50, help="evaluation episodes per run")
    ap.add_argument("--near", type=float, default=0.02, help="share of the range at its ends")
    ap.add_argument(
        "--min-pressed", type=int, default=10, help="pressed steps of a pressed failure"
    )
    args = ap.parse_args()
    print(f"# Pressed joints in failed episodes ({args.episodes} evaluation episodes per run)")
    print()
    print(f"A pressed step: a joint within {args.near:.0%} of an end of its range while the shield")
    print(
        f"changed its action. A pressed failure: a failed episode with >= {args.min_pressed} of them."
    )
    print("Critic (SAC): over the pressed steps of the pressed failures, Q(s, a) - Q(s, P(a)) and")
    print("the share of steps whose dQ/da on the pressed joint points into the limit.")
    print()
    print("| run | failures | pressed failures | pressed steps per failure | final distance, m | "
          "target of the pressed joint from that end (share of range) | pressed joint-steps | "
          "Q(a) - Q(P(a)) median | > 0 | dQ/da into the limit |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    failed = {}
    for run in args.runs:
        r = analyse(run, args.episodes, args.near, args.min_pressed)
        pf = r["pressed_failures"]

        critic = (
            f"{r['pressed_steps']} | {r['gap_median']:+.3f} | {r['gap_positive']:.0%} | "
            f"{r['grad_into']:.0%}"
            if "gap_median" in r
            else "- | - | - | -"
        )
        failed[r["run"]] = r["failures"]
        far = sum(p[3] > 0.1 for p in pf)
        share = sum(p[1] for p in pf) / max(sum(p[4] for p in pf), 1)
        print(f"| {r['run']} | {len(r['failures'])} of {r['episodes']} | {len(pf)} | "
              f"{_span(pf, 1, 'd')} ({share:.0%} of its steps at the end) | "
              f"{_span(pf, 2, '.3f')} | {_span(pf, 3, '.2f')} ({far} above 0.10) | "
              f"{critic} |")  # fmt: skip

    print()
    print("Failed episodes (index in the run's evaluation seeds):")
    print()
    for name, eps in failed.items():
        print(f"- {name}: {eps}")


if __name__ == "__main__":
    main()
