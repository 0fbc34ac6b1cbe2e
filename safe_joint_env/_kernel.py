"""Per-joint loops of the acceleration bounds (numba-compiled when numba is installed).

The per-joint math lives in `safe_joint_env._formulas` as backend-generic,
branch-free definitions; this module binds them to scalar operations and wraps them
in loops over ``(m, n)`` state arrays. The same source runs compiled by numba (the
fast path) and as plain Python when numba is missing. Nothing here validates input;
[`safe_joint_env.bounds`][safe_joint_env.bounds] does that once and builds the parameter array
``params`` (`PARAM_ROWS`, n) whose rows are listed in `_formulas`.
"""

from __future__ import annotations

import hashlib
import math
import os
import pathlib
import types
from typing import Any

import numpy as np

from safe_joint_env import _formulas
from safe_joint_env._formulas import (  # noqa: F401  (re-exported codes and rows)
    ACCELERATION,
    P_BRAKE,
    P_CTOL,
    P_DDQMAX,
    P_DQMAX,
    P_EPSQ,
    P_EPSV,
    P_EPSV2,
    P_PAPER,
    P_QMAX,
    P_QMIN,
    P_W,
    PARAM_ROWS,
    POSITION,
    RECOVERY,
    VELOCITY,
    VIABILITY,
)


def joint_bounds(q, dq, params, j, dt, inv_dt, naive, with_codes):
    """Acceleration box of joint ``j`` at state ``(q, dq)``.

    ``params`` is the full (``PARAM_ROWS``, n) array of
    [`safe_joint_env.bounds.kernel_params`][safe_joint_env.bounds.kernel_params]. Returns ``(lower, upper, active_lower,
    active_upper, viable, conflict)``: the box in rad/s^2 (always ``-ddq_max <= lower <=
    upper <= ddq_max``), the codes of the constraints that set each side, membership of
    the robust kernel (Eq. 11 with the slacks of ``params``) and whether, for a viable
    state, the raw bounds crossed by more than ``params[P_CTOL]`` (the box is then their
    midpoint).
    """
    q_min = params[P_QMIN, j]
    q_max = params[P_QMAX, j]
    dq_max = params[P_DQMAX, j]
    ddq_max = params[P_DDQMAX, j]
    w = params[P_W, j]
    brake = params[P_BRAKE, j]
    eps_q = params[P_EPSQ, j]
    eps_v2 = params[P_EPSV2, j]
    eps_v = params[P_EPSV, j]
    if naive is not None and naive:  # None: pruned at compile time (see bounds_loop)
        lo, hi, c_lo, c_hi = _naive_box(
            q, dq, q_min, q_max, dq_max, ddq_max, w, dt, inv_dt, with_codes
        )
        up_ok, down_ok = _kernel_sides(q, dq, q_min, q_max, dq_max, brake, eps_q, eps_v2, eps_v)
        lo, hi, crossed = _collapse(lo, hi, ddq_max)
        return lo, hi, c_lo, c_hi, up_ok and down_ok, crossed
    return _viability_box(
        q, dq, q_min, q_max, dq_max, ddq_max, w, brake, eps_q, eps_v2, eps_v,
        params[P_PAPER, j], params[P_CTOL, j], dt, inv_dt, with_codes,
    )  # fmt: skip


def in_kernel(q, dq, params, j):
    """Membership of the robust viability kernel (Eq. 9-11, with the slacks of ``params``)."""
    up_ok, down_ok = _kernel_sides(
        q, dq, params[P_QMIN, j], params[P_QMAX, j], params[P_DQMAX, j], params[P_BRAKE, j],
        params[P_EPSQ, j], params[P_EPSV2, j], params[P_EPSV, j],
    )  # fmt: skip
    return up_ok and down_ok


def method_flag(method: str) -> bool | None:
    """The loops' ``naive`` argument for a method: ``True`` for Eq. (2), ``None`` otherwise.

    ``None`` (not ``False``) is typed apart by numba, which then leaves Eq. (2) out of the
    compiled loop: the viability method compiles only its own formulas (a cold start
    about 0.5 s shorter). ``False`` selects the viability method too, compiling both.
    """
    return True if method == "naive" else None


