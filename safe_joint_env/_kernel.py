"""Per-joint math of the acceleration bounds: the single source of truth.

Everything here is plain scalar Python (arithmetic, ``min``/``max``, ``math.sqrt``)
so that the same source runs in three ways: compiled by numba (the fast path),
as plain Python when numba is missing, and as a readable reference. Nothing in
this module validates input; :mod:`safe_joint_env.bounds` does that once.

Equation and algorithm numbers refer to Zanolli & Del Prete, "Robust Satisfaction
of Joint Position and Velocity Bounds in Discrete-Time Acceleration Control of
Robot Manipulators", IROS 2023, with the corrections listed in the README
("Errata").
"""

from __future__ import annotations

import math
import types

# Codes of the constraint that sets a bound (mirrored by bounds.Constraint).
POSITION = 0
VELOCITY = 1
VIABILITY = 2
ACCELERATION = 3
RECOVERY = 4

#: Relative size (x ddq_max) above which crossed raw bounds count as a conflict.
CONFLICT_TOL = 1e-9
#: Relative slack of the kernel test (Eq. 11): a state on the kernel's edge that float
#: rounding puts 1e-16 outside stays "viable" (Alg. 3, not Alg. 4's full braking). In
#: units of the limits: q_max - q_min (or 1 rad), dq_max, and dq_max^2 for Eq. (9)-(10).
KERNEL_SLACK = 1e-12


def joint_bounds(q, dq, q_min, q_max, dq_max, ddq_max, w, dt, inv_dt, naive):
    """Acceleration box of one joint.

    Args are floats in rad, rad/s, rad/s^2 and s; ``w`` is the disturbance bound
    (rad/s^2), ``inv_dt = 1 / dt``, ``naive`` selects Eq. (2) instead of
    Alg. 3 + Alg. 4.

    Returns:
        ``(lower, upper, active_lower, active_upper, viable, conflict)``: the box
        in rad/s^2 (always ``lower <= upper``), the codes of the constraints that
        set each side, membership of the robust kernel (Eq. 11 with braking
        capability ``ddq_max - w``) and whether the raw bounds crossed by more
        than ``CONFLICT_TOL * ddq_max`` (then the box is collapsed to their midpoint).
    """
    brake = ddq_max - w  # worst-case braking capability (Eq. 9-10)
    viable = _in_kernel(q, dq, q_min, q_max, dq_max, brake)

    # Velocity bounds, Eq. (32) with the errata's dq_max.
    vel_lo = (-dq_max - dq) * inv_dt + w
    vel_hi = (dq_max - dq) * inv_dt - w
    # Next-step position bounds q(dt) in [q_min, q_max] (gamma = ddq + w).
    pos3_hi = 2.0 * (q_max - q - dt * dq) * inv_dt * inv_dt
    pos3_lo = 2.0 * (q_min - q - dt * dq) * inv_dt * inv_dt

    if naive:
        # Eq. (2); w > 0 tightens each term by the worst-case disturbance.
        lo = -ddq_max
        act_lo = ACCELERATION
        if vel_lo > lo:
            lo = vel_lo
            act_lo = VELOCITY
        if pos3_lo + w > lo:
            lo = pos3_lo + w
            act_lo = POSITION
        hi = ddq_max
        act_hi = ACCELERATION
        if vel_hi < hi:
            hi = vel_hi
            act_hi = VELOCITY
        if pos3_hi - w < hi:
            hi = pos3_hi - w
            act_hi = POSITION
        lo = min(lo, ddq_max)
        hi = max(hi, -ddq_max)
    elif not viable:
        # Alg. 4: outside the kernel, decelerate as hard as possible.
        lo = -ddq_max if (dq >= 0.0 and q >= q_min) or q >= q_max else ddq_max
        hi = lo
        act_lo = RECOVERY
        act_hi = RECOVERY
    else:
        # Alg. 1: position bounds over the whole step [0, dt] (errata 1 and 2).
        # Moving up, the upper limit binds either at t = dt (pos3_hi) or, when the
        # step's end is past the vertex (gamma < g1), at the vertex: gamma <= g2.
        g1 = -dq * inv_dt  # gamma that puts the parabola's vertex at t = dt
        if dq >= 0.0:
            pos_lo = pos3_lo
            if pos3_hi > g1:
                pos_hi = pos3_hi
            else:
                # Viable means dq^2 <= 2 brake (q_max - q), so g2 >= -brake exactly; the
                # clamp only absorbs rounding (subnormal or slack distances to the limit).
                den = 2.0 * (q_max - q)  # errata 2: guard q == q_max
                if den > 0.0:
                    g2 = max(-dq * dq / den, -brake)
                else:
                    g2 = 0.0 if dq == 0.0 else -brake
                pos_hi = min(g1, g2)
        else:
            pos_hi = pos3_hi
            if pos3_lo < g1:
                pos_lo = pos3_lo
            else:
                den = 2.0 * (q - q_min)
                if den > 0.0:
                    g2 = min(dq * dq / den, brake)
                else:
                    g2 = 0.0 if dq == 0.0 else brake
                pos_lo = max(g1, g2)
        pos_lo += w
        pos_hi -= w

        # Alg. 2: the next state must stay in the robust kernel (Eq. 33-35).
        # Roots of dt^2 g^2 + b g + c = 0, i.e. (-b +- sqrt(b^2 - 4 dt^2 c)) / (2 dt^2).
        inv_2a = 0.5 * inv_dt * inv_dt
        # For a viable state disc / dt^2 >= (brake dt -+ 2 dq)^2 >= 0 (expand with Eq. 9),
        # so a negative disc is rounding at the kernel's edge: clamp it to 0.
        b = dt * (2.0 * dq + brake * dt)
        c = dq * dq - 2.0 * brake * (q_max - q - dt * dq)
        disc = max(b * b - 4.0 * dt * dt * c, 0.0)
        via_hi = max(g1, (math.sqrt(disc) - b) * inv_2a)
        b = dt * (2.0 * dq - brake * dt)
        c = dq * dq - 2.0 * brake * (q + dt * dq - q_min)
        disc = max(b * b - 4.0 * dt * dt * c, 0.0)
        via_lo = min(g1, (-b - math.sqrt(disc)) * inv_2a)
        via_lo += w
        via_hi -= w

        # Alg. 3: the tightest of all bounds.
        lo = -ddq_max
        act_lo = ACCELERATION
        if pos_lo > lo:
            lo = pos_lo
            act_lo = POSITION
        if vel_lo > lo:
            lo = vel_lo
            act_lo = VELOCITY
        if via_lo > lo:
            lo = via_lo
            act_lo = VIABILITY
        hi = ddq_max
        act_hi = ACCELERATION
        if pos_hi < hi:
            hi = pos_hi
            act_hi = POSITION
        if vel_hi < hi:
            hi = vel_hi
            act_hi = VELOCITY
        if via_hi < hi:
            hi = via_hi
            act_hi = VIABILITY

    conflict = lo > hi + CONFLICT_TOL * ddq_max
    if lo > hi:  # rounding at the kernel's edge, or the naive method's conflicts
        lo = min(max(0.5 * (lo + hi), -ddq_max), ddq_max)  # never past the acceleration limit
        hi = lo
    return lo, hi, act_lo, act_hi, viable, conflict


