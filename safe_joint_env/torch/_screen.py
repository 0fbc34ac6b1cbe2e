"""The float32 box with a bound of its own rounding: the sound float32 path's fast screen.

The box of Alg. 1-3 (`safe_joint_env._formulas`' ``upper_side``, ``lower_side`` and
``kernel_sides``) evaluated in float32, each of its terms ``t`` moved to a value below
the same term in exact arithmetic on the float64 parameters. The bound of a term's
distance from its exact value is *a priori*: a constant per joint plus a constant share
of ``|t|`` (both computed once, in `screen_params`, from the float64 limits and the
largest speed a screened state may have), so that a state costs little more than the
plain float32 graph. Two parts of it are per state: the stop deceleration's (it grows as
the distance to the limit shrinks) and the square root's (as its argument does), one
division each.

Every operation is taken to round by ``U`` (add, subtract, multiply: correctly rounded
on every IEEE device) or ``R`` (divide, square root: eight ulps, which covers a GPU's
approximate ones and vectorised CPU sqrt, measured 1 ulp off) of its result, plus
``TINY`` (underflow, flush to zero). ``U`` carries ``2^-48`` more: the float64
evaluation's own rounding of the same operations, so that the screened box also lies
inside the float64 path's box and every decision the screen takes surely is the one the
float64 evaluation takes.

A state is *screened* where the evaluation decides everything surely: the kernel test
(six comparisons) holds with margins larger than their bounds, each side's branch (the
vertex of Alg. 1 inside the step, ``d > 0``) is taken on a margin larger than its
bound, and the box ``[lo + E + m, hi - E - m]`` (``E`` the bounds, ``m`` the float64
path's margin) is non-empty and not thinner than ``1 - _THIN`` of the raw one. Then the
exact box of the float64 path moved inward by ``m`` contains the screened box, which is
therefore exactly safe by the same argument (docs/guarantees.md); every other state
(outside the kernel, at its edge, thin boxes, non-finite) goes to the float64
evaluation. Only float32 states: a float64 state would be rounded first, an error of the
state itself.

The lower side is the upper side of the mirrored state ``(-q, -dq)`` against the limit
``-q_min`` (the formulas are sign-symmetric and so is float rounding); at ``dq == 0``
the two branch tests differ (``dq >= 0`` against ``dq < 0``), but both branches give
the same value there.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from safe_joint_env import _formulas as f

#: Rounding of an add, subtract or multiply, relative to its result; with the float64
#: evaluation's own (at most 2^-53 per operation, a few operations) on top.
U = 2.0**-24 + 2.0**-48
#: Rounding of a divide or square root (8 ulps: approximate hardware), with float64's.
R = 2.0**-20 + 2.0**-48
#: Absolute allowance per operation (underflow, flush-to-zero of subnormals).
TINY = 2.0**-120
#: Inflation of the per-state bounds, which float32 computes (and rounds) itself.
K = 1.0 + 2.0**-10
#: Largest share of its width the screen may take off a box (else float64 evaluates it).
_THIN = 2.0**-7
#: Relative error of a float64 constant derived in float64 (a few roundings).
_REL64 = 2.0**-50
#: Largest ``|q|`` the screen takes (beyond, doubling a distance could overflow).
_Q_CAP = 2.0**100


class ScreenParams(NamedTuple):
    """float32 columns ``(n, 1)``: ``up`` (upper side), ``dn`` (mirrored lower side), shared.

    `tiled` turns them into rows ``(width,)``. ``s`` holds scalar float32 values as Python
    floats (they convert exactly).
    """

    up: dict[str, torch.Tensor]
    dn: dict[str, torch.Tensor]
    c: dict[str, torch.Tensor]
    s: dict[str, float]


def _f32(x: np.ndarray, up: bool) -> np.ndarray:
    """float64 ``x`` rounded to float32 upward or downward (as float64; inf kept)."""
    x = np.asarray(x, dtype=np.float64)
    v = x.astype(np.float32)
    if up:
        v = np.where(v.astype(np.float64) < x, np.nextafter(v, np.float32(np.inf)), v)
    else:
        v = np.where(v.astype(np.float64) > x, np.nextafter(v, np.float32(-np.inf)), v)
    return v.astype(np.float64)


def _pad(x: np.ndarray) -> np.ndarray:
    """A bound computed in float64 (>= 0), rounded up to float32 past its own rounding."""
    return _f32(np.asarray(x, dtype=np.float64) * (1.0 + 2.0**-40), up=True)


def _split(x: np.ndarray, derived: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(float32 value, bound of its distance from x)``; infinite values are exact."""
    x = np.asarray(x, dtype=np.float64)
    v = x.astype(np.float32).astype(np.float64)
    fin = np.isfinite(x)
    err = np.abs(np.where(fin, v, 0.0) - np.where(fin, x, 0.0))
    if derived:
        err = err + _REL64 * np.where(fin, np.abs(x), 0.0)
    return v, _f32(err, up=True)


