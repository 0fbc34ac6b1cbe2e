"""Certified acceleration limits from torque limits (the paper's open problem).

The shield keeps every commanded acceleration inside ``[-ddq_max, ddq_max]``; on a
torque-controlled arm that is only a promise if the motors can produce it, and the
torque an acceleration needs depends on the state: ``tau = M(q) ddq + h(q, dq)``
(``h``: Coriolis, centrifugal and gravity forces, joint damping, stiffness and dry
friction). `certify_ddq_max` returns acceleration limits for which no state of the
joint box and no acceleration of the (disturbed) box ever needs more than
``tau_max``:

    for every q with q_min <= q <= q_max, every |dq| <= dq_max and every
    |ddq_j| <= ddq_max_j + w_max_j:   |M(q) ddq + h(q, dq)|_i <= tau_max_i.

Sound, not sampled: the recursive Newton-Euler algorithm (RNEA) runs in interval
arithmetic and in affine arithmetic (midpoint-radius and joint-angle symbols, every
float64 rounding covered) over sub-boxes of the position box, which a branch and bound
refines where the bound is worst; configuration-free geometric bounds (link offsets,
principal inertias, speed products) cap every entry, which is what makes seven joints
tractable. On each sub-box every mass-matrix entry ``|M_ij|`` and the zero-acceleration
torque ``|h_i|`` take the smallest of these bounds; the limits are
``ddq_max = s * ddq_ref`` with the largest ``s`` that every sub-box certifies:

    s = min over sub-boxes and joints i of
        (tau_max_i - |h_i| - sum_j |M_ij| w_max_j) / sum_j |M_ij| ddq_ref_j.

Dense sampling of the same quantity at exact states (`sampled_torque`) can only find
torques at or below the certified bound; the tests check that it does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env.errors import TorqueLimitError
from safe_joint_env.limits import JointLimits

__all__ = [
    "TorqueCertificate",
    "TorqueLimitError",
    "certified_limits",
    "certify_ddq_max",
    "reuse_certificate",
    "sampled_torque",
]

#: The ``speed_levels`` a shield with ``torque_box="state"`` certifies (fractions of dq_max).
STATE_SPEED_LEVELS: tuple[float, ...] = (0.25, 0.5, 0.75)

Method = Literal["interval", "sample"]
METHODS: tuple[str, ...] = ("interval", "sample")

#: Relative growth of every interval radius per operation: covers float64 rounding of
#: a dot product of up to 4 terms (gamma_4 = 4.4e-16) with a wide margin.
_REL = 4e-15
_TINY = 1e-300
#: Certified scales are taken one part in 1e12 below the computed ones: the callers'
#: products (scale x ddq_ref, then the torque bound) then stay below tau_max.
_SHRINK = 1.0 - 1e-12


class TorqueCertificate(NamedTuple):
    """Certified acceleration limits and what they leave (arrays of shape (n,)).

    Attributes:
        ddq_max: Certified acceleration limits, rad/s^2: ``scale * ddq_ref``.
        scale: The factor on ``ddq_ref`` (float; the certified minimum over the box).
        ddq_ref: The direction the limits were scaled along, rad/s^2.
        tau_max: The torque limits, N m (N for slide joints).
        torque_bound: Certified upper bound of ``|tau_i|`` over the box at ``ddq_max``
            (plus ``w_max``), N m; ``<= tau_max``.
        margin: ``tau_max - torque_bound``, N m (>= 0).
        gravity_bound: Certified bound of ``|h_i|`` (all forces at zero acceleration).
        w_max: Disturbance bound the limits cover, rad/s^2.
        q_min, q_max, dq_max: The joint box certified.
        boxes: Sub-boxes of the position box in the final cover.
        method: ``"interval"`` (sound) or ``"sample"`` (an estimate, not a certificate).
        certified: True for ``"interval"``.
        joints: Joint names.
        cover_lo, cover_hi: The cover's sub-boxes, (boxes, n) rad: they partition the
            position box (``method="sample"``: the whole box, one row).
        cover_speed: Speed fractions ``f`` (L,), ascending, the last 1.0.
        cover_scale: The scale each sub-box certifies on its own, (L, boxes): row k for
            every ``|dq| <= cover_speed[k] * dq_max`` (``>= scale``; `ddq_max_at` uses
            it; rows below 1 with ``speed_levels`` of `certify_ddq_max`).
    """

    ddq_max: NDArray[np.float64]
    scale: float
    ddq_ref: NDArray[np.float64]
    tau_max: NDArray[np.float64]
    torque_bound: NDArray[np.float64]
    margin: NDArray[np.float64]
    gravity_bound: NDArray[np.float64]
    w_max: NDArray[np.float64]
    q_min: NDArray[np.float64]
    q_max: NDArray[np.float64]
    dq_max: NDArray[np.float64]
    boxes: int
    method: str
    certified: bool
    joints: tuple[str, ...]
    cover_lo: NDArray[np.float64]
    cover_hi: NDArray[np.float64]
    cover_speed: NDArray[np.float64]
    cover_scale: NDArray[np.float64]

    def ddq_max_at(
        self, q: ArrayLike, dq: ArrayLike, dt: float, ddq_cap: ArrayLike
    ) -> NDArray[np.float64]:
        """Acceleration limits the torques realise over the next control step, rad/s^2.

        The positions a step of ``dt`` can reach from ``(q, dq)`` with accelerations up to
        ``ddq_cap + w_max`` lie in ``q - max(-dq, 0) dt - a dt^2 / 2 <= q' <= q + max(dq, 0)
        dt + a dt^2 / 2``; the limits are ``s * ddq_ref`` with ``s`` the smallest
        ``cover_scale`` of the sub-boxes that range meets, clipped into ``[ddq_max,
        ddq_cap]``, from the ``cover_scale`` row of the slowest ``cover_speed`` level
        above every speed the step can pass through (``|dq| + a dt``). A range that
        leaves the certified position box gets ``ddq_max``. Like ``ddq_max`` itself it
        presumes ``|dq'| <= dq_max`` during the step (the shield keeps it).

        Args:
            q: Joint positions, rad, shape (..., n).
            dq: Joint velocities, rad/s, same shape.
            dt: Control period, s (> 0).
            ddq_cap: The largest acceleration wanted, rad/s^2, scalar or (n,), ``>= 0``
                (e.g. the env's own ``ddq_max``).

        Returns:
            Limits of the state's shape, ``ddq_max <= limits <= max(ddq_cap, ddq_max)``.

        Raises:
            ValueError: a non-finite state, ``dt`` not finite and > 0, or a negative or
                non-finite ``ddq_cap`` (names the joint).
        """
        n = self.ddq_max.size
        qa = np.asarray(q, dtype=np.float64)
        va = np.asarray(dq, dtype=np.float64)
        if qa.shape != va.shape or qa.shape[-1:] != (n,):
            raise ValueError(
                f"Expected q and dq of one shape (..., {n}), got {qa.shape} and {va.shape}"
            )
        if not (np.isfinite(qa).all() and np.isfinite(va).all()):
            raise ValueError("Expected a finite state (q, dq)")
        if not (isinstance(dt, float | int) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"Expected dt to be finite and > 0, got {dt!r}")
        cap = _vec(ddq_cap, n, "ddq_cap", names=self.joints)
        if not (np.isfinite(cap) & (cap >= 0)).all():
            j = int(np.flatnonzero(~(np.isfinite(cap) & (cap >= 0)))[0])
            raise ValueError(
                f"Expected ddq_cap >= 0 and finite for joint {self.joints[j]!r}, got {cap[j]}"
            )
        return self._limits_at(qa, va, float(dt), cap)

    def _limits_at(self, qa: NDArray, va: NDArray, dt: float, cap: NDArray) -> NDArray:
        """`ddq_max_at` for validated float64 arguments (a shield's per-step call).

        A non-finite state gets finite limits (the constant ones where the range is not
        known): the box's own state check then reports it.
        """
        acc = np.maximum(cap, self.ddq_max) + self.w_max
        reach = 0.5 * acc * dt * dt
        lo = qa - np.maximum(-va, 0.0) * dt - reach
        hi = qa + np.maximum(va, 0.0) * dt + reach
        inside = ((lo >= self.q_min) & (hi <= self.q_max)).all(axis=-1)
        meets = ((self.cover_lo <= hi[..., None, :]) & (self.cover_hi >= lo[..., None, :])).all(
            axis=-1
        )
        # The slowest speed level that covers every velocity of the step.
        frac = ((np.abs(va) + acc * dt) / self.dq_max).max(axis=-1)
        level = np.minimum(np.searchsorted(self.cover_speed, frac), self.cover_speed.size - 1)
        s = np.where(meets, self.cover_scale[level], np.inf).min(axis=-1)
        s = np.where(inside, s, self.scale)
        out = np.minimum(np.maximum(s[..., None] * self.ddq_ref, self.ddq_max), cap)
        return np.maximum(out, self.ddq_max)


# ------------------------------------------------------------------ the model
class _Chain:
    """The rigid-body data RNEA needs, per body in tree order (world excluded).

    Every body has at most one hinge or slide joint; each joint is one of the model's
    degrees of freedom and every degree of freedom is a selected joint. Frames are the
    bodies' frames moved to their hinge's anchor (a point fixed in the parent too).
    """

    def __init__(self, m: mujoco.MjModel, joints: Sequence[str] | None) -> None:
        hinge, slide = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
        names = [m.joint(j).name for j in range(m.njnt)]
        if joints is None:
            joints = names
        joints = tuple(joints)
        if isinstance(joints, str) or not all(isinstance(j, str) for j in joints):
            raise TypeError(f"Expected joints to be a sequence of joint names, got {joints!r}")
        for j in joints:
            if j not in names:
                raise ValueError(f"No joint named {j!r} in the model; joints are {names}")
        for j in range(m.njnt):
            if int(m.jnt_type[j]) not in (hinge, slide):
                raise ValueError(
                    f"certify_ddq_max covers hinge and slide joints; joint {names[j]!r} is "
                    f"{mujoco.mjtJoint(int(m.jnt_type[j])).name}"
                )
        if m.nv != len(joints) or sorted(joints) != sorted(names):
            raise ValueError(
                f"certify_ddq_max needs every degree of freedom among the joints (the others' "
                f"accelerations are unknown): the model has {m.nv} ({names}), got {list(joints)}"
            )
        if np.any(m.body_gravcomp != 0.0):
            raise ValueError("certify_ddq_max does not cover body gravity compensation (gravcomp)")
        self.names = joints
        jid = [names.index(j) for j in joints]
        self.dof = np.array([int(m.jnt_dofadr[j]) for j in jid])  # action order -> dof
        nb = m.nbody - 1
        self.nb = nb
        self.parent = np.array([int(m.body_parentid[b + 1]) - 1 for b in range(nb)])
        self.kind = np.zeros(nb, dtype=int)  # 0 welded, 1 hinge, 2 slide
        self.dof_of = np.full(nb, -1)  # dof index of the body's joint
        self.axis = np.zeros((nb, 3))
        self.rot = np.zeros((nb, 3, 3))  # fixed rotation parent -> body (before the joint)
        self.off = np.zeros((nb, 3))  # frame origin relative to the parent frame, parent axes
        shift = np.zeros((nb, 3))  # frame origin in body coordinates (the hinge anchor)
        self.qpos0 = np.zeros(nb)
        for b in range(nb):
            body = b + 1
            nj = int(m.body_jntnum[body])
            if nj > 1:
                raise ValueError(f"certify_ddq_max needs one joint per body; body {body} has {nj}")
            if nj == 1:
                j = int(m.body_jntadr[body])
                self.kind[b] = 1 if int(m.jnt_type[j]) == hinge else 2
                self.dof_of[b] = int(m.jnt_dofadr[j])
                self.axis[b] = m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j])
                self.qpos0[b] = m.qpos0[int(m.jnt_qposadr[j])]
                if self.kind[b] == 1:
                    shift[b] = m.jnt_pos[j]
        for b in range(nb):
            body = b + 1
            r = np.zeros(9)
            mujoco.mju_quat2Mat(r, m.body_quat[body])
            self.rot[b] = r.reshape(3, 3)
            p = self.parent[b]
            sp = shift[p] if p >= 0 else np.zeros(3)
            self.off[b] = m.body_pos[body] + self.rot[b] @ shift[b] - sp
        self.mass = m.body_mass[1:].copy()
        self.com = m.body_ipos[1:] - shift  # COM in frame coordinates
        self.inertia = np.zeros((nb, 3, 3))
        for b in range(nb):
            r = np.zeros(9)
            mujoco.mju_quat2Mat(r, m.body_iquat[b + 1])
            r = r.reshape(3, 3)
            self.inertia[b] = r @ np.diag(m.body_inertia[b + 1]) @ r.T
        gravity_on = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_GRAVITY)
        self.gravity = m.opt.gravity.copy() if gravity_on else np.zeros(3)
        d = self.dof
        self.armature = m.dof_armature[d].copy()
        # Counted unless the model disables them (a flag this MuJoCo lacks counts: a
        # larger bound is still a bound).
        damper_on, spring_on = (
            not (m.opt.disableflags & int(getattr(mujoco.mjtDisableBit, f"mjDSBL_{k}", 0)))
            for k in ("DAMPER", "SPRING")
        )
        self.damping = m.dof_damping[d].copy() if damper_on else np.zeros(len(d))
        self.frictionloss = m.dof_frictionloss[d].copy()
        jd = [int(m.dof_jntid[k]) for k in d]
        self.stiffness = m.jnt_stiffness[jd].copy() if spring_on else np.zeros(len(d))
        self.springref = np.array([m.qpos_spring[int(m.jnt_qposadr[j])] for j in jd])
        # Implicit damping (Euler's eulerdamp, implicit integrators) adds h * damping to
        # the effective inertia of the discrete step (AccelerationControl's invdiscrete).
        rk4 = int(m.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4)
        self.implicit = 0.0 if rk4 else float(m.opt.timestep)


# ------------------------------------------------------------ affine arithmetic
# A value over a position sub-box with centre c and half-widths r is an affine form
# in the joint symbols eps_k in [-1, 1] (q_k = c_k + r_k eps_k) plus a remainder:
#     x = a_0 + sum_k a_k eps_k + [-e, e].
# ``a`` has a trailing axis of size 1 + n, ``e`` >= 0 the value's shape. Sums are exact
# in the symbols (dependencies cancel); products put the quadratic part into ``e``.
# Every operation also adds ``_REL`` times the magnitude of its terms to ``e``, which
# covers its float64 rounding.
class _Aff:
    __slots__ = ("a", "e")

    def __init__(self, a: NDArray, e: NDArray) -> None:
        self.a, self.e = a, e

    def mag(self) -> NDArray:
        """Bound of ``|x|`` over the sub-box."""
        return np.abs(self.a).sum(-1) + self.e

    def __add__(self, o: _Aff) -> _Aff:
        a = self.a + o.a
        return _Aff(a, self.e + o.e + _REL * (np.abs(self.a).sum(-1) + np.abs(o.a).sum(-1)))

    def __sub__(self, o: _Aff) -> _Aff:
        a = self.a - o.a
        return _Aff(a, self.e + o.e + _REL * (np.abs(self.a).sum(-1) + np.abs(o.a).sum(-1)))

    def __mul__(self, o: _Aff) -> _Aff:
        a0, b0 = self.a[..., :1], o.a[..., :1]
        al, bl = self.a[..., 1:], o.a[..., 1:]
        lin = a0 * bl + b0 * al
        a = np.concatenate([a0 * b0, lin], axis=-1)
        sa, sb = np.abs(al).sum(-1), np.abs(bl).sum(-1)
        ma, mb = np.abs(a0[..., 0]), np.abs(b0[..., 0])
        e = sa * sb + (ma + sa) * o.e + (mb + sb) * self.e + self.e * o.e
        return _Aff(a, e * (1.0 + _REL) + _REL * (ma + sa + self.e) * (mb + sb + o.e) + _TINY)

    def scale(self, c: NDArray | float) -> _Aff:
        """Times constants ``c`` broadcast against the value's shape."""
        c = np.asarray(c, dtype=np.float64)
        a = self.a * c[..., None]
        return _Aff(a, self.e * np.abs(c) * (1.0 + _REL) + _REL * np.abs(a).sum(-1) + _TINY)

    def __getitem__(self, k: Any) -> _Aff:
        """Component ``k`` of the value's last (vector) axis."""
        return _Aff(self.a[..., k, :], self.e[..., k])


def _aff_const(x: NDArray, k: int) -> _Aff:
    a = np.zeros((*x.shape, k))
    a[..., 0] = x
    return _Aff(a, np.zeros(x.shape))


def _stack(xs: list[_Aff]) -> _Aff:
    """Components into a vector (last value axis)."""
    return _Aff(np.stack([x.a for x in xs], axis=-2), np.stack([x.e for x in xs], axis=-1))


def _cross(u: _Aff, v: _Aff) -> _Aff:
    ux, uy, uz, vx, vy, vz = u[0], u[1], u[2], v[0], v[1], v[2]
    return _stack([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx])


def _mat_vec(m: _Aff, v: _Aff, transpose: bool = False) -> _Aff:
    """Affine 3x3 matrix (value axes ..., 3, 3) times affine vector (..., 3)."""
    rows = []
    for i in range(3):
        ij = [(j, i) if transpose else (i, j) for j in range(3)]
        terms = [_Aff(m.a[..., r, c, :], m.e[..., r, c]) * v[j] for j, (r, c) in enumerate(ij)]
        rows.append(terms[0] + terms[1] + terms[2])
    return _stack(rows)


def _const_mat_vec(c: NDArray, v: _Aff) -> _Aff:
    """Constant 3x3 matrix times affine vector (..., 3)."""
    a = np.einsum("ij,...jk->...ik", c, v.a)
    mag = np.einsum("ij,...j->...i", np.abs(c), np.abs(v.a).sum(-1))
    e = np.einsum("ij,...j->...i", np.abs(c), v.e)
    return _Aff(a, e * (1.0 + _REL) + _REL * mag + _TINY)


def _sin_range(lo: NDArray, hi: NDArray, peak: float) -> tuple[NDArray, NDArray]:
    """Enclosure ``(bot, top)`` of ``sin`` (``peak`` pi/2) or ``cos`` (``peak`` 0)."""
    f = np.sin if peak else np.cos
    a, b = f(lo), f(hi)
    top, bot = np.maximum(a, b) + 1e-15, np.minimum(a, b) - 1e-15
    k_max = np.ceil((lo - peak) / (2 * np.pi) - 1e-12)
    k_min = np.ceil((lo - peak - np.pi) / (2 * np.pi) - 1e-12)
    # Extremum tests widened by 1e-12 rad for the rounding of pi and of the division.
    top = np.where(peak + 2 * np.pi * k_max <= hi + 1e-12, 1.0, top)
    bot = np.where(peak + np.pi + 2 * np.pi * k_min <= hi + 1e-12, -1.0, bot)
    wide = (hi - lo) >= 2 * np.pi
    return np.where(wide, -1.0, np.maximum(bot, -1.0)), np.where(wide, 1.0, np.minimum(top, 1.0))


def _sin_cos(c: NDArray, r: NDArray, k: int, kk: int, affine: bool) -> tuple[_Aff, _Aff]:
    """``sin`` and ``cos`` of ``theta = c + r eps_k`` (B,) as forms (B, kk) or (B, 1).

    ``affine``: first-order Taylor at ``c``: ``sin(theta) = sin c + r cos c eps + R``,
    ``|R| <= r^2 / 2 max |sin|`` over the interval (likewise for cos). Otherwise the
    interval of the values (midpoint and radius, no symbol): interval arithmetic,
    tighter on wide sub-boxes.
    """
    lo, hi = c - r, c + r
    s_bot, s_top = _sin_range(lo, hi, 0.5 * np.pi)
    c_bot, c_top = _sin_range(lo, hi, 0.0)
    bsz = c.shape[0]
    if not affine:
        sa, ca = np.zeros((bsz, 1)), np.zeros((bsz, 1))
        sa[:, 0], ca[:, 0] = 0.5 * (s_top + s_bot), 0.5 * (c_top + c_bot)
        slack = 4e-16
        return _Aff(sa, 0.5 * (s_top - s_bot) + slack), _Aff(ca, 0.5 * (c_top - c_bot) + slack)
    s_abs = np.maximum(np.abs(s_bot), np.abs(s_top))
    c_abs = np.maximum(np.abs(c_bot), np.abs(c_top))
    sc, cc = np.sin(c), np.cos(c)
    sa, ca = np.zeros((bsz, kk)), np.zeros((bsz, kk))
    sa[:, 0], sa[:, 1 + k] = sc, r * cc
    ca[:, 0], ca[:, 1 + k] = cc, -r * sc
    rem = 0.5 * r * r
    slack = 4e-16 * (1.0 + r)  # sin/cos and the products' rounding
    return _Aff(sa, rem * s_abs + slack), _Aff(ca, rem * c_abs + slack)


def _skew(a: NDArray) -> NDArray:
    k = np.zeros((3, 3))
    k[0, 1], k[0, 2], k[1, 2] = -a[2], a[1], -a[0]
    return k - k.T


def _rnea_pass(
    ch: _Chain,
    q_lo: NDArray,
    q_hi: NDArray,
    *,
    affine: bool,
    dq: NDArray,
    ddq: NDArray,
    grav: NDArray,
    dq_sym: NDArray | None = None,
) -> _Aff:
    """Joint torques (B, cases, n) of a batched RNEA over position sub-boxes (B, n).

    Cases are exact inputs: velocities ``dq`` (cases, n), accelerations ``ddq``
    (cases, n) and base accelerations ``grav`` (cases, 3, the negated gravity).
    ``affine``: affine forms in the joint-angle symbols (and, with ``dq_sym`` (n,),
    velocities ``dq_sym_j eta_j`` as n more symbols, added to ``dq``); otherwise
    interval arithmetic (forms with no symbol).
    """
    nb, n = ch.nb, len(ch.names)
    kk = (1 + n + (n if dq_sym is not None else 0)) if affine else 1
    bsz = q_lo.shape[0]
    nc = dq.shape[0]
    dof_pos = {int(k): i for i, k in enumerate(ch.dof)}  # dof -> action index
    centre = 0.5 * (q_lo + q_hi)
    half = 0.5 * (q_hi - q_lo)
    # Joint transforms (B, 1, 3, 3) / (B, 1, 3): broadcast over the cases.
    rots: list[_Aff] = []
    offs: list[_Aff] = []
    for b in range(nb):
        rb = ch.rot[b]
        off = _aff_const(np.broadcast_to(ch.off[b], (bsz, 1, 3)), kk)
        if ch.kind[b] == 1:
            i = dof_pos[ch.dof_of[b]]
            s, c = _sin_cos(centre[:, i] - ch.qpos0[b], half[:, i] * (1 + 1e-15), i, kk, affine)
            ks = _skew(ch.axis[b])
            r_k, r_k2 = rb @ ks, rb @ ks @ ks
            # rb (I + sin K + (1 - cos) K^2): constant + sin part - cos part.
            a = (rb + r_k2)[None, :, :, None] * np.eye(kk)[0] + (
                r_k[None, :, :, None] * s.a[:, None, None, :]
                - r_k2[None, :, :, None] * c.a[:, None, None, :]
            )
            e = np.abs(r_k)[None] * s.e[:, None, None] + np.abs(r_k2)[None] * c.e[:, None, None]
            mag = np.abs(a).sum(-1)
            rot = _Aff(a[:, None], (e * (1.0 + _REL) + _REL * (mag + 3.0) + _TINY)[:, None])
        else:
            rot = _aff_const(np.broadcast_to(rb, (bsz, 1, 3, 3)), kk)
            if ch.kind[b] == 2:
                i = dof_pos[ch.dof_of[b]]
                d = rb @ ch.axis[b]
                a = np.zeros((bsz, 1, 3, kk))
                a[:, 0, :, 0] = ch.off[b] + (centre[:, i] - ch.qpos0[b])[:, None] * d
                spread = half[:, i][:, None] * np.abs(d)
                if affine:
                    a[:, 0, :, 1 + i] = half[:, i][:, None] * d
                    spread = 0.0 * spread
                e = spread + 1e-15 * (np.abs(a).sum(-1) + spread + 1.0)
                off = _Aff(a, e)
        rots.append(rot)
        offs.append(off)

    def case_vec(x: NDArray) -> _Aff:  # (nc, 3) constants -> (B, nc, 3) forms
        return _aff_const(np.broadcast_to(x, (bsz, nc, 3)), kk)

    zero = case_vec(np.zeros((nc, 3)))
    w: list[_Aff] = []
    al: list[_Aff] = []
    acc: list[_Aff] = []
    f_b: list[_Aff] = []
    n_b: list[_Aff] = []
    for b in range(nb):
        p = ch.parent[b]
        w_p, al_p, a_p = (zero, zero, case_vec(grav)) if p < 0 else (w[p], al[p], acc[p])
        rot, off = rots[b], offs[b]
        # The parent's motion at this frame's origin, then into this frame's axes.
        a_o = a_p + _cross(al_p, off) + _cross(w_p, _cross(w_p, off))
        w_b = _mat_vec(rot, w_p, transpose=True)
        al_b = _mat_vec(rot, al_p, transpose=True)
        a_b = _mat_vec(rot, a_o, transpose=True)
        if ch.kind[b]:
            i = dof_pos[ch.dof_of[b]]
            s = ch.axis[b]
            v_rel = case_vec(dq[:, i, None] * s)
            if dq_sym is not None:
                v_rel.a[..., 1 + n + i] = dq_sym[i] * s
            a_rel = case_vec(ddq[:, i, None] * s)
            if ch.kind[b] == 1:
                w_b = w_b + v_rel
                al_b = al_b + _cross(w_b, v_rel) + a_rel
            else:
                a_b = a_b + _cross(w_b, v_rel).scale(2.0) + a_rel
        w.append(w_b)
        al.append(al_b)
        acc.append(a_b)
        com = case_vec(np.broadcast_to(ch.com[b], (nc, 3)))
        a_c = a_b + _cross(al_b, com) + _cross(w_b, _cross(w_b, com))
        f = a_c.scale(ch.mass[b])
        iner = ch.inertia[b]
        torque = _const_mat_vec(iner, al_b) + _cross(w_b, _const_mat_vec(iner, w_b))
        f_b.append(f)
        n_b.append(torque + _cross(com, f))  # about the frame origin
    tau_a = np.zeros((bsz, nc, n, kk))
    tau_e = np.zeros((bsz, nc, n))
    for b in range(nb - 1, -1, -1):
        if ch.kind[b]:
            i = dof_pos[ch.dof_of[b]]
            s = ch.axis[b]
            src = n_b[b] if ch.kind[b] == 1 else f_b[b]
            t = src[0].scale(s[0]) + src[1].scale(s[1]) + src[2].scale(s[2])
            tau_a[:, :, i], tau_e[:, :, i] = t.a, t.e
        p = ch.parent[b]
        if p >= 0:
            f_par = _mat_vec(rots[b], f_b[b])
            n_par = _mat_vec(rots[b], n_b[b]) + _cross(offs[b], f_par)
            f_b[p] = f_b[p] + f_par
            n_b[p] = n_b[p] + n_par
    return _Aff(tau_a, tau_e)


def _rnea_terms(
    ch: _Chain, q_lo: NDArray, q_hi: NDArray, dq_max: NDArray, affine: bool
) -> tuple[NDArray, NDArray]:
    """Bounds of ``|M_ij|`` (B, n, n) and of the zero-acceleration torque ``|h_i|`` (B, n).

    ``h`` covers gravity and every velocity ``|dq| <= dq_max``. Interval arithmetic:
    cases of gravity alone, unit accelerations (the columns of ``M``), unit
    velocities of each joint and of each pair of joints; the velocity forces are a
    quadratic form ``c_i = sum_jk C_ijk dq_j dq_k`` with ``C_ijj`` the single cases and
    ``2 C_ijk = c(e_j + e_k) - c(e_j) - c(e_k)``, so ``|c_i| <= sum_j |C_ijj| v_j^2 +
    sum_{j<k} |2 C_ijk| v_j v_k``. Affine arithmetic: the columns of ``M``, and one case
    with gravity and the velocities as symbols (their products bound the same form).
    """
    n = len(ch.names)
    ar = np.arange(n)
    if affine:
        zero = np.zeros((n, n))
        t_m = _rnea_pass(ch, q_lo, q_hi, affine=True, dq=zero, ddq=np.eye(n), grav=np.zeros((n, 3)))
        t_h = _rnea_pass(
            ch, q_lo, q_hi, affine=True, dq=np.zeros((1, n)), ddq=np.zeros((1, n)),
            grav=-ch.gravity[None, :], dq_sym=dq_max,
        )  # fmt: skip
        return np.swapaxes(t_m.mag(), 1, 2), t_h.mag()[:, 0]
    pairs = [(j, k) for j in range(n) for k in range(j + 1, n)]
    nc = 1 + 2 * n + len(pairs)
    dq = np.zeros((nc, n))
    dq[1 + n + ar, ar] = 1.0
    for c, (j, k) in enumerate(pairs):
        dq[1 + 2 * n + c, [j, k]] = 1.0
    ddq = np.zeros((nc, n))
    ddq[1 + ar, ar] = 1.0
    grav = np.zeros((nc, 3))
    grav[0] = -ch.gravity  # the base accelerates against gravity (RNEA's trick)
    t = _rnea_pass(ch, q_lo, q_hi, affine=False, dq=dq, ddq=ddq, grav=grav)
    tau_a, tau_e = t.a, t.e
    m_abs = np.swapaxes(_Aff(tau_a[:, 1 : 1 + n], tau_e[:, 1 : 1 + n]).mag(), 1, 2)
    h = _Aff(tau_a[:, 0], tau_e[:, 0]).mag()
    single = [_Aff(tau_a[:, 1 + n + j], tau_e[:, 1 + n + j]) for j in range(n)]
    for j in range(n):
        h = h + single[j].mag() * dq_max[j] ** 2
    for c, (j, k) in enumerate(pairs):
        both = _Aff(tau_a[:, 1 + 2 * n + c], tau_e[:, 1 + 2 * n + c])
        h = h + (both - single[j] - single[k]).mag() * (dq_max[j] * dq_max[k])
    return m_abs, h


def _rnea_bounds(
    ch: _Chain, q_lo: NDArray, q_hi: NDArray, dq_max: NDArray, geometric: bool = True
) -> tuple[NDArray, NDArray]:
    """Bounds of ``|M_ij|`` (B, n, n) and ``|h_i|`` (B, n) over position boxes (B, n).

    ``h`` covers every ``|dq| <= dq_max``: Coriolis, centrifugal, gravity, damping,
    stiffness and friction loss, ``|c_i| <= sum_j |C_ijj| v_j^2 + sum_{j<k} |2 C_ijk| v_j
    v_k``. ``M`` includes armature and the implicit damping term. Every term is the
    smaller of its interval-arithmetic and its affine-arithmetic bound (both sound;
    intervals are tighter on wide sub-boxes, affine forms on narrow ones).
    """
    n = len(ch.names)
    m_i, h_i = _rnea_terms(ch, q_lo, q_hi, dq_max, affine=False)
    m_a, h_a = _rnea_terms(ch, q_lo, q_hi, dq_max, affine=True)
    m_abs, h = np.minimum(m_i, m_a), np.minimum(h_i, h_a)
    # Joint-space terms: armature (+ implicit damping) on the diagonal; damping,
    # stiffness and dry friction in the bias.
    diag = ch.armature + ch.implicit * ch.damping
    m_abs = m_abs + diag * np.eye(n)
    spring = np.maximum(np.abs(q_lo - ch.springref), np.abs(q_hi - ch.springref))
    h = h + ch.damping * dq_max + ch.stiffness * spring + ch.frictionloss
    up = 1.0 + 64 * _REL
    if not geometric:
        return m_abs * up, h * up
    m_geo, h_geo = _geometric_bounds(ch, dq_max)
    return np.minimum(m_abs * up, m_geo), np.minimum(h * up, h_geo)


class _Geometric(NamedTuple):
    """The configuration-free bounds by term, each (n,) except ``m`` (n, n).

    ``|h| <= grav + min(vel, chris) + rest``: ``grav`` bounds the gravity torque (the
    bias at rest), ``vel`` and ``chris`` two forms of the velocity products (the bias
    without gravity, damping and friction), ``rest`` the damping at full speed and the
    friction loss. Slide joints or springs make every entry infinite.
    """

    m: NDArray
    grav: NDArray
    vel: NDArray
    chris: NDArray
    rest: NDArray


def _geometric_bounds(ch: _Chain, dq_max: NDArray) -> tuple[NDArray, NDArray]:
    """Bounds of ``|M_ik|`` (n, n) and ``|h_i|`` (n,) valid at every configuration."""
    g = _geometric_terms(ch, dq_max)
    return g.m, g.grav + np.minimum(g.vel, g.chris) + g.rest


def _geometric_terms(ch: _Chain, dq_max: NDArray) -> _Geometric:
    """The terms of `_geometric_bounds` (each one a bound by itself).

    From the triangle inequality on the chain, not from the joint box: ``rho_bi``, the
    largest distance of body b's centre of mass from joint i's axis, is at most the
    first link offset's part across the axis (fixed in joint i's frame) plus the other
    offsets between them and the COM offset; ``J_b`` is the largest
    principal inertia; ``Omega_b`` the sum of the speed limits of b's ancestor joints.
    RNEA's joint torque ``s_i . sum_b [(c_b - o_i) x m_b (a_b - g) + I_b alpha_b + w_b x
    I_b w_b]`` then gives ``|M_ik| <= sum_b (m_b rho_bi rho_bk + J_b)`` and ``|h_i| <=
    sum_b [m_b rho_bi (|g| + |a_b^vel|) + J_b (|alpha_b^vel| + Omega_b^2)]`` with the
    velocity-product accelerations bounded by products of speed limits and distances.
    Loose where the arm cannot stretch, but needs no subdivision (it is what makes
    seven joints tractable). Hinge chains only: infinite bounds with a slide joint.
    """
    n, nb = len(ch.names), ch.nb
    inf = np.full(n, np.inf)
    infinite = _Geometric(np.full((n, n), np.inf), inf, inf, inf, inf)
    if (ch.kind == 2).any() or (ch.stiffness != 0.0).any():
        return infinite  # a spring's force depends on the box
    act = {int(k): i for i, k in enumerate(ch.dof)}  # dof -> action index
    path: list[list[int]] = []  # bodies from the root to b (inclusive)
    for b in range(nb):
        p = ch.parent[b]
        path.append([*(path[p] if p >= 0 else []), b])
    off_len = np.linalg.norm(ch.off, axis=1)
    com_len = np.linalg.norm(ch.com, axis=1)
    big_j = np.array([np.linalg.eigvalsh(ch.inertia[b]).max() for b in range(nb)])
    # |s_i . (r x g)| <= rho |g x s_i|: a joint whose axis no other hinge turns keeps
    # its world direction, so |g x s_i| is a constant there (0 for a vertical base
    # joint); otherwise at most |g|.
    g_arm = np.full(n, float(np.linalg.norm(ch.gravity)))
    for b in range(nb):
        if ch.kind[b] and not any(ch.kind[x] for x in path[b][:-1]):
            r_world = np.eye(3)
            for x in path[b]:
                r_world = r_world @ ch.rot[x]
            s_world = r_world @ ch.axis[b]
            g_arm[act[int(ch.dof_of[b])]] = float(np.linalg.norm(np.cross(ch.gravity, s_world)))
    m_bound = np.zeros((n, n))
    h_grav, h_vel = np.zeros(n), np.zeros(n)
    dm = np.zeros((n, n, n))  # bounds of |dM_ij / dq_k|
    for b in range(nb):
        chain = path[b]
        joints = [(pos, act[int(ch.dof_of[x])]) for pos, x in enumerate(chain) if ch.kind[x]]
        # rho[i]: distance bound from joint i's anchor (its body's frame origin) to c_b.
        # |s_i x (c_b - o_i)|: the first offset after joint i is fixed in joint i's
        # frame, so only its part across the axis counts; the rest turn freely.
        rho, full = {}, {}
        for pos, i in joints:
            x = chain[pos]
            s_i = ch.axis[x]
            rest = chain[pos + 1 :]
            full[i] = off_len[rest].sum() + com_len[b]
            if rest:
                first = float(np.linalg.norm(np.cross(s_i, ch.off[rest[0]])))
                rho[i] = first + off_len[rest[1:]].sum() + com_len[b]
            else:
                rho[i] = float(np.linalg.norm(np.cross(s_i, ch.com[b])))
            rho[i] = min(rho[i], full[i])
        order = [i for _, i in joints]
        speeds = [dq_max[i] for i in order]
        omega = float(sum(speeds))
        # Velocity products, first form: COM acceleration d/dt sum_k dq_k s_k x r_bk.
        a_vel = 0.0
        alpha_vel = 0.0
        before = 0.0
        for t, k in enumerate(order):
            later = sum(dq_max[j] * rho[j] for j in order[t:])
            a_vel += dq_max[k] * (before * full[k] + later)
            alpha_vel += dq_max[k] * before
            before += dq_max[k]
        depth = {i: t for t, i in enumerate(order)}
        for i in order:
            h_grav[i] += ch.mass[b] * rho[i] * g_arm[i]
            h_vel[i] += ch.mass[b] * rho[i] * a_vel + big_j[b] * (alpha_vel + omega**2)
            for k in order:
                m_bound[i, k] += ch.mass[b] * rho[i] * rho[k] + big_j[b]
        # Second form: |dM_ij/dq_k| (Christoffel symbols). M_ij depends on the joints
        # deeper than the shallower of i, j only; turning k moves s_i x r_bi by at most
        # rho_bk (k deeper than i) or rho_bi (k not deeper: a rigid turn).
        for i in order:
            for j in order:
                top = min(depth[i], depth[j])
                for k in order:
                    if depth[k] <= top:
                        continue
                    d_i = rho[k] if depth[k] > depth[i] else rho[i]
                    d_j = rho[k] if depth[k] > depth[j] else rho[j]
                    dm[i, j, k] += ch.mass[b] * (d_i * rho[j] + rho[i] * d_j) + 2.0 * big_j[b]
    # |c_i| <= sum_jk |C_ijk| v_j v_k, C_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2.
    # transpose (2, 0, 1) puts dm[j, k, i] (the bound of dM_jk/dq_i) at [i, j, k].
    chris = 0.5 * (dm + np.swapaxes(dm, 1, 2) + np.transpose(dm, (2, 0, 1)))
    h_chris = np.einsum("ijk,j,k->i", chris, dq_max, dq_max)
    diag = ch.armature + ch.implicit * ch.damping
    m_bound = m_bound + diag * np.eye(n)
    rest = ch.damping * dq_max + ch.frictionloss
    up = 1.0 + 1e-12  # the rounding of these few sums
    return _Geometric(m_bound * up, h_grav * up, h_vel * up, h_chris * up, rest * up)


# -------------------------------------------------------------- the search
def _scale_of(
    m_abs: NDArray, h: NDArray, tau: NDArray, ref: NDArray, w: NDArray
) -> tuple[NDArray, NDArray]:
    """Largest scale per box (B,) and the binding numerators (B, n)."""
    num = tau - h - np.einsum("bij,j->bi", m_abs, w)
    den = np.einsum("bij,j->bi", m_abs, ref)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 0.0, num / den, np.where(num >= 0.0, np.inf, -np.inf))
    return s.min(axis=1), num


def _branch_and_bound(
    ch: _Chain,
    q_lo: NDArray,
    q_hi: NDArray,
    dq_max: NDArray,
    tau: NDArray,
    ref: NDArray,
    w: NDArray,
    *,
    max_boxes: int,
    rtol: float,
    target: float,
) -> tuple[float, NDArray, NDArray, int, NDArray, NDArray, NDArray]:
    """Certified minimum of the box scale over the position box, and what certifies it.

    Repeatedly bisects the worst sub-boxes (lowest certified scale) along their widest
    joint among those the dynamics depend on (a joint whose angle, fixed, leaves the
    whole box's bound unchanged is never split: e.g. a vertical base joint), until the
    worst bound is within ``rtol`` of ``target`` (a sampled scale, an upper bound of
    the true minimum) or the cover holds ``max_boxes`` sub-boxes.

    Returns:
        ``(scale, |M| bounds (B, n, n), |h| bounds (B, n), B, lo (B, n), hi (B, n),
        scales (B,))`` for the B sub-boxes of the final cover, each with the bounds
        that certified it (its own, or its parent's where those gave the larger scale).
    """
    n = q_lo.size
    lo, hi = q_lo[None, :].copy(), q_hi[None, :].copy()
    mb, hb = _rnea_bounds(ch, lo, hi, dq_max)
    s, _ = _scale_of(mb, hb, tau, ref, w)
    m0, h0 = _rnea_bounds(ch, lo, hi, dq_max, geometric=False)
    # Which joints matter: fix each angle at the box centre in turn.
    mid = 0.5 * (q_lo + q_hi)
    fix_lo = np.repeat(lo, n, axis=0)
    fix_hi = np.repeat(hi, n, axis=0)
    fix_lo[np.arange(n), np.arange(n)] = mid
    fix_hi[np.arange(n), np.arange(n)] = mid
    m1, h1 = _rnea_bounds(ch, fix_lo, fix_hi, dq_max, geometric=False)
    change = np.abs(m1 - m0).max(axis=(1, 2)) + np.abs(h1 - h0).max(axis=1)
    relevant = change > 1e-9 * (np.abs(m0).max() + np.abs(h0).max())
    weight = np.where(relevant & (q_hi > q_lo), 1.0, 0.0)
    while True:
        worst = float(s.min())
        if worst >= target * (1.0 - rtol) or lo.shape[0] >= max_boxes or not weight.any():
            return worst * _SHRINK, mb, hb, lo.shape[0], lo, hi, s * _SHRINK
        k = max(1, min(256, lo.shape[0] // 2 + 1, max_boxes - lo.shape[0]))
        idx = np.argsort(s)[:k]
        pl, ph = lo[idx], hi[idx]
        d = np.argmax((ph - pl) * weight, axis=1)
        rows = np.arange(k)
        cut = 0.5 * (pl[rows, d] + ph[rows, d])
        a_hi, b_lo = ph.copy(), pl.copy()
        a_hi[rows, d] = cut
        b_lo[rows, d] = cut
        new_lo, new_hi = np.concatenate([pl, b_lo]), np.concatenate([a_hi, ph])
        m_new, h_new = _rnea_bounds(ch, new_lo, new_hi, dq_max)
        s_new, _ = _scale_of(m_new, h_new, tau, ref, w)
        # A child is inside its parent: the parent's bounds hold for it too; keep
        # whichever certifies the larger scale.
        two = np.concatenate([idx, idx])
        inherit = s[two] > s_new
        m_new = np.where(inherit[:, None, None], mb[two], m_new)
        h_new = np.where(inherit[:, None], hb[two], h_new)
        keep = np.ones(lo.shape[0], dtype=bool)
        keep[idx] = False
        lo = np.concatenate([lo[keep], new_lo])
        hi = np.concatenate([hi[keep], new_hi])
        mb = np.concatenate([mb[keep], m_new])
        hb = np.concatenate([hb[keep], h_new])
        s = np.concatenate([s[keep], np.maximum(s_new, s[two])])


def _speed_scales(
    ch: _Chain,
    lo: NDArray,
    hi: NDArray,
    dq_max: NDArray,
    tau: NDArray,
    ref: NDArray,
    w: NDArray,
    speeds: NDArray,
    full: NDArray,
    chunk: int = 512,
) -> NDArray:
    """Each sub-box's scale for ``|dq| <= f dq_max``, f in ``speeds`` (ascending, last 1).

    ``full`` (B,) is the branch and bound's scale at full speed. A bound for faster
    states holds for slower ones, so each level keeps the larger of its own and every
    faster level's scale. Returns (L, B).
    """
    out = np.empty((speeds.size, lo.shape[0]))
    out[-1] = full
    for k in range(speeds.size - 2, -1, -1):
        for a in range(0, lo.shape[0], chunk):
            mb, hb = _rnea_bounds(ch, lo[a : a + chunk], hi[a : a + chunk], speeds[k] * dq_max)
            s, _ = _scale_of(mb, hb, tau, ref, w)
            out[k, a : a + chunk] = np.maximum(s * _SHRINK, out[k + 1, a : a + chunk])
    return out


# --------------------------------------------------------------- sampling
def _point_terms(m: mujoco.MjModel, ch: _Chain, q: NDArray, dq: NDArray) -> tuple[NDArray, NDArray]:
    """``|M_ij(q)|`` (S, n, n) and ``|h_i(q, dq)|`` (S, n) at exact states, by MuJoCo."""
    d = mujoco.MjData(m)
    n = len(ch.names)
    s_n = q.shape[0]
    m_abs = np.empty((s_n, n, n))
    h = np.empty((s_n, n))
    full = np.empty((m.nv, m.nv))
    unit, col = np.zeros(m.nv), np.empty(m.nv)
    dof = ch.dof
    qadr = [int(m.jnt_qposadr[int(m.dof_jntid[k])]) for k in dof]
    for k in range(s_n):
        d.qpos[qadr] = q[k]
        d.qvel[dof] = dq[k]
        d.qacc[:] = 0.0
        mujoco.mj_forward(m, d)
        for c in range(m.nv):  # the mass matrix by columns (mj_mulM: stable API)
            unit[c] = 1.0
            mujoco.mj_mulM(m, d, col, unit)
            full[:, c] = col
            unit[c] = 0.0
        mm = full[np.ix_(dof, dof)].copy()
        mm += np.diag(ch.implicit * ch.damping)
        m_abs[k] = np.abs(mm)
        # Bias minus passive (damping, stiffness); friction loss at its bound.
        bias = d.qfrc_bias[dof] - d.qfrc_passive[dof]
        h[k] = np.abs(bias) + ch.frictionloss
    return m_abs, h


def _sample_states(
    lo: NDArray, hi: NDArray, v: NDArray, samples: int, seed: int, *, inner: bool
) -> tuple[NDArray, NDArray]:
    """States ``(samples, n)`` of the box, seeded.

    Uniform positions, a quarter of them on the box's faces; velocities at ``+-v``
    (with ``inner``, a quarter of them uniform in between).
    """
    n = lo.size
    rng = np.random.default_rng(seed)
    q = rng.uniform(lo, hi, (samples, n))
    face = rng.random((samples, n)) < 0.25
    q = np.where(face, np.where(rng.random((samples, n)) < 0.5, lo, hi), q)
    dq = rng.choice([-1.0, 1.0], (samples, n)) * v
    if inner:
        mid = rng.random((samples, n)) < 0.25
        dq = np.where(mid, rng.uniform(-v, v, (samples, n)), dq)
    return q, dq


def sampled_torque(
    model_or_env: Any,
    ddq_max: ArrayLike,
    *,
    q_min: ArrayLike,
    q_max: ArrayLike,
    dq_max: ArrayLike,
    w_max: ArrayLike = 0.0,
    samples: int = 4096,
    joints: Sequence[str] | None = None,
    seed: int = 0,
) -> NDArray[np.float64]:
    """Largest ``|tau_i|`` found by sampling states, at the worst acceleration, (n,).

    States: uniform positions in the box (a quarter of them on its faces) and
    velocities at the box's vertices ``+-dq_max`` (a quarter uniform); for each state
    the acceleration of the box ``|ddq_j| <= ddq_max_j + w_max_j`` that needs the most
    torque on joint i is exact (``sum_j |M_ij| A_j + |h_i|``). A lower bound of the true
    maximum, which `certify_ddq_max`'s bound must never be below.
    """
    m = _model_of(model_or_env)
    ch = _Chain(m, _joint_names(model_or_env, joints))
    n = len(ch.names)
    lo, hi = _vec(q_min, n, "q_min"), _vec(q_max, n, "q_max")
    v = _vec(dq_max, n, "dq_max")
    a = _vec(ddq_max, n, "ddq_max") + _vec(w_max, n, "w_max")
    q, dq = _sample_states(lo, hi, v, samples, seed, inner=True)
    m_abs, h = _point_terms(m, ch, q, dq)
    return (np.einsum("sij,j->si", m_abs, a) + h).max(axis=0)


# ------------------------------------------------------------------- API
def _model_of(model_or_env: Any) -> mujoco.MjModel:
    if isinstance(model_or_env, mujoco.MjModel):
        return model_or_env
    base = getattr(model_or_env, "unwrapped", model_or_env)
    m = getattr(base, "model", None)
    if not isinstance(m, mujoco.MjModel):
        raise TypeError(
            f"Expected a mujoco.MjModel or a MuJoCo env, got {type(model_or_env).__name__}"
        )
    return m


def _joint_names(model_or_env: Any, joints: Sequence[str] | None) -> Sequence[str] | None:
    if joints is not None or isinstance(model_or_env, mujoco.MjModel):
        return joints
    from safe_joint_env.wrappers._contract import find_contract

    holder = find_contract(model_or_env)
    names = getattr(getattr(holder, "joint_limits", None), "names", None)
    return tuple(names) if names else None


def _vec(
    x: ArrayLike | None,
    n: int,
    name: str,
    *,
    positive: bool = False,
    names: Sequence[str] | None = None,
) -> NDArray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim > 1 or (a.ndim == 1 and a.shape != (n,)):
        raise ValueError(f"Expected {name} to be a scalar or of shape ({n},), got {a.shape}")
    a = np.broadcast_to(a, (n,)).astype(np.float64)
    if np.isnan(a).any():
        raise ValueError(f"Expected {name} without NaN, got {a}")
    if positive and not (np.isfinite(a) & (a > 0)).all():
        j = int(np.flatnonzero(~(np.isfinite(a) & (a > 0)))[0])
        label = repr(names[j]) if names else str(j)
        raise ValueError(f"Expected {name} > 0 and finite for joint {label}, got {a[j]}")
    return a


def _box(
    m: mujoco.MjModel, ch: _Chain, q_min: ArrayLike | None, q_max: ArrayLike | None
) -> tuple[NDArray, NDArray]:
    n = len(ch.names)
    jid = [int(m.dof_jntid[k]) for k in ch.dof]
    limited = m.jnt_limited[jid].astype(bool)
    rng = m.jnt_range[jid]
    lo = np.where(limited, rng[:, 0], -np.inf) if q_min is None else _vec(q_min, n, "q_min")
    hi = np.where(limited, rng[:, 1], np.inf) if q_max is None else _vec(q_max, n, "q_max")
    for i in range(n):
        if not lo[i] <= hi[i]:
            raise ValueError(
                f"Expected q_min <= q_max for joint {ch.names[i]!r}, got {lo[i]} > {hi[i]}"
            )
        slide = int(m.jnt_type[jid[i]]) == int(mujoco.mjtJoint.mjJNT_SLIDE)
        if slide and not (np.isfinite(lo[i]) and np.isfinite(hi[i])):
            raise ValueError(
                f"Expected finite q_min and q_max for slide joint {ch.names[i]!r} "
                "(its position moves the bodies it carries)"
            )
    # An unlimited hinge covers every angle: one full turn is the same set.
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    return lo, hi


def certify_ddq_max(
    model_or_env: Any,
    *,
    tau_max: ArrayLike | None = None,
    dq_max: ArrayLike,
    q_min: ArrayLike | None = None,
    q_max: ArrayLike | None = None,
    w_max: ArrayLike = 0.0,
    ddq_ref: ArrayLike | None = None,
    joints: Sequence[str] | None = None,
    method: Method = "interval",
    rtol: float = 0.02,
    max_boxes: int = 4096,
    samples: int = 2048,
    seed: int = 0,
    speed_levels: Sequence[float] = (),
) -> TorqueCertificate:
    """Acceleration limits that the torque limits can always realise.

    For every state with ``q_min <= q <= q_max`` and ``|dq| <= dq_max`` and every
    acceleration with ``|ddq_j| <= ddq_max_j + w_max_j``, the joint torque the rigid-body
    dynamics need, ``|M(q) ddq + h(q, dq)|_i`` (gravity, Coriolis and centrifugal
    forces, armature, joint damping, stiffness and friction loss as the model defines
    them), is at most ``tau_max_i``. The limits are ``scale * ddq_ref``, the largest
    scale the branch and bound certifies (see the module docstring).

    Not covered: constraint forces (contacts, equality constraints, MuJoCo's own limit
    constraints), actuator dynamics and body gravity compensation (refused).

    Args:
        model_or_env: An ``MjModel`` or a MuJoCo env (its ``unwrapped.model``; the
            joints then default to the env's ``joint_limits.names``).
        tau_max: Joint torque limits, N m (N for slide joints), scalar or (n,);
            default: the model's ``jnt_actfrcrange`` where limited, else the actuator's
            ``forcerange`` times its gear.
        dq_max: Velocity limits, rad/s, scalar or (n,).
        q_min: Lower end of the position box, rad (default: the model's joint ranges;
            an unlimited hinge covers every angle).
        q_max: Upper end of the position box, rad.
        w_max: Disturbance bound the accelerations may add, rad/s^2, scalar or (n,).
        ddq_ref: Direction of the limits, rad/s^2 (e.g. the datasheet's acceleration
            limits); default ``tau_max_i / max M_ii`` (each joint's torque over its
            largest inertia).
        joints: Joint names in action order (every degree of freedom of the model).
        method: ``"interval"`` (sound, default) or ``"sample"`` (the sampled minimum:
            an estimate that is not a certificate; ``certified`` False).
        rtol: Stop refining when the certified scale is within ``rtol`` of the sampled one.
        max_boxes: Largest cover of the position box the branch and bound builds.
        samples: States sampled for the target scale and the cross-check.
        seed: Seed of the sampling.
        speed_levels: Fractions ``f`` in (0, 1) of ``dq_max`` at which each sub-box's
            scale is certified again, for ``|dq| <= f dq_max`` (``cover_scale`` rows;
            the velocity forces shrink as ``f^2``): what `TorqueCertificate.ddq_max_at`
            gives slow states. Each level costs one pass over the cover.

    Returns:
        A `TorqueCertificate`.

    Raises:
        TypeError: not a model or MuJoCo env; bad ``joints``.
        ValueError: unknown joints, joints that are not every degree of freedom, ball or
            free joints, bad shapes, non-positive ``tau_max``/``dq_max``, no torque limit.
        TorqueLimitError: no positive scale: the forces at zero acceleration (gravity,
            velocity terms, friction) already need more than ``tau_max`` (names the joint).
    """
    if method not in METHODS:
        raise ValueError(f"Expected method to be one of {METHODS}, got {method!r}")
    m = _model_of(model_or_env)
    ch = _Chain(m, _joint_names(model_or_env, joints))
    n = len(ch.names)
    lo, hi = _box(m, ch, q_min, q_max)
    v = _vec(dq_max, n, "dq_max", positive=True, names=ch.names)
    w = _vec(w_max, n, "w_max")
    if (w < 0).any() or not np.isfinite(w).all():
        j = int(np.flatnonzero((w < 0) | ~np.isfinite(w))[0])
        raise ValueError(f"Expected w_max >= 0 and finite for joint {ch.names[j]!r}, got {w[j]}")
    tau = (
        _model_tau(m, ch)
        if tau_max is None
        else _vec(tau_max, n, "tau_max", positive=True, names=ch.names)
    )
    if not np.isfinite(tau).all():
        j = int(np.flatnonzero(~np.isfinite(tau))[0])
        raise ValueError(
            f"Expected a finite torque limit for joint {ch.names[j]!r}: pass tau_max "
            "(the model does not limit its force)"
        )
    if not (isinstance(rtol, float | int) and 0.0 <= rtol < 1.0):
        raise ValueError(f"Expected 0 <= rtol < 1, got {rtol!r}")
    if not (isinstance(max_boxes, int) and max_boxes >= 1):
        raise ValueError(f"Expected max_boxes to be a positive int, got {max_boxes!r}")
    levels = np.asarray(speed_levels, dtype=np.float64).reshape(-1)
    if not ((levels > 0) & (levels < 1)).all():
        raise ValueError(f"Expected speed_levels in (0, 1), got {list(speed_levels)!r}")
    speeds = np.append(np.unique(levels), 1.0)
    # Sampled states: the target of the search and the scale of method="sample".
    qs, dqs = _sample_states(lo, hi, v, samples, seed, inner=False)
    ms, hs = _point_terms(m, ch, qs, dqs)
    if ddq_ref is None:
        m_top = ms[:, np.arange(n), np.arange(n)].max(axis=0)
        whole, _ = _rnea_bounds(ch, lo[None], hi[None], v)
        m_top = np.maximum(m_top, 1e-12 * whole[0].diagonal())
        ref = tau / m_top
    else:
        ref = _vec(ddq_ref, n, "ddq_ref", positive=True, names=ch.names)
    s_samp, num_s = _scale_of(ms, hs, tau, ref, w)
    target = float(s_samp.min())
    if target <= 0.0:
        k, i = np.unravel_index(np.argmin(num_s), num_s.shape)
        raise TorqueLimitError(
            f"No positive acceleration limit: at q={np.round(qs[k], 4).tolist()}, "
            f"dq={np.round(dqs[k], 4).tolist()} joint {ch.names[i]!r} needs "
            f"{hs[k, i] + ms[k, i] @ w:.6g} N m at zero commanded acceleration "
            f"(gravity, velocity terms, friction, w_max), above tau_max={tau[i]:.6g}"
        )
    if method == "sample":
        scale, boxes = target, 0
        ddq = scale * ref
        bound = (np.einsum("sij,j->si", ms, ddq + w) + hs).max(axis=0)
        grav = hs.max(axis=0)
        c_lo, c_hi = lo[None], hi[None]
        c_s = np.full((speeds.size, 1), scale)
    else:
        scale, m_c, h_c, boxes, c_lo, c_hi, c_s = _branch_and_bound(
            ch, lo, hi, v, tau, ref, w, max_boxes=max_boxes, rtol=rtol, target=target
        )
        if not scale > 0.0:
            raise TorqueLimitError(
                f"Could not certify a positive acceleration limit within max_boxes={max_boxes} "
                f"sub-boxes (sampled scale {target:.4g}): the torque limits leave almost "
                "nothing beyond gravity; raise max_boxes, or tau_max"
            )
        ddq = scale * ref
        bound = (np.einsum("bij,j->bi", m_c, ddq + w) + h_c).max(axis=0)
        grav = h_c.max(axis=0)
        c_s = _speed_scales(ch, c_lo, c_hi, v, tau, ref, w, speeds, c_s)
    out = TorqueCertificate(
        ddq_max=np.array(ddq),
        scale=float(scale),
        ddq_ref=np.array(ref),
        tau_max=np.array(tau),
        torque_bound=np.array(bound),
        margin=np.array(tau - bound),
        gravity_bound=np.array(grav),
        w_max=np.array(w),
        q_min=np.array(lo),
        q_max=np.array(hi),
        dq_max=np.array(v),
        boxes=int(boxes),
        method=method,
        certified=method == "interval",
        joints=tuple(ch.names),
        cover_lo=np.array(c_lo),
        cover_hi=np.array(c_hi),
        cover_speed=speeds,
        cover_scale=np.array(c_s),
    )
    for a in out:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return out


def _model_tau(m: mujoco.MjModel, ch: _Chain) -> NDArray:
    """Joint torque limits the model defines: actfrcrange, else forcerange x gear."""
    n = len(ch.names)
    tau = np.full(n, np.inf)
    for i, k in enumerate(ch.dof):
        j = int(m.dof_jntid[k])
        if m.jnt_actfrclimited[j]:
            r = m.jnt_actfrcrange[j]
            tau[i] = min(tau[i], -r[0], r[1])
        for a in range(m.nu):
            if (
                int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                and int(m.actuator_trnid[a, 0]) == j
                and m.actuator_forcelimited[a]
            ):
                g = abs(m.actuator_gear[a, 0])
                r = m.actuator_forcerange[a] * g
                tau[i] = min(tau[i], -r[0], r[1])
    return tau


def certified_limits(
    model_or_env: Any,
    limits: JointLimits,
    tau_max: ArrayLike | None,
    *,
    w_max: ArrayLike = 0.0,
    **kwargs: Any,
) -> tuple[JointLimits, TorqueCertificate]:
    """``limits`` with ``ddq_max`` lowered to what ``tau_max`` certifies, and the certificate.

    The certificate covers ``limits``' position box and ``dq_max`` (unlimited hinges:
    every angle), accelerations up to the new ``ddq_max + w_max``, along
    ``limits.ddq_max`` (``ddq_ref``); where the torque limits allow more than
    ``limits.ddq_max`` (scale >= 1) the limits stay. ``kwargs`` go to `certify_ddq_max`.
    """
    if not isinstance(limits, JointLimits):
        raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
    q_lo, q_hi = _position_box(limits)
    cert = certify_ddq_max(
        model_or_env,
        tau_max=tau_max,
        dq_max=limits.dq_max,
        q_min=q_lo,
        q_max=q_hi,
        w_max=w_max,
        ddq_ref=limits.ddq_max,
        joints=limits.names if limits.names else kwargs.pop("joints", None),
        **kwargs,
    )
    return _lowered(limits, cert), cert


def _position_box(limits: JointLimits) -> tuple[NDArray, NDArray]:
    """The position box a certificate of ``limits`` covers: unlimited joints [-pi, pi]."""
    fin = np.isfinite
    q_lo = np.where(fin(limits.q_min), limits.q_min, -np.pi)
    return q_lo, np.where(fin(limits.q_max), limits.q_max, np.pi)


def _lowered(limits: JointLimits, cert: TorqueCertificate) -> JointLimits:
    """``limits`` with ``ddq_max`` lowered to the certificate's (never raised)."""
    ddq = np.minimum(limits.ddq_max, cert.ddq_max)
    return JointLimits(limits.q_min, limits.q_max, limits.dq_max, ddq, names=limits.names)


def reuse_certificate(
    cert: TorqueCertificate, limits: JointLimits, *, w_max: ArrayLike = 0.0
) -> JointLimits:
    """``limits`` with ``ddq_max`` lowered to a certificate computed before (no new search).

    Args:
        cert: A certificate of `certify_ddq_max` (``method="interval"``).
        limits: Joint limits whose box the certificate must contain: positions (finite
            ones; unlimited joints need ``[-pi, pi]``) and velocities.
        w_max: The disturbance bound the limits must cover, ``<= cert.w_max``.

    Raises:
        ValueError: a sampled certificate, other joints, or a box, velocity or
            ``w_max`` the certificate does not cover (names the joint and the values).
    """
    if not isinstance(cert, TorqueCertificate):
        raise TypeError(f"Expected cert to be a TorqueCertificate, got {type(cert).__name__}")
    if not cert.certified:
        raise ValueError("Expected a certified (method='interval') TorqueCertificate")
    n = limits.n
    if limits.names and tuple(limits.names) != cert.joints:
        raise ValueError(f"The certificate covers joints {cert.joints}, got {limits.names}")
    if cert.ddq_max.size != n:
        raise ValueError(f"Expected a certificate of {n} joints, got {cert.ddq_max.size}")
    w = _vec(w_max, n, "w_max")
    q_lo, q_hi = _position_box(limits)
    for what, bad, have, want in (
        ("q_min", q_lo < cert.q_min, q_lo, cert.q_min),
        ("q_max", q_hi > cert.q_max, q_hi, cert.q_max),
        ("dq_max", limits.dq_max > cert.dq_max, limits.dq_max, cert.dq_max),
        ("w_max", ~(w <= cert.w_max), w, cert.w_max),
    ):
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"The certificate does not cover {what}={have[j]} of joint {cert.joints[j]!r} "
                f"(it certifies {want[j]})"
            )
    return _lowered(limits, cert)
