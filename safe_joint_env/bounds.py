"""Robust joint acceleration bounds (Zanolli & Del Prete, IROS 2023).

The public functions validate their input and call the per-joint kernel of
`safe_joint_env._kernel` (numba-compiled when numba is installed), which is
the single implementation of every formula.
"""

from __future__ import annotations

import enum
import math
import warnings
from fractions import Fraction
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import _formulas, _kernel
from safe_joint_env.errors import (
    DisturbanceError,
    PaperRecoveryWarning,
    SafeJointError,
    StateError,
)
from safe_joint_env.limits import JointLimits

__all__ = [
    "AccBounds",
    "AccelerationBounds",
    "BoundsDetail",
    "Constraint",
    "Method",
    "Projector",
    "ShieldResult",
    "ShieldStep",
    "StepArrays",
    "acc_bounds",
    "acc_bounds_detail",
    "is_viable",
    "kernel_params",
    "max_disturbance",
]

Method = Literal["viability", "naive"]
METHODS: tuple[str, ...] = ("viability", "naive")
DisturbanceBound = Literal["paper", "multistep"]
BOUNDS: tuple[str, ...] = ("paper", "multistep")
Recovery = Literal["safe", "paper"]
RECOVERIES: tuple[str, ...] = ("safe", "paper")

#: Tolerance when comparing ``w_max`` with `max_disturbance`, relative to the
#: braking capability ``ddq_max - max_disturbance`` (not to ``ddq_max``: near alpha = 1
#: one ulp of ddq_max is a large part of what is left for braking). 16 units of
#: roundoff: ``ddq_max / 3`` and ``ddq_max * (1 / 3)`` both pass.
_W_RTOL = 2.0**-48
KERNEL_SLACK = _formulas.KERNEL_SLACK
#: The generic formulas bound to numpy (parameter setup; the kernel uses the same).
_NP = _formulas.instantiate(_formulas.ops_of(np))
#: Largest alpha = w_max / ddq_max of ``bound="multistep"``: the braking margin
#: (1 - alpha)^2 ddq_max stays >= 2^12 ulps of ddq_max, and the slack's factor
#: ddq_max / (ddq_max - w_max) <= 2^20 (see docs/core.md, "Numerics").
ALPHA_CAP = 1.0 - 2.0**-20
#: Batches with at least this many joint states use the multi-threaded kernel.
_PARALLEL_MIN = 65_536


class Constraint(enum.IntEnum):
    """Which constraint sets a side of the acceleration box (see `BoundsDetail`)."""

    POSITION = _kernel.POSITION  #: position limit over the whole step, Alg. 1 / Eq. (27)
    VELOCITY = _kernel.VELOCITY  #: velocity limit at the step's end, Eq. (32)
    VIABILITY = _kernel.VIABILITY  #: next state in the robust kernel, Alg. 2 / Eq. (33)
    ACCELERATION = _kernel.ACCELERATION  #: the acceleration limit +-ddq_max
    RECOVERY = _kernel.RECOVERY  #: state outside the kernel: Alg. 4's braking box


class AccBounds(NamedTuple):
    """Box of admissible commanded accelerations, rad/s^2, same shape as the state.

    Always ``lower <= upper`` elementwise (see `BoundsDetail` for conflicts).
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]

    def clip(self, acc: ArrayLike) -> NDArray[np.float64]:
        """Project accelerations (rad/s^2, broadcastable to the box) into the box."""
        return np.minimum(np.maximum(np.asarray(acc, dtype=np.float64), self.lower), self.upper)


class BoundsDetail(NamedTuple):
    """The box and why it is what it is, all arrays of the state's shape.

    Attributes:
        lower: Lower bound, rad/s^2.
        upper: Upper bound, rad/s^2.
        active_lower: `Constraint` code (int8) of the constraint setting ``lower``.
        active_upper: `Constraint` code (int8) of the constraint setting ``upper``.
        viable: The state is in the robust viability kernel (Eq. 11, with the slack
            ``eps_q`` of docs/guarantees.md). For ``method="viability"``, ``~viable``
            means the recovery box was used (``recovery="safe"`` or Alg. 4).
        conflict: For a viable state, the raw lower bound exceeded the raw upper bound
            by more than ``ctol = 2^-46 ddq_max + 2 eps_q / dt^2`` (the acceleration
            that moves the position by the slack within a step) and the box was
            collapsed to their midpoint. Never observed on random extreme limit
            sets with ``w_max <= max_disturbance`` (figures in docs/guarantees.md); smaller crossings at the kernel's edge, where the
            exact box is one point, are collapsed without the flag. With
            ``method="naive"``: any crossing (the method's known failure).
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    active_lower: NDArray[np.int8]
    active_upper: NDArray[np.int8]
    viable: NDArray[np.bool_]
    conflict: NDArray[np.bool_]


def _check_limits(limits: object) -> JointLimits:
    if not isinstance(limits, JointLimits):
        raise TypeError(f"Expected limits to be a JointLimits, got {type(limits).__name__}")
    return limits


def _check_dt(dt: object) -> float:
    if isinstance(dt, np.ndarray) and dt.ndim == 0 and dt.dtype.kind in "fiu":
        dt = dt.item()  # a 0-d real array is a scalar (e.g. a computed control period)
    if isinstance(dt, (bool, np.bool_)) or not isinstance(
        dt, (int, float, np.floating, np.integer)
    ):
        raise TypeError(f"Expected dt to be a float (s), got {type(dt).__name__}")
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0.0):
        raise SafeJointError(f"Expected dt to be finite and > 0 (s), got dt={dt}")
    return dt