def in_kernel(q, dq, q_min, q_max, dq_max, brake):
    """Membership of the robust viability kernel, Eq. (9)-(11).

    ``brake = ddq_max - w`` is the worst-case braking capability. The square-root
    conditions of Eq. (9)-(10) are tested squared (exact for the sign cases).
    """
    q_tol = KERNEL_SLACK * min(q_max - q_min, 1.0)  # 1 rad scale for unlimited joints
    v2_tol = KERNEL_SLACK * dq_max * dq_max
    return (
        q >= q_min - q_tol
        and q <= q_max + q_tol
        and abs(dq) <= dq_max * (1.0 + KERNEL_SLACK)
        and (dq <= 0.0 or dq * dq <= 2.0 * brake * (q_max - q) + v2_tol)
        and (dq >= 0.0 or dq * dq <= 2.0 * brake * (q - q_min) + v2_tol)
    )


def bounds_loop(q, dq, params, dt, naive, lo, hi):
    """Fill ``lo``/``hi`` (m, n) for states ``q``/``dq`` (m, n); count non-finite inputs.

    ``params`` (5, n) stacks q_min, q_max, dq_max, ddq_max and w (fewer arguments
    make the compiled call cheaper to dispatch).
    """
    m, n = q.shape
    inv_dt = 1.0 / dt
    bad = 0
    for i in _prange(m):  # range, or numba's prange in the threaded compilation
        for j in range(n):
            qi = q[i, j]
            dqi = dq[i, j]
            if not (math.isfinite(qi) and math.isfinite(dqi)):
                bad += 1
                lo[i, j] = math.nan
                hi[i, j] = math.nan
                continue
            r = _joint_bounds(
                qi,
                dqi,
                params[0, j],
                params[1, j],
                params[2, j],
                params[3, j],
                params[4, j],
                dt,
                inv_dt,
                naive,
            )
            lo[i, j] = r[0]
            hi[i, j] = r[1]
    return bad


