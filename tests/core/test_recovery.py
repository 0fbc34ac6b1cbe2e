"""The safe recovery box outside the kernel (ours, docs/core.md) and Alg. 4 verbatim.

Checked against the independent oracle (tests/oracle.py): from a grid of non-viable
states (past each position limit, inside but too fast, past the velocity limit), with
and without disturbance, the recovery never breaks a limit that some command in
[-ddq_max, ddq_max] would keep over the step (velocity first), and it is back in the
kernel within the proven number of steps (``recovery_steps_bound``).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_joint_env import AccelerationBounds, Constraint, JointLimits, max_disturbance
from tests.core.cases import PANDA, SINGLE
from tests.core.test_extreme import extreme_case
from tests.oracle import keepable, kernel_excess, position_range, recovery_steps_bound, step

#: Rounding tolerance of the oracle's checks, relative to the limits' magnitudes.
RTOL = 1e-12
#: Steps allowed where the oracle proves no bound (v_c <= 0): back in the kernel anyway.
NO_BOUND_CAP = 3000
#: Longest rollout of the grid test.
MAX_STEPS = 3000


def _check_step(q, dq, a, w, dt, lim, w_max):
    """Where the step breaks a limit some command would have kept (for the realised w)."""
    vel_ok, qhi_ok, qlo_ok, *_ = keepable(q, dq, w_max, dt, lim)
    q1, dq1 = step(q, dq, a, w, dt)
    qmin_t, qmax_t = position_range(q, dq, a, w, dt)
    mag = max(float(np.max(np.abs(lim.q_max[np.isfinite(lim.q_max)]), initial=1.0)),
              float(np.max(np.abs(lim.q_min[np.isfinite(lim.q_min)]), initial=1.0)))  # fmt: skip
    bad = vel_ok & (np.abs(dq1) > lim.dq_max * (1 + RTOL))
    bad |= qhi_ok & (qmax_t > lim.q_max + RTOL * mag)
    bad |= qlo_ok & (qmin_t < lim.q_min - RTOL * mag)
    return bad, q1, dq1


def _grid(lim):
    """Non-viable single-joint states: past each limit, too fast inside, too fast."""
    q_r = float(lim.q_max[0] - lim.q_min[0])
    v = float(lim.dq_max[0])
    states = []
    for d in (1e-9, 0.01, 0.2):
        for f in np.linspace(-1.2, 1.2, 13):
            states.append((lim.q_max[0] + d * q_r, f * v))
            states.append((lim.q_min[0] - d * q_r, f * v))
    for u in np.linspace(0.0, 1.0, 9):
        q = lim.q_min[0] + u * q_r
        for f in (1.0, 1.05, 1.3):
            states.append((q, f * v))
            states.append((q, -f * v))
    return [(float(q), float(dq)) for q, dq in states]


def _rollout(b, q, dq, dist, rng, steps):
    """Recover from states (m,) under a disturbance policy, all at once.

    Returns ``(bad, used)``: per state, whether some step broke an avoidable limit, and
    the number of steps until the kernel was entered (``steps`` if never).
    """
    w_max = float(b.w_max[0])
    used = np.full(q.shape, steps)
    bad = np.zeros(q.shape, bool)
    active = np.ones(q.shape, bool)
    for k in range(steps):
        v = b.is_viable(q[:, None], dq[:, None])[:, 0]
        used = np.where(active & v, k, used)
        active &= ~v
        if not active.any():
            break
        lo, hi = b(q[:, None], dq[:, None])
        a = lo[:, 0]
        assert (lo[active] == hi[active]).all()  # one point outside the kernel
        if dist == "up":
            w = np.full(q.shape, w_max)
        elif dist == "down":
            w = np.full(q.shape, -w_max)
        elif dist == "against":  # pushes away from the side the command heads to
            w = np.where(a < 0, w_max, -w_max)
        else:
            w = rng.choice([-1.0, 1.0], q.shape) * w_max * rng.uniform(size=q.shape)
        fail, q1, dq1 = _check_step(q, dq, a, w, b.dt, b.limits, w_max)
        bad |= active & fail
        q = np.where(active, q1, q)
        dq = np.where(active, dq1, dq)
    return bad, used


LIMITS = [
    ("single-dt0.1", SINGLE, 0.1),
    ("panda0-dt0.05", PANDA.select([0]), 0.05),
    ("panda5-dt0.1", PANDA.select([5]), 0.1),
    ("tight-range", JointLimits(0.0, 0.3, 2.0, 10.0), 0.1),
    pytest.param("fast-dt0.01", JointLimits(-1.0, 1.0, 50.0, 5.0), 0.01, marks=pytest.mark.slow),
]


@pytest.mark.parametrize("frac", [0.0, 1.0])
@pytest.mark.parametrize("bound", ["paper", "multistep"])
@pytest.mark.parametrize(
    ("name", "lim", "dt"),
    LIMITS,
    ids=[c.values[0] if hasattr(c, "values") else c[0] for c in LIMITS],
)
def test_recovery_grid_no_avoidable_violation_and_back_within_bound(name, lim, dt, bound, frac):
    w_max = frac * float(max_disturbance(lim, dt, bound=bound)[0])
    assert w_max >= 0.0
    b = AccelerationBounds(lim, dt, w_max, bound=bound)
    rng = np.random.default_rng(0)
    grid = np.array(_grid(lim))
    q, dq = grid[:, 0], grid[:, 1]
    outside = ~b.is_viable(q[:, None], dq[:, None])[:, 0]
    q, dq = q[outside], dq[outside]
    assert q.size > 100
    bounds = [recovery_steps_bound(x, v, w_max, dt, lim) for x, v in zip(q, dq, strict=True)]
    proven = np.array([n is not None for n in bounds])
    # Past MAX_STEPS (tiny braking capability under a multistep disturbance: the
    # acceleration limit allows no faster return) only the no-violation part is run.
    n_max = np.array([NO_BOUND_CAP if n is None else min(n, MAX_STEPS) for n in bounds])
    must_return = np.array([n is not None and n <= MAX_STEPS for n in bounds])
    must_return |= ~proven & (bound == "paper")
    if bound == "paper" and name != "tight-range":
        assert proven.all()  # the oracle's bound applies to every grid state here
    for dist in ("up", "down", "against", "random"):
        bad, used = _rollout(b, q, dq, dist, rng, int(n_max.max()) + 1)
        assert not bad.any(), (name, dist, q[bad][:3], dq[bad][:3])
        late = (used > n_max) & must_return
        assert not late.any(), (name, dist, q[late][:3], dq[late][:3], used[late][:3])


def test_issue_counterexamples_paper_alg4_violates_safe_recovery_does_not():
    """Issue 9's three counter-examples of Alg. 4 verbatim, and the safe recovery on them."""
    dt = 0.1
    for w_max in (0.0, 10.0 / 3.0):
        safe = AccelerationBounds(SINGLE, dt, w_max)
        paper = AccelerationBounds(SINGLE, dt, w_max, recovery="paper")
        # (2.1, -5): past q_max moving inward at the velocity limit.
        lo, _ = paper([2.1], [-5.0])
        assert lo[0] == -10.0
        assert abs(-5.0 + dt * (lo[0] + 0.0)) == pytest.approx(6.0)  # |dq| = 6 with w = 0
        lo, _ = safe([2.1], [-5.0])
        for w in (-w_max, 0.0, w_max):
            assert abs(-5.0 + dt * (lo[0] + w)) <= 5.0 + 1e-12
    # (1.9, 4.9): too fast; Alg. 4 brakes past q_max and keeps -ddq_max until it is
    # back inside, ending above the velocity limit. The safe recovery never does.
    for rec, expect_violation in (("paper", True), ("safe", False)):
        b = AccelerationBounds(SINGLE, dt, 0.0, recovery=rec)
        q, dq, peak = 1.9, 4.9, 0.0
        for _ in range(60):
            lo, _ = b([q], [dq])
            q1, dq1 = step(q, dq, float(lo[0]), 0.0, dt)
            peak = max(peak, abs(dq1))
            q, dq = q1, dq1
        assert (peak > 5.0 + 1e-9) == expect_violation, (rec, peak)
        if rec == "paper":
            assert peak == pytest.approx(5.1)
    # Panda joint 1 at PandaReach's 0.05 s, 0.05 rad past q_max, moving inward at 0.9 dq_max.
    lim = PANDA.select([0])
    w_adm = float(max_disturbance(lim, 0.05)[0])
    for rec, w, expect_violation in (("paper", 0.0, True), ("safe", 0.0, False), ("safe", w_adm, False)):  # fmt: skip
        b = AccelerationBounds(lim, 0.05, w, recovery=rec)
        q, dq, peak = float(lim.q_max[0]) + 0.05, -0.9 * float(lim.dq_max[0]), 0.0
        for _ in range(40):
            lo, _ = b([q], [dq])
            q, dq = step(q, dq, float(lo[0]), w, 0.05)
            peak = max(peak, abs(dq) / float(lim.dq_max[0]))
        assert (peak > 1.0 + 1e-9) == expect_violation, (rec, peak)
        if rec == "paper":
            assert peak == pytest.approx(1.24, abs=0.01)


