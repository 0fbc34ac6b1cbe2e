"""Reaching task with joint-acceleration actions for any MuJoCo (MJCF or URDF) robot.

`ReachEnv` wires three parts together: how the arm moves (``envs/_dynamics.py``: the
exact zero-order hold, end stops, or torques by inverse dynamics), what an action means
(`ModeActionMap`, the map the shield also evaluates) and the task (``envs/_task.py``:
targets, reward, success).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.error import ResetNeeded
from numpy.typing import ArrayLike, NDArray
from safe_joint_env.envs import _dynamics, _task
from safe_joint_env.envs._dynamics import KINEMATIC_STATE_MAX, ModelError, norm
from safe_joint_env.envs._task import NEAR_LIMIT_BAND, REWARD_TYPES
from safe_joint_env.envs.models import load_spec

from safe_joint_env import JointLimits, is_viable, max_disturbance
from safe_joint_env.wrappers._action_map import ACTION_MODES, ModeActionMap

__all__ = [
    "KINEMATIC_STATE_MAX",
    "NEAR_LIMIT_BAND",
    "Dynamics",
    "ModelError",
    "PhysicsUnstableError",
    "ReachEnv",
    "torque_mode_w_max",
]

Dynamics = Literal["kinematic", "torque"]
DYNAMICS: tuple[str, ...] = ("kinematic", "torque")
ON_UNSTABLE: tuple[str, ...] = ("terminate", "raise")
Observation = Literal["normalized", "raw", "goal"]
OBSERVATIONS: tuple[str, ...] = ("normalized", "raw", "goal")
RewardType = Literal["dense", "sparse"]
ActionMode = Literal["acceleration", "joint_target", "joint_delta", "joint_velocity"]
#: The ``reset(options=...)`` keys the env understands.
RESET_OPTIONS: tuple[str, ...] = ("q0", "dq0", "target_q")
#: Largest |q0| (rad) and |dq0| (rad/s) accepted in torque mode: MuJoCo treats values past
#: 1e10 as an instability and integrates such states inaccurately long before.
TORQUE_STATE_MAX = 1e6


class PhysicsUnstableError(RuntimeError):
    """MuJoCo found a NaN, Inf or huge value (qpos, qvel or qacc) and reset the simulation."""


DEFAULT_CAMERA = {"distance": 2.2, "elevation": -45.0, "azimuth": 90.0, "lookat": np.zeros(3)}


def torque_mode_w_max(
    acc_error: ArrayLike, timestep: float, dt: float, ddq_max: ArrayLike, margin: float = 1.5
) -> NDArray[np.float64]:
    """Disturbance bound (rad/s^2) covering torque mode's errors, from a measurement.

    ``margin * acc_error + (timestep / dt) * ddq_max``: the measured worst
    model-mismatch acceleration error (``info["acc_error_max"]`` over calibration
    runs) with a safety margin, plus semi-implicit Euler's extra position
    ``dt * h * a / 2`` per step expressed as an acceleration (``dt^2 w / 2`` with
    ``w = h a / dt``). An empirical budget: it holds for the states the calibration
    visited, so calibrate with the agents and disturbances you will deploy with.
    """
    err = np.asarray(acc_error, dtype=np.float64)
    return margin * err + (timestep / dt) * np.asarray(ddq_max, dtype=np.float64)


class ReachEnv(MujocoEnv):
    """Reach a target with the end effector by commanding joint accelerations.

    ``action_space = Box(-1, 1, (n,), float32)``; in the default ``action_mode=
    "acceleration"`` the commanded acceleration is ``action * ddq_max``. The action is
    applied as is (no clipping; shields and disturbances are wrappers). Joint limits are
    not enforced by the simulator, only measured (``info``), unless ``endstops=True``.
    docs/tasks.md documents each part with its measurements.

    Parts:
        Action mode (`ModeActionMap`): ``"acceleration"``, the PD modes ``"joint_target"``
        and ``"joint_delta"``, or ``"joint_velocity"``. Outside acceleration mode the map
        depends on the state: a shield uses `action_to_acc` and `acc_to_action`.
        Dynamics: ``"kinematic"`` (the exact zero-order hold of Eq. 4, the paper's model;
        with ``endstops``, hard stops and speed saturation) or ``"torque"`` (inverse
        dynamics of the controller's model, optionally perturbed by ``model_error``, per
        physics substep, integrated by MuJoCo).
        Task: targets are the end-effector positions of sampled joint configurations
        (reachable within the limits; a share ``near_limit_fraction`` has one joint near
        a limit); reward ``reward_dist + reward_ctrl + reward_success`` (`goal_reward`).

    Observation (``observation``):
        ``"normalized"`` (default, float64, ``3n + 6``): ``[q_n, dq_n, ee, (target - ee)
        / distance_scale, a_prev]`` with ``q_n = (q - mid) / half`` over each range
        ([-pi, pi] where unlimited), ``dq_n = dq / dq_max`` and ``a_prev`` the previous
        action (0 after reset). ``"raw"`` (``2n + 9``): ``[q, dq, ee, target, target -
        ee]`` in rad, rad/s, m. ``"goal"``: a ``Dict`` of ``observation = [q_n, dq_n, ee,
        a_prev]``, ``achieved_goal = ee``, ``desired_goal = target`` (gymnasium-robotics;
        ``compute_reward`` = `goal_reward`, vectorised for HER).

    ``info`` on every step: the reward terms, ``distance``, ``speed`` (the largest ``|dq|
    / dq_max``), ``is_success`` (this step),
    ``is_success_any`` (some step so far); the continuous-time extremes of the step
    ``joint_q_min``/``joint_q_max`` (rad), ``joint_dq_abs_max`` (rad/s) and
    ``acc_command`` (rad/s^2), all (n,); ``physics_unstable``. Torque mode adds
    ``acc_error_max`` and ``q_zoh_error``; end stops add ``endstop_hit``,
    ``endstop_impact_speed`` and ``velocity_saturated``.

    Instability: a step whose state MuJoCo resets (torque mode: NaN, Inf or > 1e10 in
    qpos, qvel or qacc) or whose kinematic end state is not finite or past
    `KINEMATIC_STATE_MAX` is never passed off as normal: ``on_unstable="terminate"``
    returns ``terminated=True``, ``info["physics_unstable"] = True`` and NaN extremes, and
    stepping again before `reset` raises ``gymnasium.error.ResetNeeded``; ``"raise"``
    raises `PhysicsUnstableError`. Torque mode refuses ``|action|`` above
    ``action_limit`` (``ValueError``).

    Args:
        model: Path of an MJCF (``.xml``) or URDF (``.urdf``) file, or an ``MjSpec``.
        joint_names: The actuated joints (hinge or slide), in action order. Other
            joints of the model are removed (welded) unless ``keep_other_joints``.
        ee: Name of the end-effector site, or of a body (a site is added at its origin).
        limits: Joint limits of ``joint_names``. If None, position limits come from
            the model's joint ranges (unlimited joints get infinite limits) and
            ``dq_max`` and ``ddq_max`` are required.
        dq_max: Velocity limits, rad/s (scalar or (n,)), when ``limits`` is None.
        ddq_max: Acceleration limits, rad/s^2, when ``limits`` is None.
        control_dt: Control period, s; a multiple of ``timestep``.
        timestep: Physics timestep, s.
        dynamics: ``"kinematic"`` or ``"torque"``.
        model_error: Controller-model errors for ``"torque"``.
        tau_max: Joint torque limits, N m (scalar or (n,)), for ``"torque"``: the
            forces the inverse dynamics compute are clipped to ``+-tau_max`` (actuator
            force limits); ``info["torque_saturated"]`` flags the joints whose demand
            exceeded them, ``info["torque_demand_abs_max"]`` holds the largest demand
            (N m, every substep). None: unlimited. `safe_joint_env.envs.certify_ddq_max`
            gives acceleration limits that never saturate.
        package_dirs: ``{package: directory}`` resolving URDF ``package://`` paths.
        action_limit: Largest accepted ``|action|`` in torque mode (multiples of ``ddq_max``).
        on_unstable: ``"terminate"`` or ``"raise"``: what a detected instability does.
        observation: ``"normalized"``, ``"raw"`` or ``"goal"`` (see above).
        reward_type: ``"dense"`` or ``"sparse"``.
        action_mode: ``"acceleration"``, ``"joint_target"``, ``"joint_delta"`` or
            ``"joint_velocity"``.
        pd_gains: ``(kp, kd)`` of the PD modes (scalars or (n,)).
        target_delta: Largest step of the target per action in ``"joint_delta"``, in
            seconds at ``dq_max``.
        endstops: Hard stops at the position limits and speed saturation at ``dq_max``.
        near_limit_fraction: Share of targets with a joint near a limit, or None.
        target_fraction: The other joints of a target are drawn in this central
            fraction of their range (at most 0.8, which keeps them out of the bands).
        min_target_height: Lowest accepted target height (world z, m), or None.
        reject_self_collision: Redraw targets in self-collision.
        terminate_on_success: End the episode at the first arrival (with
            ``success_steps``, after that many in a row). An arrival is a successful
            step, with ``stop_speed`` one with the arm stopped.
        success_steps: Consecutive arrivals that end the episode when
            ``terminate_on_success``: 1 ends it on arrival; more make the agent arrive
            and stay (a hold), since passing through the target does not end it.
        success_threshold: Distance counted as success, m.
        stop_speed: With it, the success reward and the end of the episode need the
            arm stopped at the target: every joint's ``|dq| / dq_max`` at most
            ``stop_speed`` at the end of the step (``info["speed"]`` holds the largest).
            ``is_success`` stays the distance test. None (default): no speed test.
            HER needs ``HerReplayBuffer(copy_info_dict=True)`` with it (`goal_reward`).
        effort_weight: Weight of the effort term.
        success_bonus: Reward added on each arrival (dense reward).
        distance_scale: Length, m, that the ``target - ee`` slice of the normalized
            observation is divided by (1.0: metres). A smaller one magnifies the last
            centimetres of a reach (see docs/tasks.md).
        init_fraction: Initial positions are drawn in the central fraction of each range.
        keep_other_joints: Keep (frozen) joints that are not in ``joint_names``.
        render_mode: ``None``, ``"human"``, ``"rgb_array"`` or ``"depth_array"``.
        width: Render width, px.
        height: Render height, px.
        camera_config: MuJoCo free-camera settings for rendering.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}  # noqa: RUF012

    def __init__(
        self,
        model: str | os.PathLike[str] | mujoco.MjSpec,
        joint_names: Sequence[str],
        ee: str,
        *,
        limits: JointLimits | None = None,
        dq_max: ArrayLike | None = None,
        ddq_max: ArrayLike | None = None,
        control_dt: float = 0.05,
        timestep: float = 0.002,
        dynamics: Dynamics = "kinematic",
        model_error: ModelError | Mapping[str, float] | None = None,
        tau_max: ArrayLike | None = None,
        package_dirs: Mapping[str, str] | None = None,
        action_limit: float = 10.0,
        on_unstable: Literal["terminate", "raise"] = "terminate",
        observation: Observation = "normalized",
        reward_type: RewardType = "dense",
        action_mode: ActionMode = "acceleration",
        pd_gains: tuple[ArrayLike, ArrayLike] = (100.0, 20.0),
        target_delta: float = 0.25,
        endstops: bool = False,
        near_limit_fraction: float | None = 0.25,
        target_fraction: float = 0.8,
        min_target_height: float | None = None,
        reject_self_collision: bool = False,
        terminate_on_success: bool = False,
        success_steps: int = 1,
        success_threshold: float = 0.05,
        stop_speed: float | None = None,
        effort_weight: float = 0.01,
        success_bonus: float = 1.0,
        distance_scale: float = 1.0,
        init_fraction: float = 0.8,
        keep_other_joints: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_config: Mapping[str, Any] | None = None,
    ) -> None:
        if dynamics not in DYNAMICS:
            raise ValueError(f"Expected dynamics to be one of {DYNAMICS}, got {dynamics!r}")
        if isinstance(model_error, Mapping):
            model_error = ModelError(**model_error)
        if model_error is not None and dynamics != "torque":
            raise ValueError("model_error only applies to dynamics='torque'")
        if not (np.isfinite(timestep) and timestep > 0):
            raise ValueError(f"Expected timestep > 0 (s), got {timestep}")
        frame_skip = round(control_dt / timestep)
        if frame_skip < 1 or abs(frame_skip * timestep - control_dt) > 1e-9 * control_dt:
            raise ValueError(
                f"Expected control_dt to be a multiple of timestep={timestep} s, got {control_dt}"
            )
        if not (np.isfinite(action_limit) and action_limit >= 1.0):
            raise ValueError(
                f"Expected action_limit >= 1 (multiples of ddq_max), got {action_limit}"
            )
        if on_unstable not in ON_UNSTABLE:
            raise ValueError(
                f"Expected on_unstable to be one of {ON_UNSTABLE}, got {on_unstable!r}"
            )
        if not 0.0 < init_fraction <= 1.0:
            raise ValueError(f"Expected init_fraction in (0, 1], got {init_fraction}")
        for name, value, choices in (
            ("observation", observation, OBSERVATIONS),
            ("reward_type", reward_type, REWARD_TYPES),
            ("action_mode", action_mode, ACTION_MODES),
        ):
            if value not in choices:
                raise ValueError(f"Expected {name} to be one of {choices}, got {value!r}")
        self._targets = _task.TargetSampler(near_limit_fraction, target_fraction)
        if endstops and dynamics != "kinematic":
            raise ValueError("endstops=True needs dynamics='kinematic'")
        if not (np.isfinite(target_delta) and target_delta > 0):
            raise ValueError(f"Expected target_delta > 0 (s), got {target_delta}")
        self._task = _task.ReachTask(
            reward_type, success_threshold, effort_weight, success_bonus,
            terminate_on_success, success_steps, stop_speed,
        )  # fmt: skip
        real = isinstance(distance_scale, (int, float)) and not isinstance(distance_scale, bool)
        if not (real and np.isfinite(distance_scale) and distance_scale > 0):
            raise ValueError(f"Expected distance_scale > 0 (m), got {distance_scale!r}")
        if distance_scale != 1.0 and observation != "normalized":
            raise ValueError(
                f"distance_scale applies to observation='normalized' only, got "
                f"observation={observation!r} with distance_scale={distance_scale!r}"
            )
        self.observation_mode: Observation = observation
        self.action_mode: ActionMode = action_mode
        self.endstops = bool(endstops)
        self.min_target_height = min_target_height
        self.reject_self_collision = bool(reject_self_collision)
        self.target_delta = float(target_delta)
        if observation == "goal":
            self.compute_reward = self.goal_reward
        self.dynamics: Dynamics = dynamics
        self.action_limit = float(action_limit)
        self.on_unstable = on_unstable
        self._unstable = False
        self.model_error = model_error
        self.distance_scale = float(distance_scale)
        self._inv_distance_scale = 1.0 / self.distance_scale
        self.init_fraction = float(init_fraction)
        self.joint_names = tuple(joint_names)
        if not self.joint_names:
            raise ValueError("Expected at least one joint name")
        self._reset_options: dict[str, Any] = {}
        self._target_q = np.zeros(len(self.joint_names))

        built = _build(model, self.joint_names, ee, timestep, package_dirs, keep_other_joints)
        self._built_model = built.model
        self.joint_limits: JointLimits = _resolve_limits(
            limits, built.q_range, dq_max, ddq_max, self.joint_names
        )
        n = len(self.joint_names)
        model_path = model if not isinstance(model, mujoco.MjSpec) else __file__
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / control_dt)}
        obs_space = _observation_space(observation, n)
        cam = dict(DEFAULT_CAMERA if camera_config is None else camera_config)
        MujocoEnv.__init__(
            self,
            os.fspath(os.path.abspath(model_path)),
            frame_skip,
            obs_space,
            render_mode=render_mode,
            width=width,
            height=height,
            default_camera_config=cam,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        joints = _dynamics.Joints(self.model, self.joint_names)
        self._joints = joints
        self._qadr, self._dadr = joints.qadr, joints.dadr
        self._qi, self._vi = joints.qi, joints.vi
        self._view_cache: tuple[int, tuple[NDArray[np.float64], NDArray[np.float64]]] | None = None
        self._ee_site = self.model.site(built.ee_site).id
        self._target_mocap = self.model.body(built.target_body).mocapid[0]
        self._ddq_max = self.joint_limits.ddq_max.copy()
        self._dt = float(self.dt)  # the control period, s (MujocoEnv's dt is a property)
        self.tau_max: NDArray[np.float64] | None = _check_tau_max(
            tau_max, dynamics, self.joint_names
        )
        self._physics = _dynamics.make_step(
            dynamics, self.endstops, self.model, joints, self._dt, frame_skip,
            self.joint_limits, model_error, self.tau_max,
        )  # fmt: skip
        lo, hi = _task.finite_range(self.joint_limits)
        self._mid, self._half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self._inv_dq = 1.0 / self.joint_limits.dq_max
        kp, kd = (np.broadcast_to(np.asarray(g, dtype=np.float64), (n,)).copy() for g in pd_gains)
        if not (
            np.isfinite(kp).all() and (kp > 0).all() and np.isfinite(kd).all() and (kd >= 0).all()
        ):
            raise ValueError(f"Expected pd_gains kp > 0 and kd >= 0 (finite), got {pd_gains}")
        self.pd_gains = (kp, kd)
        self.action_map = ModeActionMap(
            action_mode, self._ddq_max, self.joint_limits.dq_max, self._mid, self._half, kp, kd,
            self.target_delta,
        )  # fmt: skip
        # _check_action's fast path: an action whose norm is at most this is finite, and
        # neither acc = action * ddq_max nor the effort term can overflow. Kinematic
        # acceleration mode only (torque mode checks action_limit): -1 turns it off.
        # A subclass with its own action map keeps it: no shortcut past action_to_acc_at.
        cls = type(self)
        self._direct_map = action_mode == "acceleration" and (
            cls.action_to_acc_at is ReachEnv.action_to_acc_at
            and cls.action_to_acc is ReachEnv.action_to_acc
        )
        quiet = min(1e150, 1e300 / float(self._ddq_max.max()))
        fast = self._direct_map and self.dynamics != "torque"
        self._quiet_action_norm = quiet if fast else -1.0
        # Initial states must be viable for any admissible disturbance of the shield.
        self._w_reset = np.maximum(max_disturbance(self.joint_limits, self.dt), 0.0)
        self._target = np.zeros(3)
        self._prev_action = np.zeros(n)
        self._collision_pairs = (
            _task.collision_filter(self.model, self._qadr, self._mid)
            if reject_self_collision
            else None
        )
        # one scratch MjData for the target filter's queries (allocating one costs more)
        self._collision_data = mujoco.MjData(self.model) if reject_self_collision else None

    # ------------------------------------------------------------------ task
    @property
    def reward_type(self) -> RewardType:
        """``"dense"`` or ``"sparse"``."""
        return self._task.reward_type  # type: ignore[return-value]

    @property
    def success_threshold(self) -> float:
        """Distance counted as success, m."""
        return self._task.success_threshold

    @property
    def effort_weight(self) -> float:
        """Weight of the effort term."""
        return self._task.effort_weight

    @property
    def success_bonus(self) -> float:
        """Reward added on each arrival (dense reward)."""
        return self._task.success_bonus

    @property
    def terminate_on_success(self) -> bool:
        """Whether the episode ends after `success_steps` arrivals in a row."""
        return self._task.terminate_on_success

    @property
    def success_steps(self) -> int:
        """Consecutive arrivals that end the episode when `terminate_on_success`."""
        return self._task.success_steps

    @property
    def stop_speed(self) -> float | None:
        """Largest ``|dq| / dq_max`` of a rewarded, episode-ending success (None: any)."""
        return self._task.stop_speed

    @property
    def near_limit_fraction(self) -> float | None:
        """Share of targets with a joint near a limit (None: full-range targets)."""
        return self._targets.near_limit_fraction

    @property
    def target_fraction(self) -> float:
        """The central fraction of each range the other target joints are drawn in."""
        return self._targets.target_fraction

    # ------------------------------------------------------------------ setup
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = self._built_model
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    @property
    def n_joints(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    def joint_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Copies of the actuated joints' ``(q, dq)``, rad and rad/s, shape (n,)."""
        return self.data.qpos[self._qadr].copy(), self.data.qvel[self._dadr].copy()

    def joint_state_views(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Live read-only views ``(q, dq)`` into MjData, or None if the joints are not contiguous.

        Unlike `joint_state` they are not copies: they follow the simulation.
        Batched readers (the vector shield) use them to avoid per-step allocations.
        """
        cache = self._view_cache  # only ever set past the checks below
        if cache is not None and cache[0] == id(self.data):
            return cache[1]
        if self._joints.slices is None or type(self).joint_state is not ReachEnv.joint_state:
            return None  # not contiguous, or a subclass reads its state its own way
        sq, sv = self._joints.slices
        q = self.data.qpos[sq]
        dq = self.data.qvel[sv]
        q.flags.writeable = False
        dq.flags.writeable = False
        # Keyed by the MjData object: a deep-copied env has a new one and rebuilds.
        self._view_cache = (id(self.data), (q, dq))
        return q, dq

    def set_joint_state(self, q: ArrayLike, dq: ArrayLike) -> None:
        """Set the actuated joints' positions and velocities (and update kinematics).

        Raises:
            ValueError: ``q`` or ``dq`` is not of shape (n,) or not finite.
        """
        q = self._check_joint_vector("q", q)
        dq = self._check_joint_vector("dq", dq)
        self.data.qpos[self._qadr] = q
        self.data.qvel[self._dadr] = dq
        mujoco.mj_kinematics(self.model, self.data)

    def _joint_label(self, j: int) -> str:
        """``"joint 1 ('elbow')"``: the index and the model's joint name."""
        if self.joint_limits.names is not None:
            return self.joint_limits.label(j)
        return f"joint {j} ({self.joint_names[j]!r})"

    def _check_joint_vector(self, name: str, value: ArrayLike) -> NDArray[np.float64]:
        """``value`` as a float64 array of shape (n,), finite; else a ValueError naming ``name``."""
        try:
            x = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"Expected {name} to be an array of {self.n_joints} floats: {exc}"
            ) from exc
        n = self.n_joints
        if x.shape != (n,):
            raise ValueError(f"Expected {name} to have shape ({n},), got {x.shape}")
        bad = ~np.isfinite(x)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(f"Expected {name} to be finite, got {x[j]} for {self._joint_label(j)}")
        return x

    def _check_reset_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        """Validated copies of the ``reset`` options (see `reset`)."""
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise TypeError(f"Expected options to be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"Unknown reset option(s) {unknown}; expected some of {RESET_OPTIONS}")
        out: dict[str, Any] = {}
        lim = self.joint_limits
        for key in RESET_OPTIONS:
            if key not in options:
                continue
            x = self._check_joint_vector(f"options[{key!r}]", options[key])
            if key == "target_q":
                outside = (x < lim.q_min) | (x > lim.q_max)
                if outside.any():
                    j = int(np.flatnonzero(outside)[0])
                    raise ValueError(
                        f"Expected options['target_q'] within the position limits, got {x[j]} for "
                        f"{self._joint_label(j)}, limits "
                        f"[{lim.q_min[j]}, {lim.q_max[j]}]"
                    )
            elif self.dynamics == "torque" and (np.abs(x) > TORQUE_STATE_MAX).any():
                j = int(np.flatnonzero(np.abs(x) > TORQUE_STATE_MAX)[0])
                raise ValueError(
                    f"Expected |options[{key!r}]| <= {TORQUE_STATE_MAX:g} in torque mode, got "
                    f"{x[j]} for {self._joint_label(j)}"
                )
            out[key] = x
        return out

    @property
    def target(self) -> NDArray[np.float64]:
        """Target position, m (copy)."""
        return self._target.copy()

    def ee_position(self) -> NDArray[np.float64]:
        """End-effector position, m (copy)."""
        return self.data.site_xpos[self._ee_site].copy()

    def ee_position_at(self, q: ArrayLike) -> NDArray[np.float64]:
        """End-effector position for joint positions ``q`` (state left unchanged)."""
        saved = self.data.qpos.copy()
        self.data.qpos[self._qadr] = np.asarray(q, dtype=np.float64)
        mujoco.mj_kinematics(self.model, self.data)
        pos = self.data.site_xpos[self._ee_site].copy()
        self.data.qpos[:] = saved
        mujoco.mj_kinematics(self.model, self.data)
        return pos

    # ------------------------------------------------------------------ reset
    def reset_model(self) -> NDArray[np.float64]:
        """Draw a viable initial state and a target (``self.np_random`` only)."""
        lim = self.joint_limits
        rng = self.np_random
        lo, hi = _task.finite_range(lim)
        opts = self._reset_options
        if "target_q" in opts:
            q_t = np.asarray(opts["target_q"], dtype=np.float64)
        else:
            q_t = self._targets.sample(rng, lim, self._target_acceptable)
        self._target_q = q_t
        self._prev_action = np.zeros(lim.n)
        self._task.start()
        self._target = self.ee_position_at(q_t)
        self.data.mocap_pos[self._target_mocap] = self._target
        mid = 0.5 * (lo + hi)
        half = 0.5 * self.init_fraction * (hi - lo)
        q0 = (
            np.asarray(opts["q0"], dtype=np.float64)
            if "q0" in opts
            else rng.uniform(mid - half, mid + half)
        )
        if "dq0" in opts:
            dq0 = np.asarray(opts["dq0"], dtype=np.float64)
        else:
            dq0 = rng.uniform(-0.1, 0.1, lim.n) * lim.dq_max
            for _ in range(30):  # shrink until inside the robust kernel (dq = 0 always is)
                ok = is_viable(q0, dq0, lim, self._w_reset)
                if ok.all():
                    break
                dq0 = np.where(ok, dq0, 0.5 * dq0)
            dq0 = np.where(is_viable(q0, dq0, lim, self._w_reset), dq0, 0.0)
        self.set_joint_state(q0, dq0)
        return self._get_obs()

    def _target_acceptable(self, q: NDArray[np.float64]) -> bool:
        low = self.min_target_height
        if low is not None and self.ee_position_at(q)[2] < low:
            return False
        if self._collision_pairs is not None:
            return not _task.in_self_collision(
                self.model, self._collision_pairs, self._qadr, q, self._collision_data
            )
        return True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Reset; ``options`` may fix ``q0``, ``dq0`` (initial state) or ``target_q``.

        ``info`` holds ``target_q`` (the joint configuration the target was drawn from)
        and ``near_limit_target``: whether a joint of it lies within 10 % of its range
        from a limit.

        Raises:
            ValueError: an unknown option key; an option that is not of shape (n,) or
                not finite; ``target_q`` outside the position limits; in torque mode
                ``|q0|`` or ``|dq0|`` above `TORQUE_STATE_MAX`. The message names
                the option, the joint and the value. ``q0`` and ``dq0`` may lie outside
                the limits (states to recover from).
        """
        self._reset_options = self._check_reset_options(options)
        self._unstable = False
        obs, info = super().reset(seed=seed, options=options)
        return obs, info

    def _get_reset_info(self) -> dict[str, Any]:
        return {
            "target_q": self._target_q.copy(),
            "near_limit_target": self._targets.near_limit(self._target_q, self.joint_limits),
            "distance": float(_task.distance(self.ee_position(), self._target)),
        }

    # ------------------------------------------------------------------- step
    def _get_obs(self) -> NDArray[np.float64] | dict[str, NDArray[np.float64]]:
        ee = self.data.site_xpos[self._ee_site]
        q = self.data.qpos[self._qi]
        dq = self.data.qvel[self._vi]
        mode = self.observation_mode
        if mode == "raw":
            return np.concatenate((q, dq, ee, self._target, self._target - ee))
        q_n = (q - self._mid) / self._half
        dq_n = dq * self._inv_dq
        if mode == "normalized":
            rel = (self._target - ee) * self._inv_distance_scale
            return np.concatenate((q_n, dq_n, ee, rel, self._prev_action))
        return {
            "observation": np.concatenate((q_n, dq_n, ee, self._prev_action)),
            "achieved_goal": ee.copy(),
            "desired_goal": self._target.copy(),
        }

    # ---------------------------------------------------------------- reward
    def goal_reward(self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any) -> Any:
        """The reward for end-effector positions and targets, vectorised (HER's relabelling).

        With ``observation="goal"`` it is also the env's ``compute_reward`` (only then:
        SB3's env checker takes any env with ``compute_reward`` for a goal env).

        Args:
            achieved_goal: End-effector positions, m, shape (..., 3).
            desired_goal: Targets, m, shape (..., 3).
            info: A step's ``info`` dict or an array/list of them (one per row); their
                ``reward_ctrl`` (which does not depend on the goal) is added when present,
                and with `stop_speed` their ``speed`` decides with the distance whether
                the success reward is paid.

        Raises:
            ValueError: With `stop_speed`, an ``info`` without ``speed`` (SB3's
                ``HerReplayBuffer`` passes empty ones unless ``copy_info_dict=True``).

        Returns:
            The rewards, shape (...) (a float for single positions).
        """
        d = _task.distance(achieved_goal, desired_goal)
        if self._task.stop_speed is not None and not _task.has_term(info, "speed"):
            raise ValueError(
                "Expected info with 'speed' (the reward depends on it with stop_speed="
                f"{self._task.stop_speed:g}), got {_task.describe_info(info)}; with HER use "
                "HerReplayBuffer(copy_info_dict=True)"
            )
        speed = _task.info_term(info, "speed", np.shape(d))
        r_dist, r_succ = self._task.goal_terms(d, speed)
        return r_dist + r_succ + _task.info_term(info, "reward_ctrl", np.shape(d))

    # ------------------------------------------------------------ action maps
    @property
    def action_map_state_dependent(self) -> bool:
        """True outside acceleration mode: the action-to-acceleration map depends on ``(q, dq)``."""
        return self.action_map.state_dependent

    def action_to_acc_at(
        self, action: ArrayLike, q: ArrayLike, dq: ArrayLike
    ) -> NDArray[np.float64]:
        """The acceleration (rad/s^2) that ``action`` commands at ``(q, dq)``; shapes (..., n).

        `ModeActionMap.to_acc`: acceleration mode ``action * ddq_max`` (the state is not
        used); PD modes ``kp (q_target - q) - kd dq``. Pure: batches of states work.
        """
        return self.action_map.to_acc(action, q, dq)

    def acc_to_action_at(self, acc: ArrayLike, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
        """The action that commands ``acc`` (rad/s^2) at ``(q, dq)``: the inverse map."""
        return self.action_map.to_action(acc, q, dq)

    def action_to_acc(self, action: ArrayLike) -> NDArray[np.float64]:
        """`action_to_acc_at` at the current state (a shield's ``action_to_acc``).

        A per-env shield passes this and `acc_to_action` as its custom maps; both
        are evaluated at the state of the step about to be taken.
        """
        if self._direct_map:  # acceleration mode: the state is not read
            return np.asarray(action, dtype=np.float64) * self._ddq_max
        return self.action_to_acc_at(action, self.data.qpos[self._qi], self.data.qvel[self._vi])

    def acc_to_action(self, acc: ArrayLike) -> NDArray[np.float64]:
        """`acc_to_action_at` at the current state (a shield's ``acc_to_action``)."""
        return self.acc_to_action_at(acc, self.data.qpos[self._qi], self.data.qvel[self._vi])

    def _check_action(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
        """``(action, acc, quiet)``, or a ValueError naming the joint and value.

        ``action`` and ``acc`` as float64 (n,); ``quiet``: the fast path took the action
        (no overflow is then possible in the step's effort term).
        """
        a = np.asarray(action, dtype=np.float64)
        n = self.n_joints
        if a.shape != (n,):
            raise ValueError(f"Expected action of shape ({n},), got {a.shape}")
        if norm(a) <= self._quiet_action_norm:  # NaN fails the test
            return a, a * self._ddq_max, True
        if not _all_finite(a):
            j = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ValueError(f"Expected a finite action, got {a[j]} for {self._joint_label(j)}")
        with np.errstate(over="ignore"):
            acc = self.action_to_acc(a)
        if not _all_finite(acc):
            what = "action * ddq_max" if self.action_mode == "acceleration" else "the PD command"
            raise ValueError(f"Expected {what} to be finite, got action {a}")
        if self.dynamics == "torque":
            ratio = np.abs(acc) / self._ddq_max
            over = ratio > self.action_limit
            if over.any():
                j = int(np.flatnonzero(over)[0])
                raise ValueError(
                    f"Expected |action| <= action_limit={self.action_limit:g} (x ddq_max) in "
                    f"torque mode, got {acc[j] / self._ddq_max[j]} for {self._joint_label(j)}"
                )
        return a, acc, False

    def step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Apply the commanded acceleration for one control period (no clipping)."""
        if self._unstable:
            raise ResetNeeded("The simulation became unstable: call reset() before step()")
        a, acc, quiet = self._check_action(action)
        info = self._physics.step(self.model, self.data, acc)
        unstable = info["physics_unstable"]
        if unstable:
            self._unstable = True
            if self.on_unstable == "raise":
                raise PhysicsUnstableError(
                    "MuJoCo reset the simulation (NaN, Inf or huge value in qpos/qvel/qacc) "
                    f"during this step (command {acc} rad/s^2); call reset()"
                )
        self._prev_action = a
        obs = self._get_obs()
        task = self._task
        dist = float(_task.distance(self.data.site_xpos[self._ee_site], self._target))
        speed = float(np.max(np.abs(self.data.qvel[self._vi]) / self.joint_limits.dq_max))
        r_dist, r_succ = (float(x) for x in task.goal_terms(dist, speed))
        # np.errstate costs more than the rest of this; a quiet action cannot overflow here
        with contextlib.nullcontext() if quiet else np.errstate(over="ignore"):
            u = acc / self._ddq_max
            r_ctrl = -task.effort_weight * float(u @ u)
        success, done = task.record(dist, speed)
        info.update(
            reward_dist=r_dist,
            reward_ctrl=r_ctrl,
            reward_success=r_succ,
            distance=dist,
            speed=speed,
            is_success=success,
            is_success_any=task.ever_success,
        )
        if self.render_mode == "human":
            self.render()
        terminated = unstable or done
        return obs, r_dist + r_succ + r_ctrl, terminated, False, info  # = goal_reward, bitwise


# ----------------------------------------------------------------------- model
@dataclasses.dataclass
class _Built:
    model: mujoco.MjModel
    q_range: NDArray[np.float64]  # (n, 2), +-inf where unlimited
    ee_site: str
    target_body: str


def _build(
    model: str | os.PathLike[str] | mujoco.MjSpec,
    joint_names: Sequence[str],
    ee: str,
    timestep: float,
    package_dirs: Mapping[str, str] | None,
    keep_other_joints: bool,
) -> _Built:
    spec = model.copy() if isinstance(model, mujoco.MjSpec) else load_spec(model, package_dirs)
    spec.compiler.discardvisual = False  # keep the visual-only geoms added below
    names = {j.name: j for j in spec.joints}
    q_range = np.empty((len(joint_names), 2))
    for i, name in enumerate(joint_names):
        if name not in names:
            raise ValueError(f"No joint named {name!r} in the model; joints are {sorted(names)}")
        j = names[name]
        if j.type not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            raise ValueError(f"Expected joint {name!r} to be a hinge or slide joint, got {j.type}")
        limited = j.limited == mujoco.mjtLimited.mjLIMITED_TRUE or (
            j.limited == mujoco.mjtLimited.mjLIMITED_AUTO and j.range[0] < j.range[1]
        )
        q_range[i] = j.range if limited else (-np.inf, np.inf)
    if not keep_other_joints:
        for eq in list(spec.equalities):
            spec.delete(eq)
        for j in list(spec.joints):
            if j.name not in joint_names:
                spec.delete(j)
    for j in spec.joints:  # no end stops: violations must be visible, not absorbed
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    sites = {s.name for s in spec.sites}
    if ee in sites:
        ee_site = ee
    else:
        bodies = {b.name: b for b in spec.bodies}
        if ee not in bodies:
            raise ValueError(f"No site or body named {ee!r} in the model")
        ee_site = "ee_site"
        bodies[ee].add_site(name=ee_site, size=[0.015, 0, 0], rgba=[1, 0.5, 0, 1])
    target = spec.worldbody.add_body(name="reach_target", mocap=True)
    target.add_geom(
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.025, 0, 0],
        rgba=[0.1, 0.8, 0.1, 0.6],
        contype=0,
        conaffinity=0,
    )
    if not any(True for _ in spec.lights):
        spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    # Exact inverse dynamics with Euler need eulerdamp off; the task needs no contacts.
    spec.option.disableflags |= (
        mujoco.mjtDisableBit.mjDSBL_EULERDAMP | mujoco.mjtDisableBit.mjDSBL_CONTACT
    )
    return _Built(spec.compile(), q_range, ee_site, "reach_target")


def _check_tau_max(
    tau_max: ArrayLike | None, dynamics: str, names: Sequence[str]
) -> NDArray[np.float64] | None:
    """``tau_max`` as a read-only (n,) array, or None; torque mode only."""
    if tau_max is None:
        return None
    if dynamics != "torque":
        raise ValueError("tau_max only applies to dynamics='torque'")
    n = len(names)
    a = np.asarray(tau_max, dtype=np.float64)
    if a.ndim > 1 or (a.ndim == 1 and a.shape != (n,)):
        raise ValueError(f"Expected tau_max to be a scalar or of shape ({n},), got {a.shape}")
    a = np.broadcast_to(a, (n,)).copy()
    bad = ~(a > 0.0)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise ValueError(f"Expected tau_max > 0 for joint {names[j]!r}, got {a[j]}")
    a.flags.writeable = False
    return a


def _resolve_limits(
    limits: JointLimits | None,
    q_range: NDArray[np.float64],
    dq_max: ArrayLike | None,
    ddq_max: ArrayLike | None,
    joint_names: Sequence[str],
) -> JointLimits:
    n = len(joint_names)
    if limits is not None:
        if not isinstance(limits, JointLimits):
            raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
        if limits.n != n:
            raise ValueError(f"Expected limits for {n} joints {tuple(joint_names)}, got {limits.n}")
        return limits
    if dq_max is None or ddq_max is None:
        missing = [k for k, v in (("dq_max", dq_max), ("ddq_max", ddq_max)) if v is None]
        raise ValueError(
            f"{' and '.join(missing)} required when limits is None: the model gives position "
            "limits only (pass limits=JointLimits(...) or dq_max=..., ddq_max=...)"
        )
    return JointLimits(q_range[:, 0], q_range[:, 1], dq_max, ddq_max, names=joint_names)


def _observation_space(mode: str, n: int) -> spaces.Space:
    """The observation space of ``observation=mode`` for ``n`` joints."""
    if mode == "raw":
        return spaces.Box(-np.inf, np.inf, (2 * n + 9,), np.float64)
    if mode == "normalized":
        return spaces.Box(-np.inf, np.inf, (3 * n + 6,), np.float64)
    return spaces.Dict(
        {
            "observation": spaces.Box(-np.inf, np.inf, (3 * n + 3,), np.float64),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "desired_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
        }
    )


def _all_finite(*arrays: NDArray[np.float64]) -> bool:
    """True when every value of the 1-D arrays is finite (a per-step check, kept cheap).

    A finite norm means every value is finite; only a norm that is not (a NaN, an
    infinity, or finite values too large) takes the exact element-wise test.
    """
    if all(math.isfinite(norm(x)) for x in arrays):
        return True
    return all(bool(np.isfinite(x).all()) for x in arrays)
