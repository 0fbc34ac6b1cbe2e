"""Randomised soundness and tightness over extreme limit sets (issue 9), exact oracle.

Ranges 1e-3..1e4 rad, dq_max 1e-3..1e3 rad/s, ddq_max 1e-3..1e4 rad/s^2, dt 1e-4..0.5 s,
one-sided and unlimited joints, alpha up to the paper's and the multistep bound (up to
1 - 2^-20), states inside the kernel and on its edge. Every check is done in exact
rational arithmetic on the float inputs (tests/oracle.py ``exact_*``).

Soundness: from a state of the exact kernel, every command of the box (ends and
midpoint) under every admissible constant disturbance (ends and an interior value)
keeps position and velocity within the limits widened by the documented slacks
(``eps_q``, ``eps_v``) on the whole step, and the next state lies in the kernel widened
by ``eps_q`` (docs/guarantees.md). Tightness: leaving the box by
``1e-6 ddq_max + 2 ctol`` (ctol: the acceleration equivalent of the slack) breaks a
limit or the kernel for the worst disturbance, exactly.
"""

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from safe_joint_env import AccelerationBounds, JointLimits, _kernel, max_disturbance
from tests.oracle import exact_kernel_excess, exact_step_parts


def _log(lo, hi):
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda x: float(10.0**x))


@st.composite
def extreme_case(draw):
    q_r = draw(_log(1e-3, 1e4))
    dq_max = draw(_log(1e-3, 1e3))
    ddq_max = draw(_log(1e-3, 1e4))
    dt = draw(_log(1e-4, 0.5))
    offset = draw(st.sampled_from([0.0, 1.0, -1.0])) * draw(_log(1e-3, 1e4))
    q_min = offset - draw(st.floats(0.0, 1.0)) * q_r
    q_max = q_min + q_r
    kind = draw(st.sampled_from(["both", "no_min", "no_max", "none"]))
    if kind in ("no_min", "none"):
        q_min = -np.inf
    if kind in ("no_max", "none"):
        q_max = np.inf
    lim = JointLimits(q_min, q_max, dq_max, ddq_max)
    bound = draw(st.sampled_from(["paper", "multistep"]))
    w_adm = float(max_disturbance(lim, dt, bound=bound)[0])
    assume(w_adm >= 0.0)
    frac = draw(st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1.0))
    w = frac * w_adm
    # A state of the exact kernel: position (edge included), then velocity (edge included).
    brake = ddq_max - w
    lo_s = q_min if np.isfinite(q_min) else (q_max - 2 * q_r if np.isfinite(q_max) else -q_r)
    hi_s = q_max if np.isfinite(q_max) else lo_s + 2 * q_r
    u = draw(st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1.0) | _log(1e-16, 1e-1))
    q = float(np.clip(lo_s + (hi_s - lo_s) * u, lo_s, hi_s))
    if draw(st.booleans()):  # measure from the upper end instead
        q = float(np.clip(hi_s - (hi_s - lo_s) * u, lo_s, hi_s))
    with np.errstate(invalid="ignore"):
        v_hi = min(dq_max, float(np.sqrt(2 * brake * max(q_max - q, 0.0))))
        v_lo = max(-dq_max, -float(np.sqrt(2 * brake * max(q - q_min, 0.0))))
    f = draw(st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1.0))
    dq = v_lo + (v_hi - v_lo) * f
    assume(exact_kernel_excess(q, dq, lim, w) <= 0.0)
    return lim, dt, bound, w, q, dq


def assert_box_exactly_safe(case, lo, hi, uw, eps_q, eps_v):
    """Both ends and the middle of [lo, hi], disturbances -w, w, uw w: exactly safe."""
    lim, dt, _, w, q, dq = case
    for a in (lo, hi, 0.5 * (lo + hi)):
        for ww in (-w, w, uw * w):
            pos, vel, ker = exact_step_parts(q, dq, a, ww, dt, lim, w)
            assert pos <= eps_q, ("position", pos, eps_q)
            assert vel <= eps_v, ("velocity", vel, eps_v)
            assert ker <= eps_q, ("kernel", ker, eps_q)


def _check(case, uw):
    lim, dt, bound, w, q, dq = case
    b = AccelerationBounds(lim, dt, w, bound=bound)
    d = b.detail([q], [dq])
    eps_q = float(b.position_slack[0])
    eps_v = float(b._kparams[_kernel.P_EPSV][0])
    ctol = float(b._kparams[_kernel.P_CTOL][0])
    A = float(lim.ddq_max[0])
    lo, hi = float(d.lower[0]), float(d.upper[0])
    assert d.viable[0], "a state of the exact kernel is viable"
    assert not d.conflict[0]
    assert -A <= lo <= hi <= A
    assert_box_exactly_safe(case, lo, hi, uw, eps_q, eps_v)
    delta = 1e-6 * A + 2 * ctol
    # Tightness is the exact sign: an excess below float64's smallest subnormal is real.
    if hi + delta < A:
        parts = exact_step_parts(q, dq, hi + delta, w, dt, lim, w, as_float=False)
        assert max(parts) > 0, ("upper not tight", [float(x) for x in parts])
    if lo - delta > -A:
        parts = exact_step_parts(q, dq, lo - delta, -w, dt, lim, w, as_float=False)
        assert max(parts) > 0, ("lower not tight", [float(x) for x in parts])


@settings(max_examples=250, deadline=None)
@given(case=extreme_case(), uw=st.floats(-1.0, 1.0))
# Found by hypothesis: a subnormal q_min whose dip excess (~1e-330 rad) float() made 0.
@example(
    case=(JointLimits(-5e-324, 1.0, 1.0, 1.0), 0.1, "paper", 0.0, 0.0, -3.1434555694052576e-162),
    uw=0.0,
)
def test_extreme_soundness_and_tightness(case, uw):
    _check(case, uw)


@pytest.mark.slow
@settings(max_examples=1500, deadline=None)
@given(case=extreme_case(), uw=st.floats(-1.0, 1.0))
def test_extreme_soundness_and_tightness_many(case, uw):
    _check(case, uw)


@settings(max_examples=60, deadline=None)
@given(case=extreme_case(), seed=st.integers(0, 2**32 - 1))
def test_extreme_tight_rollout_stays_in_the_slack_kernel(case, seed):
    """Always the tight command, worst-case disturbance: never falls out (no recovery)."""
    lim, dt, bound, w, q, dq = case
    b = AccelerationBounds(lim, dt, w, bound=bound)
    rng = np.random.default_rng(seed)
    up = rng.random() < 0.5
    eps_q = float(b.position_slack[0])
    for _ in range(200):
        lo, hi = b([q], [dq])
        a = float(hi[0] if up else lo[0])
        ww = w if up else -w
        q1 = q + dt * dq + 0.5 * dt * dt * (a + ww)
        dq1 = dq + dt * (a + ww)
        assert b.is_viable([q1], [dq1])[0], (q, dq, a, ww, q1, dq1)
        assert exact_kernel_excess(q1, dq1, lim, w, velocity=False) <= eps_q
        assert abs(dq1) - lim.dq_max[0] <= b._kparams[_kernel.P_EPSV][0]
        q, dq = q1, dq1