def test_recovery_codes_and_paper_flag():
    b = AccelerationBounds(SINGLE, 0.1, 10 / 3)
    d = b.detail([2.1], [-5.0])
    assert not d.viable[0]
    assert d.active_lower[0] == d.active_upper[0] == Constraint.RECOVERY
    assert d.lower[0] == d.upper[0] == pytest.approx(10 / 3)  # keeps dq >= -dq_max for w=-w_max
    assert b.recovery == "safe"
    assert AccelerationBounds(SINGLE, 0.1, recovery="paper").recovery == "paper"
    with pytest.raises(ValueError, match=r"recovery to be one of \('safe', 'paper'\), got 'x'"):
        AccelerationBounds(SINGLE, 0.1, recovery="x")  # type: ignore[arg-type]


def test_recovery_is_alg4_where_alg4_is_already_optimal():
    """Too fast toward a limit (inside) or moving outward past it: full braking, as Alg. 4."""
    b = AccelerationBounds(SINGLE, 0.1, 10 / 3)
    lo, hi = b(
        [[2.5], [1.0], [-2.5], [-1.0], [1.9], [2.5]], [[0.0], [6.0], [0.0], [-6.0], [3.0], [1.0]]
    )
    np.testing.assert_array_equal(lo[:, 0], [-10, -10, 10, 10, -10, -10])
    np.testing.assert_array_equal(hi, lo)