def bounds_loop(q, dq, params, dt, naive, lo, hi):
    """Fill ``lo``/``hi`` (m, n) for states ``q``/``dq`` (m, n); count non-finite inputs.

    ``params`` (PARAM_ROWS, n) stacks the per-joint limits, disturbance bound,
    slacks and flags (rows ``P_*`` of `_formulas`; one array keeps the compiled
    call cheap to dispatch).
    """
    m, n = q.shape
    inv_dt = 1.0 / dt
    bad = 0
    for i in _prange(m):  # range, or numba's prange in the threaded compilation
        for j in range(n):
            qi = q[i, j]
            dqi = dq[i, j]
            if not (math.isfinite(qi) and math.isfinite(dqi)):
                bad += 1
                lo[i, j] = math.nan
                hi[i, j] = math.nan
                continue
            r = _joint_bounds(qi, dqi, params, j, dt, inv_dt, naive, False)
            lo[i, j] = r[0]
            hi[i, j] = r[1]
    return bad


def detail_loop(q, dq, params, dt, naive, lo, hi, act_lo, act_hi, viable, conflict):
    """Like `bounds_loop`, also filling the active codes and the flags."""
    m, n = q.shape
    inv_dt = 1.0 / dt
    bad = 0
    for i in range(m):
        for j in range(n):
            qi = q[i, j]
            dqi = dq[i, j]
            if not (math.isfinite(qi) and math.isfinite(dqi)):
                bad += 1
                continue
            r = _joint_bounds(qi, dqi, params, j, dt, inv_dt, naive, True)
            lo[i, j] = r[0]
            hi[i, j] = r[1]
            act_lo[i, j] = r[2]
            act_hi[i, j] = r[3]
            viable[i, j] = r[4]
            conflict[i, j] = r[5]
    return bad


def viable_loop(q, dq, params, out):
    """Fill ``out`` (m, n) with kernel membership (Eq. 11) of states ``q``/``dq`` (m, n)."""
    m, n = q.shape
    for i in range(m):
        for j in range(n):
            out[i, j] = _in_kernel(q[i, j], dq[i, j], params, j)


def zoh_loop(q, dq, acc, dt, q1, dq1, q_lo, q_hi, dq_abs):
    """Exact zero-order-hold step of the double integrator, with its extremes (1-D arrays).

    ``q1``/``dq1`` get the state after ``dt`` under constant ``acc`` (Eq. 4);
    ``q_lo``/``q_hi`` the position range over [0, dt] (the parabola's vertex counts
    when it falls inside the step); ``dq_abs`` the peak |velocity| (at an end).
    """
    half_dt2 = 0.5 * dt * dt
    for i in range(q.shape[0]):
        qi = q[i]
        vi = dq[i]
        ai = acc[i]
        qe = qi + dt * vi + half_dt2 * ai
        ve = vi + dt * ai
        lo = min(qi, qe)
        hi = max(qi, qe)
        if vi * ai < 0.0 and abs(vi) < dt * abs(ai):  # vertex t* = -v/a inside (0, dt)
            qv = qi - 0.5 * vi * vi / ai
            lo = min(lo, qv)
            hi = max(hi, qv)
        q1[i] = qe
        dq1[i] = ve
        q_lo[i] = lo
        q_hi[i] = hi
        dq_abs[i] = max(abs(vi), abs(ve))


#: ``excess_loop``'s ``acc_mode``: which acceleration a step reports (see the monitor).
ACC_REALISED, ACC_COMMAND, ACC_APPLIED, ACC_NONE = 0, 1, 2, 3
#: Rows of ``excess_loop``'s ``lim`` (4, n) and ``out`` (4, n) arrays.
L_QMIN, L_QMAX, L_DQMAX, L_DDQMAX = 0, 1, 2, 3
EX_POSITION, EX_VELOCITY, EX_ACCELERATION, EX_TORQUE = 0, 1, 2, 3


