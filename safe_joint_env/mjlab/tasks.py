"""A Panda reach task built in mjlab, commanded by joint accelerations through the shield.

``SafeJoint-Mjlab-PandaReach`` (registered by `register_tasks`): the Franka Panda of
example-robot-data (7 joints, fingers welded), motor actuators, targets drawn per
episode in a box in front of the arm, reward ``-distance + success bonus``; the action
term is `JointAccelerationActionCfg` with the Panda's limits (URDF position and velocity,
datasheet acceleration), monitored after every physics substep by `joint_limit_excess`.
Contacts and MuJoCo's joint-limit constraints are off: the limits are the shield's job,
and a violation must be visible, not absorbed by an end stop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import torch
from mjlab.actuator.builtin_actuator import BuiltinMotorActuatorCfg
from mjlab.entity import EntityArticulationInfoCfg, EntityCfg
from mjlab.envs import ManagerBasedRlEnvCfg
from mjlab.envs.mdp import joint_pos_rel, joint_vel_rel, reset_joints_by_offset, time_out
from mjlab.managers.event_manager import EventTermCfg
from mjlab.managers.metrics_manager import MetricsTermCfg
from mjlab.managers.observation_manager import ObservationGroupCfg, ObservationTermCfg
from mjlab.managers.reward_manager import RewardTermCfg
from mjlab.managers.termination_manager import TerminationTermCfg
from mjlab.rl import RslRlModelCfg, RslRlOnPolicyRunnerCfg, RslRlPpoAlgorithmCfg
from mjlab.scene import SceneCfg
from mjlab.sim import MujocoCfg, SimulationCfg

from safe_joint_env.mjlab.actions import JointAccelerationActionCfg, joint_limit_excess

if TYPE_CHECKING:
    from mjlab.envs import ManagerBasedRlEnv

__all__ = [
    "PANDA_REACH_ID",
    "panda_reach_env_cfg",
    "panda_reach_runner_cfg",
    "register_tasks",
]

PANDA_REACH_ID = "SafeJoint-Mjlab-PandaReach"
ENTITY = "robot"
EE_SITE = "ee"
SUCCESS_RADIUS = 0.05  # m
# Neutral pose near the middle of every range (joint 4 and 6 have off-centre ranges).
_HOME = (0.0, 0.0, 0.0, -1.57, 0.0, 1.87, 0.785)
_TARGET_LO = (0.3, -0.3, 0.2)
_TARGET_HI = (0.6, 0.3, 0.6)


def _panda_spec() -> mujoco.MjSpec:
    from safe_joint_env.envs.models import load_spec, panda_urdf
    from safe_joint_env.envs.robots import PANDA_JOINTS

    spec = load_spec(panda_urdf())
    for eq in list(spec.equalities):
        spec.delete(eq)
    for j in list(spec.joints):
        if j.name not in PANDA_JOINTS:
            spec.delete(j)
        else:
            j.damping = [0.0, 0.0, 0.0]
            # The URDF's effort limits would clamp the motors (torque limits: issue 25).
            j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    bodies = {b.name: b for b in spec.bodies}
    bodies["panda_hand_tcp"].add_site(name=EE_SITE, size=[0.01, 0, 0])
    return spec


def _panda_entity(effort_limit: float) -> EntityCfg:
    from safe_joint_env.envs.robots import PANDA_JOINTS

    return EntityCfg(
        spec_fn=_panda_spec,
        articulation=EntityArticulationInfoCfg(
            actuators=(
                BuiltinMotorActuatorCfg(
                    target_names_expr=("panda_joint[1-7]",), effort_limit=effort_limit
                ),
            ),
        ),
        init_state=EntityCfg.InitialStateCfg(
            joint_pos=dict(zip(PANDA_JOINTS, _HOME, strict=True)), joint_vel={".*": 0.0}
        ),
    )


def _targets(env: ManagerBasedRlEnv) -> torch.Tensor:
    tgt = getattr(env, "_safe_joint_targets", None)
    if tgt is None:
        tgt = torch.zeros(env.num_envs, 3, device=env.device)
        env._safe_joint_targets = tgt  # type: ignore[attr-defined]
    return tgt


def sample_targets(env: ManagerBasedRlEnv, env_ids: torch.Tensor | None) -> None:
    """Reset event: new targets, uniform in the box in front of the arm (world frame)."""
    tgt = _targets(env)
    ids = slice(None) if env_ids is None else env_ids
    n = tgt[ids].shape[0]
    lo = torch.tensor(_TARGET_LO, device=env.device)
    hi = torch.tensor(_TARGET_HI, device=env.device)
    u = torch.rand(n, 3, device=env.device)
    tgt[ids] = lo + u * (hi - lo) + env.scene.env_origins[ids]


def _ee(env: ManagerBasedRlEnv) -> torch.Tensor:
    ent = env.scene[ENTITY]
    sid = ent.find_sites(EE_SITE)[0][0]
    return ent.data.site_pose_w[:, sid, :3]


def target_offset(env: ManagerBasedRlEnv) -> torch.Tensor:
    """Observation: target - end effector, m, (num_envs, 3)."""
    return _targets(env) - _ee(env)


def distance_reward(env: ManagerBasedRlEnv) -> torch.Tensor:
    """Reward: -|target - end effector|, m."""
    return -torch.linalg.vector_norm(_targets(env) - _ee(env), dim=-1)


def success(env: ManagerBasedRlEnv) -> torch.Tensor:
    """1 where the end effector is within `SUCCESS_RADIUS` of the target."""
    d = torch.linalg.vector_norm(_targets(env) - _ee(env), dim=-1)
    return (d < SUCCESS_RADIUS).float()


def panda_reach_env_cfg(
    *,
    num_envs: int = 16,
    shield: bool = True,
    w_max: float = 0.0,
    effort_limit: float = 1.0e6,
    control_dt: float = 0.05,
    decimation: int = 10,
    episode_length_s: float = 5.0,
) -> ManagerBasedRlEnvCfg:
    """The mjlab config of the Panda reach task.

    Args:
        num_envs: Parallel worlds.
        shield: False gives the unshielded baseline (actions clipped to ``+-ddq_max``).
        w_max: Disturbance budget of the shield, rad/s^2 (on top of the term's own).
        effort_limit: Motor effort limit, N m (large: torque limits are issue 25's).
        control_dt: Policy period, s (``decimation`` x physics timestep).
        decimation: Physics substeps per policy step.
        episode_length_s: Episode length, s.
    """
    from safe_joint_env.envs.robots import PANDA_DDQ_MAX, PANDA_JOINTS, panda_limits

    lim = panda_limits()
    joints = tuple(PANDA_JOINTS)
    actor = {
        "joint_pos": ObservationTermCfg(func=joint_pos_rel),
        "joint_vel": ObservationTermCfg(func=joint_vel_rel),
        "target": ObservationTermCfg(func=target_offset),
    }
    return ManagerBasedRlEnvCfg(
        scene=SceneCfg(
            entities={ENTITY: _panda_entity(effort_limit)}, num_envs=num_envs, env_spacing=2.0
        ),
        observations={
            "actor": ObservationGroupCfg(actor, enable_corruption=False),
            "critic": ObservationGroupCfg(dict(actor)),
        },
        actions={
            "joint_acc": JointAccelerationActionCfg(
                entity_name=ENTITY,
                actuator_names=joints,
                dq_max=dict(zip(joints, map(float, lim.dq_max), strict=True)),
                ddq_max=dict(zip(joints, map(float, PANDA_DDQ_MAX), strict=True)),
                w_max=w_max,
                shield=shield,
            )
        },
        events={
            "reset_joints": EventTermCfg(
                func=reset_joints_by_offset,
                mode="reset",
                params={"position_range": (-0.2, 0.2), "velocity_range": (-0.1, 0.1)},
            ),
            "targets": EventTermCfg(func=sample_targets, mode="reset"),
        },
        rewards={
            "distance": RewardTermCfg(func=distance_reward, weight=1.0),
            "success": RewardTermCfg(func=success, weight=1.0),
        },
        metrics={
            "joint_limit_excess": MetricsTermCfg(
                func=joint_limit_excess,
                params={"action_name": "joint_acc"},
                per_substep=True,
                reduce="max",
            ),
            "success": MetricsTermCfg(func=success, reduce="last"),
        },
        terminations={"time_out": TerminationTermCfg(func=time_out, time_out=True)},
        sim=SimulationCfg(
            mujoco=MujocoCfg(
                timestep=control_dt / decimation,
                integrator="euler",
                disableflags=("contact", "limit"),
            )
        ),
        decimation=decimation,
        episode_length_s=episode_length_s,
    )


def panda_reach_runner_cfg(max_iterations: int = 200) -> RslRlOnPolicyRunnerCfg:
    """rsl_rl PPO settings for the Panda reach task."""
    return RslRlOnPolicyRunnerCfg(
        actor=RslRlModelCfg(
            hidden_dims=(128, 128),
            activation="elu",
            obs_normalization=True,
            distribution_cfg={"class_name": "GaussianDistribution", "init_std": 0.5},
        ),
        critic=RslRlModelCfg(hidden_dims=(128, 128), activation="elu", obs_normalization=True),
        algorithm=RslRlPpoAlgorithmCfg(
            num_learning_epochs=5, num_mini_batches=4, learning_rate=1.0e-3, entropy_coef=0.005
        ),
        experiment_name="safe_joint_panda_reach",
        logger="tensorboard",
        num_steps_per_env=24,
        max_iterations=max_iterations,
        save_interval=max(max_iterations, 1),
    )


def register_tasks() -> None:
    """Register ``SafeJoint-Mjlab-PandaReach`` in mjlab's task registry (idempotent)."""
    from mjlab.tasks.registry import list_tasks, register_mjlab_task

    if PANDA_REACH_ID in list_tasks():
        return
    register_mjlab_task(
        task_id=PANDA_REACH_ID,
        env_cfg=panda_reach_env_cfg(),
        play_env_cfg=panda_reach_env_cfg(num_envs=1),
        rl_cfg=panda_reach_runner_cfg(),
    )