def max_disturbance(
    limits: JointLimits, dt: float, *, bound: DisturbanceBound = "paper"
) -> NDArray[np.float64]:
    """Largest disturbance bound for which the guarantees hold, per joint (rad/s^2).

    ``bound="paper"``: ``min(alpha_1, alpha_2, 1/3) * ddq_max``, Eq. (23)-(25) (errata 4:
    the velocity limit in alpha_2's numerator), where

    - ``alpha_1 = (q_r - dt^2 ddq_max) / (q_r + dt^2 ddq_max)``, ``q_r = q_max - q_min``
      (no condition for an infinite position range),
    - ``alpha_2 = (dq_max - dt ddq_max) / (dt ddq_max)``.

    ``bound="multistep"``: ``min(alpha_1, alpha_2, ALPHA_CAP) * ddq_max`` with
    ``ALPHA_CAP = 1 - 2^-20`` (the braking capability ``ddq_max - w`` must stay
    resolvable: docs/core.md, "Numerics"). The paper's 1/3 only comes from assuming that the worst-case recovery
    from ``(q_max, 0)`` turns the velocity positive within 3 steps. Over as many steps
    as it takes: after one step at ``-ddq_max`` with ``w = -w_max``
    (``q_1 = q_max - dt^2 (ddq_max + w)/2``, ``dq_1 = -dt (ddq_max + w)``), the recovery
    commands ``+ddq_max`` under ``w = -w_max`` at every step, so the acceleration stays
    ``ddq_max - w`` across steps and the trajectory is one parabola; its exact
    continuous-time minimum is ``q_1 - dq_1^2 / (2 (ddq_max - w))
    = q_max - dt^2 ddq_max (ddq_max + w) / (ddq_max - w)``: Eq. (20)-(21) again, for
    any number of steps, so alpha_1 and alpha_2 (the first step's velocity, Eq. 14)
    are the only conditions. Validated by dense sampling (README, tests): no empty
    box up to this bound, empty boxes 2 % past it.

    The value is computed exactly (rational arithmetic on the float inputs) and
    rounded down, so it never exceeds the exact bound, not even by an ulp.

    Up to the bound the discrete-time robust kernel equals the continuous-time one,
    so every state of `is_viable` has a non-empty box. A negative value means
    that even the nominal method (``w_max = 0``) has no guarantee: the range or the
    velocity limit is too small for this ``dt``.

    Args:
        limits: Joint limits of n joints.
        dt: Control period, s.
        bound: ``"paper"`` (Eq. 25) or ``"multistep"`` (without the 1/3 assumption).

    Returns:
        Array of shape (n,), rad/s^2.

    Example:
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> max_disturbance(lim, 0.1)  # = ddq_max / 3
        array([3.33333333])
        >>> max_disturbance(lim, 0.1, bound="multistep")  # alpha_1 = 3.9 / 4.1
        array([9.51219512])
    """
    limits = _check_limits(limits)
    dt = _check_dt(dt)
    if bound not in BOUNDS:
        raise SafeJointError(f"Expected bound to be one of {BOUNDS}, got {bound!r}")
    out = np.empty(limits.n)
    h = Fraction(dt)
    for j in range(limits.n):  # exact rational arithmetic on the float inputs
        a = Fraction(float(limits.ddq_max[j]))
        k = h * h * a
        alphas = [(Fraction(float(limits.dq_max[j])) - h * a) / (h * a)]  # alpha_2
        if np.isfinite(limits.q_min[j]) and np.isfinite(limits.q_max[j]):
            q_r = Fraction(float(limits.q_max[j])) - Fraction(float(limits.q_min[j]))
            alphas.append((q_r - k) / (q_r + k))  # alpha_1
        alphas.append(Fraction(1, 3) if bound == "paper" else Fraction(ALPHA_CAP))
        out[j] = _round_down(min(alphas) * a)
    return out


def _round_down(x: Fraction) -> float:
    """The largest float <= x."""
    f = float(x)
    if Fraction(f) > x:
        f = math.nextafter(f, -math.inf)
    return f


def w_max_array(w_max: ArrayLike) -> NDArray[np.float64]:
    """``w_max`` as a float64 array of its own shape, or a TypeError.

    Complex, object, string and bool values are refused, not converted; the range and
    shape against the limits are `_check_w_max`'s.
    """
    try:
        raw = np.asarray(w_max)
        if raw.dtype.kind not in "fiu":
            raise TypeError(f"dtype {raw.dtype}")
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"Expected w_max to be a float or an array of floats, got {w_max!r}"
        ) from exc


def _check_w_max(
    w_max: ArrayLike, limits: JointLimits, dt: float | None, bound: str = "paper"
) -> NDArray[np.float64]:
    w = w_max_array(w_max)
    n = limits.n
    if w.ndim > 1 or (w.ndim == 1 and w.shape[0] != n):
        raise DisturbanceError(f"Expected w_max to be a scalar or of shape ({n},), got {w.shape}")
    w = (np.full(n, w) if w.ndim == 0 else w) + 0.0  # a new (n,) array; + 0.0: -0.0 -> 0.0
    # Tested on a list (an env checks at every reset: small numpy ops cost more here).
    wl = w.tolist()
    if not all(0.0 <= x < math.inf for x in wl):  # NaN fails too
        j = next(j for j, x in enumerate(wl) if not 0.0 <= x < math.inf)
        raise DisturbanceError(
            f"Expected w_max to be finite and >= 0 (rad/s^2) for {limits.label(j)}, "
            f"got w_max={w[j]}"
        )
    if dt is None:
        if not all(x < a for x, a in zip(wl, limits.ddq_max.tolist(), strict=True)):
            j = next(j for j, x in enumerate(wl) if not x < limits.ddq_max[j])
            raise DisturbanceError(
                f"Expected w_max < ddq_max for {limits.label(j)}, "
                f"got w_max={w[j]}, ddq_max={limits.ddq_max[j]}"
            )
        return w
    w_adm = max_disturbance(limits, dt, bound=bound)  # type: ignore[arg-type]
    for j in range(n):
        if w_adm[j] < 0.0:
            a, v = float(limits.ddq_max[j]), float(limits.dq_max[j])
            why = (
                f"dt * ddq_max = {dt * a:.6g} rad/s exceeds dq_max = {v:.6g} rad/s (alpha_2 < 0)"
                if dt * a > v
                else f"dt^2 * ddq_max = {dt * dt * a:.6g} rad exceeds the position range "
                f"{float(limits.q_max[j] - limits.q_min[j]):.6g} rad (alpha_1 < 0)"
            )
            raise DisturbanceError(
                f"w_max={w[j]} rad/s^2 exceeds the admissible maximum "
                f"max_disturbance={w_adm[j]:.6g} rad/s^2 for {limits.label(j)} at dt={dt} s: "
                f"no disturbance bound is admissible because {why}; even the nominal method "
                f"(w_max=0) has no guarantee. Use a smaller dt (or method='naive', which "
                f"has none)"
            )
        if w[j] > w_adm[j] + _W_RTOL * abs(limits.ddq_max[j] - w_adm[j]):
            raise DisturbanceError(
                f"w_max={w[j]} rad/s^2 exceeds the admissible maximum "
                f"max_disturbance={w_adm[j]:.6g} rad/s^2 for {limits.label(j)} at dt={dt} s "
                f"(bound={bound!r}, Eq. 23-25): beyond it the guarantee is void"
            )
    return w