def detail_loop(q, dq, params, dt, naive, lo, hi, act_lo, act_hi, viable, conflict):
    """Like :func:`bounds_loop`, also filling the active codes and the flags."""
    m, n = q.shape
    inv_dt = 1.0 / dt
    bad = 0
    for i in range(m):
        for j in range(n):
            qi = q[i, j]
            dqi = dq[i, j]
            if not (math.isfinite(qi) and math.isfinite(dqi)):
                bad += 1
                continue
            r = _joint_bounds(
                qi,
                dqi,
                params[0, j],
                params[1, j],
                params[2, j],
                params[3, j],
                params[4, j],
                dt,
                inv_dt,
                naive,
            )
            lo[i, j] = r[0]
            hi[i, j] = r[1]
            act_lo[i, j] = r[2]
            act_hi[i, j] = r[3]
            viable[i, j] = r[4]
            conflict[i, j] = r[5]
    return bad


def viable_loop(q, dq, params, out):
    """Fill ``out`` (m, n) with kernel membership (Eq. 11) of states ``q``/``dq`` (m, n)."""
    m, n = q.shape
    for i in range(m):
        for j in range(n):
            brake = params[3, j] - params[4, j]
            out[i, j] = _in_kernel(
                q[i, j], dq[i, j], params[0, j], params[1, j], params[2, j], brake
            )


def zoh_loop(q, dq, acc, dt, q1, dq1, q_lo, q_hi, dq_abs):
    """Exact zero-order-hold step of the double integrator, with its extremes (1-D arrays).

    ``q1``/``dq1`` get the state after ``dt`` under constant ``acc`` (Eq. 4);
    ``q_lo``/``q_hi`` the position range over [0, dt] (the parabola's vertex counts
    when it falls inside the step); ``dq_abs`` the peak |velocity| (at an end).
    """
    half_dt2 = 0.5 * dt * dt
    for i in range(q.shape[0]):
        qi = q[i]
        vi = dq[i]
        ai = acc[i]
        qe = qi + dt * vi + half_dt2 * ai
        ve = vi + dt * ai
        lo = min(qi, qe)
        hi = max(qi, qe)
        if vi * ai < 0.0 and abs(vi) < dt * abs(ai):  # vertex t* = -v/a inside (0, dt)
            qv = qi - 0.5 * vi * vi / ai
            lo = min(lo, qv)
            hi = max(hi, qv)
        q1[i] = qe
        dq1[i] = ve
        q_lo[i] = lo
        q_hi[i] = hi
        dq_abs[i] = max(abs(vi), abs(ve))


#: Rows of ``shield_loop``'s ``out`` (K, m, n) and ``flags`` (4, m) buffers.
OUT_LOWER, OUT_UPPER, OUT_PROPOSED, OUT_APPLIED, OUT_ACTION = 0, 1, 2, 3, 4
OUT_ACTIVE_LOWER, OUT_ACTIVE_UPPER, OUT_VIABLE = 5, 6, 7
OUT_ROWS = 8
FLAG_CORRECTION, FLAG_INTERVENED, FLAG_VIABLE, FLAG_INVALID = 0, 1, 2, 3
FLAG_ROWS = 4


