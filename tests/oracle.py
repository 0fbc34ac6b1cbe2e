"""Independent checks of the bounds: simulate the step, look at the trajectory.

Nothing here reuses the library's formulas: the step is the double integrator
(Eq. 4) and the kernel test is Eq. (11) written out again in numpy, in its
squared (square-root free) form with an explicit tolerance.
"""

from __future__ import annotations

import numpy as np

from safe_joint_env import JointLimits


def step(q, dq, a, w, dt):
    """State after holding acceleration ``a + w`` for ``dt`` (Eq. 4)."""
    g = a + w
    return q + dt * dq + 0.5 * dt * dt * g, dq + dt * g


def position_range(q, dq, a, w, dt):
    """Min and max position over the continuous step t in [0, dt]."""
    g = np.asarray(a + w, dtype=float)
    q1, _ = step(q, dq, a, w, dt)
    lo = np.minimum(q, q1)
    hi = np.maximum(q, q1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_star = np.where(g != 0.0, -dq / np.where(g != 0.0, g, 1.0), -1.0)
        inside = (t_star > 0.0) & (t_star < dt)
        t_star = np.where(inside, t_star, 0.0)
        q_star = q + t_star * dq + 0.5 * t_star**2 * g
    lo = np.where(inside, np.minimum(lo, q_star), lo)
    hi = np.where(inside, np.maximum(hi, q_star), hi)
    return lo, hi


def kernel_excess(q, dq, lim: JointLimits, w_max):
    """How far a state is outside the robust kernel (<= 0 inside), per element.

    The largest of: position excess, velocity excess, and the squared viability
    excess ``dq^2 - 2 (ddq_max - w_max) * distance`` on the side dq points to.
    """
    brake = lim.ddq_max - w_max
    e_pos = np.maximum(q - lim.q_max, lim.q_min - q)
    e_vel = np.abs(dq) - lim.dq_max
    with np.errstate(invalid="ignore"):
        up = np.where(dq > 0, dq * dq - 2.0 * brake * (lim.q_max - q), -np.inf)
        dn = np.where(dq < 0, dq * dq - 2.0 * brake * (q - lim.q_min), -np.inf)
    up = np.where(np.isnan(up), -np.inf, up)
    dn = np.where(np.isnan(dn), -np.inf, dn)
    return np.maximum(np.maximum(e_pos, e_vel), np.maximum(up, dn))


def step_excess(q, dq, a, w, dt, lim: JointLimits, w_max):
    """Largest violation of one step: continuous-time limits, or next state outside the kernel."""
    lo, hi = position_range(q, dq, a, w, dt)
    q1, dq1 = step(q, dq, a, w, dt)
    e_pos = np.maximum(hi - lim.q_max, lim.q_min - lo)
    e_vel = np.maximum(np.abs(dq), np.abs(dq1)) - lim.dq_max
    e_ker = kernel_excess(q1, dq1, lim, w_max)
    return np.maximum(np.maximum(e_pos, e_vel), e_ker)


def sample_viable(rng, lim: JointLimits, w_max, m, boundary_share=0.2):
    """``m`` states (m, n) in the robust kernel, a share of them on its boundary."""
    n = lim.n
    span_lo = np.where(np.isfinite(lim.q_min), lim.q_min, -10.0)
    span_hi = np.where(np.isfinite(lim.q_max), lim.q_max, 10.0)
    u = rng.uniform(0.0, 1.0, (m, n))
    k = int(m * boundary_share) // 4
    u[:k] = 0.0
    u[k : 2 * k] = 1.0
    q = span_lo + (span_hi - span_lo) * u
    brake = lim.ddq_max - w_max
    with np.errstate(invalid="ignore"):
        v_hi = np.minimum(lim.dq_max, np.sqrt(2.0 * brake * np.maximum(lim.q_max - q, 0.0)))
        v_lo = np.maximum(-lim.dq_max, -np.sqrt(2.0 * brake * np.maximum(q - lim.q_min, 0.0)))
    f = rng.uniform(0.0, 1.0, (m, n))
    f[2 * k : 3 * k] = 1.0
    f[3 * k : 4 * k] = 0.0
    dq = v_lo + (v_hi - v_lo) * f
    # Keep only states the exact test accepts (rounding can push a sqrt boundary out).
    ok = kernel_excess(q, dq, lim, w_max) <= 0.0
    dq = np.where(ok, dq, 0.0)
    q = np.where(ok, q, 0.5 * (span_lo + span_hi))
    return q, dq


# ----------------------------------------------------------------- recovery (issue 9)
def _sup_upper_position(q, dq, q_max, dt, w_max):
    """Largest command keeping ``q(t) <= q_max`` on [0, dt] for ``w = +w_max`` (-inf: none).

    From first principles: ``a <= f(t) = 2 (q_max - q - t dq) / t^2 - w_max`` for all
    t in (0, dt]; f is minimal at t = dt or at its stationary point
    ``t* = 2 (q_max - q) / dq`` (dq > 0), where ``f(t*) = -dq^2 / (2 (q_max - q)) - w_max``.
    """
    d = q_max - q
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        f_end = 2.0 * (d - dt * dq) / (dt * dt) - w_max
        t_star = np.where(dq > 0, 2.0 * d / np.where(dq > 0, dq, 1.0), np.inf)
        f_star = np.where(d > 0, -dq * dq / (2.0 * np.where(d > 0, d, 1.0)), -np.inf) - w_max
    sup = np.where((t_star > 0) & (t_star < dt), np.minimum(f_end, f_star), f_end)
    sup = np.where(d < 0, -np.inf, sup)
    sup = np.where((d == 0) & (dq > 0), -np.inf, sup)
    return np.where(np.isinf(q_max), np.inf, sup)


def keepable(q, dq, w_max, dt, lim: JointLimits):
    """Which limits some command in [-ddq_max, ddq_max] keeps over the next step, robustly.

    Independent of the library's code: velocity by its closed form (velocity is
    linear in t), position by :func:`_sup_upper_position` (and its mirror). Velocity
    first: a position limit counts as keepable only if a command keeps it *and* both
    velocity limits (when those are keepable).

    Returns ``(vel_ok, qhi_ok, qlo_ok)``, boolean arrays of the state's shape.
    """
    A = lim.ddq_max
    a_vlo = np.maximum((-lim.dq_max - dq) / dt + w_max, -A)
    a_vhi = np.minimum((lim.dq_max - dq) / dt - w_max, A)
    vel_ok = a_vlo <= a_vhi
    a_qhi = _sup_upper_position(q, dq, lim.q_max, dt, w_max)
    a_qlo = -_sup_upper_position(-q, -dq, -lim.q_min, dt, w_max)
    lo_v = np.where(vel_ok, a_vlo, -A)
    hi_v = np.where(vel_ok, a_vhi, A)
    qhi_ok = a_qhi >= lo_v
    qlo_ok = a_qlo <= hi_v
    return vel_ok, qhi_ok, qlo_ok


def recovery_steps_bound(q, dq, w_max, dt, lim: JointLimits):
    """Proven number of steps of the safe recovery back into the kernel (docs/core.md).

    For a joint in trouble on one side only (mirrored for the lower side): with
    ``B = ddq_max - w_max`` the recovery brakes at ``-ddq_max`` while ``dq > 0``
    (net deceleration >= B): at most ``k1 = ceil(dq+ / (dt B))`` steps, after which the
    position exceeds ``q_max`` by at most ``e = q + dq+^2 / (2 B) - q_max``. Then the
    inward speed at the start of the j-th step is at least ``s_j = min(j dt B, v_c)``
    with ``v_c = min(dq_max, sqrt(2 B (q_r - dt dq_max - dt^2 (ddq_max + w_max) / 2)))
    - 2 dt w_max``: the command is ``-ddq_max`` (speed +dt B at least), or the robust
    velocity bound (speed >= dq_max - 2 dt w_max), or the lower viability bound, whose
    next state under ``-w_max`` is on the lower kernel's edge at a distance >= the
    square root's argument from q_min (so the speed under ``+w_max`` is >= v_c). The
    position falls by at least ``dt s_j`` per step: the bound is ``k1`` plus the first
    ``k`` with ``dt (s_0 + ... + s_{k-1}) >= e``, plus one step. Returns None where
    ``v_c <= 0`` (large multistep disturbances on short ranges: no proven bound, the
    return is then only slow, not excluded). Scalar inputs.
    """
    B = float(lim.ddq_max[0] - w_max)
    up = (
        (q > lim.q_max[0])
        or dq > lim.dq_max[0]
        or (dq > 0 and dq * dq > 2 * B * (lim.q_max[0] - q))
    )
    down = (
        (q < lim.q_min[0])
        or dq < -lim.dq_max[0]
        or (dq < 0 and dq * dq > 2 * B * (q - lim.q_min[0]))
    )
    if up and down:
        # Both sides: the side the joint moves toward is handled first (velocity first),
        # then the other side's limit, from rest at the start position at worst.
        first = _side_bound(q, dq, w_max, dt, lim, dq > 0)
        second = _side_bound(q, 0.0, w_max, dt, lim, dq <= 0)
        return None if first is None or second is None else first + second
    return _side_bound(q, dq, w_max, dt, lim, up)


def _side_bound(q, dq, w_max, dt, lim, up):
    B = float(lim.ddq_max[0] - w_max)
    if not up:  # mirror
        m = JointLimits(-lim.q_max, -lim.q_min, lim.dq_max, lim.ddq_max)
        return _side_bound(-q, -dq, w_max, dt, m, True)
    dqp = max(dq, 0.0)
    k1 = int(np.ceil(dqp / (dt * B)))
    e = q + dqp * dqp / (2 * B) - float(lim.q_max[0])
    q_r = float(lim.q_max[0] - lim.q_min[0])
    A = float(lim.ddq_max[0])
    reach = q_r - dt * float(lim.dq_max[0]) - 0.5 * dt * dt * (A + w_max)
    v_c = min(float(lim.dq_max[0]), np.sqrt(2 * B * max(reach, 0.0))) - 2 * dt * w_max
    if v_c <= 0.0:
        return None
    k, covered = 0, 0.0
    while covered < e:
        covered += dt * min(k * dt * B, v_c)
        k += 1
    return k1 + k + 1


# ---------------------------------------------------------- exact (rational) evaluation
def _F(x):
    from fractions import Fraction

    return Fraction(float(x))


def exact_step_excess(q, dq, a, w, dt, lim: JointLimits, w_max):
    """:func:`step_excess` of one joint in exact rational arithmetic (rad; float result).

    The position excess over the continuous step and the next state's kernel excess
    expressed as a distance (squared-velocity excess / (2 brake)), both exact for the
    float inputs, so the check does not share the rounding it judges.
    """
    Q, V, G, H = _F(q), _F(dq), _F(a) + _F(w), _F(dt)
    Q1 = Q + H * V + H * H * G / 2
    V1 = V + H * G
    lo, hi = min(Q, Q1), max(Q, Q1)
    if G != 0:
        t = -V / G
        if 0 < t < H:
            qs = Q + t * V + t * t * G / 2
            lo, hi = min(lo, qs), max(hi, qs)
    ex = []
    if np.isfinite(lim.q_max[0]):
        ex.append(hi - _F(lim.q_max[0]))
    if np.isfinite(lim.q_min[0]):
        ex.append(_F(lim.q_min[0]) - lo)
    ex.append(max(abs(V), abs(V1)) - _F(lim.dq_max[0]))
    ex.append(_F(exact_kernel_excess(Q1, V1, lim, w_max, exact=True)))
    return float(max(ex))


def exact_kernel_excess(q, dq, lim: JointLimits, w_max, exact=False, velocity=True):
    """Distance-like excess of a state outside the robust kernel (<= 0 inside), exactly.

    Position excess, velocity excess (rad/s; left out with ``velocity=False``), and
    ``(dq^2 - 2 brake d) / (2 brake)`` on the side dq points to (a distance, rad).
    """
    from fractions import Fraction

    Q = q if isinstance(q, Fraction) else _F(q)
    V = dq if isinstance(dq, Fraction) else _F(dq)
    brake = _F(lim.ddq_max[0]) - _F(w_max)
    ex = [abs(V) - _F(lim.dq_max[0])] if velocity else [Fraction(-(2**1000))]
    if np.isfinite(lim.q_max[0]):
        ex.append(Q - _F(lim.q_max[0]))
        if V > 0:
            ex.append((V * V - 2 * brake * (_F(lim.q_max[0]) - Q)) / (2 * brake))
    if np.isfinite(lim.q_min[0]):
        ex.append(_F(lim.q_min[0]) - Q)
        if V < 0:
            ex.append((V * V - 2 * brake * (Q - _F(lim.q_min[0]))) / (2 * brake))
    m = max(ex)
    return m if exact else float(m)


def exact_step_parts(q, dq, a, w, dt, lim: JointLimits, w_max, *, as_float: bool = True):
    """``(position, velocity, kernel)`` excesses of one step, exactly (floats; <= 0: kept).

    Position over the continuous step past either limit (rad), velocity past dq_max at
    either end (rad/s), and the next state's kernel excess as a distance (rad).
    ``as_float=False`` returns the exact values (Fractions; ``-inf`` without position
    limits): a positive excess below float64's smallest subnormal is not 0 there.
    """
    Q, V, G, H = _F(q), _F(dq), _F(a) + _F(w), _F(dt)
    Q1 = Q + H * V + H * H * G / 2
    V1 = V + H * G
    lo, hi = min(Q, Q1), max(Q, Q1)
    if G != 0:
        t = -V / G
        if 0 < t < H:
            qs = Q + t * V + t * t * G / 2
            lo, hi = min(lo, qs), max(hi, qs)
    pos = []
    if np.isfinite(lim.q_max[0]):
        pos.append(hi - _F(lim.q_max[0]))
    if np.isfinite(lim.q_min[0]):
        pos.append(_F(lim.q_min[0]) - lo)
    vel = max(abs(V), abs(V1)) - _F(lim.dq_max[0])
    ker = exact_kernel_excess(Q1, V1, lim, w_max, exact=True, velocity=False)
    parts = (max(pos) if pos else -np.inf, vel, ker)
    return tuple(float(x) for x in parts) if as_float else parts