def excess_loop(q_lo, q_hi, v, acc, w, sat, lim, acc_mode, out):
    """One step's excess over the limits per joint, and each kind's largest (1-D arrays (n,)).

    ``lim`` (4, n) holds the rows ``q_min, q_max, dq_max, ddq_max``. Writes ``out``
    (4, n): position ``max(q_hi - q_max, q_min - q_lo, 0)`` (rad), velocity ``max(v - dq_max, 0)`` (rad/s), acceleration ``max(a - ddq_max, 0)``
    (rad/s^2) with ``a`` by ``acc_mode``: ``ACC_REALISED`` ``acc - |w|`` (a realised
    peak less the injected disturbance), ``ACC_COMMAND`` ``|acc - w|``, ``ACC_APPLIED``
    ``|acc|``, ``ACC_NONE`` 0; torque 1.0 where ``sat``. A non-finite input (an infinite
    or NaN extreme, velocity, acceleration or ``w``: not a measurement of a safe step) is
    an excess of +inf. ``np.maximum``'s arithmetic, entry by
    entry, as ``safe_joint_env.wrappers.monitor.step_excess`` does it with arrays.

    Returns:
        The largest entry of each row, ``(position, velocity, acceleration, torque)``.
    """
    n = q_lo.shape[0]
    p_max = 0.0
    v_max = 0.0
    a_max = 0.0
    t_max = 0.0
    for j in range(n):
        lo = q_lo[j]
        hi = q_hi[j]
        if not (math.isfinite(lo) and math.isfinite(hi)):
            e = math.inf  # an infinite or NaN extreme is not a safe step
        else:
            up = hi - lim[L_QMAX, j]
            down = lim[L_QMIN, j] - lo
            e = max(max(up, down), 0.0)
        out[EX_POSITION, j] = e
        p_max = max(p_max, e)
        vj = v[j]
        e = max(vj - lim[L_DQMAX, j], 0.0) if math.isfinite(vj) else math.inf
        out[EX_VELOCITY, j] = e
        v_max = max(v_max, e)
        raw = acc[j]
        wj = w[j]
        if acc_mode == 0:
            ok = math.isfinite(raw) and math.isfinite(wj)
            a = raw - abs(wj)
        elif acc_mode == 1:
            ok = math.isfinite(raw) and math.isfinite(wj)
            a = abs(raw - wj)
        elif acc_mode == 2:
            ok = math.isfinite(raw)
            a = abs(raw)
        else:
            ok = True
            a = 0.0
        e = max(a - lim[L_DDQMAX, j], 0.0) if ok else math.inf
        out[EX_ACCELERATION, j] = e
        a_max = max(a_max, e)
        e = 1.0 if sat[j] else 0.0
        out[EX_TORQUE, j] = e
        t_max = max(t_max, e)
    return p_max, v_max, a_max, t_max


#: Rows of ``shield_loop``'s ``out`` (K, m, n) and ``flags`` (4, m) buffers.
OUT_LOWER, OUT_UPPER, OUT_PROPOSED, OUT_APPLIED, OUT_ACTION = 0, 1, 2, 3, 4
OUT_ACTIVE_LOWER, OUT_ACTIVE_UPPER, OUT_VIABLE = 5, 6, 7
OUT_ROWS = 8
FLAG_CORRECTION, FLAG_INTERVENED, FLAG_VIABLE, FLAG_INVALID = 0, 1, 2, 3
FLAG_ROWS = 4