def kernel_params(
    limits: JointLimits, dt: float | None, w: NDArray[np.float64], *, paper_recovery: bool = False
) -> NDArray[np.float64]:
    """The kernel's per-joint parameter array, shape (``_kernel.PARAM_ROWS``, n), read-only.

    Rows (``_formulas.P_*``): the limits, ``w``, then what
    `safe_joint_env._formulas.derived_params` derives from them (braking
    capability, slacks, conflict tolerance; ``dt=None`` leaves out the step terms of
    the slack) and the recovery flag (1.0 for Alg. 4 verbatim).
    """
    p = np.empty((_kernel.PARAM_ROWS, limits.n))
    p[_kernel.P_QMIN] = limits.q_min
    p[_kernel.P_QMAX] = limits.q_max
    p[_kernel.P_DQMAX] = limits.dq_max
    p[_kernel.P_DDQMAX] = limits.ddq_max
    p[_kernel.P_W] = w
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        derived = _NP.derived_params(*p[:5], 0.0 if dt is None else dt)
    for row, val in zip(
        (_kernel.P_BRAKE, _kernel.P_EPSQ, _kernel.P_EPSV2, _kernel.P_EPSV, _kernel.P_CTOL),
        derived,
        strict=True,
    ):
        p[row] = val
    p[_kernel.P_PAPER] = 1.0 if paper_recovery else 0.0
    p.setflags(write=False)
    return p


def _as_float_array(x: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(x)
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"Expected {name} to be real numbers (float or int), got dtype {arr.dtype}")
    return np.asarray(arr, dtype=np.float64)


def _as_state(q: ArrayLike, dq: ArrayLike, n: int) -> tuple[NDArray, NDArray, tuple[int, ...]]:
    q = _as_float_array(q, "q")
    dq = _as_float_array(dq, "dq")
    if q.ndim == 0 or q.shape[-1] != n:
        raise StateError(f"Expected q to have shape (..., {n}), got {q.shape}")
    if dq.shape != q.shape:
        raise StateError(f"Expected dq to have the shape of q {q.shape}, got {dq.shape}")
    shape = q.shape
    q2 = np.ascontiguousarray(q.reshape(-1, n))
    dq2 = np.ascontiguousarray(dq.reshape(-1, n))
    # numba types read-only arrays apart: one compiled version serves both (a copy of a
    # read-only state, e.g. an env's view, costs less than a second compilation)
    return (
        q2 if q2.flags.writeable else q2.copy(),
        dq2 if dq2.flags.writeable else dq2.copy(),
        shape,
    )


def _raise_non_finite(q: NDArray, dq: NDArray, shape: tuple[int, ...], limits: JointLimits) -> None:
    for name, arr in (("q", q), ("dq", dq)):
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            row, j = bad[0]
            idx = tuple(int(i) for i in np.unravel_index(row, shape[:-1]))
            where = "" if len(shape) == 1 else f" (batch index {idx})"
            label = limits.label(int(j))
            raise StateError(f"Expected finite {name} for {label}{where}, got {name}={arr[row, j]}")


