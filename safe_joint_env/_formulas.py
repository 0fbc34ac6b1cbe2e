"""Backend-generic, branch-free per-joint formulas: the single source of truth of the math.

Every function here is written only with arithmetic, comparisons, ``&``/``|`` on
booleans and six elementwise operations that are *not* defined in this module but
bound per backend by `instantiate`:

``minimum(a, b)``, ``maximum(a, b)``, ``sqrt(a)``, ``where(c, a, b)``, ``lnot(c)``,
``fabs(a)``.

There is no ``if`` on a value, so the same definitions run on Python/numba scalars
(the compiled kernel of `safe_joint_env._kernel`), on numpy arrays and on torch
tensors (a future backend binds ``torch.minimum``, ``torch.where``, ...). Both
branches of a ``where`` are evaluated, so every operand is kept finite or harmlessly
infinite where it is not selected (no 0/0: guarded denominators).

Equation and algorithm numbers refer to Zanolli & Del Prete, IROS 2023, with the
corrections of ``/docs/core.md`` ("Errata"); the recovery box and the slacks are
ours and derived in ``docs/core.md``.

Per-joint parameters (rows of ``params`` in the kernel, see `PARAM_ROWS`):
``q_min, q_max`` (rad, may be infinite), ``dq_max`` (rad/s), ``ddq_max`` (rad/s^2),
``w`` (the disturbance bound ``w_max``), ``brake = ddq_max - w`` (exact: Sterbenz for
``w >= ddq_max / 2``, else rounded once), ``eps_q`` (position slack, rad),
``eps_v2 = 2 brake eps_q`` ((rad/s)^2), ``eps_v`` (velocity slack, rad/s),
``paper`` (1.0: Alg. 4 verbatim outside the kernel, 0.0: the safe recovery).
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Mapping


def _unbound(*_args: object) -> object:
    raise RuntimeError("a generic formula was called unbound: use instantiate(ops)")


# Placeholders: every use goes through instantiate(), which binds a backend's versions.
minimum = maximum = sqrt = where = lnot = fabs = _unbound

# Codes of the constraint that sets a bound (mirrored by bounds.Constraint).
POSITION = 0
VELOCITY = 1
VIABILITY = 2
ACCELERATION = 3
RECOVERY = 4

#: Relative size of the kernel slack ``eps_q`` (64 units of roundoff) with respect to
#: the magnitudes that enter the rounding of a step (see `derived_params`).
KERNEL_SLACK = 2.0**-46
#: Rounding allowance per step of a braking arc, as a share of ``KERNEL_SLACK * S``:
#: one float step (Eq. 4) moves the state's stop point by at most ~2^-50 S (two
#: position roundings of half an ulp of ``q``, the velocity's rounding times
#: ``dq / brake``), and along the kernel's edge these errors ratchet outward (the
#: command is already full braking there and cannot take them back).
ARC_SLACK = 2.0**-4
#: Longest braking arc (steps) whose accumulated rounding the slack covers.
ARC_CAP = 2.0**20
#: Share of the slacks the kernel test uses: the test's own rounding (at most
#: ~5 * 2^-53 of its terms, i.e. ~2^-5 of the slack) then keeps every accepted state
#: exactly inside the kernel of the limits widened by ``eps_q`` (the documented slack).
TEST_SHARE = 0.875

#: Rows of the per-joint parameter array (P, n) the kernel reads. The first five rows
#: (limits and ``w``) are the inputs; the others follow from them by
#: `derived_params` (the kernel derives them itself when given only five rows).
P_QMIN, P_QMAX, P_DQMAX, P_DDQMAX, P_W, P_BRAKE, P_EPSQ, P_EPSV2, P_EPSV, P_PAPER, P_CTOL = range(
    11
)
PARAM_ROWS = 11


def derived_params(q_min, q_max, dq_max, ddq_max, w, dt):
    """``(brake, eps_q, eps_v2, eps_v, ctol)`` of one joint from its limits, ``w`` and ``dt``.

    ``brake = ddq_max - w`` (exact for ``w >= ddq_max / 2`` by Sterbenz' lemma, else
    within half an ulp). The position slack ``eps_q = KERNEL_SLACK * S``, with ``S`` the
    largest magnitude that enters the rounding of a step near a limit: the finite
    limits ``|q_min|, |q_max|``; the largest braking distance
    ``min(q_max - q_min, dq_max^2 / (2 brake))``; the largest step ``dt dq_max``
    amplified by ``ddq_max / brake`` (an acceleration rounded to ulps of ``ddq_max`` is
    a larger share of a smaller braking capability); and ``dt^2 ddq_max``.
    The float next state of a step is rounded, and along the kernel's edge (full
    braking) the rounding of successive steps accumulates outward: ``eps_q`` covers
    ``K = min(dq_max / (brake dt), ARC_CAP)`` steps of it (the longest braking arc),
    ``eps_q = KERNEL_SLACK * S * (1 + ARC_SLACK * K)``.
    ``eps_v2 = 2 brake eps_q`` makes the slack kernel the exact kernel of the limits
    widened by ``eps_q``; ``eps_v = KERNEL_SLACK * dq_max``. The kernel test uses
    ``TEST_SHARE`` of these, so that its own rounding cannot accept a state outside the
    kernel widened by ``eps_q``. ``ctol``: crossings of the raw bounds up to
    ``KERNEL_SLACK * ddq_max + 2 eps_q / dt^2`` (the acceleration that moves the
    position by ``eps_q`` within a step) are rounding, not a conflict.
    ``dt = 0`` leaves out the step terms (a test without a control period).
    """
    brake = ddq_max - w
    inf = 1.0e308 * 10.0
    mag = maximum(
        where(fabs(q_min) < inf, fabs(q_min), 0.0), where(fabs(q_max) < inf, fabs(q_max), 0.0)
    )
    dist = minimum(q_max - q_min, dq_max * dq_max / (2.0 * brake))
    scale = maximum(maximum(mag, dist), maximum(dt * dq_max * (ddq_max / brake), dt * dt * ddq_max))
    pos_dt = where(dt > 0.0, dt, 1.0)
    arc = where(dt > 0.0, minimum(dq_max / (brake * pos_dt), ARC_CAP), 0.0)
    eps_q = KERNEL_SLACK * scale * (1.0 + ARC_SLACK * arc)
    ctol = KERNEL_SLACK * ddq_max + where(dt > 0.0, 2.0 * eps_q / (pos_dt * pos_dt), 0.0)
    return brake, eps_q, 2.0 * brake * eps_q, KERNEL_SLACK * dq_max, ctol


def state_margin_coefficients(dt: float) -> tuple[float, float]:
    """``(k_q, k_dq) = (2 KERNEL_SLACK / dt^2, 2 KERNEL_SLACK / dt)`` (plain floats, ``dt > 0``).

    The float32 path's inward margin is ``ctol + k_q |q| + k_dq |dq|``: the rounding of
    the step terms of a state far from the origin, as an acceleration over one step
    (the same form as ``ctol``'s ``2 eps_q / dt^2``).
    """
    return 2.0 * KERNEL_SLACK / (dt * dt), 2.0 * KERNEL_SLACK / dt


def kernel_sides(q, dq, q_min, q_max, dq_max, brake, eps_q, eps_v2, eps_v):
    """Upper-side and lower-side membership of the robust kernel, Eq. (9)-(11), with slack.

    ``up_ok``: ``q <= q_max`` and ``dq <= dq_max`` and ``dq <= sqrt(2 brake (q_max - q))``;
    ``down_ok`` the mirror. The square roots are tested squared (exact for the sign
    cases). The slacks are those of the kernel of the limits widened by ``eps_q``:
    ``eps_v2 = 2 brake eps_q`` is the squared-velocity equivalent of ``eps_q``; the
    test uses ``TEST_SHARE`` of them, so that every state it accepts (after its own
    rounding) is exactly inside the kernel widened by ``eps_q`` and ``eps_v``.
    """
    tq = TEST_SHARE * eps_q
    tv = TEST_SHARE * eps_v
    tv2 = TEST_SHARE * eps_v2
    up_ok = (
        (q <= q_max + tq)
        & (dq <= dq_max + tv)
        & ((dq <= 0.0) | (dq * dq <= 2.0 * brake * (q_max - q) + tv2))
    )
    down_ok = (
        (q >= q_min - tq)
        & (dq >= -dq_max - tv)
        & ((dq >= 0.0) | (dq * dq <= 2.0 * brake * (q - q_min) + tv2))
    )
    return up_ok, down_ok


def stop_decel(q, dq, q_min, q_max):
    """``dq^2 / (2 d)``, d the distance to the limit dq points to (0 where d == 0).

    The deceleration that stops exactly at that limit (Alg. 1's ``q2``); one division
    serves both sides, since each side only uses it when dq points to it.
    """
    d = where(dq >= 0.0, maximum(q_max, q) - q, q - minimum(q_min, q))
    den = 2.0 * d
    return where(den > 0.0, dq * dq / where(den > 0.0, den, 1.0), 0.0)


def upper_side(q, dq, q_max, dq_max, ddq_max, w, brake, dt, inv_dt, stop, with_codes):
    """Upper bound of the commanded acceleration from the upper-side constraints, Alg. 1-3.

    The upper limit is ``max(q_max, q)``: equal to ``q_max`` inside, the current
    position past it (the recovery's "no worse than now"). Returns ``(upper, code)``.
    """
    qm = maximum(q_max, q)
    d = qm - q  # >= 0, +inf for an unlimited side
    # Velocity, Eq. (32) with errata 3 (dq_max).
    vel = (dq_max - dq) * inv_dt - w
    # Alg. 1 (errata 1, 2): q(t) <= q_max on the whole step, gamma = ddq + w.
    pos3 = 2.0 * (d - dt * dq) * inv_dt * inv_dt
    g1 = -dq * inv_dt  # gamma that puts the parabola's vertex at t = dt
    # Viable means dq^2 <= 2 brake d, so g2 >= -brake exactly; the clamp absorbs rounding.
    # At d == 0 (errata 2): 0 for dq == 0, else -brake (such a state is not viable).
    g2 = where(d > 0.0, maximum(-stop, -brake), where(dq == 0.0, 0.0, -brake))
    pos = where((dq >= 0.0) & (pos3 <= g1), minimum(g1, g2), pos3) - w
    # Alg. 2, cancellation-free: b^2 - 4 dt^2 c = dt^2 brake (brake dt^2 + 8 d - 4 dt dq),
    # root (-b + sqrt(.)) / (2 dt^2) = (sqrt(brake D) - 2 dq - brake dt) / (2 dt).
    big_d = maximum(brake * dt * dt + 8.0 * d - 4.0 * dt * dq, 0.0)
    via = maximum(g1, (sqrt(brake * big_d) - (2.0 * dq + brake * dt)) * (0.5 * inv_dt)) - w
    hi = minimum(minimum(ddq_max, pos), minimum(vel, via))
    code = ACCELERATION
    if with_codes:  # a static flag (not a per-joint branch): the codes cost nothing otherwise
        code = where(
            ddq_max == hi, code, where(pos == hi, POSITION, where(vel == hi, VELOCITY, VIABILITY))
        )
    return hi, code


def lower_side(q, dq, q_min, dq_max, ddq_max, w, brake, dt, inv_dt, stop, with_codes):
    """Mirror of `upper_side`: lower bound from the lower-side constraints.

    The lower limit is ``min(q_min, q)``. Alg. 2's lower root, cancellation-free:
    ``b^2 - 4 dt^2 c = dt^2 brake (brake dt^2 + 8 (q - q_min) + 4 dt dq)`` and
    ``(-b - sqrt(.)) / (2 dt^2) = (brake dt - 2 dq - sqrt(brake D')) / (2 dt)``.
    """
    qn = minimum(q_min, q)
    d = q - qn
    vel = (-dq_max - dq) * inv_dt + w
    pos3 = 2.0 * (-d - dt * dq) * inv_dt * inv_dt
    g1 = -dq * inv_dt
    g2 = where(d > 0.0, minimum(stop, brake), where(dq == 0.0, 0.0, brake))
    pos = where((dq < 0.0) & (pos3 >= g1), maximum(g1, g2), pos3) + w
    big_d = maximum(brake * dt * dt + 8.0 * d + 4.0 * dt * dq, 0.0)
    via = minimum(g1, (brake * dt - 2.0 * dq - sqrt(brake * big_d)) * (0.5 * inv_dt)) + w
    lo = maximum(maximum(-ddq_max, pos), maximum(vel, via))
    code = ACCELERATION
    if with_codes:
        code = where(
            -ddq_max == lo, code, where(pos == lo, POSITION, where(vel == lo, VELOCITY, VIABILITY))
        )
    return lo, code


def viability_box(q, dq, q_min, q_max, dq_max, ddq_max, w, brake, eps_q, eps_v2, eps_v, paper, ctol,
                  dt, inv_dt, with_codes):  # fmt: skip
    """The box of one joint: Alg. 3 in the kernel, the recovery box outside.

    Returns ``(lower, upper, code_lower, code_upper, viable, conflict)``; always
    ``-ddq_max <= lower <= upper <= ddq_max``. Outside the kernel the box is one point:
    ``paper`` (> 0.5) selects Alg. 4 verbatim, otherwise the safe recovery (ours,
    ``docs/core.md``): a joint in trouble on its upper side (past ``q_max``, above
    ``dq_max``, or too fast to stop before ``q_max``) gets the lowest command the
    lower-side constraints allow, the mirror for the lower side; in trouble on both
    sides, the side it moves toward wins (velocity first).
    """
    stop = stop_decel(q, dq, q_min, q_max)
    lo, code_lo = lower_side(q, dq, q_min, dq_max, ddq_max, w, brake, dt, inv_dt, stop, with_codes)
    hi, code_hi = upper_side(q, dq, q_max, dq_max, ddq_max, w, brake, dt, inv_dt, stop, with_codes)
    up_ok, down_ok = kernel_sides(q, dq, q_min, q_max, dq_max, brake, eps_q, eps_v2, eps_v)
    viable = up_ok & down_ok
    # In the kernel: Alg. 3; crossed raw bounds (rounding at the kernel's edge) collapse.
    crossed = lo > hi
    conflict = viable & (lo - hi > ctol)
    mid = minimum(maximum(0.5 * (lo + hi), -ddq_max), ddq_max)
    # Outside: the safe recovery or Alg. 4.
    go_down = lnot(up_ok) & (down_ok | (dq > 0.0))
    rec = where(go_down, minimum(lo, ddq_max), maximum(hi, -ddq_max))
    alg4 = where(((dq >= 0.0) & (q >= q_min)) | (q >= q_max), -ddq_max, ddq_max)
    rec = where(paper > 0.5, alg4, rec)
    box_lo = where(viable, where(crossed, mid, lo), rec)
    box_hi = where(viable, where(crossed, mid, hi), rec)
    if with_codes:
        code_lo = where(viable, code_lo, RECOVERY)
        code_hi = where(viable, code_hi, RECOVERY)
    return box_lo, box_hi, code_lo, code_hi, viable, conflict


def naive_box(q, dq, q_min, q_max, dq_max, ddq_max, w, dt, inv_dt, with_codes):
    """Eq. (2), each term tightened by ``w``, clipped into +-ddq_max.

    The sides may cross (see `collapse`). Returns ``(lo, hi, code_lo, code_hi)``.
    """
    vel_lo = (-dq_max - dq) * inv_dt + w
    vel_hi = (dq_max - dq) * inv_dt - w
    pos_hi = 2.0 * (q_max - q - dt * dq) * inv_dt * inv_dt - w
    pos_lo = 2.0 * (q_min - q - dt * dq) * inv_dt * inv_dt + w
    lo = maximum(maximum(-ddq_max, vel_lo), pos_lo)
    hi = minimum(minimum(ddq_max, vel_hi), pos_hi)
    code_lo = ACCELERATION
    code_hi = ACCELERATION
    if with_codes:
        code_lo = where(-ddq_max == lo, code_lo, where(vel_lo == lo, VELOCITY, POSITION))
        code_hi = where(ddq_max == hi, code_hi, where(vel_hi == hi, VELOCITY, POSITION))
    return minimum(lo, ddq_max), maximum(hi, -ddq_max), code_lo, code_hi


def collapse(lo, hi, ddq_max):
    """Crossed bounds (the naive method's conflicts) -> their midpoint within +-ddq_max."""
    mid = minimum(maximum(0.5 * (lo + hi), -ddq_max), ddq_max)
    crossed = lo > hi
    return where(crossed, mid, lo), where(crossed, mid, hi), crossed


#: The generic definitions, in dependency order (a function may call earlier ones).
GENERIC: tuple[Callable, ...] = (
    derived_params,
    kernel_sides,
    stop_decel,
    upper_side,
    lower_side,
    viability_box,
    naive_box,
    collapse,
)
OP_NAMES = ("minimum", "maximum", "sqrt", "where", "lnot", "fabs")


def _s_where(c, a, b):
    return a if c else b


def _s_lnot(c):
    return not c


#: The scalar ops that are Python functions of one line (numba inlines them in place).
TINY_OPS: tuple[Callable, ...] = (_s_where, _s_lnot)

#: Scalar operations (plain Python, and what numba compiles).
SCALAR_OPS: dict[str, Callable] = {
    "minimum": min,
    "maximum": max,
    "sqrt": math.sqrt,
    "where": _s_where,
    "lnot": _s_lnot,
    "fabs": abs,
}


def ops_of(xp: object) -> dict[str, Callable]:
    """The six operations from an array namespace (numpy, torch, ...).

    ``xp`` must have ``minimum, maximum, sqrt, where, logical_not, abs``.
    """
    return {
        "minimum": xp.minimum,
        "maximum": xp.maximum,
        "sqrt": xp.sqrt,
        "where": xp.where,
        "lnot": xp.logical_not,
        "fabs": xp.abs,
    }


def instantiate(
    ops: Mapping[str, Callable], wrap: Callable[[Callable], Callable] | None = None
) -> types.SimpleNamespace:
    """Bind the generic definitions to a backend's elementwise operations.

    Args:
        ops: ``minimum, maximum, sqrt, where, lnot, fabs`` for the backend (e.g.
            ``torch.minimum, torch.maximum, torch.sqrt, torch.where,
            torch.logical_not, torch.abs``).
        wrap: Optional decorator applied to each bound function and to the scalar
            ops (``numba.njit`` for the compiled kernel).

    Returns:
        A namespace with one attribute per generic function (``viability_box``, ...).
    """
    missing = [k for k in OP_NAMES if k not in ops]
    if missing:
        raise ValueError(f"Expected ops to define {OP_NAMES}, missing {missing}")
    env: dict[str, object] = {**globals()}
    for k in OP_NAMES:
        op = ops[k]
        # Python-level helpers (the scalar where/lnot) are compiled too; builtins are not.
        env[k] = wrap(op) if wrap is not None and isinstance(op, types.FunctionType) else op
    out = {}
    for fn in GENERIC:
        bound = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__)
        bound.__qualname__ = fn.__qualname__
        bound.__doc__ = fn.__doc__
        bound = wrap(bound) if wrap is not None else bound
        env[fn.__name__] = bound
        out[fn.__name__] = bound
    return types.SimpleNamespace(**out)
