"""How `ReachEnv` turns a commanded acceleration into the next state: one class per model.

Each strategy has ``step(model, data, acc) -> info`` (the continuous-time ``info`` keys of
one control period) and reads and writes only the actuated joints through a `Joints`
index. They hold configuration and scratch buffers, never the simulation itself, so a
deep-copied env keeps working.

- `KinematicStep`: the exact zero-order hold of the double integrator (Eq. 4).
- `EndStopStep`: the same with hard stops at the position limits and speed saturation.
- `TorqueStep`: inverse dynamics per physics substep, forces integrated by ``mj_step``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray
from safe_joint_env.envs import _substeps

from safe_joint_env import JointLimits, kinematics

__all__ = [
    "KINEMATIC_STATE_MAX",
    "EndStopStep",
    "Joints",
    "KinematicStep",
    "ModelError",
    "TorqueStep",
    "norm",
    "state_sane",
]

#: Largest |q| (rad) and |dq| (rad/s) of a sane kinematic state: MuJoCo's own bound for
#: an unstable simulation (mjMAXVAL), which torque mode reports as ``physics_unstable``.
KINEMATIC_STATE_MAX = 1e10
_BAD_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
)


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


class Joints:
    """Where the actuated joints live in ``qpos``/``qvel``.

    Attributes:
        qadr, dadr: Address arrays, shape (n,).
        slices: ``(qpos slice, qvel slice)`` when the joints are contiguous, else None.
        qi, vi: What per-step reads and writes index with: the slices (views) when
            contiguous, else the address arrays (copies on read).
    """

    def __init__(self, model: mujoco.MjModel, names: tuple[str, ...]) -> None:
        n = len(names)
        self.qadr = np.array([model.joint(j).qposadr[0] for j in names])
        self.dadr = np.array([model.joint(j).dofadr[0] for j in names])
        contiguous = (np.diff(self.qadr) == 1).all() and (np.diff(self.dadr) == 1).all()
        self.slices = (
            (slice(self.qadr[0], self.qadr[0] + n), slice(self.dadr[0], self.dadr[0] + n))
            if contiguous
            else None
        )
        self.qi, self.vi = self.slices if self.slices is not None else (self.qadr, self.dadr)


def norm(x: NDArray[np.float64]) -> float:
    """Euclidean norm of a 1-D array, quickly and without floating-point warnings.

    ``math.hypot`` of the values: inf if one is infinite, NaN if one is NaN (and none
    infinite), else finite; inf also for finite values whose norm exceeds DBL_MAX.
    """
    try:
        return math.hypot(*x.tolist())
    except OverflowError:
        return math.inf


def state_sane(*arrays: NDArray[np.float64]) -> bool:
    """True when every value is finite and at most ``KINEMATIC_STATE_MAX`` in magnitude."""
    if all(norm(x) <= KINEMATIC_STATE_MAX for x in arrays):  # NaN fails the test
        return True
    return all(bool((np.abs(x) <= KINEMATIC_STATE_MAX).all()) for x in arrays)


class KinematicStep:
    """Exact zero-order hold per control step (Eq. 4), written to qpos/qvel.

    MuJoCo computes the kinematics (``mj_kinematics``) for rendering and the end effector.
    """

    def __init__(self, joints: Joints, dt: float) -> None:
        self.joints = joints
        self.dt = float(dt)
        n = len(joints.qadr)
        self._buf = [np.empty(n) for _ in range(5)]

    def step(self, model: mujoco.MjModel, d: mujoco.MjData, acc: NDArray[np.float64]) -> dict:
        """One control period at the constant acceleration ``acc`` (rad/s^2, (n,))."""
        qi, vi = self.joints.qi, self.joints.vi
        q1, dq1, lo, hi, vmax = self._buf
        kinematics.zoh_into(d.qpos[qi], d.qvel[vi], acc, self.dt, q1, dq1, lo, hi, vmax)
        d.qpos[qi] = q1
        d.qvel[vi] = dq1
        d.time += self.dt
        mujoco.mj_kinematics(model, d)
        return {
            "joint_q_min": lo.copy(),
            "joint_q_max": hi.copy(),
            "joint_dq_abs_max": vmax.copy(),
            "acc_command": acc,
            "physics_unstable": not state_sane(q1, dq1),
        }


class EndStopStep:
    """Kinematic step with hard stops and speed saturation (``endstops=True``).

    A step that stays within the limits is the exact zero-order hold. Otherwise the
    joints are integrated over the physics substeps (trapezoidal position update,
    exact for constant acceleration): the velocity is clipped to ``[-dq_max,
    dq_max]``, and a joint past a stop is put back on it with its velocity into the
    stop removed. Hits and saturation beyond the monitor's 1e-9 are flagged.
    """

    def __init__(self, joints: Joints, dt: float, frame_skip: int, limits: JointLimits) -> None:
        self.joints = joints
        self.dt = float(dt)
        self.frame_skip = int(frame_skip)
        self.limits = limits

    def step(self, model: mujoco.MjModel, d: mujoco.MjData, acc: NDArray[np.float64]) -> dict:
        """One control period at ``acc`` (rad/s^2, (n,)) against the stops."""
        lim = self.limits
        qadr, dadr = self.joints.qadr, self.joints.dadr
        tol = 1e-9
        q, dq = d.qpos[qadr].copy(), d.qvel[dadr].copy()
        n = len(qadr)
        q1, dq1, lo, hi, vabs = (np.empty(n) for _ in range(5))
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
            h = model.opt.timestep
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
        d.qpos[qadr] = q1
        d.qvel[dadr] = dq1
        d.time += self.dt
        mujoco.mj_kinematics(model, d)
        return {
            "joint_q_min": lo,
            "joint_q_max": hi,
            "joint_dq_abs_max": vabs,
            "acc_command": acc,
            "physics_unstable": not state_sane(q1, dq1),
            "endstop_hit": hit,
            "endstop_impact_speed": impact,
            "velocity_saturated": sat,
        }


class TorqueStep:
    """Inverse dynamics per physics substep, integrated by MuJoCo (``dynamics="torque"``).

    At each substep the controller's model (the simulated one, or a copy perturbed by
    ``model_error``) turns the commanded acceleration into joint forces, applied to the
    true model and integrated by ``mj_step`` (Euler with ``mjDSBL_EULERDAMP``, contacts
    off). The substeps run in one compiled loop (``envs/_substeps.py``) where it can;
    `compiled` False runs the Python loop, the fallback for MuJoCo builds and platforms
    the compiled loop cannot call (tests/envs/test_envs.py checks the two agree).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        joints: Joints,
        dt: float,
        frame_skip: int,
        model_error: ModelError | None,
        tau_max: NDArray[np.float64] | None = None,
    ) -> None:
        self.joints = joints
        self.dt = float(dt)
        self.frame_skip = int(frame_skip)
        # Torque limits per dof (inf where none): the applied force is clipped to them.
        self._lim = np.full(model.nv, np.inf)
        if tau_max is not None:
            self._lim[joints.dadr] = tau_max
        self._demand = np.zeros(model.nv)
        self.compiled = _substeps.AVAILABLE and hasattr(model, "_address")
        self.ctrl_model: mujoco.MjModel | None = None
        self.ctrl_data: mujoco.MjData | None = None
        if model_error is not None:
            self.ctrl_model = copy.deepcopy(model)
            self.ctrl_model.body_mass[:] *= model_error.mass_scale
            self.ctrl_model.body_inertia[:] *= model_error.inertia_scale
            self.ctrl_data = mujoco.MjData(self.ctrl_model)
        self._tau = np.empty(model.nv)

    def step(self, m: mujoco.MjModel, d: mujoco.MjData, acc: NDArray[np.float64]) -> dict:
        """One control period of ``frame_skip`` substeps at the command ``acc`` (rad/s^2)."""
        qa, da = self.joints.qadr, self.joints.dadr
        q0 = d.qpos[qa].copy()
        dq0 = d.qvel[da].copy()
        acc_full = np.zeros(m.nv)
        acc_full[da] = acc
        # The step's extremes start from its initial state and are updated per substep.
        lo, hi, vmax = q0.copy(), q0.copy(), np.abs(dq0)
        err, vprev = np.zeros_like(q0), dq0.copy()
        inv_h = 1.0 / m.opt.timestep
        cm, cd = self.ctrl_model, self.ctrl_data
        warn = d.warning
        counts = [warn[w].number for w in _BAD_WARNINGS]
        t_end = d.time + self.frame_skip * m.opt.timestep
        lim, demand = self._lim, self._demand
        demand[:] = 0.0
        if not self.compiled:
            self._python_substeps(m, d, acc_full, lo, hi, vmax, err, vprev)
        elif cm is None:
            _substeps.exact_substeps(
                m._address, d._address, self.frame_skip, self._tau, acc_full, d.qfrc_bias,
                d.qfrc_passive, d.qfrc_applied, d.qpos, d.qvel, qa, da, inv_h, lo, hi, vmax, err, vprev,
                lim, demand,
            )  # fmt: skip
        else:
            if cd is None:  # set together with cm in __init__
                raise RuntimeError("TorqueStep: controller model without its MjData")
            _substeps.inverse_substeps(
                m._address, d._address, cm._address, cd._address, self.frame_skip, acc_full,
                d.qfrc_applied, d.qpos, d.qvel, cd.qpos, cd.qvel, cd.qacc, cd.qfrc_inverse, qa, da,
                inv_h, lo, hi, vmax, err, vprev, lim, demand,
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
            "torque_demand_abs_max": demand[da].copy(),
            "torque_saturated": demand[da] > lim[da],
        }

    def _clip(self, applied: NDArray[np.float64]) -> None:
        """Clip the forces to the torque limits in place, keeping the largest demand."""
        np.maximum(self._demand, np.abs(applied), out=self._demand)
        np.clip(applied, -self._lim, self._lim, out=applied)

    def _python_substeps(
        self, m: mujoco.MjModel, d: mujoco.MjData, acc_full: NDArray[np.float64], lo: NDArray,
        hi: NDArray, vmax: NDArray, err: NDArray, vprev: NDArray,
    ) -> None:  # fmt: skip
        """The substep loop of `step` in Python (the compiled loop's reference).

        Updates the extremes in place like ``envs._substeps``: position range, peak
        speed and the largest realised-minus-commanded acceleration (Euler: the velocity
        increment over the substep divided by its length).
        """
        tau = self._tau
        cm, cd = self.ctrl_model, self.ctrl_data
        qpos, qvel = d.qpos, d.qvel
        qa, da = self.joints.qadr, self.joints.dadr
        acc = acc_full[da]
        inv_h = 1.0 / m.opt.timestep
        bias, passive, applied = d.qfrc_bias, d.qfrc_passive, d.qfrc_applied
        step1, step2, mul_m, add, sub = (
            mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_mulM, np.add, np.subtract
        )  # fmt: skip
        for _ in range(self.frame_skip):
            if cm is None or cd is None:
                # Exact model: tau = M(q) a + bias - passive, from the state's own
                # position/velocity stage (mj_step1), then integrate (mj_step2).
                step1(m, d)
                mul_m(m, d, tau, acc_full)
                add(tau, bias, out=tau)
                sub(tau, passive, out=applied)
                self._clip(applied)
                step2(m, d)
            else:
                # The controller's (perturbed) model computes the forces.
                cd.qpos[:] = qpos
                cd.qvel[:] = qvel
                cd.qacc[:] = acc_full
                mujoco.mj_inverse(cm, cd)
                applied[:] = cd.qfrc_inverse
                self._clip(applied)
                mujoco.mj_step(m, d)
            q, v = qpos[qa], qvel[da]
            np.minimum(lo, q, out=lo)
            np.maximum(hi, q, out=hi)
            np.maximum(vmax, np.abs(v), out=vmax)
            np.maximum(err, np.abs((v - vprev) * inv_h - acc), out=err)
            vprev[:] = v


def make_step(
    dynamics: str,
    endstops: bool,
    model: mujoco.MjModel,
    joints: Joints,
    dt: float,
    frame_skip: int,
    limits: JointLimits,
    model_error: ModelError | None,
    tau_max: NDArray[np.float64] | None = None,
) -> Any:
    """The strategy for ``dynamics`` (``"kinematic"``/``"torque"``) and ``endstops``."""
    if dynamics == "torque":
        return TorqueStep(model, joints, dt, frame_skip, model_error, tau_max)
    if endstops:
        return EndStopStep(joints, dt, frame_skip, limits)
    return KinematicStep(joints, dt)
