"""Reaching task with joint-acceleration actions for any MuJoCo (MJCF or URDF) robot."""

from __future__ import annotations

import contextlib
import copy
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
from safe_joint_env.envs import _substeps
from safe_joint_env.envs.models import load_spec

from safe_joint_env import JointLimits, is_viable, kinematics, max_disturbance

__all__ = ["Dynamics", "ModelError", "PhysicsUnstableError", "ReachEnv", "torque_mode_w_max"]

Dynamics = Literal["kinematic", "torque"]
DYNAMICS: tuple[str, ...] = ("kinematic", "torque")
ON_UNSTABLE: tuple[str, ...] = ("terminate", "raise")
Observation = Literal["normalized", "raw", "goal"]
OBSERVATIONS: tuple[str, ...] = ("normalized", "raw", "goal")
RewardType = Literal["dense", "sparse"]
REWARD_TYPES: tuple[str, ...] = ("dense", "sparse")
ActionMode = Literal["acceleration", "joint_target", "joint_delta", "joint_velocity"]
ACTION_MODES: tuple[str, ...] = ("acceleration", "joint_target", "joint_delta", "joint_velocity")
#: Width of the band at each end of a joint's range that counts as "near a limit".
NEAR_LIMIT_BAND = 0.1
#: The ``reset(options=...)`` keys the env understands.
RESET_OPTIONS: tuple[str, ...] = ("q0", "dq0", "target_q")
#: Largest |q0| (rad) and |dq0| (rad/s) accepted in torque mode: MuJoCo treats values past
#: 1e10 as an instability and integrates such states inaccurately long before.
TORQUE_STATE_MAX = 1e6
_BAD_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
)


class PhysicsUnstableError(RuntimeError):
    """MuJoCo found a NaN, Inf or huge value (qpos, qvel or qacc) and reset the simulation."""


DEFAULT_CAMERA = {"distance": 2.2, "elevation": -45.0, "azimuth": 90.0, "lookat": np.zeros(3)}


