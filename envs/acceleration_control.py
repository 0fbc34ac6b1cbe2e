"""Joint-acceleration actions for torque-driven Gymnasium MuJoCo envs, by inverse dynamics.

`AccelerationControl` turns a MuJoCo env whose actuators apply joint forces
(Gymnasium's Reacher-v5, Pusher-v5, a user's own arm) into an env with this project's
contract: the action is a normalised joint acceleration, and ``joint_limits``, ``dt``
and ``joint_state()`` tell a [`JointLimitShield`][safe_joint_env.wrappers.shield.JointLimitShield] what it needs.
`calibrate_w_max` measures the disturbance budget the robust shield then needs;
`calibrate` returns the whole measurement (budget, errors, torque feasibility).

The acceleration interface is only as good as the actuators: an acceleration limit is
real only where the actuators can produce it (Del Prete, RA-L 2018, Sec. on
torque-controlled robots: joint accelerations are bounded only indirectly, through
torque limits and the state-dependent dynamics). Every step therefore reports whether
the computed force hit an actuator limit (``torque_saturated``) and how far the realised
acceleration was from the command (``acc_error_max``).
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from numpy.typing import ArrayLike, NDArray
from safe_joint_env.envs.reach import ModelError, torque_mode_w_max
from safe_joint_env.envs.torque import TorqueCertificate, certified_limits

from safe_joint_env.bounds import AccelerationBounds, max_disturbance
from safe_joint_env.limits import JointLimits
from safe_joint_env.wrappers._action_map import check_real
from safe_joint_env.wrappers._contract import action_wrapper_between, stack
from safe_joint_env.wrappers._mujoco import hinge_slide_kinds, joint_name

__all__ = ["AccelerationControl", "Calibration", "ControlMode", "calibrate", "calibrate_w_max"]

ControlMode = Literal["substep", "hold"]
CONTROL_MODES: tuple[str, ...] = ("substep", "hold")

_HINGE_SLIDE = hinge_slide_kinds()
#: Integrators whose position update is not exact for a constant acceleration (Euler
#: family: ``q+ = q + h dq+``); RK4 integrates a constant acceleration exactly.
_RK4 = int(mujoco.mjtIntegrator.mjINT_RK4)


@dataclasses.dataclass(frozen=True)
class _Actuation:
    """The selected joints, their actuators and the static force limits, shape (n,) each."""

    names: tuple[str, ...]
    jnt: NDArray[np.intp]
    qadr: NDArray[np.intp]
    dadr: NDArray[np.intp]
    act: NDArray[np.intp]
    gear: NDArray[np.float64]
    gain: NDArray[np.float64]
    bias: NDArray[np.float64]  # (n, 3): b0 + b1 * length + b2 * velocity
    ctrl_lo: NDArray[np.float64]
    ctrl_hi: NDArray[np.float64]
    force_lo: NDArray[np.float64]  # actuator force (forcerange), -inf if unlimited
    force_hi: NDArray[np.float64]
    jfrc_lo: NDArray[np.float64]  # joint actuator force (actfrcrange), -inf if unlimited
    jfrc_hi: NDArray[np.float64]
    actgravcomp: NDArray[np.float64]  # 1.0 where the joint has actuatorgravcomp, else 0.0


def _actuator_problem(m: mujoco.MjModel, a: int) -> str | None:
    """Why actuator ``a`` is not a joint-force actuator this wrapper can invert, or None."""
    if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
        return f"its transmission is {mujoco.mjtTrn(int(m.actuator_trntype[a])).name}, not a joint"
    j = int(m.actuator_trnid[a, 0])
    if int(m.jnt_type[j]) not in _HINGE_SLIDE:
        return f"it drives a {mujoco.mjtJoint(int(m.jnt_type[j])).name} joint (hinge/slide only)"
    if int(m.actuator_dyntype[a]) != int(mujoco.mjtDyn.mjDYN_NONE):
        return (
            f"it has activation dynamics ({mujoco.mjtDyn(int(m.actuator_dyntype[a])).name}): "
            "its force is not a function of the current control"
        )
    if int(m.actuator_gaintype[a]) != int(mujoco.mjtGain.mjGAIN_FIXED):
        return f"its gain type is {mujoco.mjtGain(int(m.actuator_gaintype[a])).name}, not FIXED"
    if int(m.actuator_biastype[a]) not in (
        int(mujoco.mjtBias.mjBIAS_NONE),
        int(mujoco.mjtBias.mjBIAS_AFFINE),
    ):
        return f"its bias type is {mujoco.mjtBias(int(m.actuator_biastype[a])).name}"
    if m.actuator_gainprm[a, 0] == 0 or m.actuator_gear[a, 0] == 0:
        return "its gain or gear is 0 (the control has no effect)"
    return None


def _refuse_action_wrappers(env: gym.Env) -> None:
    """Action wrappers below AccelerationControl would transform its actuator controls.

    Raises:
        TypeError: a ``gym.ActionWrapper`` between ``env`` and its MuJoCo env (named).
    """
    e = action_wrapper_between(stack(env), wrapper_type=gym.ActionWrapper)
    if e is not None:
        raise TypeError(
            f"AccelerationControl: {type(e).__name__} sits between AccelerationControl and "
            "the MuJoCo env and would transform the actuator controls computed by inverse "
            f"dynamics (the realised acceleration would not be the command). Put "
            f"{type(e).__name__} outside AccelerationControl, or leave it out"
        )


def _actuator_name(m: mujoco.MjModel, a: int) -> str:
    return m.actuator(a).name or f"#{a}"


def _resolve_actuation(m: mujoco.MjModel, joints: Sequence[str] | None) -> _Actuation:
    """Map joints (by name) to the force actuators that drive them.

    Raises:
        ValueError: unknown joint name, a joint without (or with several) actuators, a
            non-force actuator (named, with the reason).
        TypeError: ``joints`` is a string or holds a non-string.
    """
    by_joint: dict[int, list[int]] = {}
    for a in range(m.nu):
        if int(m.actuator_trntype[a]) in (
            int(mujoco.mjtTrn.mjTRN_JOINT),
            int(mujoco.mjtTrn.mjTRN_JOINTINPARENT),
        ):
            by_joint.setdefault(int(m.actuator_trnid[a, 0]), []).append(a)
    if joints is None:
        problems = [(a, _actuator_problem(m, a)) for a in range(m.nu)]
        bad = [(a, p) for a, p in problems if p is not None]
        if bad:
            a, p = bad[0]
            raise ValueError(
                f"AccelerationControl needs actuators that apply joint forces (motor/general "
                f"actuators on hinge/slide joints); actuator {_actuator_name(m, a)!r} cannot be "
                f"inverted: {p}. Select the force-driven joints with joints=[...]"
            )
        if m.nu == 0:
            raise ValueError("AccelerationControl: the MuJoCo model has no actuator")
        jnt = [int(m.actuator_trnid[a, 0]) for a in range(m.nu)]
        seen: list[int] = []
        for j in jnt:
            if j not in seen:
                seen.append(j)
        jnt = seen
    else:
        if isinstance(joints, str):
            raise TypeError(f"Expected joints to be a sequence of joint names, got {joints!r}")
        jnt = []
        names = [joint_name(m, j) for j in range(m.njnt)]
        for nm in joints:
            if not isinstance(nm, str):
                raise TypeError(f"Expected joints to hold joint names (str), got {nm!r}")
            if nm not in names:
                raise ValueError(f"No joint named {nm!r} in the model; its joints are {names}")
            j = names.index(nm)
            if j in jnt:
                raise ValueError(f"Joint {nm!r} is listed twice in joints")
            jnt.append(j)
        if not jnt:
            raise ValueError("Expected at least one joint in joints")
    acts = []
    for j in jnt:
        found = by_joint.get(j, [])
        if len(found) != 1:
            what = "no actuator drives it" if not found else f"{len(found)} actuators drive it"
            raise ValueError(
                f"Expected one force actuator on joint {joint_name(m, j)!r}, but {what}"
            )
        a = found[0]
        problem = _actuator_problem(m, a)
        if problem is not None:
            raise ValueError(
                f"Actuator {_actuator_name(m, a)!r} on joint {joint_name(m, j)!r} cannot be "
                f"inverted by AccelerationControl: {problem}"
            )
        acts.append(a)
    jnt_a = np.array(jnt, dtype=np.intp)
    act_a = np.array(acts, dtype=np.intp)
    ctrl_lim = m.actuator_ctrllimited[act_a].astype(bool)
    frc_lim = m.actuator_forcelimited[act_a].astype(bool)
    jfrc_lim = m.jnt_actfrclimited[jnt_a].astype(bool)
    bias = np.zeros((len(acts), 3))
    affine = m.actuator_biastype[act_a] == int(mujoco.mjtBias.mjBIAS_AFFINE)
    bias[affine] = m.actuator_biasprm[act_a[affine], :3]
    inf = np.inf
    return _Actuation(
        names=tuple(joint_name(m, j) for j in jnt),
        jnt=jnt_a,
        qadr=m.jnt_qposadr[jnt_a].astype(np.intp),
        dadr=m.jnt_dofadr[jnt_a].astype(np.intp),
        act=act_a,
        gear=m.actuator_gear[act_a, 0].copy(),
        gain=m.actuator_gainprm[act_a, 0].copy(),
        bias=bias,
        ctrl_lo=np.where(ctrl_lim, m.actuator_ctrlrange[act_a, 0], -inf),
        ctrl_hi=np.where(ctrl_lim, m.actuator_ctrlrange[act_a, 1], inf),
        force_lo=np.where(frc_lim, m.actuator_forcerange[act_a, 0], -inf),
        force_hi=np.where(frc_lim, m.actuator_forcerange[act_a, 1], inf),
        jfrc_lo=np.where(jfrc_lim, m.jnt_actfrcrange[jnt_a, 0], -inf),
        jfrc_hi=np.where(jfrc_lim, m.jnt_actfrcrange[jnt_a, 1], inf),
        actgravcomp=m.jnt_actgravcomp[jnt_a].astype(np.float64),
    )


def _force_range(
    ac: _Actuation,
    q: NDArray[np.float64],
    dq: NDArray[np.float64],
    gravcomp: NDArray[np.float64] | float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Joint-force interval the actuators can produce at ``(q, dq)``, and their bias force.

    Actuator force ``f = gain * ctrl + b0 + b1 * gear * q + b2 * gear * dq`` (MuJoCo's
    joint transmission: length ``gear * q``), clamped to ``forcerange``; joint force
    ``gear * f``, clamped to the joint's ``actfrcrange``. ``gravcomp``: the gravity
    compensation MuJoCo adds to the joint's actuator force (joints with
    ``actuatorgravcomp``), which the ``actfrcrange`` clamp includes. Returns
    ``(lo, hi, bias)``, ``lo``/``hi`` being the range of ``gear * f``.
    """
    g = ac.gear
    bias = ac.bias[:, 0] + ac.bias[:, 1] * g * q + ac.bias[:, 2] * g * dq
    with np.errstate(invalid="ignore"):
        f1 = ac.gain * ac.ctrl_lo + bias
        f2 = ac.gain * ac.ctrl_hi + bias
    f_lo = np.maximum(np.minimum(f1, f2), ac.force_lo)
    f_hi = np.minimum(np.maximum(f1, f2), ac.force_hi)
    t1, t2 = g * f_lo, g * f_hi
    lo = np.maximum(np.minimum(t1, t2), ac.jfrc_lo - gravcomp)
    hi = np.minimum(np.maximum(t1, t2), ac.jfrc_hi - gravcomp)
    return lo, hi, bias


