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
from safe_joint_env.train.cli import read_run_config
from safe_joint_env.train.config import default_policy, shield_settings
from safe_joint_env.train.model_io import load_model
from safe_joint_env.train.run import EnvSetting, make_env_fn
from safe_joint_env.train.seeds import eval_seed


def main() -> None:
    """Play the episodes and print the lines."""
    model_path = pathlib.Path(sys.argv[1], "model.zip")
    episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 50
    cfg = read_run_config(model_path)
    first = eval_seed(int(sys.argv[3]) if len(sys.argv) > 3 else cfg["seed"])
    kw = {**cfg["env_kwargs"], "terminate_on_success": False}
    shield = shield_settings(cfg["shield_projection"], cfg["shield_intervention_penalty"])
    setting = EnvSetting(
        cfg["env_id"], cfg["shield"], cfg["disturbance"], cfg["alpha"], cfg["dynamics"], kw,
        settings=shield, observe_box=bool(cfg.get("shield_box_critic", False)),
    )  # fmt: skip
    env = make_env_fn(setting)()
    model = load_model(  # not SB3's load: it would unpickle the file's data
        model_path, cfg["algo"], env, env_id=cfg["env_id"],
        policy=cfg.get("policy") or default_policy(env.observation_space),
        box_critic=bool(cfg.get("shield_box_critic", False)),
        policy_kwargs=(cfg.get("algo_kwargs") or {}).get("policy_kwargs"),
    )  # fmt: skip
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
