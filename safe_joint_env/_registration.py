"""Registration of the ``SafeJoint/*`` environment ids (no MuJoCo import here).

``import safe_joint_env`` calls `register_envs`, so Gymnasium's module prefix works
without an import line: ``gym.make("safe_joint_env:SafeJoint/PandaReach-v0")``. Gymnasium 1.x
no longer loads plugins from the ``gymnasium.envs`` entry-point group (it was removed in 1.0);
the package still declares `register_envs` there for tools that read the group. The
entry points are strings: MuJoCo is imported only when an env is made.
"""

from __future__ import annotations

#: ``(id, entry point, max_episode_steps)`` of every env the project registers.
ENV_SPECS: tuple[tuple[str, str, int], ...] = (
    ("SafeJoint/SingleJoint-v0", "safe_joint_env.envs.robots:SingleJointEnv", 50),
    ("SafeJoint/PlanarReach-v0", "safe_joint_env.envs.robots:PlanarReachEnv", 100),
    ("SafeJoint/PandaReach-v0", "safe_joint_env.envs.robots:PandaReachEnv", 100),
)

ENV_IDS: tuple[str, ...] = tuple(spec[0] for spec in ENV_SPECS)


def register_envs() -> None:
    """Register the ``SafeJoint/*`` ids with Gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    for env_id, entry_point, steps in ENV_SPECS:
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, max_episode_steps=steps)