def _side_params(
    lim: np.ndarray, tq: np.ndarray, sh: dict[str, np.ndarray]
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """The constants of one side (upper form) against the limit ``lim`` (float64, inf ok).

    ``sh`` holds the shared float32 values, their errors and the relative roundings.
    Every bound is derived in the module's docstring terms; the comments name the term.
    """
    L, eL = _split(lim, False)
    fin = np.isfinite(L)
    V, dt, c2 = sh["V"], sh["dt"], sh["c2"]
    # a = dq dt; b = d - a: |b - b*| <= C_b + 2.01 U |b|.
    e_a = V * (sh["e_dt"] + U * dt) + TINY
    c_b = eL + e_a + U * V * dt * (1 + U) + 2 * TINY
    # pos3 = b c2.
    c_p3 = c_b * (c2 + sh["e_c2"]) + TINY
    rho_p3 = 3.02 * U + 1.01 * sh["eps_c2"]
    # Non-branch position term pos = pos3 - w.
    c_pos_n = c_p3 + rho_p3 * sh["w"] + sh["e_w"] + TINY
    rho_pos = rho_p3 * (1 + U) + U
    # Branch position term pos = min(g1, g2) - w; g2's stop error is added per state.
    c_pos_b = sh["rho_g1"] * sh["G1"] + sh["e_brake"] + sh["e_w"] + 3 * TINY
    # Branch decision pos3 <= g1: |fl(pos3 - g1) - exact| <= C_d + rho_d |delta|.
    c_dl = c_p3 + (rho_p3 + sh["rho_g1"]) * sh["G1"] + 2 * TINY
    rho_dl = rho_p3 * (1 + U) + U
    d0 = c_dl / (1 - rho_dl)
    # Alg. 2: big_d = bdt2 + 8 d - 4 dt dq, x = brake big_d, root, rh = (root - t2) / (2 dt).
    t4 = V * sh["four_dt"] * (1 + U)
    c_bd = sh["e_bdt2"] + 8 * eL + V * sh["e_four_dt"] + 11 * TINY + 3.02 * U * t4
    rho_bd = 3.03 * U
    c_x = (sh["brake"] + sh["e_brake"]) * c_bd * (1 + 4 * rho_bd) + TINY
    rho_x = (1 + U) * (rho_bd * (1 + sh["eps_b"]) + sh["eps_b"]) + U
    rho_root = (rho_x + R) / (1 - R)
    half, e_half, eps_h = sh["half"], sh["e_half"], sh["eps_half"]
    t2max = 2 * V + sh["bdt"]
    c_t2 = sh["e_bdt"] + U * t2max * (1 + U) + TINY
    a_num = (half + e_half) * c_x * (1 + R)
    c_rh = (half + e_half) * (c_t2 + 2 * TINY + rho_root * t2max * (1 + U)) + TINY
    rho_rh = (
        rho_root * (1 + eps_h) * (1 + U) ** 2
        + (1 + U) * (U * (1 + eps_h) + eps_h)
        + U
        + U * (1 + eps_h) * (1 + U)
    )
    rho_z = K * (U + rho_rh) * (1 + 2 * U)  # K: second-order terms
    # The kernel test's third comparison, y = 2 brake (lim - q) + tv2 - dq^2 > 0.
    tb, e_tb, eps_tb = sh["tb"], sh["e_tb"], sh["eps_tb"]
    c_yb = (tb + e_tb) * (eL + TINY) + TINY
    rho_yb = (1 + U) * (U * (1 + eps_tb) + eps_tb) + U
    num = V * V * (1 + U)
    c_y = c_yb + sh["e_tv2"] + 3 * TINY + (rho_yb * (1 + U) + 2 * U) * num * (1 + U)
    c_y = c_y + rho_yb * sh["tv2"]
    rho_y = rho_yb * (1 + U) ** 2 + 3 * U
    y0 = c_y / (1 - rho_y)
    # The position test q <= lim + tq, below the float64 path's own sum.
    s64 = lim + tq
    q_top = np.where(fin, _f32(s64 - 2.0**-50 * np.abs(np.where(fin, s64, 0.0)), up=False), np.inf)
    zero = np.zeros_like(L)
    cols = {
        "L": L,
        "q_top": q_top,
        "c_pos_n": np.where(fin, _pad(K * c_pos_n), zero),
        "c_pos_b": _pad(K * c_pos_b),
        "d0": np.where(fin, _pad(K * d0), zero),
        "a_num": np.where(fin, _pad(K * a_num), zero),
        "c_rh": np.where(fin, _pad(K * c_rh), zero),
        "y0": np.where(fin, _pad(K * y0), zero),
    }
    return cols, rho_pos, rho_z, eL


def screen_params(
    p64: np.ndarray, dt: float, inv_dt: float, a_out: np.ndarray, device: torch.device
) -> ScreenParams | None:
    """The screen's constants from the float64 kernel rows ``p64`` (``_formulas.P_*``).

    None when a constant is not a finite float32 (limits or ``dt`` too extreme for the
    screen: the float64 evaluation serves every state then).
    """
    n = p64.shape[1]
    brake64 = p64[f.P_BRAKE]
    tq = f.TEST_SHARE * p64[f.P_EPSQ]
    tv = f.TEST_SHARE * p64[f.P_EPSV]
    tv2 = f.TEST_SHARE * p64[f.P_EPSV2]
    sh: dict[str, np.ndarray] = {}
    for k, x, derived in (
        ("dt", np.full(n, dt), False),
        ("inv", np.full(n, inv_dt), False),
        ("c2", np.full(n, 2.0 / (dt * dt)), True),
        ("half", np.full(n, 0.5 / dt), True),
        ("four_dt", np.full(n, 4.0 * dt), False),
        ("D", p64[f.P_DQMAX], False),
        ("w", p64[f.P_W], False),
        ("brake", brake64, False),
        ("tb", 2.0 * brake64, False),
        ("tv2", tv2, False),
        ("bdt2", brake64 * dt * dt, True),
        ("bdt", brake64 * dt, True),
    ):
        sh[k], sh["e_" + k] = _split(x, derived)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k, base in (("c2", "c2"), ("half", "half"), ("b", "brake"), ("tb", "tb")):
            sh["eps_" + k] = np.where(sh[base] > 0, sh["e_" + base] / sh[base], np.inf)
        eps_inv = sh["e_inv"] / sh["inv"]
    # The speed test |dq| <= v_top, below the float64 path's dq_max + tv; V bounds |dq|.
    s64 = p64[f.P_DQMAX] + tv
    v_top = _f32(s64 - 2.0**-50 * s64, up=False)
    sh["V"] = v_top
    rho_g1 = (eps_inv + U) * (1 + 2 * U)
    sh["rho_g1"] = rho_g1
    sh["G1"] = v_top * sh["inv"] * (1 + U)
    # Velocity term vel = (dq_max - dq) / dt - w.
    c_t2 = (sh["e_D"] + TINY) * (sh["inv"] + sh["e_inv"]) + TINY
    rho_t2 = (1 + U) * (U * (1 + eps_inv) + eps_inv) + U
    c_vel = c_t2 + rho_t2 * sh["w"] + sh["e_w"] + TINY
    rho_vel = rho_t2 * (1 + U) + U
    up, rho_pos_u, rho_z_u, e_up = _side_params(p64[f.P_QMAX], tq, sh)
    dn, rho_pos_d, rho_z_d, e_dn = _side_params(-p64[f.P_QMIN], tq, sh)
    # The via term's lower end: g1 (relative rho_g1, absolute TINY) or the root's;
    # w moves up by what rho_g1 takes off |via0| (the via term's relative part).
    w_up = _f32((p64[f.P_W] + TINY) / (1 - rho_g1) * (1 + _REL64), up=True)
    rho_via = (U + rho_g1) * (1 + 2 * U)
    # The stop deceleration dq^2 / (2 d): relative error (F / den + sigma) where
    # den > den_min; F from the larger side's limit rounding.
    e_l = np.maximum(e_up, e_dn)
    rhos = [(U + r) * (1 + 2 * U) for r in (rho_pos_u, rho_pos_d, rho_vel)]
    rho_t = max(float(np.max(rhos)), float(np.max(rho_via)))
    rho_f = K * (U + rho_t) * (1 + 2 * U)  # K: second-order terms
    c = {
        "D": sh["D"],
        "w": sh["w"],
        "w_up": w_up,
        "brake": sh["brake"],
        "tv2": sh["tv2"],
        "bdt2": sh["bdt2"],
        "bdt": sh["bdt"],
        "v_top": v_top,
        "c_vel": _pad(K * c_vel),
        "a_out": a_out,
        "stop_f": _pad(K * (4 * e_l + 4 * TINY) * (1 + R)),
        "den_min": _pad(8 * (e_l + TINY)),
        "ctol": _pad(K * p64[f.P_CTOL] * (1 + _REL64)),
    }
    rho_z = float(max(np.max(rho_z_u), np.max(rho_z_d)))
    k_q, k_dq = f.state_margin_coefficients(dt)
    s = {k: float(sh[k][0]) for k in ("dt", "inv", "c2", "half", "four_dt")}
    s |= {
        "stop_s": float(_pad(K * 1.6 * (R + 3 * U))),
        "k_q": float(_pad(K * k_q * (1 + _REL64))),
        "k_dq": float(_pad(K * k_dq * (1 + _REL64))),
        "z_lo": float(_f32(1.0 - (rho_z + 2 * U), up=False)),
        "z_hi": float(_f32(1.0 + (rho_z + 2 * U), up=True)),
        "f_lo": float(_f32(1.0 - (rho_f + 2 * U), up=False)),
        "f_hi": float(_f32(1.0 + (rho_f + 2 * U), up=True)),
    }
    cols = [*up.values(), *dn.values(), *c.values()]
    finite_ok = all(np.isfinite(np.where(np.isinf(x) & (x > 0), 0.0, x)).all() for x in cols)
    mags = [np.abs(np.where(np.isfinite(x), x, 0.0)).max() for x in cols]
    if not finite_ok or max(mags) > 2.0**100 or not all(np.isfinite(v) for v in s.values()):
        return None
    col = lambda x: torch.as_tensor(x, dtype=torch.float32, device=device)[:, None]  # noqa: E731
    return ScreenParams(
        {k: col(v) for k, v in up.items()},
        {k: col(v) for k, v in dn.items()},
        {k: col(v) for k, v in c.items()},
        s,
    )


def row(col: torch.Tensor, width: int) -> torch.Tensor:
    """A parameter column ``(n, 1)`` as a row ``(width,)`` (``width`` a multiple of n).

    Row-major states ``(..., n)`` read as ``(rows, width)`` put joint ``i % n`` at
    column ``i``: with ``width = lcm(n, 8)`` a compiled CPU kernel loads whole vectors
    of states and parameters (no partial loads over n joints, no transposes).
    """
    return col[:, 0].repeat(width // col.shape[0])


def tiled(sp: ScreenParams, width: int) -> ScreenParams:
    """The columns of ``sp`` as rows ``(width,)`` for row-major states ``(rows, width)``."""

    def rows(d: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: row(v, width) for k, v in d.items()}

    return ScreenParams(rows(sp.up), rows(sp.dn), rows(sp.c), sp.s)


# ---------------------------------------------------------------- the screen
def _shrink(x: torch.Tensor, lo_f: float, hi_f: float) -> torch.Tensor:
    """A float32 value at most ``x - rho |x|`` (``lo_f``/``hi_f`` bracket ``1 -+ rho``).

    Infinite ``x`` stays infinite (no ``inf - inf``).
    """
    return torch.minimum(x * lo_f, x * hi_f)


def _side(
    q: torch.Tensor,
    dq: torch.Tensor,
    d: torch.Tensor,
    p: dict[str, torch.Tensor],
    c: dict[str, torch.Tensor],
    s: dict[str, float],
    stop: torch.Tensor,
    e_stop: torch.Tensor,
    den_ok: torch.Tensor,
    num: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One side in upper form: ``(low end of its bound, raw bound, inside, unsure)``.

    ``d`` is the distance to the side's limit (``max(L, q) - q``); the lower side is
    this function of ``(-q, -dq)`` against ``-q_min``, negated.
    """
    # The raw terms, as _formulas.upper_side computes them.
    a = dq * s["dt"]
    pos3 = (d - a) * s["c2"]
    g1 = -dq * s["inv"]
    vel = (c["D"] - dq) * s["inv"] - c["w"]
    pos_dq = dq >= 0.0
    branch = pos_dq & (pos3 <= g1)
    g2 = torch.where(
        d > 0.0, torch.maximum(-stop, -c["brake"]), torch.where(dq == 0.0, 0.0, -c["brake"])
    )
    pos = torch.where(branch, torch.minimum(g1, g2), pos3) - c["w"]
    big_d = torch.clamp(c["bdt2"] + 8.0 * d - dq * s["four_dt"], min=0.0)
    root = torch.sqrt(c["brake"] * big_d)
    rh = (root - (2.0 * dq + c["bdt"])) * s["half"]
    via = torch.maximum(g1, rh) - c["w"]
    raw = torch.minimum(torch.minimum(c["a_out"], pos), torch.minimum(vel, via))
    # Their low ends: below the exact terms up to the shared relative share rho_t.
    y_pos = pos - torch.where(branch, p["c_pos_b"] + e_stop, p["c_pos_n"])
    y_vel = vel - c["c_vel"]
    z = rh - (p["a_num"] / root + p["c_rh"])
    y_via = torch.maximum(g1, _shrink(z, s["z_lo"], s["z_hi"])) - c["w_up"]
    y = torch.minimum(torch.minimum(c["a_out"], y_pos), torch.minimum(y_vel, y_via))
    # Decisions taken surely: the vertex test, d > 0 where the branch uses the stop.
    unsure = pos_dq & ~((pos3 - g1).abs() > p["d0"])
    unsure = unsure | (branch & (dq != 0.0) & ~den_ok)
    # The kernel test (_formulas.kernel_sides, this side), on margins past its rounding.
    yk = ((2.0 * c["brake"]) * (p["L"] - q) + c["tv2"]) - num  # 2 brake: exact
    inside = (q <= p["q_top"]) & (dq <= c["v_top"]) & ((dq <= 0.0) | (yk > p["y0"]))
    return y, raw, inside, unsure


def screened_box(
    q: torch.Tensor, dq: torch.Tensor, sp: ScreenParams
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(low, high, ok)`` of float32 states: the certified box where ``ok``.

    States ``(n, batch)`` against the columns of `screen_params`, or ``(rows, width)``
    against the rows of `tiled` (any layout whose parameters broadcast).

    ``low``/``high`` are float32 and inside ``+-a_out`` where ``ok``; elsewhere
    meaningless (the caller evaluates those states in float64).
    """
    up, dn, c, s = sp
    d_up = torch.maximum(up["L"], q) - q
    d_dn = torch.maximum(dn["L"], -q) + q
    # The stop deceleration dq^2 / (2 d) of the side dq points to (shared, as in
    # _formulas.stop_decel), with its relative error bound where den > den_min.
    den = 2.0 * torch.where(dq >= 0.0, d_up, d_dn)
    rd = 1.0 / torch.where(den > 0.0, den, 1.0)
    num = dq * dq
    stop = num * rd
    e_stop = stop * (c["stop_f"] * rd + s["stop_s"])
    den_ok = den > c["den_min"]
    y_up, raw_up, in_up, un_up = _side(q, dq, d_up, up, c, s, stop, e_stop, den_ok, num)
    y_dn, raw_dn, in_dn, un_dn = _side(-q, -dq, d_dn, dn, c, s, stop, e_stop, den_ok, num)
    # The float64 path's margin m, then the shared relative share and its rounding.
    m = c["ctol"] + s["k_q"] * q.abs() + s["k_dq"] * dq.abs()
    high = _shrink(y_up - m, s["f_lo"], s["f_hi"])
    low = -_shrink(y_dn - m, s["f_lo"], s["f_hi"])
    # A box the bounds would thin by more than _THIN of its width goes to float64 too
    # (the kernel's edge: float64's margin is far smaller). Not needed for safety.
    width = raw_up + raw_dn
    wide = width - (high - low) <= _THIN * width
    ok = in_up & in_dn & ~(un_up | un_dn) & (low <= high) & wide & (q.abs() <= _Q_CAP)
    return low, high, ok
