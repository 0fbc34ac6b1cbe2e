"""The kernel's loops start in plain Python and compile later: both give the same numbers.

``_kernel.Tiered`` serves the first joint states of each loop with the plain-Python
version of the same source, then numba's. A cold start answers at once, and the switch
must not change a single bit: every loop is compared here, Python against compiled, on
random and extreme inputs (states inside, on the edge of and outside the kernel,
non-finite actions, float32 actions, unlimited joints, both methods and recoveries).
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_joint_env import _kernel, max_disturbance
from safe_joint_env.bounds import kernel_params
from safe_joint_env.limits import JointLimits
from tests.core.cases import PANDA, SINGLE
from tests.core.test_extreme import extreme_case

pytestmark = pytest.mark.skipif(not _kernel.COMPILED, reason="numba is not installed")

LOOPS = (
    "bounds_loop",
    "detail_loop",
    "viable_loop",
    "zoh_loop",
    "shield_loop",
    "shield_step",
    "excess_loop",
)


def _pair(name):
    compiled = getattr(_kernel, name)  # the Tiered wrapper, or the dispatcher after the switch
    compiled = compiled.compiled if isinstance(compiled, _kernel.Tiered) else compiled
    return getattr(_kernel, "py_" + name), compiled


def _eq(a, b):
    """Bitwise equal results: arrays (NaN at the same places) and tuples of scalars."""
    if isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _eq(x, y)
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    np.testing.assert_array_equal(a, b)
    # signed zeros too
    af = a.astype(np.float64)
    bf = b.astype(np.float64)
    assert np.array_equal(np.signbit(af), np.signbit(bf))


def _states(rng, lim, m):
    span = np.where(np.isfinite(lim.q_max - lim.q_min), lim.q_max - lim.q_min, 2.0)
    lo = np.where(np.isfinite(lim.q_min), lim.q_min, -1.0)
    q = lo - 0.2 * span + 1.4 * span * rng.random((m, lim.n))
    dq = lim.dq_max * (2.6 * rng.random((m, lim.n)) - 1.3)
    return q, dq


def _bounds_args(lim, dt, w, naive, paper, q, dq):
    params = kernel_params(
        lim, dt, np.broadcast_to(w, (lim.n,)).astype(float), paper_recovery=paper
    )
    return params, (_kernel.method_flag("naive" if naive else "viability"))


def _check_bounds_loops(lim, dt, w, q, dq):
    for naive in (False, True):
        for paper in (False, True):
            params, flag = _bounds_args(lim, dt, w, naive, paper, q, dq)
            py, nb = _pair("bounds_loop")
            outs = [np.full_like(q, 7.0) for _ in range(4)]
            _eq(
                py(q, dq, params, dt, flag, outs[0], outs[1]),
                nb(q, dq, params, dt, flag, outs[2], outs[3]),
            )
            _eq(outs[0], outs[2])
            _eq(outs[1], outs[3])
            py, nb = _pair("detail_loop")
            o = [
                [
                    np.zeros(q.shape),
                    np.zeros(q.shape),
                    np.zeros(q.shape, np.int8),
                    np.zeros(q.shape, np.int8),
                    np.zeros(q.shape, bool),
                    np.zeros(q.shape, bool),
                ]
                for _ in range(2)
            ]
            _eq(py(q, dq, params, dt, flag, *o[0]), nb(q, dq, params, dt, flag, *o[1]))
            for x, y in zip(o[0], o[1], strict=True):
                _eq(x, y)
            py, nb = _pair("viable_loop")
            v = [np.zeros(q.shape, bool) for _ in range(2)]
            py(q, dq, params, v[0])
            nb(q, dq, params, v[1])
            _eq(v[0], v[1])


def _check_shield(lim, dt, w, q, dq, action, scale, brake):
    m, n = q.shape
    center = np.linspace(-0.5, 0.5, n)
    half = np.linspace(0.5, 2.0, n)
    for naive in (False, True):
        params, flag = _bounds_args(lim, dt, w, naive, False, q, dq)
        py, nb = _pair("shield_loop")
        outs = [np.zeros((_kernel.OUT_ROWS, m, n)) for _ in range(2)]
        flags = [np.zeros((_kernel.FLAG_ROWS, m)) for _ in range(2)]
        _eq(
            py(q, dq, action, params, dt, flag, center, half, scale, brake, outs[0], flags[0]),
            nb(q, dq, action, params, dt, flag, center, half, scale, brake, outs[1], flags[1]),
        )
        _eq(outs[0], outs[1])
        _eq(flags[0], flags[1])
        py, nb = _pair("shield_step")
        for i in range(m):
            works = []
            for _ in range(2):
                k = _kernel.WORK_CFG * n
                work = np.zeros(k + _kernel.WORK_SCALARS + _kernel.OUT_ROWS * n)
                work[: _kernel.PARAM_ROWS * n] = params.reshape(-1)
                work[_kernel.PARAM_ROWS * n : (_kernel.PARAM_ROWS + 1) * n] = center
                work[(_kernel.PARAM_ROWS + 1) * n : k] = half
                work[k + _kernel.WORK_DT] = dt
                work[k + _kernel.WORK_SCALE] = scale
                work[k + _kernel.WORK_BRAKE] = brake
                works.append(work)
            _eq(
                py(q[i], dq[i], action[i], works[0], flag),
                nb(q[i], dq[i], action[i], works[1], flag),
            )
            _eq(works[0], works[1])


@pytest.mark.parametrize(
    "lim,dt", [(PANDA, 0.05), (SINGLE, 0.1), (JointLimits(-np.inf, 1.0, 2.0, 3.0), 0.01)]
)
def test_python_and_compiled_loops_agree_bitwise(lim, dt):
    rng = np.random.default_rng(11)
    q, dq = _states(rng, lim, 400)
    w = max_disturbance(lim, dt)
    _check_bounds_loops(lim, dt, w, q, dq)
    a = 3.0 * rng.standard_normal(q.shape)
    a[::17, 0] = np.nan
    a[5::23, -1] = np.inf
    for dtype in (np.float64, np.float32):
        for scale in (False, True):
            for brake in (False, True):
                _check_shield(lim, dt, w, q[:60], dq[:60], a[:60].astype(dtype), scale, brake)


@settings(max_examples=60, deadline=None)
@given(case=extreme_case(), scale=st.booleans(), u=st.floats(-3.0, 3.0))
def test_python_and_compiled_loops_agree_on_extreme_sets(case, scale, u):
    lim, dt, _bound, w, q, dq = case
    eps = np.array([0.0, 1e-12, -1e-12, 1e-6, -1e-6])
    qs = (q + eps * max(abs(q), 1.0)).reshape(-1, 1)
    dqs = (dq + eps[::-1] * max(abs(dq), 1.0)).reshape(-1, 1)
    _check_bounds_loops(lim, dt, w, qs, dqs)
    _check_shield(lim, dt, w, qs, dqs, np.full(qs.shape, u), scale, True)


def test_zoh_and_excess_agree_bitwise():
    rng = np.random.default_rng(3)
    n = 9
    q, dq, acc = (rng.standard_normal(n) * 3 for _ in range(3))
    acc[0] = 0.0
    dq[1] = 0.0
    acc[2] = np.nan
    py, nb = _pair("zoh_loop")
    outs = [[np.zeros(n) for _ in range(5)] for _ in range(2)]
    py(q, dq, acc, 0.05, *outs[0])
    nb(q, dq, acc, 0.05, *outs[1])
    for x, y in zip(outs[0], outs[1], strict=True):
        _eq(x, y)
    lim = np.vstack([-np.ones(n), np.ones(n), 2 * np.ones(n), 5 * np.ones(n)])
    q_lo, q_hi = q - 0.5, q + 0.5
    q_hi[3] = np.nan
    w = rng.standard_normal(n)
    sat = rng.random(n) < 0.3
    py, nb = _pair("excess_loop")
    for mode in range(4):
        o = [np.zeros((4, n)) for _ in range(2)]
        _eq(
            py(q_lo, q_hi, dq, acc, w, sat, lim, mode, o[0]),
            nb(q_lo, q_hi, dq, acc, w, sat, lim, mode, o[1]),
        )
        _eq(o[0], o[1])


def test_tiered_switches_after_the_budget_and_rebinds_the_module_attribute(monkeypatch):
    calls = []
    t = _kernel.Tiered(
        "_test_loop", lambda a: calls.append("py") or 1, lambda a: calls.append("nb") or 2
    )
    t._left = 10
    monkeypatch.setitem(_kernel.__dict__, "_test_loop", t)
    a = np.zeros(4)
    assert [t(a), t(a), t(a)] == [1, 1, 2]  # 4 + 4 fit in 10, the third call does not
    assert _kernel._test_loop is t.compiled  # later attribute calls skip the wrapper
    assert t(np.zeros(1)) == 2
    assert calls == ["py", "py", "nb", "nb"]


def test_jit_after_environment_variable():
    code = "from safe_joint_env import _kernel; print(_kernel.WARM_STATES)"
    run = lambda v: subprocess.run(  # noqa: E731
        [sys.executable, "-c", code], env={**os.environ, "SAFE_JOINT_ENV_JIT_AFTER": v},
        capture_output=True, text=True,
    )  # fmt: skip
    assert run("0").stdout.strip() == "0"
    assert run("123").stdout.strip() == "123"
    bad = run("lots")
    assert bad.returncode != 0 and "SAFE_JOINT_ENV_JIT_AFTER" in bad.stderr