@dataclasses.dataclass(frozen=True)
class ModelError:
    """Errors of the controller's model in ``dynamics="torque"`` (a real disturbance).

    The inverse dynamics that turn commanded accelerations into torques use a copy of
    the simulated model with every body's mass and rotational inertia scaled.

    Attributes:
        mass_scale: Factor on ``body_mass`` of the controller's model (1 = exact).
        inertia_scale: Factor on ``body_inertia`` of the controller's model.
    """

    mass_scale: float = 1.0
    inertia_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in ("mass_scale", "inertia_scale"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Expected ModelError.{f} to be finite and > 0, got {v}")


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

    The action is the commanded joint acceleration divided by ``ddq_max``:
    ``action_space = Box(-1, 1, (n,), float32)``. The value given to `step`
    is applied as is (no clipping; shields and disturbances are wrappers), so a
    value past +-1 commands more than ``ddq_max``. By default the simulator has no
    end stops: joint limits are not enforced, only measured (see ``info``);
    ``endstops=True`` adds hard stops and velocity saturation (below). The task
    design (observation, reward, targets, episode length) is documented with its
    measurements in ``docs/tasks.md``.

    Action modes (``action_mode``):
        ``"acceleration"`` (default): ``acc = action * ddq_max``.
        ``"joint_target"``: the action is a joint position target, ``q_target = mid +
        action * half`` over each range, turned into an acceleration by the PD law
        ``acc = kp (q_target - q) - kd dq`` (``pd_gains=(kp, kd)``, 1/s^2 and 1/s).
        ``"joint_delta"``: ``q_target = q + action * delta_max`` with ``delta_max =
        target_delta * dq_max`` (rad; ``target_delta`` in s), same PD law.
        ``"joint_velocity"``: the action is a velocity target ``dq_target = action *
        dq_max``, tracked by ``acc = (ddq_max / dq_max) (dq_target - dq) = ddq_max
        (action - dq / dq_max)``: at rest the action spans ``[-ddq_max, ddq_max]`` as in
        acceleration mode, and a held action settles at its velocity in ``dq_max /
        ddq_max`` seconds (time constant; ``pd_gains`` are not used).
        In the PD and velocity modes the map from action to acceleration depends on the state: a
        shield must use `action_to_acc` and `acc_to_action` (evaluated at
        the state it reads, before the step) instead of the linear map.

    Observation (``observation``):
        ``"normalized"`` (default, float64, ``3n + 6``): ``[q_n (n), dq_n (n), ee (3),
        target - ee (3), a_prev (n)]`` with ``q_n = (q - mid) / half`` (the joint's
        range; [-pi, pi] where unlimited), ``dq_n = dq / dq_max``, positions in m
        (``target - ee`` divided by ``distance_scale``) and ``a_prev`` the previous
        action the env received (0 after reset).
        ``"raw"`` (``2n + 9``): ``[q, dq, ee, target, target - ee]`` in rad, rad/s, m.
        ``"goal"``: a ``Dict`` with ``observation = [q_n, dq_n, ee, a_prev]`` (``3n + 3``),
        ``achieved_goal = ee`` and ``desired_goal = target`` (3 each, m): the
        gymnasium-robotics convention; ``compute_reward`` (= `goal_reward`) is
        vectorised for HER.

    Dynamics:
        ``"kinematic"`` (default): exact zero-order hold of the double integrator
        per control step (Eq. 4), written to qpos/qvel; MuJoCo computes kinematics
        (``mj_kinematics``) and renders. The paper's model exactly.
        ``"torque"``: at each physics substep, inverse dynamics (``mj_inverse``) of
        the controller's model (optionally perturbed by ``model_error``) turns the
        commanded acceleration into joint forces, applied to the true model and
        integrated by ``mj_step`` (Euler with ``mjDSBL_EULERDAMP``, contacts off).

    Reward (`goal_reward`): ``reward_dist + reward_ctrl + reward_success``.
    ``reward_type="dense"``: ``reward_dist = -||target - ee||`` (m) and
    ``reward_success = success_bonus`` when the distance is below ``success_threshold``;
    ``"sparse"`` (panda-gym's sparse reward): ``reward_dist = -1`` unless successful,
    ``reward_success = 0``. ``reward_ctrl = -effort_weight * ||action||^2``. The terms,
    ``distance``, ``is_success`` (this step; at the episode's last step: success at the
    final step) and ``is_success_any`` (success at some step of the episode so far)
    are in ``info``. ``terminate_on_success`` ends the episode at the first success.

    Targets: a joint configuration ``target_q`` is drawn and the target is its
    end-effector position, so every target is reachable within the limits. Each
    joint is drawn in the central ``target_fraction`` (at most 0.8) of its range; with
    probability ``near_limit_fraction`` one joint, chosen at random, is drawn in the
    outer 10 % band next to one of its limits instead (``info["near_limit_target"]``).
    ``near_limit_fraction=None`` draws every joint over its full range (the legacy
    task: ``1 - 0.8^n`` of the targets are then near a limit). Targets whose
    end effector lies below ``min_target_height`` (m) or whose configuration has
    the robot's collision geometry intersecting itself (``reject_self_collision``;
    pairs of bodies at most two joints apart and pairs already touching at the
    range middle are ignored) are redrawn.

    End stops (``endstops=True``, kinematic mode): a joint reaching a position limit
    stops there (its velocity into the stop is removed) and the drive saturates the
    speed at ``dq_max``, integrated over the physics substeps. ``info`` then has
    ``endstop_hit`` (bool (n,): the stop was hit during the step),
    ``endstop_impact_speed`` (rad/s, 0 without a hit) and ``velocity_saturated``
    (bool (n,): the command would have exceeded ``dq_max``). Either counts as a
    violation for a monitor: the positions and speeds themselves never exceed
    the limits.

    Continuous-time ``info`` keys on every step (arrays of shape (n,)):
        ``joint_q_min``/``joint_q_max``: the smallest/largest position reached during
        the step (rad; analytic parabola extremum in kinematic mode, every physics
        substep in torque mode); ``joint_dq_abs_max``: the largest |velocity| (rad/s);
        ``acc_command``: the commanded acceleration ``action * ddq_max`` (rad/s^2).
        Torque mode adds ``acc_error_max`` (largest |realised - commanded|
        acceleration over the substeps, rad/s^2) and ``q_zoh_error`` (end position
        minus the exact zero-order-hold position, rad). Both modes report the scalar
        ``physics_unstable`` (see below).

    Instability (torque mode): when MuJoCo meets a NaN, Inf or huge (> 1e10) value in
    qpos, qvel or qacc it resets the simulation to the model's default state and goes
    on. The env detects that (MuJoCo's warning counters and the simulation clock) and
    never passes the reset off as a normal step: with ``on_unstable="terminate"`` the
    step returns ``terminated=True`` with ``info["physics_unstable"] = True`` and NaN
    extremes (a monitor counts them as a violation), and stepping again before
    `reset` raises ``gymnasium.error.ResetNeeded``; with ``"raise"`` the step
    raises `PhysicsUnstableError`. In kinematic mode a step whose end state is
    not finite or past 1e10 (MuJoCo's own bound, ``KINEMATIC_STATE_MAX``) is flagged the
    same way. Torque mode refuses ``|action|`` above
    ``action_limit`` (``ValueError``): such accelerations are not a control command
    and are what drives MuJoCo into the instability reset.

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
        terminate_on_success: End the episode at the first successful step (with
            ``success_steps``, after that many successful steps in a row).
        success_steps: Consecutive successful steps that end the episode when
            ``terminate_on_success``: 1 ends it on arrival; more make the agent arrive
            and stay (a hold), since passing through the target does not end it.
        success_threshold: Distance counted as success, m.
        effort_weight: Weight of the effort term.
        success_bonus: Reward added on success (dense reward).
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
        if near_limit_fraction is not None and not 0.0 <= near_limit_fraction <= 1.0:
            raise ValueError(
                f"Expected near_limit_fraction in [0, 1] or None, got {near_limit_fraction}"
            )
        if not 0.0 < target_fraction <= 1.0 - 2 * NEAR_LIMIT_BAND:
            raise ValueError(
                f"Expected target_fraction in (0, {1.0 - 2 * NEAR_LIMIT_BAND:g}], got {target_fraction}"
            )
        if endstops and dynamics != "kinematic":
            raise ValueError("endstops=True needs dynamics='kinematic'")
        if not (np.isfinite(target_delta) and target_delta > 0):
            raise ValueError(f"Expected target_delta > 0 (s), got {target_delta}")
        if not (np.isfinite(success_threshold) and success_threshold > 0):
            raise ValueError(f"Expected success_threshold > 0 (m), got {success_threshold}")
        real = isinstance(distance_scale, (int, float)) and not isinstance(distance_scale, bool)
        if not (real and np.isfinite(distance_scale) and distance_scale > 0):
            raise ValueError(f"Expected distance_scale > 0 (m), got {distance_scale!r}")
        if distance_scale != 1.0 and observation != "normalized":
            raise ValueError(
                f"distance_scale applies to observation='normalized' only, got "
                f"observation={observation!r} with distance_scale={distance_scale!r}"
            )
        self.observation_mode: Observation = observation
        self.reward_type: RewardType = reward_type
        self.action_mode: ActionMode = action_mode
        self.endstops = bool(endstops)
        self.near_limit_fraction = near_limit_fraction
        self.target_fraction = float(target_fraction)
        self.min_target_height = min_target_height
        self.reject_self_collision = bool(reject_self_collision)
        self.terminate_on_success = bool(terminate_on_success)
        if (
            isinstance(success_steps, bool)
            or not isinstance(success_steps, (int, np.integer))
            or success_steps < 1
        ):
            raise ValueError(f"Expected success_steps to be an integer >= 1, got {success_steps!r}")
        self.success_steps = int(success_steps)
        self._streak = 0
        self.target_delta = float(target_delta)
        if observation == "goal":
            self.compute_reward = self.goal_reward
        self.dynamics: Dynamics = dynamics
        self.action_limit = float(action_limit)
        self.on_unstable = on_unstable
        self._unstable = False
        self.model_error = model_error
        self.success_threshold = float(success_threshold)
        self.effort_weight = float(effort_weight)
        self.success_bonus = float(success_bonus)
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
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in self.joint_names])
        self._dadr = np.array([self.model.joint(j).dofadr[0] for j in self.joint_names])
        contiguous = (np.diff(self._qadr) == 1).all() and (np.diff(self._dadr) == 1).all()
        self._view_slices = (
            (slice(self._qadr[0], self._qadr[0] + n), slice(self._dadr[0], self._dadr[0] + n))
            if contiguous
            else None
        )
        self._view_cache: tuple[int, tuple[NDArray[np.float64], NDArray[np.float64]]] | None = None
        # Per-step reads and writes of the joint state: slices (views) when the joints are
        # contiguous in qpos/qvel, else the address arrays (copies on read).
        self._qi, self._vi = (
            self._view_slices if self._view_slices is not None else (self._qadr, self._dadr)
        )
        self._ee_site = self.model.site(built.ee_site).id
        self._target_mocap = self.model.body(built.target_body).mocapid[0]
        self._ddq_max = self.joint_limits.ddq_max.copy()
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
        self._dt = float(self.dt)  # the control period, s (MujocoEnv's dt is a property)
        self._target = np.zeros(3)
        self._buf = [np.empty(n) for _ in range(5)]
        self._ctrl_model: mujoco.MjModel | None = None
        self._ctrl_data: mujoco.MjData | None = None
        self._compiled_substeps = False
        if dynamics == "torque":
            self._compiled_substeps = _substeps.AVAILABLE and hasattr(self.model, "_address")
            if model_error is not None:
                self._ctrl_model = copy.deepcopy(self.model)
                self._ctrl_model.body_mass[:] *= model_error.mass_scale
                self._ctrl_model.body_inertia[:] *= model_error.inertia_scale
                self._ctrl_data = mujoco.MjData(self._ctrl_model)
            self._tau = np.empty(self.model.nv)
        lo, hi = _finite_range(self.joint_limits)
        self._mid, self._half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self._inv_dq = 1.0 / self.joint_limits.dq_max
        self._prev_action = np.zeros(n)
        self._ever_success = False
        kp, kd = (np.broadcast_to(np.asarray(g, dtype=np.float64), (n,)).copy() for g in pd_gains)
        if not (
            np.isfinite(kp).all() and (kp > 0).all() and np.isfinite(kd).all() and (kd >= 0).all()
        ):
            raise ValueError(f"Expected pd_gains kp > 0 and kd >= 0 (finite), got {pd_gains}")
        self.pd_gains = (kp, kd)
        # acc = slope * action + offset(q, dq) in the PD modes.
        if action_mode == "joint_velocity":
            self._pd_slope = self._ddq_max.copy()
        else:
            self._pd_slope = kp * (
                self._half
                if action_mode == "joint_target"
                else self.target_delta * self.joint_limits.dq_max
            )
        self._collision_pairs = (
            _collision_filter(self.model, self._qadr, self._mid) if reject_self_collision else None
        )
        # one scratch MjData for the target filter's queries (allocating one costs more)
        self._collision_data = mujoco.MjData(self.model) if reject_self_collision else None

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
        if self._view_slices is None or type(self).joint_state is not ReachEnv.joint_state:
            return None  # not contiguous, or a subclass reads its state its own way
        sq, sv = self._view_slices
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
        lo, hi = _finite_range(lim)
        opts = self._reset_options
        if "target_q" in opts:
            q_t = np.asarray(opts["target_q"], dtype=np.float64)
        else:
            q_t = self._sample_target_q(rng)
        self._target_q = q_t
        self._prev_action = np.zeros(lim.n)
        self._ever_success = False
        self._streak = 0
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

    def _sample_target_q(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """A target configuration (see the class docstring), redrawn until accepted."""
        lo, hi = _finite_range(self.joint_limits)
        band = NEAR_LIMIT_BAND * (hi - lo)
        mid, half = 0.5 * (lo + hi), 0.5 * self.target_fraction * (hi - lo)
        p = self.near_limit_fraction
        for _ in range(1000):
            if p is None:
                q = rng.uniform(lo, hi)
            else:
                q = rng.uniform(mid - half, mid + half)
                if rng.random() < p:
                    j = int(rng.integers(self.n_joints))
                    if rng.random() < 0.5:
                        q[j] = rng.uniform(lo[j], lo[j] + band[j])
                    else:
                        q[j] = rng.uniform(hi[j] - band[j], hi[j])
            if self._target_acceptable(q):
                return q
        raise RuntimeError(
            "No acceptable target in 1000 draws: min_target_height or the self-collision "
            "filter rejects (nearly) every configuration"
        )

    def _target_acceptable(self, q: NDArray[np.float64]) -> bool:
        low = self.min_target_height
        if low is not None and self.ee_position_at(q)[2] < low:
            return False
        if self._collision_pairs is not None:
            return not _in_self_collision(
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
        lo, hi = _finite_range(self.joint_limits)
        frac = (self._target_q - lo) / (hi - lo)
        near = (frac < NEAR_LIMIT_BAND) | (frac > 1.0 - NEAR_LIMIT_BAND)
        return {
            "target_q": self._target_q.copy(),
            "near_limit_target": bool(near.any()),
            "distance": float(_distance(self.ee_position(), self._target)),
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
                ``reward_ctrl`` (which does not depend on the goal) is added when present.

        Returns:
            The rewards, shape (...) (a float for single positions).
        """
        d = _distance(achieved_goal, desired_goal)
        r_dist, r_succ = self._goal_terms(d)
        return r_dist + r_succ + _info_term(info, "reward_ctrl", np.shape(d))

    def _goal_terms(self, d: Any) -> tuple[Any, Any]:
        """``(reward_dist, reward_success)`` for distances ``d`` (m): one formula for both uses."""
        success = d < self.success_threshold
        if self.reward_type == "dense":
            return -d, np.where(success, self.success_bonus, 0.0)
        return np.where(success, 0.0, -1.0), np.zeros_like(d)

    # ------------------------------------------------------------ action maps
    @property
    def action_map_state_dependent(self) -> bool:
        """True in the PD modes: the action-to-acceleration map depends on ``(q, dq)``."""
        return self.action_mode != "acceleration"

    def _acc_offset(self, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64] | float:
        """``acc - slope * action`` at the state ``(q, dq)`` (0 in acceleration mode)."""
        if self.action_mode == "acceleration":
            return 0.0
        if self.action_mode == "joint_velocity":
            return -self._ddq_max * (np.asarray(dq, dtype=np.float64) * self._inv_dq)
        kp, kd = self.pd_gains
        if self.action_mode == "joint_target":
            return kp * (self._mid - np.asarray(q)) - kd * np.asarray(dq)
        return -kd * np.asarray(dq, dtype=np.float64)

    def action_to_acc_at(
        self, action: ArrayLike, q: ArrayLike, dq: ArrayLike
    ) -> NDArray[np.float64]:
        """The acceleration (rad/s^2) that ``action`` commands at ``(q, dq)``; shapes (..., n).

        Acceleration mode: ``action * ddq_max`` (the state is not used). PD modes:
        ``kp (q_target - q) - kd dq``. Pure: batches of states work (a vector shield).
        """
        a = np.asarray(action, dtype=np.float64)
        if self.action_mode == "acceleration":
            return a * self._ddq_max
        return self._pd_slope * a + self._acc_offset(q, dq)

    def acc_to_action_at(self, acc: ArrayLike, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
        """The action that commands ``acc`` (rad/s^2) at ``(q, dq)``: the inverse map."""
        x = np.asarray(acc, dtype=np.float64)
        if self.action_mode == "acceleration":
            return x / self._ddq_max
        return (x - self._acc_offset(q, dq)) / self._pd_slope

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
        if _norm(a) <= self._quiet_action_norm:  # NaN fails the test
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
        if self.dynamics == "torque":
            info = self._step_torque(acc)
        elif self.endstops:
            info = self._step_endstops(acc)
        else:
            info = self._step_kinematic(acc)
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
        dist = float(_distance(self.data.site_xpos[self._ee_site], self._target))
        r_dist, r_succ = (float(x) for x in self._goal_terms(dist))
        # np.errstate costs more than the rest of this; a quiet action cannot overflow here
        with contextlib.nullcontext() if quiet else np.errstate(over="ignore"):
            u = acc / self._ddq_max
            r_ctrl = -self.effort_weight * float(u @ u)
        success = dist < self.success_threshold
        self._ever_success = self._ever_success or success
        self._streak = self._streak + 1 if success else 0
        info.update(
            reward_dist=r_dist,
            reward_ctrl=r_ctrl,
            reward_success=r_succ,
            distance=dist,
            is_success=success,
            is_success_any=self._ever_success,
        )
        if self.render_mode == "human":
            self.render()
        terminated = unstable or (self.terminate_on_success and self._streak >= self.success_steps)
        return obs, r_dist + r_succ + r_ctrl, terminated, False, info  # = goal_reward, bitwise

    def _step_kinematic(self, acc: NDArray[np.float64]) -> dict[str, Any]:
        d = self.data
        q = d.qpos[self._qi]
        dq = d.qvel[self._vi]
        q1, dq1, lo, hi, vmax = self._buf
        kinematics.zoh_into(q, dq, acc, self._dt, q1, dq1, lo, hi, vmax)
        d.qpos[self._qi] = q1
        d.qvel[self._vi] = dq1
        d.time += self._dt
        mujoco.mj_kinematics(self.model, d)
        unstable = not _state_sane(q1, dq1)
        return {
            "joint_q_min": lo.copy(),
            "joint_q_max": hi.copy(),
            "joint_dq_abs_max": vmax.copy(),
            "acc_command": acc,
            "physics_unstable": unstable,
        }

    def _step_endstops(self, acc: NDArray[np.float64]) -> dict[str, Any]:
        """Kinematic step with hard stops and speed saturation (``endstops=True``).

        A step that stays within the limits is the exact zero-order hold. Otherwise the
        joints are integrated over the physics substeps (trapezoidal position update,
        exact for constant acceleration): the velocity is clipped to ``[-dq_max,
        dq_max]``, and a joint past a stop is put back on it with its velocity into the
        stop removed. Hits and saturation beyond the monitor's 1e-9 are flagged.
        """
        lim = self.joint_limits
        d = self.data
        tol = 1e-9
        q, dq = d.qpos[self._qadr].copy(), d.qvel[self._dadr].copy()
        n = self.n_joints
        q1, dq1, lo, hi, vabs = (b.copy() for b in self._buf)
        kinematics.zoh_into(q, dq, acc, self.dt, q1, dq1, lo, hi, vabs)
        hit = np.zeros(n, dtype=bool)
        impact = np.zeros(n)
        sat = np.zeros(n, dtype=bool)
        free = (lo >= lim.q_min) & (hi <= lim.q_max) & (vabs <= lim.dq_max)
        if not free.all():
            # Start: a state outside the stops (a reset option) is put on them first.
            sat |= np.abs(dq) - lim.dq_max > tol
            dq = np.clip(dq, -lim.dq_max, lim.dq_max)
            hit_up, hit_dn = q - lim.q_max > tol, lim.q_min - q > tol
            q = np.clip(q, lim.q_min, lim.q_max)
            dq = np.where(q >= lim.q_max, np.minimum(dq, 0.0), dq)
            dq = np.where(q <= lim.q_min, np.maximum(dq, 0.0), dq)
            hit |= hit_up | hit_dn
            lo, hi, vabs = q.copy(), q.copy(), np.abs(dq)
            h = self.model.opt.timestep
            for _ in range(self.frame_skip):
                v1 = dq + acc * h
                sat |= np.abs(v1) - lim.dq_max > tol
                v1 = np.clip(v1, -lim.dq_max, lim.dq_max)
                qn = q + 0.5 * h * (dq + v1)
                up, dn = qn > lim.q_max, qn < lim.q_min
                new_hit = ((qn - lim.q_max > tol) | (lim.q_min - qn > tol)) & (impact == 0.0)
                impact = np.where(new_hit, np.abs(v1), impact)
                hit |= (qn - lim.q_max > tol) | (lim.q_min - qn > tol)
                q = np.clip(qn, lim.q_min, lim.q_max)
                dq = np.where(up, np.minimum(v1, 0.0), np.where(dn, np.maximum(v1, 0.0), v1))
                np.minimum(lo, q, out=lo)
                np.maximum(hi, q, out=hi)
                np.maximum(vabs, np.abs(dq), out=vabs)
            q1, dq1 = q, dq
        d.qpos[self._qadr] = q1
        d.qvel[self._dadr] = dq1
        d.time += self.dt
        mujoco.mj_kinematics(self.model, d)
        unstable = not _state_sane(q1, dq1)
        return {
            "joint_q_min": lo,
            "joint_q_max": hi,
            "joint_dq_abs_max": vabs,
            "acc_command": acc,
            "physics_unstable": unstable,
            "endstop_hit": hit,
            "endstop_impact_speed": impact,
            "velocity_saturated": sat,
        }

    def _step_torque(self, acc: NDArray[np.float64]) -> dict[str, Any]:
        m, d = self.model, self.data
        qa, da = self._qadr, self._dadr
        q0 = d.qpos[qa].copy()
        dq0 = d.qvel[da].copy()
        acc_full = np.zeros(m.nv)
        acc_full[da] = acc
        # The step's extremes start from its initial state and are updated per substep.
        lo, hi, vmax = q0.copy(), q0.copy(), np.abs(dq0)
        err, vprev = np.zeros_like(q0), dq0.copy()
        inv_h = 1.0 / m.opt.timestep
        cm, cd = self._ctrl_model, self._ctrl_data
        warn = d.warning
        counts = [warn[w].number for w in _BAD_WARNINGS]
        t_end = d.time + self.frame_skip * m.opt.timestep
        if not self._compiled_substeps:
            self._python_substeps(acc_full, lo, hi, vmax, err, vprev)
        elif cm is None:
            _substeps.exact_substeps(
                m._address, d._address, self.frame_skip, self._tau, acc_full, d.qfrc_bias,
                d.qfrc_passive, d.qfrc_applied, d.qpos, d.qvel, qa, da, inv_h, lo, hi, vmax, err, vprev,
            )  # fmt: skip
        else:
            assert cd is not None
            _substeps.inverse_substeps(
                m._address, d._address, cm._address, cd._address, self.frame_skip, acc_full,
                d.qfrc_applied, d.qpos, d.qvel, cd.qpos, cd.qvel, cd.qacc, cd.qfrc_inverse, qa, da,
                inv_h, lo, hi, vmax, err, vprev,
            )  # fmt: skip
        mujoco.mj_kinematics(m, d)
        dt = self.dt
        # MuJoCo's reset zeroes the counters and counts the bad value again, and sets the
        # clock to 0: a counter that changed or a clock that is not where the substeps
        # took it means a reset happened inside this step.
        unstable = (
            any(warn[w].number != c for w, c in zip(_BAD_WARNINGS, counts, strict=True))
            or abs(d.time - t_end) > 0.5 * m.opt.timestep
        )
        if unstable:
            for x in (lo, hi, vmax, err):
                x[:] = np.nan  # the step's extremes are those of a teleported state
        zoh_error = d.qpos[qa] - (q0 + dt * dq0 + 0.5 * dt * dt * acc)
        if unstable:
            zoh_error[:] = np.nan
        return {
            "joint_q_min": lo,
            "joint_q_max": hi,
            "joint_dq_abs_max": vmax,
            "acc_command": acc,
            "acc_error_max": err,
            "q_zoh_error": zoh_error,
            "physics_unstable": unstable,
        }

    def _python_substeps(
        self, acc_full: NDArray[np.float64], lo: NDArray, hi: NDArray, vmax: NDArray, err: NDArray,
        vprev: NDArray,
    ) -> None:  # fmt: skip
        """The substep loop of `_step_torque` in Python (the compiled loop's reference).

        Kept as the fallback where the compiled loop cannot run (no numba, or a MuJoCo
        build without ``MjModel._address``); tests/envs/test_envs.py checks the two agree.

        Updates the extremes in place like ``envs._substeps``: position range, peak
        speed and the largest realised-minus-commanded acceleration (Euler: the velocity
        increment over the substep divided by its length).
        """
        m, d = self.model, self.data
        tau = self._tau
        cm, cd = self._ctrl_model, self._ctrl_data
        qpos, qvel = d.qpos, d.qvel
        qa, da = self._qadr, self._dadr
        acc = acc_full[da]
        inv_h = 1.0 / m.opt.timestep
        bias, passive, applied = d.qfrc_bias, d.qfrc_passive, d.qfrc_applied
        step1, step2, mul_m, add, sub = (
            mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_mulM, np.add, np.subtract
        )  # fmt: skip
        for _ in range(self.frame_skip):
            if cm is None:
                # Exact model: tau = M(q) a + bias - passive, from the state's own
                # position/velocity stage (mj_step1), then integrate (mj_step2).
                step1(m, d)
                mul_m(m, d, tau, acc_full)
                add(tau, bias, out=tau)
                sub(tau, passive, out=applied)
                step2(m, d)
            else:
                # The controller's (perturbed) model computes the forces.
                cd.qpos[:] = qpos
                cd.qvel[:] = qvel
                cd.qacc[:] = acc_full
                mujoco.mj_inverse(cm, cd)
                applied[:] = cd.qfrc_inverse
                mujoco.mj_step(m, d)
            q, v = qpos[qa], qvel[da]
            np.minimum(lo, q, out=lo)
            np.maximum(hi, q, out=hi)
            np.maximum(vmax, np.abs(v), out=vmax)
            np.maximum(err, np.abs((v - vprev) * inv_h - acc), out=err)
            vprev[:] = v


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


def _finite_range(lim: JointLimits) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sampling range per joint: the limits, or [-pi, pi] where a side is unlimited."""
    lo = np.where(np.isfinite(lim.q_min), lim.q_min, np.minimum(-np.pi, lim.q_max - 2 * np.pi))
    hi = np.where(np.isfinite(lim.q_max), lim.q_max, np.maximum(np.pi, lo + 2 * np.pi))
    return lo, hi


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


def _norm(x: NDArray[np.float64]) -> float:
    """Euclidean norm of a 1-D array, quickly and without floating-point warnings.

    ``math.hypot`` of the values: inf if one is infinite, NaN if one is NaN (and none
    infinite), else finite; inf also for finite values whose norm exceeds DBL_MAX.
    """
    try:
        return math.hypot(*x.tolist())
    except OverflowError:
        return math.inf


def _all_finite(*arrays: NDArray[np.float64]) -> bool:
    """True when every value of the 1-D arrays is finite (a per-step check, kept cheap).

    A finite norm means every value is finite; only a norm that is not (a NaN, an
    infinity, or finite values too large) takes the exact element-wise test.
    """
    if all(math.isfinite(_norm(x)) for x in arrays):
        return True
    return all(bool(np.isfinite(x).all()) for x in arrays)


#: Largest |q| (rad) and |dq| (rad/s) of a sane kinematic state: MuJoCo's own bound for
#: an unstable simulation (mjMAXVAL), which torque mode reports as ``physics_unstable``.
KINEMATIC_STATE_MAX = 1e10


def _state_sane(*arrays: NDArray[np.float64]) -> bool:
    """True when every value is finite and at most ``KINEMATIC_STATE_MAX`` in magnitude."""
    if all(_norm(x) <= KINEMATIC_STATE_MAX for x in arrays):  # NaN fails the test
        return True
    return all(bool((np.abs(x) <= KINEMATIC_STATE_MAX).all()) for x in arrays)


def _distance(a: ArrayLike, b: ArrayLike) -> Any:
    """Euclidean distance over the last axis, m: one rounding for single and batched goals.

    ``np.linalg.norm`` rounds a lone vector (a BLAS dot product) differently from the rows
    of a batch (a reduction); the step reward must equal `ReachEnv.goal_reward`
    bitwise (SB3's goal-env check), so both use this explicit, ordered sum of squares.
    """
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if diff.ndim == 1:  # one goal: the same operations on Python floats (IEEE doubles)
        acc = 0.0
        for x in diff.tolist():
            acc = acc + x * x
        return math.sqrt(acc)
    sq = diff * diff
    total = sq[..., 0].copy() if sq.shape[-1] else np.zeros(sq.shape[:-1])
    for k in range(1, sq.shape[-1]):
        total = total + sq[..., k]
    return np.sqrt(total)


def _info_term(info: Any, key: str, shape: tuple[int, ...]) -> Any:
    """``info[key]`` for one info dict, or the array of them for an array/list of dicts."""
    if info is None:
        return 0.0
    if isinstance(info, Mapping):
        return info.get(key, 0.0)
    vals = np.array([float(i.get(key, 0.0)) for i in np.asarray(info, dtype=object).ravel()])
    return vals.reshape(shape) if vals.size == int(np.prod(shape)) else vals


def _collision_filter(
    model: mujoco.MjModel, qadr: NDArray[np.intp], q_ref: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Geom pairs that count as a self-collision: ``(ngeom, ngeom)`` bool.

    Ignored: geoms that cannot collide (``contype``/``conaffinity``), pairs on bodies at
    most two joints apart along the kinematic tree (neighbouring links whose collision
    shapes overlap by design), and pairs already in contact at ``q_ref``.
    """
    nb = model.nbody
    parent = model.body_parentid
    jnt = model.body_jntnum

    def ancestors(b: int) -> list[int]:
        out = [b]
        while b != 0:
            b = int(parent[b])
            out.append(b)
        return out

    chains = [ancestors(b) for b in range(nb)]
    joints_apart = np.zeros((nb, nb), dtype=np.int64)
    for a in range(nb):
        for b in range(a + 1, nb):
            common = next(x for x in chains[a] if x in chains[b])
            k = sum(int(jnt[x]) for x in chains[a][: chains[a].index(common)])
            k += sum(int(jnt[x]) for x in chains[b][: chains[b].index(common)])
            joints_apart[a, b] = joints_apart[b, a] = k
    gb = model.geom_bodyid
    can = (model.geom_contype[:, None] & model.geom_conaffinity[None, :]) | (
        model.geom_conaffinity[:, None] & model.geom_contype[None, :]
    )
    pairs = (can != 0) & (joints_apart[gb[:, None], gb[None, :]] > 2)
    for g1, g2 in _contacts(model, qadr, q_ref):
        pairs[g1, g2] = pairs[g2, g1] = False
    return pairs


def _contact_geoms(
    model: mujoco.MjModel,
    qadr: NDArray[np.intp],
    q: NDArray[np.float64],
    data: mujoco.MjData | None = None,
) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """``(geom1, geom2)`` of the contacts at joint positions ``q`` (contacts enabled for the query).

    The other joints stay at the model's ``qpos0``. ``data`` is a scratch ``MjData`` of
    ``model`` to reuse (allocating one costs more than the query); None: a new one.
    """
    if data is None:
        data = mujoco.MjData(model)
    else:
        data.qpos[:] = model.qpos0
    data.qpos[qadr] = q
    flag = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    saved = model.opt.disableflags
    model.opt.disableflags = saved & ~flag
    try:
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
    finally:
        model.opt.disableflags = saved
    c = data.contact
    return np.array(c.geom1), np.array(c.geom2)


def _contacts(
    model: mujoco.MjModel, qadr: NDArray[np.intp], q: NDArray[np.float64]
) -> list[tuple[int, int]]:
    """Geom pairs in contact at joint positions ``q`` (contacts enabled for the query only)."""
    g1, g2 = _contact_geoms(model, qadr, q)
    return list(zip(g1.tolist(), g2.tolist(), strict=True))


def _in_self_collision(
    model: mujoco.MjModel,
    pairs: NDArray[np.bool_],
    qadr: NDArray[np.intp],
    q: NDArray[np.float64],
    data: mujoco.MjData,
) -> bool:
    """Whether a filtered geom pair touches at ``q`` (``data``: a scratch ``MjData`` of ``model``)."""
    g1, g2 = _contact_geoms(model, qadr, q, data)
    return bool(pairs[g1, g2].any())
