"""The method's guarantees, checked against an independent simulation (tests/oracle.py).

Soundness: from any state in the robust kernel, any commanded acceleration in the
box and any disturbance |w| <= w_max held over the step keep position and velocity
inside their limits on the whole step and land in the kernel. Tightness: leaving
the box by 1e-3 * ddq_max is unsafe for some admissible disturbance. Non-empty box
for every viable state. Recovery from non-viable states.
"""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from safe_joint_env import JointLimits, _kernel, acc_bounds_detail, is_viable, max_disturbance
from safe_joint_env.bounds import kernel_params
from tests.core.cases import LIMIT_CASES
from tests.oracle import kernel_excess, sample_viable, step, step_excess

#: Rounding slack of the soundness checks (rad, rad/s, (rad/s)^2): the worst excess
#: measured on the dense tests is about 3e-14.
TOL = 1e-10
FRACTIONS = [0.0, 0.5, 1.0]  # w_max as a fraction of max_disturbance


def _worst_excess(q, dq, d, lim, dt, w):
    """Largest violation over a in {lower, mid, upper, random} x w in {-w, 0, +w, random}."""
    rng = np.random.default_rng(0)
    worst = -np.inf
    accs = [d.lower, d.upper, 0.5 * (d.lower + d.upper), rng.uniform(d.lower, d.upper)]
    dists = [-w + 0 * q, 0 * q, w + 0 * q, rng.uniform(-w, w, q.shape)]
    for a in accs:
        for ww in dists:
            worst = max(worst, float(step_excess(q, dq, a, ww, dt, lim, w).max()))
    return worst


@pytest.mark.parametrize("frac", FRACTIONS)
@pytest.mark.parametrize(("case", "lim", "dt"), LIMIT_CASES, ids=[c[0] for c in LIMIT_CASES])
def test_dense_soundness_nonempty_tightness(case, lim, dt, frac):
    rng = np.random.default_rng(abs(hash((case, frac))) % 2**32)
    w = frac * max_disturbance(lim, dt)
    q, dq = sample_viable(rng, lim, w, 20_000)
    d = acc_bounds_detail(q, dq, lim, dt, w)
    assert d.viable.all()
    # Non-empty: the raw bounds never cross for a viable state.
    assert not d.conflict.any()
    # Soundness in continuous time, next state in the kernel.
    assert _worst_excess(q, dq, d, lim, dt, w) <= TOL
    # Tightness: just outside the box some admissible disturbance breaks a limit.
    eps = 1e-3 * lim.ddq_max
    up_free = d.upper < lim.ddq_max
    e_up = step_excess(q, dq, d.upper + eps, w, dt, lim, w)
    assert (e_up[up_free] > 0.0).all()
    lo_free = d.lower > -lim.ddq_max
    e_lo = step_excess(q, dq, d.lower - eps, -w, dt, lim, w)
    assert (e_lo[lo_free] > 0.0).all()


@st.composite
def limit_sets(draw):
    n = draw(st.integers(1, 3))
    q_min = np.array(draw(st.lists(st.floats(-3.0, 1.0), min_size=n, max_size=n)))
    q_r = np.array(draw(st.lists(st.floats(0.05, 6.0), min_size=n, max_size=n)))
    dq_max = np.array(draw(st.lists(st.floats(0.3, 10.0), min_size=n, max_size=n)))
    ddq_max = np.array(draw(st.lists(st.floats(0.5, 50.0), min_size=n, max_size=n)))
    q_max = q_min + q_r
    if draw(st.booleans()):  # some unlimited sides
        q_max = np.where(
            np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n))), np.inf, q_max
        )
    lim = JointLimits(q_min, q_max, dq_max, ddq_max)
    dt = draw(st.sampled_from([0.002, 0.01, 0.05, 0.1, 0.2]))
    w_adm = max_disturbance(lim, dt)
    assume((w_adm >= 0).all())
    frac = draw(st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1.0))
    return lim, dt, frac * w_adm


