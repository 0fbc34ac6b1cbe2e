"""The acceleration box in torch: any device, batched, float32-certified."""

from __future__ import annotations

import builtins
import itertools
import math
import sys
import types
from typing import Any, NamedTuple

import numpy as np
import torch

from safe_joint_env import _formulas
from safe_joint_env import bounds as _np_bounds
from safe_joint_env.errors import SafeJointError, StateError
from safe_joint_env.limits import JointLimits
from safe_joint_env.torch._ops import TORCH, ErrorOps, Tracked

__all__ = ["AccelerationBounds", "Box", "BoxDetail", "instantiate"]

#: Largest magnitude the kernel's intermediate values may reach in float32 (rejects
#: limits/dt whose float32 evaluation could overflow; float32's max is 3.4e38).
_F32_MAX_MAGNITUDE = 1e30


_BOUND_MODULES = itertools.count()


def instantiate(xp: Any) -> Any:
    """The kernel's generic per-joint definitions bound to the elementwise ops of ``xp``.

    ``xp`` is `TORCH` or an `ErrorOps`; the definitions are
    `safe_joint_env._formulas`' (one source of truth for every backend).

    Like ``_formulas.instantiate``, but the bound functions' globals are those of a real
    (registered) module: ``torch.compile`` resolves a function's globals through its
    module name, which a bare globals dict does not have.
    """
    name = f"{__name__}._bound{next(_BOUND_MODULES)}"
    mod = types.ModuleType(name)
    mod.__dict__.update({k: v for k, v in vars(_formulas).items() if not k.startswith("__")})
    mod.__dict__.update(_formulas.ops_of(xp))
    mod.__dict__["__builtins__"] = builtins
    sys.modules[name] = mod
    out = {}
    for fn in _formulas.GENERIC:
        bound = types.FunctionType(fn.__code__, mod.__dict__, fn.__name__, fn.__defaults__)
        bound.__qualname__ = fn.__qualname__
        bound.__module__ = name
        setattr(mod, fn.__name__, bound)
        out[fn.__name__] = bound
    return types.SimpleNamespace(**out)


def _joint_box(ns: Any, q: Any, dq: Any, p: list[Any], dt: float, inv_dt: float, naive: bool):
    """``(lower, upper, viable)`` of every joint: the kernel's ``joint_bounds`` wiring."""
    if naive:
        lo, hi, _, _ = ns.naive_box(q, dq, p[0], p[1], p[2], p[3], p[4], dt, inv_dt, False)
        up_ok, down_ok = ns.kernel_sides(q, dq, p[0], p[1], p[2], p[5], p[6], p[7], p[8])
        lo, hi, _ = ns.collapse(lo, hi, p[3])
        return lo, hi, up_ok & down_ok
    lo, hi, _, _, viable, _ = ns.viability_box(q, dq, *p, dt, inv_dt, False)
    return lo, hi, viable


class Box(NamedTuple):
    """Box of admissible commanded accelerations, rad/s^2, tensors of the state's shape."""

    lower: torch.Tensor
    upper: torch.Tensor

    def clip(self, acc: torch.Tensor) -> torch.Tensor:
        """Project accelerations (rad/s^2, broadcastable to the box) into the box."""
        return torch.minimum(torch.maximum(acc, self.lower), self.upper)


class BoxDetail(NamedTuple):
    """The box and its flags, tensors of the state's shape.

    Attributes:
        lower: Lower bound, rad/s^2.
        upper: Upper bound, rad/s^2.
        viable: The state is in the robust kernel (Eq. 11), as evaluated in the dtype.
        certified: The box is provably inside the exact box (see
            `AccelerationBounds`); always True without the error analysis.
    """

    lower: torch.Tensor
    upper: torch.Tensor
    viable: torch.Tensor
    certified: torch.Tensor


def _round_up_f32(err64: np.ndarray) -> np.ndarray:
    """float32 values >= the float64 errors ``err64``."""
    e32 = err64.astype(np.float32)
    low = e32.astype(np.float64) < err64
    return np.where(low, np.nextafter(e32, np.float32(np.inf)), e32)