def shield_row(
    q, dq, action, params, dt, inv_dt, naive, center, half, scale, brake_invalid, out, i
):
    """The shield for one state ``q``, ``dq`` and action (n,): see `shield_loop`.

    Writes column block ``out[:, i, :]``. Returns ``(bad_states, invalid, correction,
    intervened, viable)``: the count of non-finite ``q``/``dq`` entries, whether the
    action has a non-finite entry, ``||(applied - proposed) / ddq_max||`` (from the
    proposal clipped to the action box), any change, and all joints viable.
    """
    n = q.shape[0]
    invalid = False
    for j in range(n):
        if not math.isfinite(action[j]):
            invalid = True
    bad_states = 0
    corr2 = 0.0
    intervened = invalid
    viable_all = True
    for j in range(n):
        qi = q[j]
        dqi = dq[j]
        if not (math.isfinite(qi) and math.isfinite(dqi)):
            bad_states += 1
            continue
        ddq = params[P_DDQMAX, j]
        r = _joint_bounds(qi, dqi, params, j, dt, inv_dt, naive, True)
        lo = r[0]
        hi = r[1]
        if invalid:
            proposed = math.nan
            if dqi > 0.0:
                applied = lo
            elif dqi < 0.0:
                applied = hi
            else:
                applied = min(max(0.0, lo), hi)
        else:
            proposed = (action[j] - center[j]) * ddq / half[j]
            u = min(max(proposed / ddq, -1.0), 1.0)  # the proposal within the action box
            if scale and (lo > -ddq or hi < ddq):
                applied = lo + 0.5 * (u + 1.0) * (hi - lo)
                applied = min(max(applied, lo), hi)  # rounding must not leave the box
            else:  # clip; also scale on the whole range, where that map is the identity
                applied = min(max(proposed, lo), hi)
            # Correction from the proposal clipped to +-ddq_max: finite for any action.
            diff = applied / ddq - u
            corr2 += diff * diff
            if applied != proposed:
                intervened = True
        viable_all = viable_all and r[4]
        out[OUT_LOWER, i, j] = lo
        out[OUT_UPPER, i, j] = hi
        out[OUT_PROPOSED, i, j] = proposed
        out[OUT_APPLIED, i, j] = applied
        out[OUT_ACTION, i, j] = applied * half[j] / ddq + center[j]
        out[OUT_ACTIVE_LOWER, i, j] = r[2]
        out[OUT_ACTIVE_UPPER, i, j] = r[3]
        out[OUT_VIABLE, i, j] = r[4]
    return bad_states, invalid, math.sqrt(corr2), intervened, viable_all


#: Layout of the per-env shield's flat ``work`` buffer (n joints): ``params`` rows
#: (``PARAM_ROWS``), the action map's ``center`` and ``half`` (one row each), the three
#: scalars ``dt, scale, brake_invalid``, then ``out`` (``OUT_ROWS``, 1, n). One flat
#: buffer keeps the compiled call at five arguments (its dispatch cost grows with each).
WORK_CFG = PARAM_ROWS + 2
WORK_SCALARS = 4
#: Offsets of the scalars after the rows (slot 1 is unused).
WORK_DT, WORK_SCALE, WORK_BRAKE = 0, 2, 3


def shield_step(q, dq, action, work, naive):
    """`shield_row` for one state (n,) with everything else in ``work`` (see WORK_CFG).

    ``naive`` is `method_flag` of the method. Returns ``(bad, correction,
    intervened, viable, recovery, invalid)``: ``bad`` counts the non-finite states, plus
    one for a non-finite action that is not braked (nonzero: the caller raises);
    ``recovery`` is ``not (viable or naive)``. The kernel's ``out`` rows go to ``work``.
    """
    n = q.shape[0]
    k = WORK_CFG * n
    p = work[:k].reshape((WORK_CFG, n))
    dt = work[k + WORK_DT]
    brake = work[k + WORK_BRAKE] != 0.0
    out = work[k + WORK_SCALARS : k + WORK_SCALARS + OUT_ROWS * n].reshape((OUT_ROWS, 1, n))
    bs, invalid, corr, intervened, viable = _shield_row(
        q, dq, action, p[:PARAM_ROWS], dt, 1.0 / dt, naive, p[PARAM_ROWS], p[PARAM_ROWS + 1],
        work[k + WORK_SCALE] != 0.0, brake, out, 0,
    )  # fmt: skip
    bad = bs + 1 if invalid and not brake else bs
    is_naive = naive is not None and naive
    viable = bool(viable)
    return bad, float(corr), bool(intervened), viable, not (viable or is_naive), bool(invalid)


