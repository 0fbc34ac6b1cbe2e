"""The float32 box with a bound of its own rounding: the sound float32 path's fast screen.

The box of Alg. 1-3 (`safe_joint_env._formulas`' ``upper_side``, ``lower_side`` and
``kernel_sides``) evaluated in float32 alongside a rigorous bound ``e`` of each
intermediate's distance from the same expression in exact arithmetic, on the exact
float64 parameters (running error analysis: a sum carries its operands' bounds, a
product ``|a| e_b + |b| e_a + e_a e_b``, a quotient and a square root theirs, and every
operation adds ``R`` times its result plus ``TINY``). ``R = 2^-20`` is eight float32
ulps, so it also covers hardware whose division or square root is not correctly rounded
(a GPU's approximate ones); accumulated bounds are inflated by ``K`` where they are
used, which covers their own float32 rounding and the float64 evaluation's (at most
``2^-53`` of the same magnitudes where ours has ``2^-20``).

A state is *screened* where the evaluation decides everything surely: the kernel test's
six comparisons hold with a margin larger than their bound, each side's branch (the
vertex of Alg. 1 inside the step, ``d > 0``) is taken on a margin larger than its
bound, and the box ``[lo + E + m, hi - E - m]`` (``E`` the bounds, ``m`` the float64
path's margin) is non-empty. Then the exact box of the float64 path moved inward by
``m`` contains the screened box, which is therefore exactly safe by the same argument
(docs/guarantees.md); every other state (outside the kernel, at its edge, thin boxes,
non-finite) goes to the float64 evaluation. Only float32 states: a float64 state would
be rounded first, an error of the state itself.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from safe_joint_env import _formulas as f

#: Rounding allowance per float32 operation, relative to its result (8 ulps).
R = 2.0**-20
#: Inflation of an accumulated bound where it is used (its own float32 rounding).
K = 1.0 + 2.0**-8
#: Absolute allowance per operation (float32 underflow: at most 2^-150).
TINY = 2.0**-140
#: Largest share of its width the screen may take off a box (else float64 evaluates it).
_THIN = 2.0**-7
#: Relative error of a float64 constant derived in float64 (a few roundings).
_REL64 = 2.0**-50

_NAMES = (
    "q_min", "q_max", "dq_max", "ddq", "w", "brake", "two_brake", "tq", "tv", "tv2",
    "bdt2", "bdt", "ctol", "a_out",
)  # fmt: skip


class ScreenParams(NamedTuple):
    """float32 parameter columns ``(n, 1)`` (values ``v``, bounds ``e``) and scalars."""

    v: dict[str, torch.Tensor]
    e: dict[str, torch.Tensor]
    s: dict[str, float]  # scalar float32 values (as Python floats: converted exactly)
    se: dict[str, float]  # their bounds


def _f32_up(x: np.ndarray) -> np.ndarray:
    """The smallest float32 values >= ``x`` (>= 0 inputs; as float64)."""
    v = np.asarray(x, dtype=np.float64).astype(np.float32)
    v = np.where(v.astype(np.float64) < x, np.nextafter(v, np.float32(np.inf)), v)
    return v.astype(np.float64)


def _split(x: np.ndarray, derived: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(float32 value, bound of its distance from x)``; infinite values are exact."""
    x = np.asarray(x, dtype=np.float64)
    v = x.astype(np.float32).astype(np.float64)
    fin = np.isfinite(x)
    err = np.abs(np.where(fin, v, 0.0) - np.where(fin, x, 0.0))
    if derived:
        err = err + _REL64 * np.where(fin, np.abs(x), 0.0)
    return v, _f32_up(err)


