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