def shield_loop(q, dq, action, params, dt, naive, center, half, scale, brake_invalid, out, flags):
    """The shield for m states at once: box, action map, projection, inverse map.

    ``action`` (m, n) is in the agent's units, mapped affinely to accelerations by
    ``acc = (action - center) * ddq_max / half``. With ``scale`` False the command is
    clipped into [lower, upper]; with ``scale`` True, ``u = clip(acc / ddq_max, -1, 1)``
    is mapped onto the box: ``lower + (u + 1) / 2 (upper - lower)`` (when the box is the
    whole ``[-ddq_max, ddq_max]`` that map is the identity, applied as such: no rounding
    makes an unchanged command count as an intervention). The correction is
    ``||applied / ddq_max - u||`` (finite for any finite action). A row with a
    non-finite action gets the box's strongest deceleration (``lower`` when moving
    up, ``upper`` when moving down) when ``brake_invalid``; otherwise it is counted.
    Each row is `shield_row` (as in `shield_step`, the per-env shield's call).

    Writes ``out[OUT_*]`` (m, n) and ``flags[FLAG_*]`` (m,): correction
    ``||(applied - proposed) / ddq_max||``, intervened, all joints viable, invalid.

    Returns:
        ``(bad_states, bad_actions)``: counts of non-finite ``q``/``dq`` entries and of
        rows with a non-finite action that were not braked.
    """
    m = q.shape[0]
    inv_dt = 1.0 / dt
    bad_states = 0
    bad_actions = 0
    for i in range(m):
        bs, invalid, corr, intervened, viable = _shield_row(
            q[i], dq[i], action[i], params, dt, inv_dt, naive, center, half, scale,
            brake_invalid, out, i,
        )  # fmt: skip
        bad_states += bs
        if invalid and not brake_invalid:
            bad_actions += 1
        flags[FLAG_CORRECTION, i] = corr
        flags[FLAG_INTERVENED, i] = intervened
        flags[FLAG_VIABLE, i] = viable
        flags[FLAG_INVALID, i] = invalid
    return bad_states, bad_actions


_prange = range


try:  # pragma: no cover - exercised through both branches in CI via NUMBA_DISABLE_JIT
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

COMPILED = _numba is not None


def _pure(fn, **bindings):
    """A copy of ``fn`` whose globals resolve the helpers to the given versions.

    Why a second binding of one source: `Tiered` serves a loop's first calls in plain
    Python while numba compiles the same source against its njit helpers
    (results/benchmarks/bench_coldstart.md: 16.6 s to the first ``acc_bounds`` before,
    under 5 ms after); the two are bitwise equal (tests/core/test_tiered.py).
    """
    return types.FunctionType(fn.__code__, {**globals(), **bindings}, fn.__name__)


#: The generic formulas bound to plain-Python scalar operations (reference and fallback).
PY = _formulas.instantiate(_formulas.SCALAR_OPS)
_py_f = dict(
    _viability_box=PY.viability_box,
    _naive_box=PY.naive_box,
    _kernel_sides=PY.kernel_sides,
    _collapse=PY.collapse,
)
py_joint_bounds = _pure(joint_bounds, **_py_f)
py_in_kernel = _pure(in_kernel, **_py_f)
py_bounds_loop = _pure(bounds_loop, _joint_bounds=py_joint_bounds)
py_detail_loop = _pure(detail_loop, _joint_bounds=py_joint_bounds)
py_viable_loop = _pure(viable_loop, _in_kernel=py_in_kernel)
py_zoh_loop = zoh_loop
py_shield_row = _pure(shield_row, _joint_bounds=py_joint_bounds)
py_shield_loop = _pure(shield_loop, _shield_row=py_shield_row)
py_shield_step = _pure(shield_step, _shield_row=py_shield_row)
py_excess_loop = excess_loop

_GENERIC_CACHE: dict[int, tuple[object, object]] = {}


