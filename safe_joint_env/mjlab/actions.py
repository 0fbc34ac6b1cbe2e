"""Shielded joint action terms and a joint-limit monitor for mjlab (MuJoCo Warp).

Two action terms, each a subclass of mjlab's ``BaseAction`` (scale, offset and clip as
mjlab's own terms) whose processed action is projected into the robust box of
[`safe_joint_env.torch.AccelerationBounds`][safe_joint_env.torch._bounds.AccelerationBounds]
once per policy step (Alg. 3-4 of Zanolli & Del Prete, float32 sound):

- `JointAccelerationActionCfg`: the processed action is a joint acceleration (rad/s^2;
  default scale ``ddq_max``, so actions in [-1, 1]); each physics substep turns it into
  joint torques by MuJoCo Warp's inverse dynamics at the substep's state and sends them
  to the joints' motor actuators. The arm then follows the command exactly up to
  semi-implicit Euler's discretisation and float32 rounding, both budgeted in the
  disturbance bound (`JointAccelerationAction.w_budget`).
- `ShieldedJointPositionActionCfg`: the processed action is a joint position target, as
  mjlab's ``JointPositionAction``; the target's implied acceleration over one policy
  step, ``2 (target - q - T dq) / T^2``, is projected and turned back into a target.
  The guarantee covers the reference the targets define; the position actuators' tracking
  error is not in it (measure it with the monitor, budget it in ``w_max``).

`joint_limit_excess` is a per-substep metrics term (``MetricsTermCfg(per_substep=True)``)
that reads the simulator's own ``qpos``/``qvel``/``qacc`` after every physics substep and
records, per env, the largest excess over the term's limits; `joint_limit_cost` returns
it per env as a reward-term cost. Both also write ``Shield/*`` scalars into
``env.extras["log"]``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import mujoco_warp as mjwarp
import numpy as np
import torch
from mjlab.actuator.actuator import TransmissionType
from mjlab.envs.mdp.actions.actions import BaseAction, BaseActionCfg
from mjlab.utils.lab_api.string import resolve_matching_names_values

from safe_joint_env.limits import JointLimits
from safe_joint_env.torch import AccelerationBounds

if TYPE_CHECKING:
    from mjlab.envs import ManagerBasedRlEnv

__all__ = [
    "JointAccelerationAction",
    "JointAccelerationActionCfg",
    "ShieldedJointAction",
    "ShieldedJointPositionAction",
    "ShieldedJointPositionActionCfg",
    "joint_limit_cost",
    "joint_limit_excess",
]

PerJoint = float | tuple[float, ...] | dict[str, float]

_U32 = 2.0**-24  # float32 unit roundoff


def _per_joint(value: Any, names: list[str], what: str) -> np.ndarray:
    """A float, a sequence of one value per joint, or mjlab's ``{regex: value}`` dict."""
    n = len(names)
    if isinstance(value, dict):
        out = np.full(n, np.nan)
        idx, _, vals = resolve_matching_names_values(value, names)
        out[idx] = vals
        missing = [names[i] for i in range(n) if np.isnan(out[i])]
        if missing:
            raise ValueError(f"{what}: no value for joints {missing} (patterns {list(value)})")
        return out
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(
            f"Expected {what} to have shape ({n},) for joints {names}, got {arr.shape}"
        )
    return arr.copy()


@dataclass(kw_only=True)
class _ShieldCfg:
    """Fields shared by the shielded terms (mixed into mjlab's ``BaseActionCfg``)."""

    dq_max: PerJoint
    """Velocity limit per joint, rad/s (float, one per joint, or ``{regex: value}``)."""
    ddq_max: PerJoint
    """Acceleration limit per joint, rad/s^2."""
    w_max: PerJoint = 0.0
    """Disturbance bound the user budgets (model error, pushes), rad/s^2; the terms add
    their own realisation budget (`ShieldedJointAction.w_budget`)."""
    q_min: PerJoint | None = None
    """Lower position limits, rad; None: the model's ``jnt_range`` (unlimited: -inf)."""
    q_max: PerJoint | None = None
    """Upper position limits, rad; None: the model's ``jnt_range``."""
    shield: bool = True
    """False: no projection, only the clip to ``+-ddq_max`` (the unshielded baseline)."""


