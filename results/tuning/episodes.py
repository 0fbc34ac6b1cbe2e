"""Replay a trained run on its hold evaluation and print one line per episode.

Usage: python results/tuning/episodes.py RUN_DIR [EPISODES [SEED]]

RUN_DIR holds a run's ``config.yaml`` and ``model.zip``; the episodes are those of the
run's evaluation (``eval_seed(seed)`` onwards, or of ``SEED``), without ending on success.
Per episode: final and closest distance to the target (m), the first step within 5 cm,
steps with each joint within 2 % of its range from a limit, whether the target has a joint
near a limit, and the final ``speed`` (largest |dq| / dq_max).
"""

import pathlib
import sys

import numpy as np
import yaml
from safe_joint_env.train.run import EnvSetting, make_env_fn
from safe_joint_env.train.seeds import eval_seed
from stable_baselines3 import PPO, SAC

from safe_joint_env.wrappers.settings import ShieldConfig


def main() -> None:
    """Play the episodes and print the lines."""
    run = sys.argv[1]
    episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 50
    cfg = yaml.safe_load(pathlib.Path(run, "config.yaml").read_text())
    first = eval_seed(int(sys.argv[3]) if len(sys.argv) > 3 else cfg["seed"])
    kw = {**cfg["env_kwargs"], "terminate_on_success": False}
    shield = ShieldConfig(
        info="lean",
        projection=cfg["shield_projection"],
        intervention_penalty=cfg["shield_intervention_penalty"],
    )
    setting = EnvSetting(
        cfg["env_id"], cfg["shield"], cfg["disturbance"], cfg["alpha"], cfg["dynamics"], kw,
        settings=shield,
    )  # fmt: skip
    model = {"ppo": PPO, "sac": SAC}[cfg["algo"]].load(f"{run}/model.zip", device="cpu")
    env = make_env_fn(setting)()
    u = env.unwrapped
    lim = u.joint_limits
    for ep in range(episodes):
        obs, info0 = env.reset(seed=first + ep)
        done, dist, near = False, [], np.zeros(u.n_joints, dtype=int)
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            dist.append(info["distance"])
            frac = (u.data.qpos[u._qi] - lim.q_min) / (lim.q_max - lim.q_min)
            near += (frac < 0.02) | (frac > 0.98)
            done = term or trunc
        d = np.array(dist)
        hit = int(np.argmax(d < u.success_threshold)) if (d < u.success_threshold).any() else -1
        print(
            f"ep {ep:2d} final {d[-1]:.3f} closest {d.min():.3f} first_within {hit:3d} "
            f"near_limit_target {int(info0['near_limit_target'])} "
            f"steps_near_limit {near.tolist()} speed {info['speed']:.2f} "
            f"{'held' if d[-1] < u.success_threshold else 'FAILED'}"
        )


if __name__ == "__main__":
    main()