def joint_bounds_generic(xp, q, dq, q_min, q_max, dq_max, ddq_max, w, dt, inv_dt, naive, *,
                         brake=None, eps_q=0.0, eps_v2=0.0, eps_v=0.0, paper=0.0, ctol=0.0):  # fmt: skip
    """The per-joint box evaluated with a backend namespace ``xp`` (torch, numpy, ...).

    ``xp`` provides ``minimum, maximum, sqrt, where, logical_not, abs``; all other
    arguments are scalars or arrays/tensors broadcasting together (e.g. the rows of
    ``AccelerationBounds._params``: pass ``brake, eps_q, eps_v2, eps_v, paper, ctol``
    from rows ``P_BRAKE ... P_CTOL`` to get exactly the numba kernel's numbers; with
    the defaults the kernel test has no slack and ``brake = ddq_max - w``).

    Returns:
        ``(lower, upper, viable)``, the same definitions as the compiled kernel.
    """
    key = id(xp)
    hit = _GENERIC_CACHE.get(key)
    if hit is None or hit[0] is not xp:
        hit = (xp, _formulas.instantiate(_formulas.ops_of(xp)))
        _GENERIC_CACHE[key] = hit
    f = hit[1]
    if brake is None:
        brake = ddq_max - w
    if naive:
        lo, hi, _, _ = f.naive_box(q, dq, q_min, q_max, dq_max, ddq_max, w, dt, inv_dt, False)
        up_ok, down_ok = f.kernel_sides(q, dq, q_min, q_max, dq_max, brake, eps_q, eps_v2, eps_v)
        lo, hi, _ = f.collapse(lo, hi, ddq_max)
        return lo, hi, up_ok & down_ok
    lo, hi, _, _, viable, _ = f.viability_box(
        q, dq, q_min, q_max, dq_max, ddq_max, w, brake, eps_q, eps_v2, eps_v, paper, ctol,
        dt, inv_dt, False,
    )  # fmt: skip
    return lo, hi, viable


def _source_digest() -> str:
    """Digest of the sources whose code the compiled loops contain (this file and the formulas)."""
    h = hashlib.sha256()
    for path in (_formulas.__file__, __file__):
        h.update(pathlib.Path(path).read_bytes())
    return h.hexdigest()[:12]


def _keyed(fn: types.FunctionType, name: str | None = None) -> types.FunctionType:
    """A copy of ``fn`` whose name carries `_source_digest`.

    numba's on-disk cache is keyed by the function's file, name and line and checked
    against that file's time stamp only: code inlined from another module
    (`_formulas`) does not invalidate it, so a changed formula could be served
    from a stale cache. Naming the cached loops by the digest of both sources makes any
    change of either a cache miss. (A distinct name also keeps the serial and parallel
    compilations of the same loop apart.)
    """
    keyed = f"{name or fn.__name__}_{_source_digest()}"
    out = types.FunctionType(fn.__code__, fn.__globals__, keyed, fn.__defaults__, fn.__closure__)
    out.__qualname__ = keyed
    return out


def _warm_states() -> int:
    raw = os.environ.get("SAFE_JOINT_ENV_JIT_AFTER", "")
    try:
        value = int(raw) if raw.strip() else 8192
    except ValueError:
        raise ValueError(
            f"Expected SAFE_JOINT_ENV_JIT_AFTER to be a number of joint states, got {raw!r}"
        ) from None
    if value < 0:
        raise ValueError(f"Expected SAFE_JOINT_ENV_JIT_AFTER >= 0, got {value}")
    return value


#: Joint states each loop serves in plain Python in a process before numba compiles it
#: (or loads it from its disk cache): about 0.2-0.3 s of Python work. Set by the
#: environment variable ``SAFE_JOINT_ENV_JIT_AFTER`` (0: compile at the first call).
WARM_STATES = _warm_states()