class ShieldedJointAction(BaseAction):
    """Common part of the shielded terms: limits, control period, the box, the monitor.

    Attributes:
        limits: The `JointLimits` of the term's joints (entity joint order of mjlab).
        bounds: The float32 `AccelerationBounds` (``sim_dtype=float32``) or None when
            ``shield=False``.
        acc_command: The projected acceleration of the current policy step, (num_envs, n).
    """

    cfg: Any

    def __init__(self, cfg: Any, env: ManagerBasedRlEnv) -> None:
        if cfg.transmission_type != TransmissionType.JOINT:
            raise ValueError(
                f"Expected transmission_type JOINT for a shielded joint term, got "
                f"{cfg.transmission_type}"
            )
        super().__init__(cfg=cfg, env=env)
        names = list(self._target_names)
        ent = self._entity
        self.decimation = int(env.cfg.decimation)
        self.physics_dt = float(env.physics_dt)
        self.dt = float(env.step_dt)
        if self.decimation < 1 or not abs(self.dt - self.decimation * self.physics_dt) <= (
            1e-12 * self.dt
        ):
            raise ValueError(
                f"Expected the control dt to be decimation x timestep, got step_dt {self.dt} "
                f"with decimation {self.decimation} and timestep {self.physics_dt}"
            )
        rng = ent.data.joint_pos_limits[:, self._target_ids].double().cpu().numpy()
        if not np.all(rng == rng[:1]):
            raise ValueError(
                "The joint ranges differ between envs (randomised jnt_range); pass q_min/q_max"
            )
        q_lo = rng[0, :, 0] if cfg.q_min is None else _per_joint(cfg.q_min, names, "q_min")
        q_hi = rng[0, :, 1] if cfg.q_max is None else _per_joint(cfg.q_max, names, "q_max")
        self.limits = JointLimits(
            q_lo,
            q_hi,
            _per_joint(cfg.dq_max, names, "dq_max"),
            _per_joint(cfg.ddq_max, names, "ddq_max"),
            names=names,
        )
        self.w_user = _per_joint(cfg.w_max, names, "w_max")
        self.w_budget = self.w_user + self._realisation_budget()
        dev = torch.device(self.device)
        self.bounds: AccelerationBounds | None = None
        if cfg.shield:
            self.bounds = AccelerationBounds(
                self.limits,
                self.dt,
                self.w_budget,
                device=dev,
                dtype=torch.float32,
                sim_dtype=torch.float32,
            )
        f32 = dict(device=dev, dtype=torch.float32)
        self._ddq = torch.tensor(self.limits.ddq_max, **f32)
        self._q_min = torch.tensor(self.limits.q_min, **f32)
        self._q_max = torch.tensor(self.limits.q_max, **f32)
        self._dq_max = torch.tensor(self.limits.dq_max, **f32)
        self._acc_lim = torch.tensor(self.limits.ddq_max + self.w_budget, **f32)
        self.acc_command = torch.zeros(self.num_envs, self.action_dim, **f32)
        self._v_adr = ent.indexing.joint_v_adr[self._target_ids]
        # Monitor state: per env, over the current policy step and in total.
        self.step_excess = torch.zeros(self.num_envs, **f32)
        self.violations = torch.zeros(self.num_envs, device=dev, dtype=torch.long)
        self.substeps = 0

    def _realisation_budget(self) -> np.ndarray:
        """Extra disturbance (rad/s^2) the realisation of a command needs; 0 by default."""
        return np.zeros(self.limits.n)

    def _state(self) -> tuple[torch.Tensor, torch.Tensor]:
        d = self._entity.data
        return d.joint_pos[:, self._target_ids], d.joint_vel[:, self._target_ids]

    def _project(self, acc: torch.Tensor) -> torch.Tensor:
        """The applied acceleration for the commanded one at the current state."""
        if self.bounds is None:
            return torch.clamp(acc, -self._ddq, self._ddq)
        q, dq = self._state()
        return self.bounds.shield(q, dq, acc)

    def excess(self) -> torch.Tensor:
        """Largest limit excess per env at the simulator's current state, (num_envs,).

        ``max(q - q_max, q_min - q, |dq| - dq_max, |ddq| - (ddq_max + w_budget))`` over
        the term's joints, floored at 0 (the acceleration part only for the acceleration
        term: position actuators realise their own), from ``qpos``/``qvel``/``qacc`` as MuJoCo Warp
        left them (positions between two substeps are linear in time, so the substep
        states bound the continuous trajectory the integrator produces).
        """
        d = self._entity.data
        q = d.joint_pos[:, self._target_ids]
        dq = d.joint_vel[:, self._target_ids]
        ddq = self._env.sim.data.qacc[:, self._v_adr]
        e = torch.maximum(q - self._q_max, self._q_min - q)
        e = torch.maximum(e, dq.abs() - self._dq_max)
        e = torch.maximum(e, ddq.abs() - self._acc_lim)
        return torch.clamp(e.amax(dim=-1), min=0.0)

    def monitor_substep(self) -> torch.Tensor:
        """Record the excess after a physics substep; returns it per env."""
        e = self.excess()
        torch.maximum(self.step_excess, e, out=self.step_excess)
        self.violations += (e > 0).long()
        self.substeps += 1
        log = self._env.extras.setdefault("log", {})
        log["Shield/violation_rate"] = (self.step_excess > 0).float().mean()
        log["Shield/excess_max"] = self.step_excess.max()
        return e

    def process_actions(self, actions: torch.Tensor) -> None:
        """Scale, offset and clip the raw action (mjlab's), then start a new monitored step."""
        super().process_actions(actions)
        self.step_excess.zero_()

    def reset(self, env_ids: torch.Tensor | slice | None = None) -> None:
        """Zero the raw action and the command of the envs ``env_ids``."""
        super().reset(env_ids)
        self.acc_command[env_ids] = 0.0


