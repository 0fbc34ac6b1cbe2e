"""float32 safety by construction, judged in exact rational arithmetic.

The float32 object computes the float64 box from the state as given and rounds it
inward. What is checked, on states sampled densely on the kernel's edge and a few ulps
around it, for every limit set (ranges 1e-3..1e4 rad, dt 1e-4..0.5 s) and disturbance
level, with the oracle of tests/oracle.py (no library formula):

1. From a state in the exact robust kernel, every command the float32 path returns
   (both ends of a box, certified or not; float32 or float64 states), held over the
   step under the worst disturbance +-w_max, keeps the position limits in continuous
   time and ends in the exact kernel; exactly (0 tolerance), or within
   ``command_slack`` where ``ddq_max`` is no float32 value and the box is its braking end.
2. Outside the exact kernel, the float32 command breaks no limit (position over the
   step, velocity at its end) that the float64 recovery command keeps.
3. The certified float32 box lies inside the float64 box.

Each check runs twice: the float64 evaluation (eager's path), and the float32 screen
(``safe_joint_env.torch._screen``, compiled graphs' path) with every state it leaves
to the float64 evaluation gathered.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from safe_joint_env import AccelerationBounds as NpBounds
from safe_joint_env import JointLimits, max_disturbance
from safe_joint_env.errors import Float32LimitWarning
from safe_joint_env.torch import AccelerationBounds, _screen
from tests import oracle
from tests.torch._states import cases, extreme_limits, states, w_levels

CASES = cases()
#: The screen's run of a check (in the slow run: the fast one has the screen's own tests).
SLOW_SCREEN = pytest.param(True, marks=pytest.mark.slow)
ULPS = (0, 1, 2, 4, 16)


def ulp_shift(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """float32 values ``k`` ulps from the nearest rounding of ``x``, k in `ULPS`, either side."""
    out = x.astype(np.float32)
    k = rng.choice(ULPS, x.shape)
    sign = np.where(rng.uniform(size=x.shape) < 0.5, np.float32(np.inf), np.float32(-np.inf))
    for step in range(max(ULPS)):
        out = np.where(k > step, np.nextafter(out, sign), out)
    return out.astype(np.float32)


def _joint(lim: JointLimits, j: int) -> JointLimits:
    return JointLimits(
        lim.q_min[j : j + 1], lim.q_max[j : j + 1], lim.dq_max[j : j + 1], lim.ddq_max[j : j + 1]
    )


def _quiet_bounds(lim, dt, w, screen=False, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Float32LimitWarning)
        b = AccelerationBounds(lim, dt, w, **kw)
    if screen:  # the compiled path's screen, eagerly; every leftover state gathered
        b._screen_every_state()
    return b


def _scale(lim, q, dt):
    span = np.where(np.isfinite(lim.q_max - lim.q_min), lim.q_max - lim.q_min, 0.0)
    return 1.0 + np.abs(q) + span + lim.dq_max * (1.0 + dt) + lim.dq_max**2 / lim.ddq_max


def check_float32_path(lim, dt, w, q, dq, method="viability", screen=False):
    """Assert guarantees 1-3 on the float64 arrays ``q``, ``dq`` (m, n).

    Returns the number of joint states in the exact kernel, outside it, and of
    non-certified ones in it.
    """
    b32 = _quiet_bounds(lim, dt, w, screen=screen, method=method)
    ref = NpBounds(lim, dt, b32.w_max, method)
    tq, tdq = torch.from_numpy(q), torch.from_numpy(dq)
    is32 = (q.astype(np.float32).astype(np.float64) == q).all() and (
        dq.astype(np.float32).astype(np.float64) == dq
    ).all()
    d = b32.detail(tq.float() if is32 else tq, tdq.float() if is32 else tdq)
    lo, hi = d.lower.double().numpy(), d.upper.double().numpy()
    cert = d.certified.numpy()
    ref_lo, ref_hi = ref(q, dq)
    a32 = lim.ddq_max.astype(np.float32).astype(np.float64)
    a_out = np.where(a32 > lim.ddq_max, np.nextafter(lim.ddq_max.astype(np.float32), 0), a32)
    # Always a box inside the float32 +-ddq_max, finite, lower <= upper.
    assert np.isfinite(lo).all() and np.isfinite(hi).all()
    assert (lo <= hi).all() and (lo >= -a_out).all() and (hi <= a_out).all()
    # 3. Certified boxes lie inside the float64 box.
    bad = cert & ((lo < ref_lo) | (hi > ref_hi))
    assert not bad.any(), (q[bad][:3], dq[bad][:3], lo[bad][:3], ref_lo[bad][:3])
    if method == "naive":  # the baseline has no safety guarantee: the box is all there is
        return 0, 0, int((~cert).sum())
    w = b32.w_max
    slack = b32.command_slack
    ker64 = oracle.kernel_excess(q, dq, lim, w)
    scale = _scale(lim, q, dt)
    n_in = n_out = n_nc = 0
    for i, j in zip(*np.nonzero(np.ones_like(q, dtype=bool)), strict=True):
        lj = _joint(lim, j)
        if ker64[i, j] < -1e-6 * scale[i, j]:
            inside = True  # far inside: the float64 test decides
        elif ker64[i, j] > 1e-6 * scale[i, j]:
            inside = False
        else:
            inside = oracle.exact_kernel_excess(q[i, j], dq[i, j], lj, w[j], exact=True) <= 0
        cmds = {lo[i, j], hi[i, j]}
        if inside:
            n_in += 1
            n_nc += not cert[i, j]
            # the braking end of a non-representable ddq_max is allowed its command slack
            tol = slack[j] if (not cert[i, j] and slack[j] > 0) else 0.0
            for a in cmds:
                for s in (-1.0, 1.0):
                    ex = oracle.step_excess(q[i, j], dq[i, j], a, s * w[j], dt, lj, w[j])
                    if float(ex[0]) < -1e-6 * scale[i, j]:
                        continue
                    pos, vel, ker = oracle.exact_step_parts(
                        q[i, j], dq[i, j], a, s * w[j], dt, lj, w[j]
                    )
                    assert max(pos, ker) <= tol and vel <= 0.0, (
                        f"unsafe command {a!r} (certified={bool(cert[i, j])}) from q={q[i, j]!r}, "
                        f"dq={dq[i, j]!r}, joint {j}, w={s * w[j]!r}: position {pos:.3g}, "
                        f"velocity {vel:.3g}, kernel {ker:.3g} (allowed {tol:.3g})"
                    )
        else:
            n_out += 1
            r = ref_lo[i, j]
            tol_v = dt * (lim.ddq_max[j] - a_out[j])
            for s in (-1.0, 1.0):
                p64, v64, _ = oracle.exact_step_parts(q[i, j], dq[i, j], r, s * w[j], dt, lj, w[j])
                p32, v32, _ = oracle.exact_step_parts(
                    q[i, j], dq[i, j], lo[i, j], s * w[j], dt, lj, w[j]
                )
                assert p64 > 0 or p32 <= slack[j], (
                    f"float32 recovery {lo[i, j]!r} breaks a position limit float64's {r!r} "
                    f"keeps: q={q[i, j]!r}, dq={dq[i, j]!r}, joint {j}, excess {p32:.3g}"
                )
                assert v64 > 0 or v32 <= tol_v, (
                    f"float32 recovery {lo[i, j]!r} breaks the velocity limit float64's {r!r} "
                    f"keeps: q={q[i, j]!r}, dq={dq[i, j]!r}, joint {j}, excess {v32:.3g}"
                )
    return n_in, n_out, n_nc


def _edge_states(rng, lim, w, m):
    q, dq = states(rng, lim, w, m)
    return ulp_shift(q, rng).astype(np.float64), ulp_shift(dq, rng).astype(np.float64)


@pytest.mark.parametrize("screen", [False, SLOW_SCREEN], ids=["float64", "screen"])
@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("level", [0, 2])
def test_float32_commands_are_exactly_safe(case, level, screen):
    _, lim, dt = case
    rng = np.random.default_rng(11 + level)
    w = w_levels(lim, dt)[level]
    q, dq = _edge_states(rng, lim, w, 600)
    n_in, n_out, _ = check_float32_path(lim, dt, w, q, dq, screen=screen)
    assert n_in > 100 and n_out > 50


def _screened_share(lim, dt, w, q, dq) -> float:
    b = _quiet_bounds(lim, dt, w)
    tq = torch.from_numpy(q).float().t().contiguous()
    tdq = torch.from_numpy(dq).float().t().contiguous()
    return float(_screen.screened_box(tq, tdq, b._screen)[2].float().mean())


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_the_screen_certifies_states_inside_the_kernel(case):
    """Uniform viable states (and near-edge ones): the screen keeps most, all exactly safe."""
    _, lim, dt = case
    rng = np.random.default_rng(5)
    w = w_levels(lim, dt)[1]
    q, dq = oracle.sample_viable(rng, lim, w, 500, boundary_share=0.0)
    q = q.astype(np.float32).astype(np.float64)
    dq = dq.astype(np.float32).astype(np.float64)
    assert _screened_share(lim, dt, w, q, dq) > 0.5
    check_float32_path(lim, dt, w, q, dq, screen=True)
    q2, dq2 = _edge_states(rng, lim, w, 300)  # near the edge: ulps away, some screened
    check_float32_path(lim, dt, w, q2, dq2, screen=True)


@pytest.mark.parametrize("case", CASES[:4], ids=[c[0] for c in CASES[:4]])
def test_float64_states_into_the_float32_object(case):
    """A float64 state is not rounded to float32 first: the same guarantees hold for it."""
    _, lim, dt = case
    rng = np.random.default_rng(23)
    w = w_levels(lim, dt)[2]
    q, dq = states(rng, lim, w, 600)
    check_float32_path(lim, dt, w, q, dq)


@pytest.mark.parametrize("screen", [False, SLOW_SCREEN], ids=["float64", "screen"])
@pytest.mark.parametrize("ddq", [0.9, 10.1, np.float32(0.9), 10.0])
@pytest.mark.parametrize("dt", [0.1, 0.01])
def test_limits_float32_cannot_represent(ddq, dt, screen):
    """ddq_max 0.9 / 10.1, dt 0.1: only the documented braking-end case may exceed, by command_slack."""
    lim = JointLimits([-1.0, -1e3, 0.0], [1.0, 1e3, 0.5], [5.0, 40.0, 2.0], ddq)
    rng = np.random.default_rng(int(ddq * 10) + int(1 / dt))
    w = w_levels(lim, dt)[2]
    q, dq = _edge_states(rng, lim, w, 800)
    check_float32_path(lim, dt, w, q, dq, screen=screen)
    b = _quiet_bounds(lim, dt, w)
    representable = float(np.float32(ddq)) == float(ddq)
    assert (b.command_slack == 0).all() == representable


def test_warning_names_the_joint_and_the_slack():
    lim = JointLimits(-1.0, 1.0, 5.0, 0.9, names=["elbow"])
    with pytest.warns(Float32LimitWarning, match=r"ddq_max=0\.9 of joint 0 \('elbow'\).*"
                      r"command_slack="):  # fmt: skip
        AccelerationBounds(lim, 0.1, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", Float32LimitWarning)
        AccelerationBounds(JointLimits(-1.0, 1.0, 5.0, np.float32(0.9)), 0.1, 0.0)
        AccelerationBounds(lim, 0.1, 0.0, dtype=torch.float64)  # float64 has no such case


def test_the_reviewed_examples():
    """The two states of the review (issue 23): both safe now."""
    lim = JointLimits(-1.0, 1.0, 5.0, 0.9)
    dt, w = 0.1, max_disturbance(lim, 0.1)
    b = _quiet_bounds(lim, dt, w)
    d = b.detail(torch.tensor([[1.0]]), torch.tensor([[-1.5491933]]))
    lo, hi = float(d.lower), float(d.upper)
    for a in (lo, hi):
        for s in (-1.0, 1.0):
            pos, vel, ker = oracle.exact_step_parts(1.0, float(np.float32(-1.5491933)), a,
                                                    s * float(w[0]), dt, lim, float(w[0]))  # fmt: skip
            assert max(pos, vel, ker) <= 0.0
    # closed loop at the lower end with w = -w_max: q_min kept (was broken by 3.8e-6 rad)
    q, dq = torch.tensor([[1.0]]), torch.tensor([[-1.5491933]])
    worst = -np.inf
    for _ in range(200):
        a = b(q, dq).lower
        g = a.double() - float(w[0])
        lo_q, _ = oracle.position_range(q.double().numpy(), dq.double().numpy(), g.numpy(), 0.0, dt)
        worst = max(worst, float(lim.q_min[0] - lo_q.min()))
        q1 = q.double() + dt * dq.double() + 0.5 * dt * dt * g
        dq1 = dq.double() + dt * g
        q, dq = q1.float(), dq1.float()
    assert worst <= b.command_slack[0]
    lim2 = JointLimits(-1000.0, 1000.0, 40.0, 0.9)
    b2 = _quiet_bounds(lim2, dt, 0.0)
    dq0 = float(np.sqrt(2 * 0.9 * 0.001))
    d2 = b2.detail(torch.tensor([[999.999]], dtype=torch.float64), torch.tensor([[dq0]]).double())
    pos, _, _ = oracle.exact_step_parts(999.999, dq0, float(d2.lower), 0.0, dt, lim2, 0.0)
    assert pos <= b2.command_slack[0]  # was 2.6e-5 rad: the point -0.877, not the braking end
    assert float(np.float32(0.9)) < 0.9  # the largest float32 below ddq_max
    assert float(d2.lower) == -float(np.float32(0.9))


def test_thin_boxes_are_their_braking_end():
    """On the edge the exact box is the braking command: +-ddq_max, kept exactly when float32 has it."""
    lim = JointLimits(-2.0, 2.0, 5.0, 10.0)
    dt, w = 0.1, max_disturbance(lim, 0.1)
    brake = 10.0 - w
    d = np.linspace(0.05, 1.2, 64)
    q = np.float32(2.0 - d).astype(np.float64)
    dq = np.sqrt(2 * brake * (2.0 - q))  # on the upper edge of the kernel
    dq = dq.astype(np.float32).astype(np.float64)
    b = AccelerationBounds(lim, dt, w)
    det = b.detail(torch.from_numpy(q)[:, None].float(), torch.from_numpy(dq)[:, None].float())
    thin = ~det.certified.numpy()[:, 0]
    assert (det.lower.numpy()[thin, 0] == -10.0).all()
    check_float32_path(lim, dt, w, q[:, None], dq[:, None])


@pytest.mark.parametrize("method", ["viability", "naive"])
def test_naive_method_box_in_range(method):
    _, lim, dt = CASES[4]
    rng = np.random.default_rng(3)
    w = w_levels(lim, dt)[1]
    q, dq = _edge_states(rng, lim, w, 400)
    check_float32_path(lim, dt, w, q, dq, method=method)


@pytest.mark.slow
@pytest.mark.parametrize("screen", [False, True], ids=["float64", "screen"])
def test_many_extreme_limit_sets(screen):
    """30 random extreme limit sets x 3 disturbance levels, float32 and float64 states."""
    rng = np.random.default_rng(2026)
    total = 0
    for s in range(30):
        lim, dt = extreme_limits(rng, n=4)
        for w in w_levels(lim, dt):
            q, dq = _edge_states(rng, lim, w, 400) if s % 2 else states(rng, lim, w, 400)
            if screen and s % 3 == 0:  # uniform viable states: the screen's own boxes
                q, dq = oracle.sample_viable(rng, lim, w, 400, boundary_share=0.2)
                q, dq = (x.astype(np.float32).astype(np.float64) for x in (q, dq))
            n_in, n_out, _ = check_float32_path(lim, dt, w, q, dq, screen=screen)
            total += n_in + n_out
    assert total > 100_000