def screen_params(
    p64: np.ndarray, dt: float, inv_dt: float, a_out: np.ndarray, device: torch.device
) -> ScreenParams:
    """The screen's constants from the float64 kernel rows ``p64`` (``_formulas.P_*``)."""
    brake = p64[f.P_BRAKE]
    rows = {
        "q_min": (p64[f.P_QMIN], False),
        "q_max": (p64[f.P_QMAX], False),
        "dq_max": (p64[f.P_DQMAX], False),
        "ddq": (p64[f.P_DDQMAX], False),
        "w": (p64[f.P_W], False),
        "brake": (brake, False),
        "two_brake": (2.0 * brake, False),
        "tq": (f.TEST_SHARE * p64[f.P_EPSQ], False),
        "tv": (f.TEST_SHARE * p64[f.P_EPSV], False),
        "tv2": (f.TEST_SHARE * p64[f.P_EPSV2], False),
        "bdt2": (brake * dt * dt, True),
        "bdt": (brake * dt, True),
    }
    v, e = {}, {}
    col = lambda x: torch.as_tensor(x, dtype=torch.float32, device=device)[:, None]  # noqa: E731
    for k, (x, derived) in rows.items():
        val, err = _split(x, derived)
        v[k], e[k] = col(val), col(err)
    v["ctol"] = col(_f32_up(p64[f.P_CTOL] * (1.0 + _REL64)))
    v["a_out"] = col(a_out)
    s, se = {}, {}
    scalars = {
        "dt": (dt, False),
        "four_dt": (4.0 * dt, False),
        "inv": (inv_dt, False),
        "c2": (2.0 * inv_dt * inv_dt, True),
        "half": (0.5 * inv_dt, False),
    }
    for k, (x, derived) in scalars.items():
        val, err = _split(np.array(x), derived)
        s[k], se[k] = float(val), float(err)
    s["k_q"] = float(_f32_up(np.array(2.0 * f.KERNEL_SLACK / (dt * dt) * (1.0 + _REL64))))
    s["k_dq"] = float(_f32_up(np.array(2.0 * f.KERNEL_SLACK / dt * (1.0 + _REL64))))
    return ScreenParams(v, e, s, se)


# ---------------------------------------------------------------- error algebra
def _r(v: torch.Tensor) -> torch.Tensor:
    return R * v.abs() + TINY