@dataclass(kw_only=True)
class JointAccelerationActionCfg(_ShieldCfg, BaseActionCfg):
    """Shielded joint-acceleration commands realised by inverse dynamics.

    The joints' actuators must be mjlab motors (``BuiltinMotorActuatorCfg``, gear 1):
    the term writes the torque inverse dynamics gives, and a saturated motor (effort
    limit) breaks the realisation (it is counted, ``Shield/torque_saturated``).
    ``scale`` None (default) means ``ddq_max``: actions in [-1, 1].
    """

    scale: float | dict[str, float] | None = None  # type: ignore[assignment]
    acc_error: PerJoint | None = None
    """Budget for float32 inverse/forward dynamics (realised minus commanded
    acceleration), rad/s^2; None: ``1e-3 ddq_max`` (measured: at most 2.2e-4 rad/s^2 on
    the Panda, ``1.5e-5 ddq_max``)."""

    def __post_init__(self) -> None:
        self.transmission_type = TransmissionType.JOINT

    def build(self, env: ManagerBasedRlEnv) -> JointAccelerationAction:
        """The term for ``env`` (mjlab's ``ActionTermCfg.build``)."""
        return JointAccelerationAction(self, env)


class JointAccelerationAction(ShieldedJointAction):
    """The term of `JointAccelerationActionCfg`.

    Per policy step: ``acc = clip(raw * scale + offset)``, projected into the box at the
    state the step starts from. Per physics substep: ``qacc`` of the joints is set to
    the projected command and MuJoCo Warp's ``inverse`` gives the joint forces, sent as
    the motors' effort targets; the forward step then reproduces the command.

    ``w_budget = w_max + ddq_max / decimation + rounding + acc_error``: semi-implicit Euler adds
    ``T h a / 2`` of position per step (``T`` the control period, ``h`` the timestep),
    the displacement a constant disturbance ``h a / T`` gives; float32 integration over
    ``decimation`` substeps rounds each position and velocity once per substep;
    ``acc_error`` covers float32 inverse and forward dynamics.
    """

    cfg: JointAccelerationActionCfg

    def __init__(self, cfg: JointAccelerationActionCfg, env: ManagerBasedRlEnv) -> None:
        if cfg.scale is None:
            cfg = _replace_scale(cfg)
        super().__init__(cfg, env)
        self._check_motors(env)
        self._effort = torch.zeros_like(self.acc_command)
        self.torque_saturated = torch.zeros(self.num_envs, device=self.device, dtype=torch.long)

    def _realisation_budget(self) -> np.ndarray:
        lim = self.limits
        n_sub = self.decimation
        q_abs = np.maximum(
            np.abs(np.nan_to_num(lim.q_min, neginf=0.0)),
            np.abs(np.nan_to_num(lim.q_max, posinf=0.0)),
        )
        q_abs = q_abs + self.dt * lim.dq_max
        # One float32 rounding of q and of dq per substep, as an acceleration over T.
        rounding = n_sub * _U32 * (2.0 * q_abs / self.dt**2 + lim.dq_max / self.dt)
        if self.cfg.acc_error is None:
            acc_error = 1e-3 * lim.ddq_max
        else:
            acc_error = _per_joint(self.cfg.acc_error, list(lim.names), "acc_error")
        return lim.ddq_max / n_sub + rounding + acc_error

    def _check_motors(self, env: ManagerBasedRlEnv) -> None:
        m: mujoco.MjModel = env.sim.mj_model
        jnt_ids = self._entity.indexing.joint_ids[self._target_ids].cpu().tolist()
        frc = np.full(len(jnt_ids), np.inf)
        for i, (name, jid) in enumerate(zip(self._target_names, jnt_ids, strict=True)):
            acts = [
                a
                for a in range(m.nu)
                if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                and m.actuator_trnid[a, 0] == jid
            ]
            ok = len(acts) == 1 and (
                m.actuator_gaintype[acts[0]] == mujoco.mjtGain.mjGAIN_FIXED
                and m.actuator_biastype[acts[0]] == mujoco.mjtBias.mjBIAS_NONE
                and m.actuator_gainprm[acts[0], 0] == 1.0
                and m.actuator_gear[acts[0], 0] == 1.0
            )
            if not ok:
                raise ValueError(
                    f"Expected joint {name!r} to be driven by one motor actuator with gear 1 "
                    f"(BuiltinMotorActuatorCfg), got actuators {acts}"
                )
            if m.actuator_forcelimited[acts[0]]:
                frc[i] = min(-m.actuator_forcerange[acts[0], 0], m.actuator_forcerange[acts[0], 1])
            if m.jnt_actfrclimited[jid]:
                frc[i] = min(frc[i], -m.jnt_actfrcrange[jid, 0], m.jnt_actfrcrange[jid, 1])
            if m.dof_damping[m.jnt_dofadr[jid]] != 0.0:
                raise ValueError(
                    f"Expected joint {name!r} without joint damping (the implicit integrator "
                    f"would change the realised acceleration), got {m.dof_damping[m.jnt_dofadr[jid]]}"
                )
        self.effort_limit = torch.as_tensor(frc, device=self.device, dtype=torch.float32)

    def process_actions(self, actions: torch.Tensor) -> None:
        """Project the processed acceleration into the box at the step's starting state."""
        super().process_actions(actions)
        self.acc_command[:] = self._project(self._processed_actions)

    def apply_actions(self) -> None:
        """One substep: inverse dynamics for the command, sent as the motors' efforts."""
        sim = self._env.sim
        qacc = sim.data.qacc
        qacc[:, self._v_adr] = self.acc_command
        mjwarp.inverse(sim.wp_model, sim.wp_data)
        self._effort[:] = sim.data.qfrc_inverse[:, self._v_adr]
        self.torque_saturated += (self._effort.abs() > self.effort_limit).any(dim=-1).long()
        self._entity.set_joint_effort_target(self._effort, joint_ids=self._target_ids)