@given(
    case=limit_sets(),
    uq=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
    uv=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
    ua=st.floats(0.0, 1.0),
    uw=st.floats(-1.0, 1.0),
)
def test_property_soundness_and_tightness(case, uq, uv, ua, uw):
    lim, dt, w = case
    n = lim.n
    span_lo = lim.q_min
    span_hi = np.where(np.isfinite(lim.q_max), lim.q_max, lim.q_min + 10.0)
    q = span_lo + (span_hi - span_lo) * np.array(uq[:n])
    brake = lim.ddq_max - w
    v_hi = np.minimum(lim.dq_max, np.sqrt(2 * brake * (lim.q_max - q)))
    v_lo = np.maximum(-lim.dq_max, -np.sqrt(2 * brake * (q - lim.q_min)))
    dq = v_lo + (v_hi - v_lo) * np.array(uv[:n])
    assume((kernel_excess(q, dq, lim, w) <= 0).all())
    d = acc_bounds_detail(q, dq, lim, dt, w)
    assert d.viable.all()
    assert not d.conflict.any()
    assert (d.lower <= d.upper).all()
    for a in (d.lower, d.upper, d.lower + ua * (d.upper - d.lower)):
        for ww in (-w, w, uw * w):
            assert (step_excess(q, dq, a, ww, dt, lim, w) <= TOL).all()
    eps = 1e-3 * lim.ddq_max
    # > 0, not > TOL: near a boundary crossed at low speed the excess is tiny (1e-12).
    # Within 1e-9 rad of a limit (but not on it) the excess falls below the float
    # resolution of q itself, so tightness is only asserted where it is observable.
    gap = np.minimum(q - lim.q_min, lim.q_max - q)
    resolvable = (gap == 0.0) | (gap > 1e-9)
    free = (d.upper < lim.ddq_max) & resolvable
    assert (step_excess(q, dq, d.upper + eps, w, dt, lim, w)[free] > 0.0).all()
    free = (d.lower > -lim.ddq_max) & resolvable
    assert (step_excess(q, dq, d.lower - eps, -w, dt, lim, w)[free] > 0.0).all()


def test_checks_can_fail_past_the_admissible_disturbance():
    """The non-empty check is not vacuous: past alpha_2 boxes do cross.

    Baxter's joint 3 at dt = 0.05: alpha_2 = (2 - 1.5) / 1.5 = 1/3; take alpha = 0.5.
    """
    lim = JointLimits(-0.05, 2.618, 2.0, 30.0)
    rng = np.random.default_rng(5)
    w = 15.0  # bypass the validation: call the kernel directly
    q, dq = sample_viable(rng, lim, w, 20_000)
    params = kernel_params(lim, 0.05, np.array([w]))
    shape = q.shape
    lo, hi = np.empty(shape), np.empty(shape)
    act_lo, act_hi = np.empty(shape, np.int8), np.empty(shape, np.int8)
    viable, conflict = np.empty(shape, bool), np.empty(shape, bool)
    _kernel.detail_loop(q, dq, params, 0.05, None, lo, hi, act_lo, act_hi, viable, conflict)
    assert viable.all() and conflict.any()


def test_soundness_check_can_fail_for_the_nominal_box_under_disturbance():
    lim = JointLimits(-2.0, 2.0, 5.0, 10.0)
    rng = np.random.default_rng(6)
    q, dq = sample_viable(rng, lim, 0.0, 5_000)
    d = acc_bounds_detail(q, dq, lim, 0.1, 0.0)
    w = 10.0 / 3.0
    assert step_excess(q, dq, d.upper, w, 0.1, lim, 0.0).max() > 1e-3


@pytest.mark.parametrize("frac", [0.0, 1.0])
@pytest.mark.parametrize(
    ("case", "lim", "dt"), LIMIT_CASES[:5], ids=[c[0] for c in LIMIT_CASES[:5]]
)
def test_recovery_reaches_the_kernel_and_stays(case, lim, dt, frac):
    """From non-viable states near the feasible set, Alg. 4 then Alg. 3 reach the kernel."""
    rng = np.random.default_rng(7)
    w = frac * max_disturbance(lim, dt)
    m = 4000
    q_r = lim.q_max - lim.q_min
    q = rng.uniform(lim.q_min - 0.3 * q_r, lim.q_max + 0.3 * q_r, (m, lim.n))
    dq = rng.uniform(-1.5 * lim.dq_max, 1.5 * lim.dq_max, (m, lim.n))
    start_bad = ~is_viable(q, dq, lim, w)
    assert start_bad.mean() > 0.3
    entered = np.zeros_like(start_bad)
    for _ in range(300):
        d = acc_bounds_detail(q, dq, lim, dt, w)
        # Once inside, never outside again (beyond rounding: a degenerate box at the
        # kernel's edge lands exactly on it, and Alg. 4 then brakes, which is safe).
        assert (kernel_excess(q, dq, lim, w)[entered] <= TOL).all()
        entered |= d.viable
        a = rng.uniform(d.lower, d.upper)
        q, dq = step(q, dq, a, rng.choice([-1.0, 1.0], q.shape) * w, dt)
    assert entered.all()