class Tiered:
    """A cached numba loop whose first calls run the same source in plain Python.

    Calls run the plain-Python version (``python``, this module's code bound to the
    scalar formulas) while they add up to at most `WARM_STATES` joint states
    (``args[0].size``); the first call past that compiles the loop with numba, or loads
    it from numba's disk cache, and it serves every later call. A first call with an
    empty cache thus answers in milliseconds instead of waiting seconds for the
    compiler, and short scripts never compile. Both versions compute the same numbers
    (tested bitwise, tests/core/test_tiered.py). After the switch the module attribute
    is the numba dispatcher itself (no wrapper in the call).
    """

    __slots__ = ("__name__", "_left", "compiled", "python")

    def __init__(self, name: str, python: Any, compiled: Any) -> None:
        self.__name__ = name
        self.python = python
        self.compiled = compiled
        self._left = WARM_STATES

    @property
    def py_func(self) -> Any:
        """The compiled loop's Python function (numba's ``py_func``)."""
        return self.compiled.py_func

    def __call__(self, *args: Any) -> Any:
        left = self._left - args[0].size
        if left >= 0:
            self._left = left
            # numpy scalars warn (or raise, under np.seterr) on overflow where the
            # compiled loop silently gives inf: the same numbers, the same silence
            with np.errstate(all="ignore"):
                return self.python(*args)
        self._left = -1
        globals()[self.__name__] = self.compiled
        return self.compiled(*args)


if COMPILED:
    # Inlined into the cached loops below (never cached on their own: see _keyed).
    # Helpers compile once per process each and LLVM inlines them into the cached loops;
    # numba-level inlining (``inline="always"``) re-typed every body at every call site
    # and tripled the first compilation (14.8 s against 4.5 s for the first acc_bounds).
    # Only the one-line scalar ops are inlined at numba's level (no call of their own).
    _inline = _numba.njit(cache=False, error_model="numpy")
    _tiny = _numba.njit(cache=False, error_model="numpy", inline="always")
    NB = _formulas.instantiate(
        _formulas.SCALAR_OPS,
        wrap=lambda fn: (_tiny if fn in _formulas.TINY_OPS else _inline)(fn),
    )
    _viability_box = NB.viability_box
    _naive_box = NB.naive_box
    _kernel_sides = NB.kernel_sides
    _collapse = NB.collapse
    _cache_jit = _numba.njit(cache=True, error_model="numpy")

    def _jit(fn: types.FunctionType) -> Any:
        return _cache_jit(_keyed(fn))

    _joint_bounds = _inline(joint_bounds)
    joint_bounds = _joint_bounds
    _in_kernel = _inline(in_kernel)
    in_kernel = _in_kernel
    _prange = _numba.prange  # a plain range where parallel=False
    bounds_loop_parallel = _numba.njit(cache=True, error_model="numpy", parallel=True)(
        _keyed(bounds_loop, "bounds_loop_parallel")
    )
    _shield_row = _inline(shield_row)
    shield_row = _shield_row
    bounds_loop = Tiered("bounds_loop", py_bounds_loop, _jit(bounds_loop))
    detail_loop = Tiered("detail_loop", py_detail_loop, _jit(detail_loop))
    viable_loop = Tiered("viable_loop", py_viable_loop, _jit(viable_loop))
    zoh_loop = Tiered("zoh_loop", py_zoh_loop, _jit(zoh_loop))
    shield_loop = Tiered("shield_loop", py_shield_loop, _jit(shield_loop))
    shield_step = Tiered("shield_step", py_shield_step, _jit(shield_step))
    excess_loop = Tiered("excess_loop", py_excess_loop, _jit(excess_loop))
else:  # pragma: no cover
    globals().update(_py_f)
    _joint_bounds = py_joint_bounds
    joint_bounds = py_joint_bounds
    _in_kernel = py_in_kernel
    in_kernel = py_in_kernel
    bounds_loop = py_bounds_loop
    detail_loop = py_detail_loop
    viable_loop = py_viable_loop
    shield_row = py_shield_row
    shield_loop = py_shield_loop
    shield_step = py_shield_step
    bounds_loop_parallel = py_bounds_loop