def _replace_scale(cfg: JointAccelerationActionCfg) -> JointAccelerationActionCfg:
    """A copy of ``cfg`` whose scale is ``ddq_max`` (as mjlab's ``{regex: value}``)."""
    ddq = cfg.ddq_max
    if isinstance(ddq, (int, float)):
        scale: float | dict[str, float] = float(ddq)
    elif isinstance(ddq, dict):
        scale = dict(ddq)
    else:
        raise ValueError(
            "scale=None needs ddq_max as a float or a {regex: value} dict; give scale too"
        )
    return dataclasses.replace(cfg, scale=scale)


@dataclass(kw_only=True)
class ShieldedJointPositionActionCfg(_ShieldCfg, BaseActionCfg):
    """Shielded joint position targets (mjlab's ``JointPositionActionCfg`` plus a shield).

    ``use_default_offset`` as mjlab's: the offset is the entity's default joint position.
    """

    use_default_offset: bool = True

    def __post_init__(self) -> None:
        self.transmission_type = TransmissionType.JOINT

    def build(self, env: ManagerBasedRlEnv) -> ShieldedJointPositionAction:
        """The term for ``env`` (mjlab's ``ActionTermCfg.build``)."""
        return ShieldedJointPositionAction(self, env)


class ShieldedJointPositionAction(ShieldedJointAction):
    """The term of `ShieldedJointPositionActionCfg`.

    Per policy step: the target ``p = raw * scale + offset`` implies the acceleration
    ``a = 2 (p - q - T dq) / T^2`` that reaches it at the step's end under a zero-order
    hold; ``a`` is projected and the applied target is ``q + T dq + T^2 a_s / 2``.
    """

    cfg: ShieldedJointPositionActionCfg

    def __init__(self, cfg: ShieldedJointPositionActionCfg, env: ManagerBasedRlEnv) -> None:
        super().__init__(cfg, env)
        if cfg.use_default_offset:
            self._offset = self._entity.data.default_joint_pos[:, self._target_ids].clone()
        self._target = torch.zeros_like(self.acc_command)
        # The realised acceleration is the PD actuators', not the command: not monitored.
        self._acc_lim.fill_(float("inf"))

    def process_actions(self, actions: torch.Tensor) -> None:
        """Project the target's implied acceleration and turn it back into a target."""
        super().process_actions(actions)
        q, dq = self._state()
        t = self.dt
        base = q + t * dq
        acc = (self._processed_actions - base) * (2.0 / (t * t))
        self.acc_command[:] = self._project(acc)
        self._target[:] = base + (0.5 * t * t) * self.acc_command

    def apply_actions(self) -> None:
        """One substep: send the projected target (minus mjlab's encoder bias)."""
        bias = self._entity.data.encoder_bias[:, self._target_ids]
        self._entity.set_joint_position_target(self._target - bias, joint_ids=self._target_ids)