def _check_out(arr: object, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    if not isinstance(arr, np.ndarray):
        raise TypeError(f"Expected out {name} to be a numpy array, got {type(arr).__name__}")
    if arr.shape != shape or arr.dtype != np.float64 or not arr.flags.c_contiguous:
        raise ValueError(
            f"Expected out {name} to be a C-contiguous float64 array of shape {shape}, "
            f"got {arr.dtype} {arr.shape}"
        )
    if not arr.flags.writeable:
        raise ValueError(f"Expected out {name} to be writeable, got a read-only array")
    return arr


def _check_out_pair(
    out: object, shape: tuple[int, ...], inputs: tuple[NDArray, ...]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if not isinstance(out, tuple) or len(out) != 2:
        raise TypeError(f"Expected out to be a tuple (lower, upper) of arrays, got {out!r}")
    lo, hi = (_check_out(a, shape, name) for a, name in zip(out, ("lower", "upper"), strict=True))
    if np.may_share_memory(lo, hi):
        raise ValueError("Expected out lower and upper to be distinct, non-overlapping arrays")
    for arr, name in ((lo, "lower"), (hi, "upper")):
        for x, xname in zip(inputs, ("q", "dq"), strict=True):
            if np.may_share_memory(arr, x):
                raise ValueError(f"Expected out {name} not to overlap the input {xname}")
    return lo, hi


class AccelerationBounds:
    """Validated, precomputed acceleration-bound computer for fixed limits, dt and w_max.

    Calling it maps joint states to the box of commanded accelerations that keeps
    every joint inside its position and velocity limits in continuous time, for
    ever, for any disturbance ``w`` with ``|w| <= w_max`` held constant over each
    step (Alg. 3, with Alg. 4 outside the kernel), or Eq. (2) for ``method="naive"``.

    Args:
        limits: Joint limits of n joints.
        dt: Control period, s (finite, > 0).
        w_max: Disturbance bound on the acceleration, rad/s^2, scalar or (n,),
            ``0 <= w_max <= max_disturbance(limits, dt)``. ``0`` gives the nominal
            method of Del Prete (RA-L 2018).
        method: ``"viability"`` (the paper's method) or ``"naive"`` (Eq. 2; a
            positive ``w_max`` tightens its terms by ``w_max``).
        bound: Which `max_disturbance` limits ``w_max``: ``"paper"`` (Eq. 25) or
            ``"multistep"`` (the larger bound without the 1/3 assumption).
        recovery: The box outside the kernel. ``"safe"`` (default, ours,
            docs/core.md): the command that heads back to the kernel fastest without
            breaking a limit that some command in +-ddq_max would keep, velocity first.
            ``"paper"``: Alg. 4 verbatim (``-ddq_max`` when ``dq >= 0`` or past
            ``q_max``, else ``+ddq_max``), for the paper's reproductions. **It can break
            the velocity limit outside the kernel**: full acceleration toward the other
            limit from a legal velocity drives ``|dq|`` past ``dq_max``
            (tests/core/test_recovery.py); constructing it warns
            (`PaperRecoveryWarning`).

    Raises:
        TypeError: ``limits`` is not a JointLimits or ``dt`` is not a number.
        SafeJointError: ``dt`` not finite and > 0, unknown ``method``, ``bound`` or
            ``recovery``.
        DisturbanceError: ``w_max`` negative, malformed or above ``max_disturbance``, or
            ``max_disturbance < 0`` (``dt`` too large for the limits: no guarantee at all).

    Example:
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> bounds = AccelerationBounds(lim, dt=0.1, w_max=10 / 3)
        >>> lo, up = bounds([1.9], [2.0])
        >>> bool(lo[0] <= up[0] < 0)  # near q_max and moving up: must brake
        True
    """

    __slots__ = (
        "_bound",
        "_dt",
        "_kparams",
        "_limits",
        "_method",
        "_naive",
        "_naive_flag",
        "_params",
        "_recovery",
        "_w_max",
    )

    def __init__(
        self,
        limits: JointLimits,
        dt: float,
        w_max: ArrayLike = 0.0,
        method: Method = "viability",
        *,
        bound: DisturbanceBound = "paper",
        recovery: Recovery = "safe",
    ) -> None:
        self._limits = _check_limits(limits)
        self._dt = _check_dt(dt)
        if method not in METHODS:
            raise SafeJointError(f"Expected method to be one of {METHODS}, got {method!r}")
        self._method = method
        self._naive = method == "naive"
        self._naive_flag = _kernel.method_flag(method)
        if bound not in BOUNDS:
            raise SafeJointError(f"Expected bound to be one of {BOUNDS}, got {bound!r}")
        self._bound = bound
        if recovery not in RECOVERIES:
            raise SafeJointError(f"Expected recovery to be one of {RECOVERIES}, got {recovery!r}")
        self._recovery = recovery
        if recovery == "paper":
            warnings.warn(
                "recovery='paper' (Alg. 4 verbatim) can break the velocity limit outside the "
                "robust kernel (it commands full acceleration from a legal velocity); the "
                "default recovery='safe' never breaks a limit some command would keep",
                PaperRecoveryWarning,
                stacklevel=2,
            )
        # Eq. (2) has no guarantee to void: only the viability method is held to max_disturbance.
        self._w_max = _check_w_max(w_max, limits, None if self._naive else self._dt, bound)
        self._w_max.setflags(write=False)
        # The kernel's full parameter array (the wrappers pass it to
        # ``_kernel.shield_loop`` too); ``_params`` is its first five rows (limits, w_max).
        self._kparams = kernel_params(
            limits, self._dt, self._w_max, paper_recovery=recovery == "paper"
        )
        self._params = self._kparams[:5]

    @property
    def limits(self) -> JointLimits:
        """The joint limits."""
        return self._limits

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self._dt

    @property
    def w_max(self) -> NDArray[np.float64]:
        """Disturbance bound per joint, shape (n,), rad/s^2 (read-only)."""
        return self._w_max

    @property
    def method(self) -> str:
        """``"viability"`` or ``"naive"``."""
        return self._method

    @property
    def recovery(self) -> str:
        """``"safe"`` (ours) or ``"paper"`` (Alg. 4): the box outside the kernel."""
        return self._recovery

    @property
    def bound(self) -> str:
        """``"paper"`` or ``"multistep"``: which `max_disturbance` caps ``w_max``."""
        return self._bound

    @property
    def position_slack(self) -> NDArray[np.float64]:
        """The guaranteed position slack ``eps_q`` per joint, rad (docs/guarantees.md).

        Every state the kernel test accepts is exactly inside the kernel of the limits
        widened by ``eps_q`` (the test itself uses ``_formulas.TEST_SHARE`` of it).
        """
        return self._kparams[_kernel.P_EPSQ]

    def __call__(
        self,
        q: ArrayLike,
        dq: ArrayLike,
        out: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> AccBounds:
        """Box of commanded accelerations for states of shape (..., n).

        Args:
            q: Joint positions, rad, shape (..., n).
            dq: Joint velocities, rad/s, same shape as ``q``.
            out: Optional ``(lower, upper)`` float64 C-contiguous, writeable arrays of
                the state's shape to write into (saves allocating large batches). They
                must not overlap each other or ``q``/``dq``. If a ``StateError`` is
                raised (non-finite state) their contents are unspecified; every other
                error is raised before anything is written.

        Returns:
            ``AccBounds(lower, upper)``, each of the state's shape, rad/s^2.

        Raises:
            StateError: wrong shape or non-finite entry (names the joint and value).
            TypeError: ``q``/``dq`` not real (complex, object, str), ``out`` not arrays.
            ValueError: ``out`` arrays of the wrong shape, dtype or layout, read-only,
                or overlapping each other or an input.
        """
        n = self._limits.n
        q2, dq2, shape = _as_state(q, dq, n)
        if out is None:
            lo = np.empty_like(q2)
            hi = np.empty_like(q2)
        else:
            lo, hi = _check_out_pair(out, shape, (q2, dq2))
            lo = lo.reshape(q2.shape)
            hi = hi.reshape(q2.shape)
        loop = _kernel.bounds_loop_parallel if q2.size >= _PARALLEL_MIN else _kernel.bounds_loop
        if loop(q2, dq2, self._kparams, self._dt, self._naive_flag, lo, hi):
            _raise_non_finite(q2, dq2, shape, self._limits)
        if out is not None:
            return AccBounds(out[0], out[1])
        return AccBounds(lo.reshape(shape), hi.reshape(shape))

    def detail(self, q: ArrayLike, dq: ArrayLike) -> BoundsDetail:
        """The box plus the active constraint per side and the kernel flags.

        Same arguments and errors as `__call__`; see `BoundsDetail`.
        """
        n = self._limits.n
        q2, dq2, shape = _as_state(q, dq, n)
        lo = np.empty_like(q2)
        hi = np.empty_like(q2)
        act_lo = np.empty(q2.shape, dtype=np.int8)
        act_hi = np.empty(q2.shape, dtype=np.int8)
        viable = np.empty(q2.shape, dtype=np.bool_)
        conflict = np.empty(q2.shape, dtype=np.bool_)
        if _kernel.detail_loop(
            q2,
            dq2,
            self._kparams,
            self._dt,
            self._naive_flag,
            lo,
            hi,
            act_lo,
            act_hi,
            viable,
            conflict,
        ):
            _raise_non_finite(q2, dq2, shape, self._limits)
        return BoundsDetail(*(a.reshape(shape) for a in (lo, hi, act_lo, act_hi, viable, conflict)))

    def is_viable(self, q: ArrayLike, dq: ArrayLike) -> NDArray[np.bool_]:
        """Membership of the robust kernel for this object's ``w_max`` (see `is_viable`).

        Raises:
            StateError: wrong shape or non-finite entry (as `is_viable`).
            TypeError: ``q``/``dq`` not real.
        """
        n = self._limits.n
        q2, dq2, shape = _as_state(q, dq, n)
        if not (np.isfinite(q2).all() and np.isfinite(dq2).all()):
            _raise_non_finite(q2, dq2, shape, self._limits)
        out = np.empty(q2.shape, dtype=np.bool_)
        _kernel.viable_loop(q2, dq2, self._kparams, out)
        return out.reshape(shape)

    def projector(
        self,
        center: ArrayLike = 0.0,
        half: ArrayLike | None = None,
        *,
        scale: bool = False,
        brake: bool = False,
    ) -> Projector:
        """The shield's per-step computation for an affine action map (see `Projector`)."""
        return Projector(self, center, half, scale=scale, brake=brake)

    def __repr__(self) -> str:
        return (
            f"AccelerationBounds(n={self._limits.n}, dt={self._dt}, "
            f"w_max={np.array2string(self._w_max, precision=4)}, method={self._method!r}, "
            f"recovery={self._recovery!r})"
        )

    def __reduce__(self) -> tuple[object, ...]:
        return (
            _rebuild,
            (self._limits, self._dt, self._w_max, self._method, self._bound, self._recovery),
        )


class ShieldStep(NamedTuple):
    """One state's shield result (`Projector.step`).

    ``action`` is the applied action in the agent's units, shape (n,), a new array.
    ``correction`` is ``||applied / ddq_max - u||`` with ``u`` the proposal over
    ``ddq_max`` clipped to [-1, 1]; ``intervened``: the command changed (or was not
    finite); ``viable``: every joint in the robust kernel; ``recovery``: some joint was
    outside it, so its recovery box was used (never for ``method="naive"``);
    ``invalid``: the action had a non-finite entry (braked with ``brake=True``, else
    the rest of the result is meaningless and the caller raises).
    """

    action: NDArray[np.float64]
    correction: float
    intervened: bool
    viable: bool
    recovery: bool
    invalid: bool


class StepArrays(NamedTuple):
    """The arrays of one `Projector.step` (`Projector.last_all`), copies of shape (n,).

    Accelerations in rad/s^2: ``proposed`` (the agent's), ``applied``, the box ``lower``
    and ``upper``; ``active_lower``/``active_upper``: the `Constraint` codes (int8).
    """

    proposed: NDArray[np.float64]
    applied: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    active_lower: NDArray[np.int8]
    active_upper: NDArray[np.int8]


class ShieldResult(NamedTuple):
    """The shield's result for m states (`Projector.__call__`).

    Arrays (m, n): ``action`` (agent units), ``applied``, ``proposed`` (NaN for a
    non-finite action), ``lower``, ``upper`` (rad/s^2), ``active_lower``,
    ``active_upper`` (int8 `Constraint` codes). Arrays (m,): ``correction``,
    ``intervened``, ``viable``, ``recovery``, ``invalid`` (as in `ShieldStep`).
    ``unbraked``: rows with a non-finite action that were not braked (the caller
    raises when nonzero).
    """

    action: NDArray[np.float64]
    applied: NDArray[np.float64]
    proposed: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    active_lower: NDArray[np.int8]
    active_upper: NDArray[np.int8]
    correction: NDArray[np.float64]
    intervened: NDArray[np.bool_]
    viable: NDArray[np.bool_]
    recovery: NDArray[np.bool_]
    invalid: NDArray[np.bool_]
    unbraked: int


class Projector:
    """The shield's computation: box, action map, projection and inverse map in one call.

    An action ``a`` (agent units) commands ``acc = (a - center) * ddq_max / half``
    (``half`` defaults to ``ddq_max``, ``center`` to 0: actions in rad/s^2). With
    ``scale=False`` the command is clipped into the box [lower, upper] of
    `AccelerationBounds`; with ``scale=True`` the action box ``[-1, 1]`` (after the
    map, ``u = clip(acc / ddq_max, -1, 1)``) is mapped affinely onto [lower, upper],
    ``lower + (u + 1) / 2 (upper - lower)`` (the identity where the box is the whole
    range). A non-finite action gets the box's strongest deceleration with
    ``brake=True`` (``lower`` when moving up, ``upper`` when moving down).

    `step` is one state (n,), the per-env shield's hot path (its buffers are reused
    and `last` reads them); calling the projector takes m states (m, n) at once. Both
    raise the `StateError` of `AccelerationBounds` for a non-finite state.

    Example:
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> p = AccelerationBounds(lim, dt=0.1).projector(half=1.0)  # actions in [-1, 1]
        >>> r = p.step(np.array([1.99]), np.array([2.0]), np.array([1.0]))
        >>> bool(r.intervened), bool(r.action[0] < 0)  # full speed at q_max: brake
        (True, True)
    """

    __slots__ = (
        "_action", "_bounds", "_brake", "_center", "_flag", "_half", "_scale", "_views", "_work",
    )  # fmt: skip

    def __init__(
        self,
        bounds: AccelerationBounds,
        center: ArrayLike = 0.0,
        half: ArrayLike | None = None,
        *,
        scale: bool = False,
        brake: bool = False,
    ) -> None:
        if not isinstance(bounds, AccelerationBounds):
            raise TypeError(
                f"Expected bounds to be an AccelerationBounds, got {type(bounds).__name__}"
            )
        n = bounds.limits.n
        ddq = bounds.limits.ddq_max
        c = np.broadcast_to(_as_float_array(center, "center"), (n,)).copy()
        h = (
            ddq.copy()
            if half is None
            else np.broadcast_to(_as_float_array(half, "half"), (n,)).copy()
        )
        for name, v, ok in (("center", c, np.isfinite(c)), ("half", h, np.isfinite(h) & (h > 0))):
            if not ok.all():
                j = int(np.flatnonzero(~ok)[0])
                want = "finite" if name == "center" else "finite and > 0"
                raise SafeJointError(
                    f"Expected {name} to be {want}, got {float(v[j])!r} for {bounds.limits.label(j)}"
                )
        c.setflags(write=False)
        h.setflags(write=False)
        self._bounds, self._center, self._half = bounds, c, h
        self._scale, self._brake = bool(scale), bool(brake)
        self._flag = _kernel.method_flag(bounds.method)
        self._work = _shield_work(bounds, c, h, self._scale, self._brake)
        self._views = _work_views(self._work, n)
        self._action = self._views[_kernel.OUT_ACTION]

    @property
    def bounds(self) -> AccelerationBounds:
        """The bounds the box comes from."""
        return self._bounds

    @property
    def center(self) -> NDArray[np.float64]:
        """The action that commands zero acceleration, (n,) read-only."""
        return self._center

    @property
    def half(self) -> NDArray[np.float64]:
        """The action offset that commands ``ddq_max``, (n,) read-only."""
        return self._half

    def step(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], action: NDArray[np.float64]
    ) -> ShieldStep:
        """The shield for one state: ``q``, ``dq``, ``action`` C-contiguous (n,).

        float64 arrays (``action`` may be float32: read exactly as float64). Not validated beyond finiteness (the wrappers check shapes once); `last` gives
        the box, proposal and applied acceleration of this call.
        """
        r = _kernel.shield_step(q, dq, action, self._work, self._flag)
        if r[0] and (r[0] > 1 or not r[5] or self._brake):  # a non-finite state
            self._bounds(q, dq)  # raises the StateError naming the joint and value
        # tuple.__new__ skips the NamedTuple's Python-level __new__ (a per-step cost)
        return _new_tuple(ShieldStep, (self._action.copy(), r[1], r[2], r[3], r[4], r[5]))

    def step_widened(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        action: NDArray[np.float64],
        ddq_clip: NDArray[np.float64],
    ) -> ShieldStep:
        """`step` for a state that can realise accelerations up to ``ddq_clip >= ddq_max``.

        The box is the same formulas (Alg. 1-3) with ``ddq_clip`` in place of the
        acceleration limit ``ddq_max``, while the braking capability that the kernel
        and the viability constraint assume stays ``ddq_max - w_max``: every command
        keeps the joint inside its limits over the step and leads to a state of the
        same kernel, from which the ``ddq_max`` box is non-empty again. The box
        contains the ``ddq_max`` box (only sides set by the acceleration limit move),
        up to rounding at the kernel's edge, where that box collapses crossed bounds.
        For a state-dependent limit such as torque limits
        (`TorqueCertificate.ddq_max_at`): ``ddq_max`` is what every state can realise,
        ``ddq_clip`` what this one can. The action map is unchanged; with
        ``scale=True`` the action box maps onto the wider box. ``w_max`` must cover
        disturbances of commands up to ``ddq_clip`` (e.g. an integrator's error that
        grows with the acceleration). The position slack of docs/core.md covers
        rounding of steps with accelerations up to ``ddq_max``.

        Raises:
            ValueError: ``ddq_clip`` not of shape (n,), not finite or below ``ddq_max``
                (names the joint and the value).
        """
        work = self._work
        n = self._center.size
        ddq = self._bounds._kparams[_kernel.P_DDQMAX]
        clip = np.asarray(ddq_clip, dtype=np.float64)
        if clip.shape != (n,):
            raise ValueError(f"Expected ddq_clip to have shape ({n},), got {clip.shape}")
        ok = np.isfinite(clip) & (clip >= ddq)
        if not ok.all():
            j = int(np.flatnonzero(~ok)[0])
            raise ValueError(
                f"Expected ddq_clip finite and >= ddq_max ({float(ddq[j])!r}), got "
                f"{float(clip[j])!r} for {self._bounds.limits.label(j)}"
            )
        rows = work[: _kernel.PARAM_ROWS * n].reshape(_kernel.PARAM_ROWS, n)
        half = work[(_kernel.PARAM_ROWS + 1) * n : (_kernel.PARAM_ROWS + 2) * n]
        rows[_kernel.P_DDQMAX] = clip
        half[:] = self._half * (clip / ddq)  # the same action -> acceleration map
        try:
            return self.step(q, dq, action)
        finally:
            rows[_kernel.P_DDQMAX] = ddq
            half[:] = self._half

    def last_all(self) -> StepArrays:
        """Copies of every array of the last `step` (one copy of the kernel's rows)."""
        o = self._views.copy()
        return StepArrays(
            o[_kernel.OUT_PROPOSED],
            o[_kernel.OUT_APPLIED],
            o[_kernel.OUT_LOWER],
            o[_kernel.OUT_UPPER],
            o[_kernel.OUT_ACTIVE_LOWER].astype(np.int8),
            o[_kernel.OUT_ACTIVE_UPPER].astype(np.int8),
        )

    def last(self, field: str) -> NDArray[np.float64]:
        """A copy of ``field`` (a `ShieldResult` array name) of the last `step`, (n,)."""
        row = _STEP_ROWS.get(field)
        if row is None:
            raise ValueError(f"Expected field to be one of {tuple(_STEP_ROWS)}, got {field!r}")
        v = self._views[row].copy()
        return v.astype(np.int8) if field.startswith("active") else v

    def applied_view(self) -> NDArray[np.float64]:
        """The last `step`'s applied acceleration, (n,): a read-only view.

        The next call overwrites it: for comparing at once, not for keeping.
        """
        v = self._views[_kernel.OUT_APPLIED].view()
        v.setflags(write=False)
        return v

    def __call__(self, q: ArrayLike, dq: ArrayLike, actions: NDArray[np.float64]) -> ShieldResult:
        """The shield for m states: ``actions`` (m, n) float64, ``q``/``dq`` reshaping to it."""
        m, n = actions.shape
        q2 = q if type(q) is np.ndarray and q.dtype is _F64 else np.asarray(q, dtype=np.float64)
        dq2 = (
            dq if type(dq) is np.ndarray and dq.dtype is _F64 else np.asarray(dq, dtype=np.float64)
        )
        if q2.shape != (m, n):
            q2 = q2.reshape(m, n)
        if dq2.shape != (m, n):
            dq2 = dq2.reshape(m, n)
        out = np.empty((_kernel.OUT_ROWS, m, n))
        flags = np.empty((_kernel.FLAG_ROWS, m))
        b = self._bounds
        bad_states, unbraked = _kernel.shield_loop(
            q2, dq2, actions, b._kparams, b.dt, self._flag, self._center, self._half,
            self._scale, self._brake, out, flags,
        )  # fmt: skip
        if bad_states:
            b(q2, dq2)  # raises the StateError naming the joint and value
        # One conversion per dtype (a per-step cost of the vector adapters).
        fb = flags.astype(bool)
        codes = out[_kernel.OUT_ACTIVE_LOWER : _kernel.OUT_ACTIVE_UPPER + 1].astype(np.int8)
        viable = fb[_kernel.FLAG_VIABLE]
        recovery = ~viable if self._flag is None else np.zeros(m, dtype=bool)
        return _new_tuple(
            ShieldResult,
            (
                out[_kernel.OUT_ACTION], out[_kernel.OUT_APPLIED], out[_kernel.OUT_PROPOSED],
                out[_kernel.OUT_LOWER], out[_kernel.OUT_UPPER], codes[0], codes[1],
                flags[_kernel.FLAG_CORRECTION], fb[_kernel.FLAG_INTERVENED], viable, recovery,
                fb[_kernel.FLAG_INVALID], int(unbraked),
            ),
        )  # fmt: skip

    def __reduce__(self) -> tuple[object, ...]:
        return (
            _rebuild_projector,
            (self._bounds, self._center, self._half, self._scale, self._brake),
        )

    def __repr__(self) -> str:
        return f"Projector({self._bounds!r}, scale={self._scale}, brake={self._brake})"


_new_tuple = tuple.__new__
_F64 = np.dtype(np.float64)

#: `Projector.last` fields and their ``_kernel.OUT_*`` rows.
_STEP_ROWS = {
    "applied": _kernel.OUT_APPLIED,
    "proposed": _kernel.OUT_PROPOSED,
    "lower": _kernel.OUT_LOWER,
    "upper": _kernel.OUT_UPPER,
    "active_lower": _kernel.OUT_ACTIVE_LOWER,
    "active_upper": _kernel.OUT_ACTIVE_UPPER,
}


def _shield_work(
    bounds: AccelerationBounds, center: NDArray, half: NDArray, scale: bool, brake: bool
) -> NDArray[np.float64]:
    """The flat buffer of ``_kernel.shield_step`` (layout: ``_kernel.WORK_CFG``)."""
    n = bounds.limits.n
    cfg = _kernel.WORK_CFG * n
    work = np.zeros(cfg + _kernel.WORK_SCALARS + _kernel.OUT_ROWS * n)
    work[: _kernel.PARAM_ROWS * n] = bounds._kparams.reshape(-1)
    work[_kernel.PARAM_ROWS * n : (_kernel.PARAM_ROWS + 1) * n] = center
    work[(_kernel.PARAM_ROWS + 1) * n : cfg] = half
    work[cfg + _kernel.WORK_DT] = bounds.dt
    work[cfg + _kernel.WORK_SCALE] = scale
    work[cfg + _kernel.WORK_BRAKE] = brake
    return work


def _work_views(work: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The ``out`` rows of a `_shield_work` buffer as an (OUT_ROWS, n) view."""
    o = _kernel.WORK_CFG * n + _kernel.WORK_SCALARS
    return work[o : o + _kernel.OUT_ROWS * n].reshape(_kernel.OUT_ROWS, n)


def _rebuild_projector(
    bounds: AccelerationBounds, center: NDArray, half: NDArray, scale: bool, brake: bool
) -> Projector:
    return Projector(bounds, center, half, scale=scale, brake=brake)


def _rebuild(
    limits: JointLimits,
    dt: float,
    w_max: NDArray,
    method: str,
    bound: str,
    recovery: str = "safe",
) -> AccelerationBounds:
    return AccelerationBounds(limits, dt, w_max, method, bound=bound, recovery=recovery)  # type: ignore[arg-type]


def _w_key(w_max: ArrayLike) -> object:
    if isinstance(w_max, (int, float)) and not isinstance(w_max, bool):
        return float(w_max)
    try:
        arr = np.asarray(w_max, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return (arr.shape, arr.tobytes())


_CACHE: dict[tuple[object, ...], AccelerationBounds] = {}
_CACHE_MAX = 64


def _get(
    limits: JointLimits,
    dt: float,
    w_max: ArrayLike,
    method: str,
    bound: str = "paper",
    recovery: str = "safe",
) -> AccelerationBounds:
    """An `AccelerationBounds` for these arguments, reused across calls."""
    key_w = _w_key(w_max)

    def build() -> AccelerationBounds:
        return AccelerationBounds(limits, dt, w_max, method, bound=bound, recovery=recovery)  # type: ignore[arg-type]

    if not isinstance(dt, (float, int, np.floating)) or isinstance(dt, bool):
        return build()  # raises the TypeError
    try:
        key = (limits, float(dt), key_w, method, bound, recovery)
        hit = _CACHE.get(key)
    except TypeError:  # unhashable or non-numeric: let the constructor raise
        return build()
    if hit is not None and key_w is not None:
        return hit
    obj = build()
    if key_w is not None:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = obj
    return obj


def acc_bounds(
    q: ArrayLike,
    dq: ArrayLike,
    limits: JointLimits,
    dt: float,
    w_max: ArrayLike = 0.0,
    method: Method = "viability",
    *,
    bound: DisturbanceBound = "paper",
    recovery: Recovery = "safe",
) -> AccBounds:
    """Box of commanded joint accelerations that keeps the joints safe (Alg. 3-4).

    Functional form of `AccelerationBounds` (which it builds once per
    distinct ``(limits, dt, w_max, method)`` and reuses).

    Args:
        q: Joint positions, rad, shape (..., n).
        dq: Joint velocities, rad/s, same shape.
        limits: Joint limits of n joints.
        dt: Control period, s.
        w_max: Disturbance bound, rad/s^2, scalar or (n,), at most
            `max_disturbance`. ``0`` is the nominal method.
        method: ``"viability"`` (Alg. 3 + Alg. 4) or ``"naive"`` (Eq. 2).
        bound: ``"paper"`` or ``"multistep"``: which `max_disturbance` caps ``w_max``.
        recovery: ``"safe"`` (default) or ``"paper"`` (Alg. 4 verbatim) outside the
            kernel; see `AccelerationBounds`.

    Returns:
        ``AccBounds(lower, upper)`` of the state's shape, rad/s^2.

    Raises:
        StateError: bad state shape or non-finite state.
        DisturbanceError: bad ``w_max`` or ``w_max > max_disturbance(limits, dt)``.
        SafeJointError: bad ``dt`` or ``method``.

    Example:
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> lower, upper = acc_bounds([0.0], [0.0], lim, dt=0.1)
        >>> lower, upper
        (array([-10.]), array([10.]))
    """
    return _get(limits, dt, w_max, method, bound, recovery)(q, dq)


def acc_bounds_detail(
    q: ArrayLike,
    dq: ArrayLike,
    limits: JointLimits,
    dt: float,
    w_max: ArrayLike = 0.0,
    method: Method = "viability",
    *,
    bound: DisturbanceBound = "paper",
    recovery: Recovery = "safe",
) -> BoundsDetail:
    """Like `acc_bounds`, plus the active constraint of each side and the flags.

    Example:
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> d = acc_bounds_detail([0.0], [4.9], lim, dt=0.1)
        >>> Constraint(int(d.active_upper[0])).name
        'VELOCITY'
    """
    return _get(limits, dt, w_max, method, bound, recovery).detail(q, dq)


def is_viable(
    q: ArrayLike,
    dq: ArrayLike,
    limits: JointLimits,
    w_max: ArrayLike = 0.0,
    *,
    dt: float | None = None,
) -> NDArray[np.bool_]:
    """Membership of the robust viability kernel, Eq. (9)-(11).

    A state is viable when it is feasible (``q_min <= q <= q_max``,
    ``|dq| <= dq_max``) and can still stop before a position limit when braking
    with ``ddq_max - w_max`` (the worst case under disturbance):
    ``-sqrt(2 (ddq_max - w_max) (q - q_min)) <= dq <= sqrt(2 (ddq_max - w_max) (q_max - q))``.

    Args:
        q: Joint positions, rad, shape (..., n).
        dq: Joint velocities, rad/s, same shape.
        limits: Joint limits of n joints.
        w_max: Disturbance bound, rad/s^2, scalar or (n,), ``0 <= w_max < ddq_max``.
        dt: Optional control period, s: with it the test uses exactly the slack of
            ``AccelerationBounds(limits, dt, w_max).is_viable`` (whose step terms
            depend on dt); without it only the limits' magnitudes set the slack.

    The test accepts states up to a rounding-level slack outside the exact kernel:
    the kernel of the limits widened by ``eps_q`` (docs/guarantees.md).

    Returns:
        Boolean array of the state's shape.

    Example:
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> is_viable([[1.9], [1.9]], [[1.0], [2.0]], lim)
        array([[ True],
               [False]])
    """
    limits = _check_limits(limits)
    w = _check_w_max(w_max, limits, None)
    q2, dq2, shape = _as_state(q, dq, limits.n)
    if not (np.isfinite(q2).all() and np.isfinite(dq2).all()):
        _raise_non_finite(q2, dq2, shape, limits)
    params = _viable_params(limits, None if dt is None else _check_dt(dt), w)
    out = np.empty(q2.shape, dtype=np.bool_)
    _kernel.viable_loop(q2, dq2, params, out)
    return out.reshape(shape)


_PARAMS_CACHE: dict[tuple[object, ...], NDArray[np.float64]] = {}


def _viable_params(
    limits: JointLimits, dt: float | None, w: NDArray[np.float64]
) -> NDArray[np.float64]:
    """`kernel_params` for validated arguments, reused across `is_viable` calls.

    (Deriving them costs more than testing a state; an env tests its initial state at
    every reset.) The cached array is only read by the kernel.
    """
    key = (limits, dt, _w_key(w))
    hit = _PARAMS_CACHE.get(key)
    if hit is None:
        hit = kernel_params(limits, dt, w)
        if len(_PARAMS_CACHE) >= _CACHE_MAX:
            _PARAMS_CACHE.clear()
        _PARAMS_CACHE[key] = hit
    return hit