def shield_loop(q, dq, action, params, dt, naive, center, half, scale, brake_invalid, out, flags):
    """The shield for m states at once: box, action map, projection, inverse map.

    ``action`` (m, n) is in the agent's units, mapped affinely to accelerations by
    ``acc = (action - center) * ddq_max / half``. With ``scale`` False the command is
    clipped into [lower, upper]; with ``scale`` True, ``u = clip(acc / ddq_max, -1, 1)``
    is mapped onto the box: ``lower + (u + 1) / 2 (upper - lower)``. The correction is
    ``||applied / ddq_max - u||`` (finite for any finite action). A row with a
    non-finite action gets the box's strongest deceleration (``lower`` when moving
    up, ``upper`` when moving down) when ``brake_invalid``; otherwise it is counted.

    Writes ``out[OUT_*]`` (m, n) and ``flags[FLAG_*]`` (m,): correction
    ``||(applied - proposed) / ddq_max||``, intervened, all joints viable, invalid.

    Returns:
        ``(bad_states, bad_actions)``: counts of non-finite ``q``/``dq`` entries and of
        rows with a non-finite action that were not braked.
    """
    m, n = q.shape
    inv_dt = 1.0 / dt
    bad_states = 0
    bad_actions = 0
    for i in range(m):
        invalid = False
        for j in range(n):
            if not math.isfinite(action[i, j]):
                invalid = True
        if invalid and not brake_invalid:
            bad_actions += 1
        corr2 = 0.0
        intervened = invalid
        viable_all = True
        for j in range(n):
            qi = q[i, j]
            dqi = dq[i, j]
            if not (math.isfinite(qi) and math.isfinite(dqi)):
                bad_states += 1
                continue
            ddq = params[3, j]
            r = _joint_bounds(
                qi,
                dqi,
                params[0, j],
                params[1, j],
                params[2, j],
                ddq,
                params[4, j],
                dt,
                inv_dt,
                naive,
            )
            lo = r[0]
            hi = r[1]
            if invalid:
                proposed = math.nan
                if dqi > 0.0:
                    applied = lo
                elif dqi < 0.0:
                    applied = hi
                else:
                    applied = min(max(0.0, lo), hi)
            else:
                proposed = (action[i, j] - center[j]) * ddq / half[j]
                u = min(max(proposed / ddq, -1.0), 1.0)  # the proposal within the action box
                if scale:
                    applied = lo + 0.5 * (u + 1.0) * (hi - lo)
                    applied = min(max(applied, lo), hi)  # rounding must not leave the box
                else:
                    applied = min(max(proposed, lo), hi)
                # Correction from the proposal clipped to +-ddq_max: finite for any action.
                diff = applied / ddq - u
                corr2 += diff * diff
                if applied != proposed:
                    intervened = True
            viable_all = viable_all and r[4]
            out[0, i, j] = lo
            out[1, i, j] = hi
            out[2, i, j] = proposed
            out[3, i, j] = applied
            out[4, i, j] = applied * half[j] / ddq + center[j]
            out[5, i, j] = r[2]
            out[6, i, j] = r[3]
            out[7, i, j] = r[4]
        flags[0, i] = math.sqrt(corr2)
        flags[1, i] = intervened
        flags[2, i] = viable_all
        flags[3, i] = invalid
    return bad_states, bad_actions


_prange = range

try:  # pragma: no cover - exercised through both branches in CI via NUMBA_DISABLE_JIT
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

COMPILED = _numba is not None


def _pure(fn, **bindings):
    """A copy of ``fn`` whose globals resolve the helpers to their pure-Python versions."""
    return types.FunctionType(fn.__code__, {**globals(), **bindings}, fn.__name__)


#: Pure-Python versions, always available (reference, baseline and fallback).
py_in_kernel = in_kernel
py_joint_bounds = _pure(joint_bounds, _in_kernel=in_kernel)
py_bounds_loop = _pure(bounds_loop, _joint_bounds=py_joint_bounds)
py_detail_loop = _pure(detail_loop, _joint_bounds=py_joint_bounds)
py_viable_loop = _pure(viable_loop, _in_kernel=in_kernel)
py_zoh_loop = zoh_loop
py_shield_loop = _pure(shield_loop, _joint_bounds=py_joint_bounds)

if COMPILED:
    _jit = _numba.njit(cache=True, error_model="numpy")
    _in_kernel = _numba.njit(cache=True, error_model="numpy", inline="always")(in_kernel)
    in_kernel = _in_kernel
    _joint_bounds = _numba.njit(cache=True, error_model="numpy", inline="always")(joint_bounds)
    joint_bounds = _joint_bounds
    _prange = _numba.prange  # a plain range where parallel=False
    # A distinct function object and name: numba's on-disk cache is keyed by the
    # function's name, and the serial compilation must not be loaded in its place.
    bounds_loop_parallel = types.FunctionType(
        bounds_loop.__code__, globals(), "bounds_loop_parallel"
    )
    bounds_loop_parallel.__qualname__ = "bounds_loop_parallel"
    bounds_loop_parallel = _numba.njit(cache=True, error_model="numpy", parallel=True)(
        bounds_loop_parallel
    )
    bounds_loop = _jit(bounds_loop)
    detail_loop = _jit(detail_loop)
    viable_loop = _jit(viable_loop)
    zoh_loop = _jit(zoh_loop)
    shield_loop = _jit(shield_loop)
else:  # pragma: no cover
    _in_kernel = in_kernel
    _joint_bounds = joint_bounds
    bounds_loop_parallel = bounds_loop