def _term(env: ManagerBasedRlEnv, action_name: str) -> ShieldedJointAction:
    term = env.action_manager.get_term(action_name)
    if not isinstance(term, ShieldedJointAction):
        raise TypeError(
            f"Expected action term {action_name!r} to be a shielded joint term, got "
            f"{type(term).__name__}"
        )
    return term


def joint_limit_excess(env: ManagerBasedRlEnv, action_name: str = "joint_acc") -> torch.Tensor:
    """Metrics term (``per_substep=True``): the limit excess per env after each substep.

    Reads ``qpos``/``qvel``/``qacc`` of the joints of action term ``action_name`` and
    records the excess in the term's monitor (``violations`` per env, ``step_excess``)
    and in ``env.extras["log"]`` (``Shield/violation_rate``: share of envs with an
    excess this step; ``Shield/excess_max``). Returns (num_envs,), >= 0.
    """
    return _term(env, action_name).monitor_substep()


def joint_limit_cost(env: ManagerBasedRlEnv, action_name: str = "joint_acc") -> torch.Tensor:
    """Reward/cost term: the largest limit excess of the last policy step, per env.

    Use with a negative weight as a penalty, or read as the constraint cost of a
    constrained-RL algorithm. Needs `joint_limit_excess` as a per-substep metric.
    """
    return _term(env, action_name).step_excess.clone()