class AccelerationBounds:
    """The shield's acceleration box for batched torch states, on any device.

    Same mathematics as [`safe_joint_env.AccelerationBounds`][safe_joint_env.bounds.AccelerationBounds] (Alg. 3 with Alg. 4
    outside the kernel, or Eq. 2 for ``method="naive"``), evaluated elementwise with
    torch ops from the kernel's backend-generic per-joint definition: no Python loop
    over joints or states, no host-device synchronisation, usable inside
    ``torch.compile(fullgraph=True)`` and CUDA graphs.

    **float64**: the same numbers as the numpy path (to 1e-12 ddq_max).

    **float32 (certified)**: the formulas are evaluated with a running error analysis
    (`safe_joint_env.torch._ops`) that bounds, for every side of the box, the
    distance ``e`` of the float32 value to the exact real value of the same formula
    (state as given, limits and dt as the numpy path has them in float64). Each side
    is then moved inward by its bound, with directed rounding:
    ``lower = up(lower32 + e_lo)``, ``upper = down(upper32 - e_hi)``. Wherever this
    box is non-empty (``certified``), it lies inside the exact box: no command in it
    is unsafe. Where the exact box is narrower than the two error bounds together
    (only within a few float32 ulps of the kernel's edge, where the exact box shrinks
    to a point), the box collapses to the tightened side with the smaller error (the
    exact side when one side is a representable ``+-ddq_max``) and ``certified`` is
    False; it is then within its error bound of the exact box.

    A float64 state given to a float32 object is rounded to float32 and that
    rounding enters the error analysis, so the guarantee holds for the float64 state.
    A float32 state is taken as exact: the rounding of the simulator that produced it
    is the simulator's.

    Non-finite states give NaN boxes (no check, which would synchronise); call
    `check_state` to raise a [`StateError`][safe_joint_env.errors.StateError] naming the joint.

    Args:
        limits: Joint limits of n joints.
        dt: Control period, s.
        w_max: Disturbance bound, rad/s^2, scalar or (n,), at most
            [`safe_joint_env.max_disturbance`][safe_joint_env.bounds.max_disturbance] (viability method).
        method: ``"viability"`` or ``"naive"``.
        bound: ``"paper"`` or ``"multistep"``: which ``max_disturbance`` caps ``w_max``.
        device: Torch device of the parameters (and of the states it accepts).
        dtype: ``torch.float32`` (certified) or ``torch.float64``.
        recovery: The box outside the kernel, as for the numpy path: ``"safe"``
            (default) or ``"paper"`` (Alg. 4 verbatim).
        certify: Tighten the box by the running error analysis (default: True for
            float32, False for float64, whose boxes then equal the numpy path's). False
            for float32 is faster but not safe by construction (a box may exceed the
            exact one by rounding); True for float64 makes float64 safe by
            construction too (the tightening is ~1e-16 relative to the terms' magnitudes).

    Raises:
        TypeError: ``limits`` not a JointLimits, ``dt`` not a number, ``dtype`` not
            float32/float64.
        SafeJointError: bad ``dt``, ``method`` or ``bound``, or float32 overflow risk.
        DisturbanceError: bad ``w_max``.

    Example:
        >>> import torch
        >>> from safe_joint_env import JointLimits
        >>> from safe_joint_env.torch import AccelerationBounds
        >>> lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
        >>> b = AccelerationBounds(lim, dt=0.1, w_max=10 / 3, dtype=torch.float64)
        >>> lo, up = b(torch.tensor([[1.9]], dtype=torch.float64), torch.tensor([[2.0]]).double())
        >>> bool(lo[0, 0] <= up[0, 0] < 0)
        True
    """

    def __init__(
        self,
        limits: JointLimits,
        dt: float,
        w_max: Any = 0.0,
        method: str = "viability",
        *,
        bound: str = "paper",
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        recovery: str = "safe",
        certify: bool | None = None,
    ) -> None:
        # The numpy object validates everything once (same messages as the numpy path);
        # kernel_params builds the same parameter rows (one source for the slacks too).
        ref = _np_bounds.AccelerationBounds(
            limits,
            dt,
            w_max,
            method,
            bound=bound,
            recovery=recovery,  # type: ignore[arg-type]
        )
        if dtype not in (torch.float32, torch.float64):
            raise TypeError(f"Expected dtype to be torch.float32 or torch.float64, got {dtype}")
        self._ref = ref
        self._limits = limits
        self._dt = ref.dt
        self._inv_dt = 1.0 / ref.dt  # as the numpy path computes it
        self._method = method
        self._bound = bound
        self._naive = method == "naive"
        self._dtype = dtype
        self._device = torch.device("cpu") if device is None else torch.device(device)
        self._certify = dtype == torch.float32 if certify is None else bool(certify)
        p64 = self._params64(ref)
        if dtype == torch.float32:
            self._check_f32_range(p64)
        self._p = torch.as_tensor(p64, dtype=dtype, device=self._device)
        self._rows = [self._p[k] for k in range(p64.shape[0])]
        self._ns = instantiate(TORCH)
        if self._certify:
            if dtype == torch.float32:
                p32 = p64.astype(np.float32)
                with np.errstate(invalid="ignore"):
                    err = np.where(np.isinf(p64), 0.0, np.abs(p64 - p32.astype(np.float64)))
                err = _round_up_f32(err)
                d32 = p32[_formulas.P_DDQMAX]
                ddq_in = np.where(
                    d32 > p64[_formulas.P_DDQMAX], np.nextafter(d32, np.float32(0)), d32
                )
            else:  # float64 parameters are the numpy path's, exactly
                err = np.zeros_like(p64)
                ddq_in = p64[_formulas.P_DDQMAX]
            self._e = torch.as_tensor(err, dtype=dtype, device=self._device)
            self._xp = ErrorOps(dtype)
            self._ns_err = instantiate(self._xp)
            self._tracked_rows = [
                Tracked(self._p[k], self._e[k], self._xp) for k in range(p64.shape[0])
            ]
            self._ddq_in = torch.as_tensor(ddq_in, dtype=dtype, device=self._device)
        self._inf = torch.tensor(math.inf, dtype=dtype, device=self._device)

    # ---------------------------------------------------------------- properties
    @property
    def limits(self) -> JointLimits:
        """The joint limits."""
        return self._limits

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self._dt

    @property
    def w_max(self) -> np.ndarray:
        """Disturbance bound per joint, (n,), rad/s^2 (float64, read-only)."""
        return self._ref.w_max

    @property
    def method(self) -> str:
        """``"viability"`` or ``"naive"``."""
        return self._method

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the computation and of the returned boxes."""
        return self._dtype

    @property
    def device(self) -> torch.device:
        """Device of the parameters and of the accepted states."""
        return self._device

    @property
    def certified(self) -> bool:
        """Whether boxes are tightened by the running error analysis."""
        return self._certify

    @property
    def numpy_bounds(self) -> _np_bounds.AccelerationBounds:
        """The numpy/numba counterpart (same limits, dt, w_max, method, bound)."""
        return self._ref

    def __repr__(self) -> str:
        return (
            f"AccelerationBounds(n={self._limits.n}, dt={self._dt}, "
            f"w_max={np.array2string(self._ref.w_max, precision=4)}, method={self._method!r}, "
            f"device={self._device}, dtype={self._dtype}, certify={self._certify})"
        )

    # -------------------------------------------------------------------- checks
    @staticmethod
    def _params64(ref: _np_bounds.AccelerationBounds) -> np.ndarray:
        """The numpy path's kernel parameter rows (``_formulas.P_*``), float64 (P, n)."""
        p64 = _np_bounds.kernel_params(
            ref.limits, ref.dt, ref.w_max, paper_recovery=ref.recovery == "paper"
        )
        return np.array(p64, dtype=np.float64)

    def _check_f32_range(self, p64: np.ndarray) -> None:
        dt = self._dt
        fin = np.where(np.isfinite(p64[:2]), np.abs(p64[:2]), 0.0)
        scale = 2.0 * fin.max() + 1.0
        dqm, ddq = p64[2].max(), p64[3].max()
        mags = [
            2.0 * (scale + dt * dqm) / (dt * dt),
            (dqm * (1.0 + 1e-9)) / dt,
            (dt * (2.0 * dqm + ddq * dt)) ** 2 + 4 * dt * dt * (dqm**2 + 2 * ddq * 2 * scale),
        ]
        if max(mags) > _F32_MAX_MAGNITUDE:
            raise SafeJointError(
                f"Expected limits and dt={dt} whose float32 evaluation cannot overflow "
                f"(intermediate magnitude {max(mags):.3g} > {_F32_MAX_MAGNITUDE:g}): "
                "use dtype=torch.float64"
            )

    def _state(self, x: Any, name: str) -> tuple[torch.Tensor, torch.Tensor | None]:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"Expected {name} to be a torch.Tensor, got {type(x).__name__}")
        n = self._limits.n
        if x.ndim == 0 or x.shape[-1] != n:
            raise StateError(f"Expected {name} to have shape (..., {n}), got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise TypeError(f"Expected {name} to be a floating tensor, got {x.dtype}")
        if x.device != self._device:
            raise ValueError(
                f"Expected {name} on device {self._device} (the bounds' device), got {x.device}"
            )
        if x.dtype == self._dtype:
            return x, None
        v = x.to(self._dtype)
        if self._certify and x.dtype == torch.float64:
            # The state's rounding to float32 is part of the error analysis.
            e = (x - v.to(torch.float64)).abs().to(torch.float32)
            e = e * self._xp.c.grow + self._xp.c.eta
            return v, e
        return v, None

    def _states(self, q: Any, dq: Any) -> tuple[Any, Any, Any, Any]:
        qv, qe = self._state(q, "q")
        dqv, dqe = self._state(dq, "dq")
        if dqv.shape != qv.shape:
            raise StateError(
                f"Expected dq to have the shape of q {tuple(qv.shape)}, got {tuple(dqv.shape)}"
            )
        return qv, qe, dqv, dqe

    def check_state(self, q: torch.Tensor, dq: torch.Tensor) -> None:
        """Raise [`StateError`][safe_joint_env.errors.StateError] for a non-finite entry (synchronises)."""
        qv, _, dqv, _ = self._states(q, dq)
        for name, x in (("q", qv), ("dq", dqv)):
            bad = ~torch.isfinite(x)
            if bool(bad.any()):
                idx = tuple(int(i) for i in torch.nonzero(bad)[0])
                j = idx[-1]
                where = "" if len(idx) == 1 else f" (batch index {idx[:-1]})"
                raise StateError(
                    f"Expected finite {name} for {self._limits.label(j)}{where}, "
                    f"got {name}={float(x[idx])}"
                )

    # --------------------------------------------------------------- evaluation
    def _evaluate(self, q: torch.Tensor, qe: Any, dq: torch.Tensor, dqe: Any) -> BoxDetail:
        if not self._certify:
            lo, hi, viable = _joint_box(
                self._ns, q, dq, self._rows, self._dt, self._inv_dt, self._naive
            )
            return BoxDetail(lo, hi, viable, torch.ones_like(viable))
        lo, hi, viable = self._tracked(q, qe, dq, dqe)
        lo_c, hi_c = self._tighten(lo), self._tighten(hi, down=True)
        cert = lo_c <= hi_c
        # Empty after tightening: the exact box is thinner than the error; keep the side
        # with the smaller error (exact when it is 0), inside the inward-rounded +-ddq_max.
        pick = torch.where(lo.e <= hi.e, lo_c, hi_c)
        if not self._naive:
            # A state that may be in the kernel: Alg. 3's raw sides, tightened (before
            # the kernel formula's collapse and recovery, whose switching would spread
            # the rounding of the kernel test onto both sides).
            lo3, hi3 = self._raw_sides(q, qe, dq, dqe)
            lo3_c, hi3_c = self._tighten(lo3), self._tighten(hi3, down=True)
            cert3 = lo3_c <= hi3_c
            maybe = viable.v | ~viable.sure
            # Non-certified: at the kernel's edge the exact box shrinks to the braking
            # command, the acceleration limit on the side the joint must brake toward;
            # when that raw side is exact (a representable +-ddq_max) and not certainly
            # crossed, it is in the exact box of a viable state.
            lo_ok = (lo3.e == 0.0) & (lo3.v <= hi3.v + hi3.e)
            hi_ok = (hi3.e == 0.0) & (hi3.v >= lo3.v - lo3.e)
            pick3 = torch.where(lo_ok, lo3.v, torch.where(hi_ok, hi3.v, pick))
            use3 = maybe & (cert3 | ~cert)
            pick = torch.where(use3, pick3, pick)
            lo_c = torch.where(use3, lo3_c, lo_c)
            hi_c = torch.where(use3, hi3_c, hi_c)
            cert = torch.where(use3, cert3, cert)
        pick = torch.where(torch.isfinite(pick), pick, 0.5 * (lo.v + hi.v))
        pick = torch.minimum(torch.maximum(pick, -self._ddq_in), self._ddq_in)
        lower = torch.where(cert, lo_c, pick)
        upper = torch.where(cert, hi_c, pick)
        return BoxDetail(lower, upper, viable.v, cert)

    def _tighten(self, side: Tracked, down: bool = False) -> torch.Tensor:
        """``up(v + e)`` (or ``down(v - e)``), rounding directed by nextafter.

        An exact side (error 0, e.g. a representable +-ddq_max) stays as it is.
        """
        if down:
            moved = torch.nextafter(side.v - side.e, -self._inf)
        else:
            moved = torch.nextafter(side.v + side.e, self._inf)
        return torch.where(side.e > 0.0, moved, side.v)

    def _tracked(self, q: torch.Tensor, qe: Any, dq: torch.Tensor, dqe: Any) -> tuple[Any, ...]:
        """The untightened sides as `Tracked` (value, error bound), and viable."""
        xp = self._xp
        tq = xp.exact(q) if qe is None else xp.value(q, qe)
        tdq = xp.exact(dq) if dqe is None else xp.value(dq, dqe)
        return _joint_box(
            self._ns_err, tq, tdq, self._tracked_rows, self._dt, self._inv_dt, self._naive
        )

    def _raw_sides(self, q: Any, qe: Any, dq: Any, dqe: Any) -> tuple[Tracked, Tracked]:
        """Alg. 3's lower and upper sides (``_formulas.lower_side/upper_side``), tracked.

        Under ``torch.compile`` these evaluations are shared with the box's own
        (common subexpressions).
        """
        xp, p = self._xp, self._tracked_rows
        tq = xp.exact(q) if qe is None else xp.value(q, qe)
        tdq = xp.exact(dq) if dqe is None else xp.value(dq, dqe)
        f, ns, dt, inv_dt = _formulas, self._ns_err, self._dt, self._inv_dt
        # The sides' shared stopping deceleration, when the formulas factor it out.
        extra = (
            (ns.stop_decel(tq, tdq, p[f.P_QMIN], p[f.P_QMAX]),) if hasattr(ns, "stop_decel") else ()
        )
        lo3, _ = ns.lower_side(
            tq, tdq, p[f.P_QMIN], p[f.P_DQMAX], p[f.P_DDQMAX], p[f.P_W], p[f.P_BRAKE],
            dt, inv_dt, *extra, False,
        )  # fmt: skip
        hi3, _ = ns.upper_side(
            tq, tdq, p[f.P_QMAX], p[f.P_DQMAX], p[f.P_DDQMAX], p[f.P_W], p[f.P_BRAKE],
            dt, inv_dt, *extra, False,
        )  # fmt: skip
        return lo3, hi3

    def __call__(self, q: torch.Tensor, dq: torch.Tensor) -> Box:
        """Box of commanded accelerations for states of shape (..., n).

        Args:
            q: Joint positions, rad, (..., n), on `device`.
            dq: Joint velocities, rad/s, same shape.

        Returns:
            ``Box(lower, upper)``, tensors of the state's shape in `dtype`, rad/s^2.

        Raises:
            TypeError: not a floating tensor.
            StateError: wrong shape.
            ValueError: wrong device.
        """
        d = self._evaluate(*self._states(q, dq))
        return Box(d.lower, d.upper)

    def detail(self, q: torch.Tensor, dq: torch.Tensor) -> BoxDetail:
        """The box plus the ``viable`` and ``certified`` flags (see `BoxDetail`)."""
        return self._evaluate(*self._states(q, dq))

    def shield(self, q: torch.Tensor, dq: torch.Tensor, acc: torch.Tensor) -> torch.Tensor:
        """Project commanded accelerations into the box (clip), elementwise.

        Args:
            q: Joint positions, rad, (..., n).
            dq: Joint velocities, rad/s, same shape.
            acc: Commanded accelerations, rad/s^2, broadcastable to the state's shape.
                A non-finite entry is replaced by the box's strongest deceleration
                (``lower`` when moving up, ``upper`` when moving down, else the point
                of the box closest to 0).

        Returns:
            The applied accelerations, the state's shape, rad/s^2 (never modifies ``acc``).
        """
        qv, qe, dqv, dqe = self._states(q, dq)
        d = self._evaluate(qv, qe, dqv, dqe)
        if not isinstance(acc, torch.Tensor):
            raise TypeError(f"Expected acc to be a torch.Tensor, got {type(acc).__name__}")
        a = acc.to(self._dtype)
        clipped = torch.minimum(torch.maximum(a, d.lower), d.upper)
        rest = torch.minimum(torch.maximum(torch.zeros_like(d.lower), d.lower), d.upper)
        brake = torch.where(dqv > 0.0, d.lower, torch.where(dqv < 0.0, d.upper, rest))
        return torch.where(torch.isfinite(a), clipped, brake)