def test_once_back_in_the_kernel_it_stays():
    lim, dt = PANDA.select([0]), 0.05
    w = float(max_disturbance(lim, dt)[0])
    b = AccelerationBounds(lim, dt, w)
    rng = np.random.default_rng(3)
    q = rng.uniform(lim.q_min[0] - 0.3, lim.q_max[0] + 0.3, 2000)
    dq = rng.uniform(-1.3 * lim.dq_max[0], 1.3 * lim.dq_max[0], 2000)
    entered = np.zeros(q.shape, bool)
    for _ in range(200):
        lo, hi = b(q[:, None], dq[:, None])
        v = b.is_viable(q[:, None], dq[:, None])[:, 0]
        assert (kernel_excess(q[entered, None], dq[entered, None], lim, w) <= 1e-12).all()
        entered |= v
        a = rng.uniform(lo[:, 0], hi[:, 0])
        q, dq = step(q, dq, a, rng.choice([-1.0, 1.0], q.shape) * w, dt)
    assert entered.all()


@settings(max_examples=150, deadline=None)
@given(
    case=extreme_case(),
    uq=st.floats(-0.5, 1.5),
    uv=st.floats(-2.5, 2.5),
    seed=st.integers(0, 2**31),
)
def test_extreme_recovery_never_breaks_a_keepable_limit(case, uq, uv, seed):
    """Random states in and around the feasible box of extreme limit sets, 60 steps."""
    lim, dt, bound, w, _, _ = case
    b = AccelerationBounds(lim, dt, w, bound=bound)
    q_r = float(lim.q_max[0] - lim.q_min[0]) if np.isfinite(lim.q_max[0] - lim.q_min[0]) else 1.0
    base = float(lim.q_min[0]) if np.isfinite(lim.q_min[0]) else float(lim.q_max[0]) - q_r
    if not np.isfinite(base):
        base = 0.0
    q = np.array([base + uq * q_r])
    dq = np.array([uv * float(lim.dq_max[0])])
    rng = np.random.default_rng(seed)
    bad, _ = _rollout(b, q, dq, "random", rng, 60)
    assert not bad.any()
    bad, _ = _rollout(b, q, dq, "against", rng, 60)
    assert not bad.any()


def test_paper_recovery_warns_at_construction_and_the_reproductions_stay_quiet():
    import warnings

    from safe_joint_env import AccelerationBounds
    from safe_joint_env.errors import PaperRecoveryWarning
    from safe_joint_env.paper import make_bounds

    with pytest.warns(PaperRecoveryWarning, match="can break the velocity limit"):
        AccelerationBounds(SINGLE, 0.1, recovery="paper")
    with warnings.catch_warnings():
        warnings.simplefilter("error", PaperRecoveryWarning)
        AccelerationBounds(SINGLE, 0.1)  # the default recovery: no warning
        make_bounds("robust", SINGLE, 0.1, 1.0)  # the paper's reproductions use it on purpose