def _fin(v: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """Bounds of infinite values (an unlimited side) are 0: they only ever lose a min/max."""
    return torch.where(torch.isfinite(v), e, 0.0)


def _add(a, ea, b, eb):
    v = a + b
    return v, ea + eb + _r(v)


def _sub(a, ea, b, eb):
    v = a - b
    return v, ea + eb + _r(v)


def _mul(a, ea, b, eb):
    v = a * b
    return v, a.abs() * eb + b.abs() * ea + ea * eb + _r(v)


def _mul_s(a, ea, c: float, ec: float):
    v = a * c
    return v, a.abs() * ec + abs(c) * ea + ea * ec + _r(v)


def _sqrt(x, ex):
    """``sqrt(x)`` for ``x >= 0``: ``|sqrt(x') - sqrt(x)| <= min(e / sqrt(x), sqrt(e))``."""
    v = torch.sqrt(x)
    return v, torch.minimum(ex / v, torch.sqrt(ex)) + _r(v)


def _low_end(v, e):
    """A float32 value <= every value within ``e`` of ``v`` (infinite ``v`` kept)."""
    return torch.where(torch.isfinite(v), v - (K * e + R * v.abs()), v)


def _high_end(v, e):
    return torch.where(torch.isfinite(v), v + (K * e + R * v.abs()), v)


def _surely_positive(v, e):
    """``v`` and every value within ``e`` of it are > 0 (``inf`` is)."""
    return torch.isposinf(v) | (v - K * e > R * v.abs())


def _apart(a, ea, b, eb):
    """``a`` and ``b`` compare the same way as their exact values."""
    return torch.isinf(a) | ((a - b).abs() > K * (ea + eb) + R * (a.abs() + b.abs()))


# ---------------------------------------------------------------- the screen
def screened_box(
    q: torch.Tensor, dq: torch.Tensor, c: ScreenParams
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(low, high, ok)`` of float32 states ``(n, batch)``: the certified box where ``ok``.

    ``low``/``high`` are float32 and inside ``+-a_out`` where ``ok``; elsewhere
    meaningless (the caller evaluates those states in float64).
    """
    v, e, s, se = c
    dt, e_dt = s["dt"], se["dt"]
    inv, e_inv = s["inv"], se["inv"]
    aq, adq = q.abs(), dq.abs()
    # Shared terms: the step's position change, g1 = -dq / dt, the stop deceleration.
    a, e_a = dq * dt, adq * e_dt + _r(dq * dt)
    g1, e_g1 = _mul_s(-dq, 0.0, inv, e_inv)
    qm = torch.maximum(v["q_max"], q)
    d_up = qm - q
    e_up = _fin(d_up, e["q_max"] + _r(d_up))
    qn = torch.minimum(v["q_min"], q)
    d_lo = q - qn
    e_lo = _fin(d_lo, e["q_min"] + _r(d_lo))
    pos_dq = dq >= 0.0
    d_sel = torch.where(pos_dq, d_up, d_lo)
    e_sel = torch.where(pos_dq, e_up, e_lo)
    num = dq * dq
    e_num = _r(num)
    den_ok = d_sel > K * e_sel
    den = torch.where(den_ok, 2.0 * d_sel, 1.0)
    stop = torch.where(den_ok, num / den, 0.0)
    e_stop = torch.where(
        den_ok, (e_num + stop * 2.0 * e_sel) / (den - 2.0 * e_sel) + _r(stop), torch.inf
    )
    e_stop = _fin(stop, e_stop)  # d = inf: stop = 0 exactly

    # ------------------------------------------------------------ upper side
    t, et = _sub(v["dq_max"], e["dq_max"], dq, 0.0)
    t, et = _mul_s(t, et, inv, e_inv)
    vel_hi, e_vel_hi = _sub(t, et, v["w"], e["w"])
    b, eb = _sub(d_up, e_up, a, e_a)
    pos3, e_pos3 = _mul_s(b, eb, s["c2"], se["c2"])
    e_pos3 = _fin(pos3, e_pos3)
    g2 = torch.where(
        d_up > 0.0,
        torch.maximum(-stop, -v["brake"]),
        torch.where(dq == 0.0, 0.0, -v["brake"]),
    )
    e_g2 = torch.where(
        d_up > 0.0, torch.maximum(e_stop, e["brake"]), torch.where(dq == 0.0, 0.0, e["brake"])
    )
    branch = pos_dq & (pos3 <= g1)
    unsure = ~(~pos_dq | _apart(pos3, e_pos3, g1, e_g1))
    unsure = unsure | (branch & (dq != 0.0) & ~den_ok)
    inner = torch.where(branch, torch.minimum(g1, g2), pos3)
    e_inner = torch.where(branch, torch.maximum(e_g1, e_g2), e_pos3)
    pos_hi, e_pos_hi = _sub(inner, e_inner, v["w"], e["w"])
    e_pos_hi = _fin(pos_hi, e_pos_hi)
    s1, e1 = _add(v["bdt2"], e["bdt2"], 8.0 * d_up, 8.0 * e_up)
    t4, e4 = _mul_s(dq, 0.0, s["four_dt"], se["four_dt"])
    bd, ebd = _sub(s1, e1, t4, e4)
    bd = torch.clamp(bd, min=0.0)
    x, ex = _mul(v["brake"], e["brake"], bd, _fin(bd, ebd))
    root, e_root = _sqrt(x, _fin(x, ex))
    e_root = _fin(root, e_root)
    t2, e_t2 = _add(2.0 * dq, 0.0, v["bdt"], e["bdt"])
    r, er = _sub(root, e_root, t2, e_t2)
    r, er = _mul_s(r, _fin(r, er), s["half"], se["half"])
    via0 = torch.maximum(g1, r)
    e_via0 = torch.maximum(e_g1, _fin(r, er))
    via_hi, e_via_hi = _sub(via0, e_via0, v["w"], e["w"])
    e_via_hi = _fin(via_hi, e_via_hi)
    hi = torch.minimum(
        torch.minimum(_low_end(v["ddq"], e["ddq"]), _low_end(pos_hi, e_pos_hi)),
        torch.minimum(_low_end(vel_hi, e_vel_hi), _low_end(via_hi, e_via_hi)),
    )

    # ------------------------------------------------------------ lower side
    t, et = _sub(-v["dq_max"], e["dq_max"], dq, 0.0)
    t, et = _mul_s(t, et, inv, e_inv)
    vel_lo, e_vel_lo = _add(t, et, v["w"], e["w"])
    b, eb = _sub(-d_lo, e_lo, a, e_a)
    pos3, e_pos3 = _mul_s(b, eb, s["c2"], se["c2"])
    e_pos3 = _fin(pos3, e_pos3)
    g2 = torch.where(
        d_lo > 0.0,
        torch.minimum(stop, v["brake"]),
        torch.where(dq == 0.0, 0.0, v["brake"]),
    )
    e_g2 = torch.where(
        d_lo > 0.0, torch.maximum(e_stop, e["brake"]), torch.where(dq == 0.0, 0.0, e["brake"])
    )
    branch = ~pos_dq & (pos3 >= g1)
    unsure = unsure | ~(pos_dq | _apart(pos3, e_pos3, g1, e_g1))
    unsure = unsure | (branch & ~den_ok)
    inner = torch.where(branch, torch.maximum(g1, g2), pos3)
    e_inner = torch.where(branch, torch.maximum(e_g1, e_g2), e_pos3)
    pos_lo, e_pos_lo = _add(inner, e_inner, v["w"], e["w"])
    e_pos_lo = _fin(pos_lo, e_pos_lo)
    s1, e1 = _add(v["bdt2"], e["bdt2"], 8.0 * d_lo, 8.0 * e_lo)
    bd, ebd = _add(s1, e1, t4, e4)
    bd = torch.clamp(bd, min=0.0)
    x, ex = _mul(v["brake"], e["brake"], bd, _fin(bd, ebd))
    root, e_root = _sqrt(x, _fin(x, ex))
    e_root = _fin(root, e_root)
    t2, e_t2 = _sub(v["bdt"], e["bdt"], 2.0 * dq, 0.0)
    r, er = _sub(t2, e_t2, root, e_root)
    r, er = _mul_s(r, _fin(r, er), s["half"], se["half"])
    via0 = torch.minimum(g1, r)
    e_via0 = torch.maximum(e_g1, _fin(r, er))
    via_lo, e_via_lo = _add(via0, e_via0, v["w"], e["w"])
    e_via_lo = _fin(via_lo, e_via_lo)
    lo = torch.maximum(
        torch.maximum(_high_end(-v["ddq"], e["ddq"]), _high_end(pos_lo, e_pos_lo)),
        torch.maximum(_high_end(vel_lo, e_vel_lo), _high_end(via_lo, e_via_lo)),
    )

    # ------------------------------------------------------------ kernel test
    x, ex = _add(v["q_max"], e["q_max"], v["tq"], e["tq"])
    m1, em1 = _sub(x, _fin(x, ex), q, 0.0)
    inside = _surely_positive(m1, _fin(m1, em1))
    x, ex = _sub(v["q_min"], e["q_min"], v["tq"], e["tq"])
    m1, em1 = _sub(q, 0.0, x, _fin(x, ex))
    inside = inside & _surely_positive(m1, _fin(m1, em1))
    x, ex = _add(v["dq_max"], e["dq_max"], v["tv"], e["tv"])
    m1, em1 = _sub(x, ex, dq, 0.0)
    inside = inside & _surely_positive(m1, em1)
    m1, em1 = _add(x, ex, dq, 0.0)
    inside = inside & _surely_positive(m1, em1)
    to_max, e_max = _sub(v["q_max"], e["q_max"], q, 0.0)  # not clamped: q may pass by tq
    to_min, e_min = _sub(q, 0.0, v["q_min"], e["q_min"])
    for dist, e_dist, ok_sign in ((to_max, e_max, dq <= 0.0), (to_min, e_min, dq >= 0.0)):
        # 2 brake d + tv2 - dq^2 > 0
        y, ey = _mul(v["two_brake"], e["two_brake"], dist, _fin(dist, e_dist))
        y, ey = _add(y, _fin(y, ey), v["tv2"], e["tv2"])
        y, ey = _sub(y, _fin(y, ey), num, e_num)
        inside = inside & (ok_sign | _surely_positive(y, _fin(y, ey)))

    # ------------------------------------------------------------ the box
    m = (v["ctol"] + s["k_q"] * aq + s["k_dq"] * adq) * K
    low = torch.maximum(lo + m + R * (lo.abs() + m), -v["a_out"])
    high = torch.minimum(hi - m - R * (hi.abs() + m), v["a_out"])
    # A box the bounds would thin by more than 1/128 of its width goes to float64 too
    # (the kernel's edge: float64's margin is 2^29 times smaller). Not needed for safety.
    hi_raw = torch.minimum(torch.minimum(v["ddq"], pos_hi), torch.minimum(vel_hi, via_hi))
    lo_raw = torch.maximum(torch.maximum(-v["ddq"], pos_lo), torch.maximum(vel_lo, via_lo))
    wide = (hi_raw - lo_raw) - (high - low) <= _THIN * (hi_raw - lo_raw)
    ok = inside & ~unsure & (low <= high) & wide
    return low, high, ok