class AccelerationControl(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Command joint accelerations of a torque-driven MuJoCo env (inverse dynamics).

    The action is the joint acceleration divided by ``ddq_max``:
    ``Box(-1, 1, (n,), float32)`` (a value past +-1 commands more than ``ddq_max``; it is
    not clipped, the shield is the place for limits). Each step the commanded
    acceleration ``a = action * ddq_max`` (rad/s^2) becomes actuator controls:
    ``mj_inverse`` on the controller's copy of the model (optionally perturbed by
    ``model_error``) gives the joint forces that realise ``a`` at the current state
    (the other degrees of freedom keep the acceleration of the last forward pass, and
    constraint forces are those of MuJoCo's invertible soft-constraint model), minus
    ``qfrc_applied`` and, on joints with ``actuatorgravcomp``, minus the gravity
    compensation MuJoCo adds to the actuator force; the force is clipped to what the actuator can produce (``gear``,
    ``gain``, affine ``bias``, ``ctrlrange``, ``forcerange``, the joint's
    ``actfrcrange``) and converted to ``ctrl``. Actuators of unselected joints get the
    control 0 (clipped into their ``ctrlrange``). The wrapped env then steps with that
    control, so reward, observation and termination are the env's own (a control cost
    is computed on the control of the step's first substep).

    Substeps (``control``): the env integrates ``frame_skip`` physics substeps per step.
    ``"substep"`` (default) recomputes the inverse dynamics before every substep, like a
    torque loop running at the physics rate, so the realised acceleration follows the
    command while the state moves; ``"hold"`` computes the control once per step and
    holds it, as the env itself does with its actions: the realised acceleration then
    drifts with ``M(q)`` and the velocity-dependent forces within the step
    (``benchmarks/own_robot.py`` measures both). Per-substep control and measurement
    hook the env's ``_step_mujoco_simulation`` (Gymnasium's ``MujocoEnv``; it runs
    exactly the same ``mj_step`` calls). An env that steps MuJoCo another way is
    measured at the step's end points only (a warning says so).

    Contract for the shield (same as this project's envs): ``joint_limits``
    ([`JointLimits`][safe_joint_env.limits.JointLimits]: position limits from the model's joint
    ranges, unlimited joints infinite; ``dq_max``, ``ddq_max`` from the arguments),
    ``dt`` (the env's control period, s) and `joint_state`.

    ``info`` keys added on every step (arrays of shape (n,), per selected joint, measured
    at every physics substep):
        ``joint_q_min``/``joint_q_max``: smallest/largest position (rad);
        ``joint_dq_abs_max``: largest |velocity| (rad/s); ``acc_command``: the commanded
        acceleration (rad/s^2); ``acc_error_max``: largest |realised - commanded|
        acceleration (rad/s^2; realised = velocity increment of a substep over its
        length); ``acc_realised_abs_max``: largest |realised acceleration| (rad/s^2);
        ``torque_saturated`` (bool): the force needed for the command was outside the
        actuator's range on some substep, so the command could not be realised.

    Args:
        env: A Gymnasium ``MujocoEnv`` (possibly wrapped) with a Box action space of one
            entry per actuator.
        dq_max: Velocity limits, rad/s (scalar or (n,)).
        ddq_max: Acceleration limits, rad/s^2 (scalar or (n,)): the action scale.
        joints: Joint names, in action order; default: every joint driven by an actuator
            (all actuators must then be force actuators).
        model_error: Errors of the controller's model (`ModelError` or its
            fields as a mapping); None: the controller uses an exact copy.
        control: ``"substep"`` or ``"hold"`` (see above).
        tau_max: Joint torque limits, N m (scalar or (n,)): ``joint_limits.ddq_max``
            becomes the largest multiple (at most 1) of ``ddq_max`` that
            [`certify_ddq_max`][safe_joint_env.envs.torque.certify_ddq_max] proves the
            torques can realise at every state of the joint box (the model's degrees of
            freedom must be exactly the selected joints), and is the action scale.
            ``torque_certificate`` keeps the certificate.
        w_max: Disturbance bound the certificate covers, rad/s^2 (the shield's ``w_max``).

    The controls applied are the ones computed here, even if the env's ``step``
    transforms its action before stepping MuJoCo (a warning says so once); a
    ``gym.ActionWrapper`` between this wrapper and the MuJoCo env is refused. A deep copy
    or pickle carries the simulator state and the substep hook over (Gymnasium's MuJoCo
    envs are rebuilt from their constructor arguments when copied).

    Raises:
        TypeError: not a MuJoCo env, not a Box action space, bad ``joints``/``model_error``,
            a ``gym.ActionWrapper`` below this wrapper.
        ValueError: unknown joint, joint without one force actuator, an actuator that
            does not apply joint forces (named, with the reason), bad limits.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        dq_max: ArrayLike,
        ddq_max: ArrayLike,
        joints: Sequence[str] | None = None,
        model_error: ModelError | Mapping[str, float] | None = None,
        control: ControlMode = "substep",
        tau_max: ArrayLike | None = None,
        w_max: ArrayLike = 0.0,
    ) -> None:
        if not isinstance(env.action_space, spaces.Box):
            raise TypeError(
                "AccelerationControl needs a Box action space (one control per actuator), "
                f"got {type(env.action_space).__name__}"
            )
        base = env.unwrapped
        if not isinstance(base, MujocoEnv):
            raise TypeError(
                "AccelerationControl wraps a Gymnasium MuJoCo env (a MujocoEnv subclass), got "
                f"{type(base).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self,
            dq_max=dq_max,
            ddq_max=ddq_max,
            joints=joints,
            model_error=model_error,
            control=control,
            tau_max=tau_max,
            w_max=w_max,
        )
        gym.Wrapper.__init__(self, env)
        _refuse_action_wrappers(env)
        if control not in CONTROL_MODES:
            raise ValueError(f"Expected control to be one of {CONTROL_MODES}, got {control!r}")
        if isinstance(model_error, Mapping):
            model_error = ModelError(**model_error)
        if model_error is not None and not isinstance(model_error, ModelError):
            raise TypeError(
                f"Expected model_error to be a ModelError or a mapping, got {model_error!r}"
            )
        m: mujoco.MjModel = base.model
        if env.action_space.shape != (m.nu,):
            raise ValueError(
                f"Expected the env's action space to have shape ({m.nu},) (one control per "
                f"actuator), got {env.action_space.shape}"
            )
        self._ac = ac = _resolve_actuation(m, joints)
        n = len(ac.names)
        rng = m.jnt_range[ac.jnt]
        limited = m.jnt_limited[ac.jnt].astype(bool)
        self.joint_limits: JointLimits = JointLimits(
            np.where(limited, rng[:, 0], -np.inf),
            np.where(limited, rng[:, 1], np.inf),
            dq_max,
            ddq_max,
            names=ac.names,
        )
        #: The torque certificate of ``joint_limits.ddq_max`` (``tau_max`` given), else None.
        self.torque_certificate: TorqueCertificate | None = None
        if tau_max is not None:
            self.joint_limits, self.torque_certificate = certified_limits(
                m, self.joint_limits, tau_max, w_max=w_max
            )
        self.joint_names: tuple[str, ...] = ac.names
        self.dt: float = float(base.dt)
        self.control: ControlMode = control
        self.model_error = model_error
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self._base = base
        self._ddq = np.array(self.joint_limits.ddq_max)
        # The controller's model: a copy taken now (later changes to the env's model,
        # e.g. domain randomisation, are unknown to the controller, as on a real robot).
        cm = copy.deepcopy(m)
        if model_error is not None:
            cm.body_mass[:] *= model_error.mass_scale
            cm.body_inertia[:] *= model_error.inertia_scale
        if int(m.opt.integrator) != _RK4:
            # Inverse dynamics of the discrete-time integrator (Euler's implicit damping).
            cm.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_INVDISCRETE)
        self._cm = cm
        self._cd = mujoco.MjData(cm)
        neutral = np.zeros(m.nu)
        lim = m.actuator_ctrllimited.astype(bool)
        neutral[lim] = np.clip(0.0, m.actuator_ctrlrange[lim, 0], m.actuator_ctrlrange[lim, 1])
        self._ctrl = neutral
        self._neutral = neutral.copy()
        self._acc = np.zeros(n)
        self._acc_full = np.zeros(m.nv)
        # Per-step extremes, updated per substep.
        self._lo, self._hi, self._vmax = np.zeros(n), np.zeros(n), np.zeros(n)
        self._err, self._rmax, self._vprev = np.zeros(n), np.zeros(n), np.zeros(n)
        self._sat = np.zeros(n, dtype=bool)
        self._in_step = False
        self._substeps = 0
        self._warned_endpoints = False
        self._warned_ctrl = False
        self._hooked = False
        if type(base)._step_mujoco_simulation is MujocoEnv._step_mujoco_simulation:
            if "_step_mujoco_simulation" in vars(base):
                raise ValueError(
                    "This env is already wrapped by an AccelerationControl (one per env)"
                )
            base._step_mujoco_simulation = self._simulate  # type: ignore[method-assign]
            self._hooked = True
        else:
            warnings.warn(
                f"{type(base).__name__} overrides _step_mujoco_simulation: AccelerationControl "
                "holds the control over the step and measures its end points only",
                stacklevel=2,
            )

    # ------------------------------------------------------------- copy/pickle
    #: MjData fields carried through a copy (Gymnasium's MuJoCo envs are EzPickle: a
    #: deep copy or unpickling rebuilds them from their constructor arguments, at the
    #: model's initial state and without this wrapper's substep hook).
    _SIM_FIELDS: tuple[str, ...] = (
        "qpos", "qvel", "act", "ctrl", "qacc_warmstart", "qfrc_applied", "xfrc_applied",
        "mocap_pos", "mocap_quat", "userdata",
    )  # fmt: skip

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        d = self._base.data
        sim = {k: np.array(getattr(d, k)) for k in self._SIM_FIELDS}
        sim["time"] = float(d.time)
        sim["qacc"] = np.array(d.qacc)
        state["_sim_snapshot"] = sim
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        sim = state.pop("_sim_snapshot", None)
        self.__dict__.update(state)
        base = self._base
        if sim is not None:
            d = base.data
            for k in self._SIM_FIELDS:
                getattr(d, k)[...] = sim[k]
            d.time = sim["time"]
            mujoco.mj_forward(base.model, d)
            d.qacc[:] = sim["qacc"]  # the last step's, which the controller reads
        if self._hooked:
            hook = vars(base).get("_step_mujoco_simulation")
            if getattr(hook, "__self__", None) is not self:
                base._step_mujoco_simulation = self._simulate  # type: ignore[method-assign]

    # ---------------------------------------------------------------- contract
    @property
    def n_joints(self) -> int:
        """Number of controlled joints."""
        return self.joint_limits.n

    def joint_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Copies of the controlled joints' ``(q, dq)``, rad and rad/s, shape (n,)."""
        d = self._base.data
        return d.qpos[self._ac.qadr].copy(), d.qvel[self._ac.dadr].copy()

    # -------------------------------------------------------------- inverse dyn
    def _controls(self, acc: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Write into ``data.ctrl`` the controls realising ``acc`` at the current state.

        Returns the per-joint saturation flags (force outside the actuator's range).
        """
        d = self._base.data
        cm, cd, ac = self._cm, self._cd, self._ac
        cd.qpos[:] = d.qpos
        cd.qvel[:] = d.qvel
        if cm.na:
            cd.act[:] = d.act
        cd.qacc[:] = d.qacc
        cd.qacc[ac.dadr] = acc
        mujoco.mj_inverse(cm, cd)
        # Joints with actuatorgravcomp: MuJoCo adds the gravity compensation to the
        # actuator force (not to qfrc_passive, which mj_inverse subtracts), so the
        # actuator itself must produce only the rest.
        gc = cd.qfrc_gravcomp[ac.dadr] * ac.actgravcomp
        tau = cd.qfrc_inverse[ac.dadr] - d.qfrc_applied[ac.dadr] - gc
        lo, hi, bias = _force_range(ac, d.qpos[ac.qadr], d.qvel[ac.dadr], gc)
        tol = 1e-9 * (1.0 + np.abs(tau))
        sat = (tau < lo - tol) | (tau > hi + tol)
        tau_c = np.minimum(np.maximum(tau, lo), hi)
        ctrl = (tau_c / ac.gear - bias) / ac.gain
        ctrl = np.minimum(np.maximum(ctrl, ac.ctrl_lo), ac.ctrl_hi)
        d.ctrl[ac.act] = ctrl
        self._ctrl[ac.act] = ctrl
        return sat

    def _track(self, h: float) -> None:
        d = self._base.data
        q, v = d.qpos[self._ac.qadr], d.qvel[self._ac.dadr]
        realised = (v - self._vprev) / h
        np.minimum(self._lo, q, out=self._lo)
        np.maximum(self._hi, q, out=self._hi)
        np.maximum(self._vmax, np.abs(v), out=self._vmax)
        np.maximum(self._err, np.abs(realised - self._acc), out=self._err)
        np.maximum(self._rmax, np.abs(realised), out=self._rmax)
        self._vprev[:] = v

    def _simulate(self, ctrl: ArrayLike, n_frames: int) -> None:
        """Replacement of ``MujocoEnv._step_mujoco_simulation`` (same ``mj_step`` calls).

        One substep at a time, with per-substep control and measurement.
        """
        base = self._base
        m, d = base.model, base.data
        if not self._in_step:  # stepped outside this wrapper: behave like the original
            MujocoEnv._step_mujoco_simulation(base, ctrl, n_frames)
            return
        # The controller's own control, not what reached the env: a wrapper or the env's
        # step may have transformed it on the way (scaling, clipping to another range).
        if not self._warned_ctrl and not np.allclose(
            np.asarray(ctrl, dtype=np.float64), self._ctrl, rtol=1e-6, atol=1e-9
        ):
            warnings.warn(
                f"{type(base).__name__} changed the controls AccelerationControl computed "
                "before stepping MuJoCo (the env's step transforms its action): "
                "AccelerationControl applies its own controls; the env's reward and "
                "observation may use the transformed ones",
                stacklevel=3,
            )
            self._warned_ctrl = True
        d.ctrl[:] = self._ctrl
        h = float(m.opt.timestep)
        for _ in range(int(n_frames)):
            if self._substeps and self.control == "substep":
                self._sat |= self._controls(self._acc)
            mujoco.mj_step(m, d)
            self._substeps += 1
            self._track(h)
        mujoco.mj_rnePostConstraint(m, d)

    # ----------------------------------------------------------------- gym API
    def step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Realise ``action * ddq_max`` (rad/s^2) for one control period (no clipping).

        Raises:
            ValueError: wrong shape or a non-finite action (names the joint).
        """
        a = np.asarray(check_real(action, "AccelerationControl"), dtype=np.float64)
        n = self.joint_limits.n
        if a.shape != (n,):
            raise ValueError(f"Expected action of shape ({n},), got {a.shape}")
        acc = a * self._ddq
        if not np.isfinite(acc).all():
            j = int(np.flatnonzero(~np.isfinite(acc))[0])
            raise ValueError(
                f"Expected a finite action, got {a[j]} for {self.joint_limits.label(j)}"
            )
        q0, dq0 = self.joint_state()
        self._acc[:] = acc
        self._lo[:] = q0
        self._hi[:] = q0
        np.abs(dq0, out=self._vmax)
        self._err[:] = 0.0
        self._rmax[:] = 0.0
        self._vprev[:] = dq0
        self._ctrl[:] = self._neutral
        self._sat[:] = self._controls(acc)
        ctrl = self._ctrl.copy()  # float64: the control is not rounded to the space's dtype
        self._substeps = 0
        self._in_step = True
        try:
            obs, reward, terminated, truncated, info = self.env.step(ctrl)
        finally:
            self._in_step = False
        if self._substeps == 0:
            # The env stepped MuJoCo without the hook: measure the end points only.
            if not self._warned_endpoints:
                warnings.warn(
                    f"{type(self._base).__name__} did not step through "
                    "_step_mujoco_simulation: AccelerationControl measured the step's end "
                    "points only (extremes between them are not seen)",
                    stacklevel=2,
                )
                self._warned_endpoints = True
            self._track(self.dt)
        info = dict(info)
        info.update(
            joint_q_min=self._lo.copy(),
            joint_q_max=self._hi.copy(),
            joint_dq_abs_max=self._vmax.copy(),
            acc_command=acc,
            acc_error_max=self._err.copy(),
            acc_realised_abs_max=self._rmax.copy(),
            torque_saturated=self._sat.copy(),
        )
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Close the env and remove the substep hook."""
        if self._hooked and vars(self._base).get("_step_mujoco_simulation") == self._simulate:
            del self._base._step_mujoco_simulation
            self._hooked = False
        super().close()

    # --------------------------------------------------------------- analysis
    def force_demand(
        self, q: ArrayLike | None = None, dq: ArrayLike | None = None
    ) -> dict[str, NDArray[np.float64]]:
        """Joint forces needed for any acceleration in ``[-ddq_max, ddq_max]`` at a state.

        With the env's true model at ``(q, dq)`` (default: the current state; other
        degrees of freedom at their current values): ``tau = M a + bias - passive``, whose
        extremes over the box are ``c +- sum_i |M_ji| ddq_max_i`` (``c = bias - passive``,
        contact and limit forces ignored). Returns ``need_lo``, ``need_hi`` (N m or N) and
        the actuators' range ``avail_lo``, ``avail_hi`` at that state, each shape (n,).
        """
        base = self._base
        m, ac = base.model, self._ac
        scratch = getattr(self, "_scratch", None)
        if scratch is None:
            scratch = self._scratch = mujoco.MjData(m)
            self._dense_m = np.zeros((m.nv, m.nv))
        scratch.qpos[:] = base.data.qpos
        scratch.qvel[:] = base.data.qvel
        if q is not None:
            scratch.qpos[ac.qadr] = np.asarray(q, dtype=np.float64)
        if dq is not None:
            scratch.qvel[ac.dadr] = np.asarray(dq, dtype=np.float64)
        mujoco.mj_fwdPosition(m, scratch)
        mujoco.mj_fwdVelocity(m, scratch)
        mujoco.mj_fullM(m, scratch, self._dense_m)
        mm = self._dense_m[np.ix_(ac.dadr, ac.dadr)]
        gc = scratch.qfrc_gravcomp[ac.dadr] * ac.actgravcomp  # added to the actuator force
        c = scratch.qfrc_bias[ac.dadr] - scratch.qfrc_passive[ac.dadr] - gc
        span = np.abs(mm) @ self._ddq
        lo, hi, _ = _force_range(ac, scratch.qpos[ac.qadr], scratch.qvel[ac.dadr], gc)
        return {"need_lo": c - span, "need_hi": c + span, "avail_lo": lo, "avail_hi": hi}


# ------------------------------------------------------------------ calibration
@dataclasses.dataclass(frozen=True)
class Calibration:
    """What `calibrate` measured (all arrays per joint, shape (n,)).

    Attributes:
        w_max: The disturbance budget, rad/s^2: ``margin * acc_error_max +
            integration_term`` ([`torque_mode_w_max`][safe_joint_env.envs.reach.torque_mode_w_max]).
        acc_error_max: Worst |realised - commanded| acceleration over the calibration
            (every substep, saturated steps included), rad/s^2.
        acc_error_max_unsaturated: The same over steps without torque saturation.
        integration_term: ``(h / dt) * ddq_max`` for Euler-type integrators (their
            position update ``q+ = q + h dq+`` adds ``dt h a / 2`` per step), 0 for RK4
            (exact for a constant acceleration), rad/s^2.
        max_admissible: [`max_disturbance`][safe_joint_env.bounds.max_disturbance] for these limits and dt.
        admissible: ``w_max <= max_admissible`` on every joint (the robust shield can be
            built with this budget).
        saturated_steps: Steps with ``torque_saturated`` per joint; ``steps``: all steps.
        force_needed: Largest |joint force| needed for any acceleration in
            ``[-ddq_max, ddq_max]`` over the visited states (N m or N).
        force_available: Smallest actuator range ``min(hi, -lo)`` over those states.
        ddq_achievable_fraction: Fraction of visited states where every acceleration
            in the box was achievable, per joint.
        ddq_scale_achievable: Largest factor ``s`` such that ``s * ddq_max`` (all joints
            together) was achievable at every visited state, per joint (1 = fine).
        ddq_max_achievable: ``ddq_scale_achievable >= 1`` per joint.
        rounds: ``(label, steps)`` of each calibration round.
    """

    w_max: NDArray[np.float64]
    acc_error_max: NDArray[np.float64]
    acc_error_max_unsaturated: NDArray[np.float64]
    integration_term: NDArray[np.float64]
    max_admissible: NDArray[np.float64]
    admissible: bool
    saturated_steps: NDArray[np.int64]
    steps: int
    force_needed: NDArray[np.float64]
    force_available: NDArray[np.float64]
    ddq_achievable_fraction: NDArray[np.float64]
    ddq_scale_achievable: NDArray[np.float64]
    ddq_max_achievable: NDArray[np.bool_]
    margin: float
    rounds: tuple[tuple[str, int], ...]


def _find_control(env: gym.Env) -> AccelerationControl:
    e: Any = env
    while True:
        if isinstance(e, AccelerationControl):
            return e
        if not isinstance(e, gym.Wrapper):
            raise TypeError(
                "calibrate_w_max needs an AccelerationControl env (or a wrapper of one), got "
                f"{type(env).__name__}"
            )
        e = e.env


def _run_round(
    ac_env: AccelerationControl,
    bounds: AccelerationBounds,
    agent: str,
    steps: int,
    rng: np.random.Generator,
    seed: int,
    acc: dict[str, Any],
) -> None:
    n = ac_env.n_joints
    ddq = ac_env.joint_limits.ddq_max
    done = True
    sign = np.ones(n)
    episode = 0
    for _ in range(steps):
        if done:
            ac_env.reset(seed=seed + episode)
            episode += 1
            sign = rng.choice([-1.0, 1.0], n)
        if agent == "random":
            a = rng.uniform(-1.0, 1.0, n)
        else:  # bang-bang: +-1 per joint, each flips with probability 0.1 per step
            sign = np.where(rng.random(n) < 0.1, -sign, sign)
            a = sign
        q, dq = ac_env.joint_state()
        dem = ac_env.force_demand()
        lo, hi = bounds(q, dq)
        a = np.clip(a * ddq, lo, hi) / ddq
        _, _, term, trunc, info = ac_env.step(a)
        done = bool(term or trunc)
        sat = info["torque_saturated"]
        acc["err"] = np.maximum(acc["err"], info["acc_error_max"])
        acc["err_unsat"] = np.maximum(acc["err_unsat"], np.where(sat, 0.0, info["acc_error_max"]))
        acc["sat"] += sat
        acc["steps"] += 1
        need = np.maximum(np.abs(dem["need_lo"]), np.abs(dem["need_hi"]))
        acc["need"] = np.maximum(acc["need"], need)
        acc["avail"] = np.minimum(acc["avail"], np.minimum(dem["avail_hi"], -dem["avail_lo"]))
        ok = (dem["need_hi"] <= dem["avail_hi"]) & (dem["need_lo"] >= dem["avail_lo"])
        acc["ok"] += ok
        c = 0.5 * (dem["need_hi"] + dem["need_lo"])
        span = 0.5 * (dem["need_hi"] - dem["need_lo"])
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.minimum(dem["avail_hi"] - c, c - dem["avail_lo"]) / span
        acc["scale"] = np.minimum(acc["scale"], np.where(span > 0, room, np.inf))


def _run_agents(
    ac_env: AccelerationControl,
    bounds: AccelerationBounds,
    counts: tuple[int, int],
    rng: np.random.Generator,
    seed: int,
    acc: dict[str, Any],
    rounds: list[tuple[str, int]],
    label: str,
) -> None:
    for i, (agent, k) in enumerate(zip(("random", "bang-bang"), counts, strict=True)):
        _run_round(ac_env, bounds, agent, k, rng, seed + 1000 * i, acc)
        rounds.append((f"{agent}, {label}", k))


def calibrate(
    env: gym.Env, *, steps: int = 4000, seed: int = 0, margin: float = 1.5
) -> Calibration:
    """Measure the disturbance budget of an `AccelerationControl` env (empirical).

    Runs a random agent (uniform actions) and a bang-bang agent (+-1 per joint, each
    flipping with probability 0.1 per step), a quarter of ``steps`` each, behind a
    provisional robust box (``w = max_disturbance / 2``) so that the states are those a
    shield visits; then, if that first budget is admissible, the same two agents behind
    the robust box of that budget (it lets the joints come closer to their limits). The budget is ``margin * (worst acceleration error) +
    integration term`` ([`torque_mode_w_max`][safe_joint_env.envs.reach.torque_mode_w_max]; the term is 0
    for RK4). At every step's start state it also computes the joint force needed for
    any acceleration in ``[-ddq_max, ddq_max]`` (`AccelerationControl.force_demand`)
    and warns when the actuators cannot produce it.

    The budget is empirical: it covers the errors seen in the states and with the
    agents of the calibration, nothing more (no bound on model errors is derived).
    Calibrate with the model error, agents and ``control`` mode you deploy with. The
    env is reset (seeds ``seed, seed + 1, ...``) and left in its last state.

    Args:
        env: An `AccelerationControl` (or a wrapper of one).
        steps: Total calibration steps (>= 4).
        seed: Seed of the agents and of the env resets.
        margin: Factor on the worst measured error (>= 1).

    Raises:
        TypeError: no AccelerationControl in ``env``.
        ValueError: ``steps < 4`` or ``margin < 1``.
    """
    ac_env = _find_control(env)
    if not isinstance(steps, (int, np.integer)) or steps < 4:
        raise ValueError(f"Expected steps to be an integer >= 4, got {steps!r}")
    if not (np.isfinite(margin) and margin >= 1.0):
        raise ValueError(f"Expected margin >= 1, got {margin}")
    lim, dt = ac_env.joint_limits, ac_env.dt
    n = lim.n
    m = ac_env.unwrapped.model  # type: ignore[attr-defined]
    h = 0.0 if int(m.opt.integrator) == _RK4 else float(m.opt.timestep)
    integration = torque_mode_w_max(np.zeros(n), h, dt, lim.ddq_max, margin)
    admissible_w = max_disturbance(lim, dt)
    rng = np.random.default_rng(seed)
    acc: dict[str, Any] = {
        "err": np.zeros(n),
        "err_unsat": np.zeros(n),
        "sat": np.zeros(n, dtype=np.int64),
        "steps": 0,
        "need": np.zeros(n),
        "avail": np.full(n, np.inf),
        "ok": np.zeros(n, dtype=np.int64),
        "scale": np.full(n, np.inf),
    }
    rounds: list[tuple[str, int]] = []
    quarter = steps // 4
    # Round 1 behind a provisional robust box (half the admissible budget: states a shield
    # visits, kept off the limits, where MuJoCo's own joint-limit constraints would add
    # errors no deployed robust shield meets); round 2 behind the box of round 1's budget.
    w0 = 0.5 * np.maximum(admissible_w, 0.0)
    _run_agents(ac_env, AccelerationBounds(lim, dt, w0), (quarter, steps // 2 - quarter), rng,
                seed, acc, rounds, "provisional box (w = max_disturbance / 2)")  # fmt: skip
    w1 = torque_mode_w_max(acc["err"], h, dt, lim.ddq_max, margin)
    if (w1 <= admissible_w).all():
        rest = steps - steps // 2
        _run_agents(ac_env, AccelerationBounds(lim, dt, w1), (rest // 2, rest - rest // 2), rng,
                    seed + 2000, acc, rounds, "box of the first budget")  # fmt: skip
    w = torque_mode_w_max(acc["err"], h, dt, lim.ddq_max, margin)
    scale = np.where(np.isfinite(acc["scale"]), acc["scale"], 1e9)
    cal = Calibration(
        w_max=w,
        acc_error_max=acc["err"],
        acc_error_max_unsaturated=acc["err_unsat"],
        integration_term=integration,
        max_admissible=admissible_w,
        admissible=bool((w <= admissible_w).all()),
        saturated_steps=acc["sat"],
        steps=int(acc["steps"]),
        force_needed=acc["need"],
        force_available=acc["avail"],
        ddq_achievable_fraction=acc["ok"] / max(acc["steps"], 1),
        ddq_scale_achievable=scale,
        ddq_max_achievable=scale >= 1.0,
        margin=float(margin),
        rounds=tuple(rounds),
    )
    names = lim.names or tuple(f"joint {j}" for j in range(n))
    bad = [j for j in range(n) if not cal.ddq_max_achievable[j]]
    if bad:
        detail = ", ".join(
            f"{names[j]!r} needs {cal.force_needed[j]:.3g} of {cal.force_available[j]:.3g} "
            f"(ddq_max achievable x{cal.ddq_scale_achievable[j]:.2f})"
            for j in bad
        )
        warnings.warn(
            f"ddq_max is not achievable by the actuators on {len(bad)} joint(s): {detail}; "
            "commands near +-ddq_max saturate (info['torque_saturated']) and the realised "
            "accelerations then fall short: lower ddq_max",
            stacklevel=2,
        )
    if not cal.admissible:
        j = int(np.argmax(w / admissible_w))
        warnings.warn(
            f"The calibrated budget w_max={w[j]:.4g} for {names[j]!r} exceeds "
            f"max_disturbance={admissible_w[j]:.4g}: the robust shield cannot guarantee the "
            "limits (reduce the model error, ddq_max, or the env's frame_skip)",
            stacklevel=2,
        )
    return cal


def calibrate_w_max(
    env: gym.Env, *, steps: int = 4000, seed: int = 0, margin: float = 1.5
) -> NDArray[np.float64]:
    """Per-joint disturbance budget (rad/s^2) for a robust shield on ``env`` (empirical).

    ``calibrate(env, steps=steps, seed=seed, margin=margin).w_max``: see `calibrate`
    for what is run and measured, the warnings (ddq_max not achievable by the actuators,
    budget above ``max_disturbance``) and the full result.

    Returns:
        Array of shape (n,), rad/s^2.
    """
    return calibrate(env, steps=steps, seed=seed, margin=margin).w_max
