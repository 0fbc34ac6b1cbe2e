"""Backends that bind the kernel's backend-generic per-joint definitions to torch.

The per-joint math is written once, with arithmetic operators and a small namespace
``xp`` of elementwise functions (``where``, ``minimum``, ``maximum``, ``sqrt``,
``abs``, logical ``&``/``|``/``~``). This module provides two such namespaces:

- `TORCH`: plain torch ops (the float64 path, and float32 without certification).
- `ErrorOps`: a *running error analysis* (Wilkinson) of the same code. Each
  value is a `Tracked` pair ``(v, e)``: the float32 (or float64) value ``v``
  and a rigorous bound ``e >= |v - x|`` on its distance to the exact real value ``x``
  of the same expression (exact inputs, exact arithmetic). Every operation adds its
  own rounding error (``|fl(a op b) - a op b| <= u |fl(a op b)|``, Higham, "Accuracy
  and Stability of Numerical Algorithms", 2nd ed., Eq. 2.5) to the propagated error
  of its operands; comparisons carry whether their outcome is certain, and a
  ``where`` on an uncertain condition accounts for the other branch. The bounds are
  thus derived from the formula's structure (number of operations, magnitudes of the
  terms, conditioning of ``sqrt`` and division), not guessed.

The error bounds themselves are computed in floating point: all their terms are
non-negative (no cancellation), so multiplying by ``1 + 16 u`` (16 units of roundoff)
after each operation covers the roundings of the bound's own evaluation; an absolute
``eta`` per operation (2^-60 in float32) covers underflow and flush-to-zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["TORCH", "ErrorOps", "Tracked", "TrackedBool"]


def _t(x: Any, like: torch.Tensor) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)


class _TorchOps:
    """Plain elementwise torch ops; Python scalars are accepted on either side."""

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        if isinstance(cond, bool):
            return a if cond else b
        if not isinstance(a, torch.Tensor) and not isinstance(b, torch.Tensor):
            a = torch.as_tensor(a, device=cond.device)
        return torch.where(cond, a, b)

    @staticmethod
    def minimum(a: Any, b: Any) -> Any:
        if not isinstance(a, torch.Tensor):
            if not isinstance(b, torch.Tensor):
                return min(a, b)
            a, b = b, a
        if not isinstance(b, torch.Tensor):
            return torch.clamp(a, max=b)
        return torch.minimum(a, b)

    @staticmethod
    def maximum(a: Any, b: Any) -> Any:
        if not isinstance(a, torch.Tensor):
            if not isinstance(b, torch.Tensor):
                return max(a, b)
            a, b = b, a
        if not isinstance(b, torch.Tensor):
            return torch.clamp(a, min=b)
        return torch.maximum(a, b)

    @staticmethod
    def sqrt(a: Any) -> Any:
        return torch.sqrt(a) if isinstance(a, torch.Tensor) else math.sqrt(a)

    @staticmethod
    def abs(a: Any) -> Any:
        return torch.abs(a) if isinstance(a, torch.Tensor) else abs(a)

    @staticmethod
    def logical_and(a: Any, b: Any) -> Any:
        return a & b

    @staticmethod
    def logical_or(a: Any, b: Any) -> Any:
        return a | b

    @staticmethod
    def logical_not(a: Any) -> Any:
        if isinstance(a, TrackedBool):
            return a.invert()
        return (not a) if isinstance(a, bool) else ~a


#: Plain torch namespace for the generic definitions.
TORCH = _TorchOps()


@dataclass(frozen=True)
class _Consts:
    u: float  # unit roundoff of + - * (round to nearest)
    u_ds: float  # relative error allowed for / and sqrt (4 u: covers x * (1/y) rewrites)
    grow: float  # 1 + 16 u: covers the roundings of each error-bound evaluation
    eta: float  # absolute floor: underflow / flush-to-zero of any one result
    big: float  # finite stand-in for an unbounded error


def _consts(dtype: torch.dtype) -> _Consts:
    fi = torch.finfo(dtype)
    u = fi.eps / 2.0
    # eta covers underflow and flush-to-zero (any result below fi.tiny). It is chosen
    # far above fi.tiny (2^-60 in float32, 8.7e-19 in the values' units) so that the
    # product of two error bounds stays a normal number: subnormal arithmetic is 100x
    # slower on CPUs, and the floor is negligible next to u |value| for the kernel's terms.
    eta = 2.0**-60 if dtype == torch.float32 else 2.0**-500
    return _Consts(u=u, u_ds=4.0 * u, grow=1.0 + 16.0 * u, eta=eta, big=math.inf)


class TrackedBool:
    """A comparison's outcome ``v`` and whether it is certain for the exact values."""

    __slots__ = ("sure", "v")

    def __init__(self, v: torch.Tensor, sure: torch.Tensor) -> None:
        self.v = v
        self.sure = sure

    def __and__(self, other: Any) -> TrackedBool:
        o = _as_tbool(other, self.v)
        v = self.v & o.v
        # Certain when both are, or when either is certainly False.
        sure = (self.sure & o.sure) | (self.sure & ~self.v) | (o.sure & ~o.v)
        return TrackedBool(v, sure)

    __rand__ = __and__

    def __or__(self, other: Any) -> TrackedBool:
        o = _as_tbool(other, self.v)
        v = self.v | o.v
        sure = (self.sure & o.sure) | (self.sure & self.v) | (o.sure & o.v)
        return TrackedBool(v, sure)

    __ror__ = __or__

    def invert(self) -> TrackedBool:
        """Logical not (certainty unchanged)."""
        return TrackedBool(~self.v, self.sure)

    __invert__ = invert

    def __bool__(self) -> bool:
        raise TypeError(
            "A tracked comparison has no Python truth value: the per-joint definitions "
            "must be branch-free (use xp.where and &, |, ~ instead of if/and/or/not)"
        )


def _as_tbool(x: Any, like: torch.Tensor) -> TrackedBool:
    if isinstance(x, TrackedBool):
        return x
    if isinstance(x, bool):
        v = torch.full_like(like, x, dtype=torch.bool)
    else:
        v = x
    return TrackedBool(v, torch.ones_like(v, dtype=torch.bool))


class Tracked:
    """A value ``v`` and a rigorous bound ``e`` on its error w.r.t. the exact real value.

    Infinite values (unlimited joints) are exact: their error is 0. Finite values
    that overflow are outside the analysis (construction rejects limits for which the
    kernel's magnitudes could overflow).
    """

    __slots__ = ("e", "ops", "v")

    def __init__(self, v: torch.Tensor, e: Any, ops: ErrorOps) -> None:
        self.v = v
        self.e = e
        self.ops = ops

    # --------------------------------------------------------------- arithmetic
    def __add__(self, other: Any) -> Tracked:
        ov, oe = self.ops.operand(other)
        return self.ops.finish(self.v + ov, self.e + oe, self.ops.c.u)

    __radd__ = __add__

    def __sub__(self, other: Any) -> Tracked:
        ov, oe = self.ops.operand(other)
        return self.ops.finish(self.v - ov, self.e + oe, self.ops.c.u)

    def __rsub__(self, other: Any) -> Tracked:
        ov, oe = self.ops.operand(other)
        return self.ops.finish(ov - self.v, self.e + oe, self.ops.c.u)

    def __mul__(self, other: Any) -> Tracked:
        ov, oe = self.ops.operand(other)
        z = self.v * ov
        if isinstance(oe, float) and oe == 0.0:
            prop = _abs(ov) * self.e
        else:
            prop = torch.abs(self.v) * oe + _abs(ov) * self.e + self.e * oe
        return self.ops.finish(z, prop, self.ops.c.u)

    __rmul__ = __mul__

    def __truediv__(self, other: Any) -> Tracked:
        ov, oe = self.ops.operand(other)
        return self.ops.divide(self.v, self.e, ov, oe)

    def __rtruediv__(self, other: Any) -> Tracked:
        ov, oe = self.ops.operand(other)
        return self.ops.divide(ov, oe, self.v, self.e)

    def __neg__(self) -> Tracked:
        return Tracked(-self.v, self.e, self.ops)

    def __pos__(self) -> Tracked:
        return self

    def __abs__(self) -> Tracked:
        return Tracked(torch.abs(self.v), self.e, self.ops)

    # -------------------------------------------------------------- comparisons
    def _cmp(self, other: Any, op: str) -> TrackedBool:
        ov, oe = self.ops.operand(other)
        v = getattr(self.v, op)(ov)
        return TrackedBool(v, self.ops.certain(self.v, self.e, ov, oe))

    def __lt__(self, other: Any) -> TrackedBool:
        return self._cmp(other, "__lt__")

    def __le__(self, other: Any) -> TrackedBool:
        return self._cmp(other, "__le__")

    def __gt__(self, other: Any) -> TrackedBool:
        return self._cmp(other, "__gt__")

    def __ge__(self, other: Any) -> TrackedBool:
        return self._cmp(other, "__ge__")

    def __eq__(self, other: Any) -> TrackedBool:  # type: ignore[override]
        return self._cmp(other, "__eq__")

    def __ne__(self, other: Any) -> TrackedBool:  # type: ignore[override]
        return self._cmp(other, "__ne__")

    __hash__ = None  # type: ignore[assignment]

    def __bool__(self) -> bool:
        raise TypeError("A tracked value has no Python truth value (branch-free code only)")


def _abs(x: Any) -> Any:
    return torch.abs(x) if isinstance(x, torch.Tensor) else abs(x)


class ErrorOps:
    """The ``xp`` namespace of the running error analysis, for one floating dtype.

    Args:
        dtype: ``torch.float32`` (the certified path) or ``torch.float64`` (used by the
            tests as a rigorous float64 reference).
    """

    def __init__(self, dtype: torch.dtype) -> None:
        self.dtype = dtype
        self.c = _consts(dtype)
        self._np = np.float32 if dtype == torch.float32 else np.float64

    # ------------------------------------------------------------------ lifting
    def exact(self, v: torch.Tensor) -> Tracked:
        """A value taken as exact (e.g. the state as given)."""
        return Tracked(v, torch.zeros_like(v), self)

    def value(self, v: torch.Tensor, e: torch.Tensor) -> Tracked:
        """A value with a known error bound (e.g. a limit rounded to float32)."""
        return Tracked(v, e, self)

    def operand(self, x: Any) -> tuple[Any, Any]:
        """``(value, error)`` of an operand; a Python float is exact in float64 semantics.

        A float not representable in the dtype is rounded (by the op, to nearest) and
        carries that rounding as its error (computed here, in float64, rounded up).
        """
        if isinstance(x, Tracked):
            return x.v, x.e
        if isinstance(x, torch.Tensor):
            return x, 0.0
        xf = float(x)
        r = float(self._np(xf))
        if r == xf or not math.isfinite(xf):
            return xf, 0.0
        return r, abs(xf - r) * (1.0 + 1e-6)

    def finish(self, z: torch.Tensor, prop: Any, u: float) -> Tracked:
        """Result ``z`` with propagated error ``prop`` plus its own rounding ``u |z|``."""
        c = self.c
        e = (prop + u * torch.abs(z)) * c.grow + c.eta
        e = torch.where(torch.isinf(z), 0.0, e)  # exact infinities (unlimited joints)
        e = torch.where(torch.isnan(e), c.big, e)
        return Tracked(z, e, self)

    def divide(self, xv: Any, xe: Any, yv: Any, ye: Any) -> Tracked:
        """``x / y``: ``|x/y - x^/y^| <= (e_x + |x^/y^| e_y) / (|y^| - e_y)``."""
        c = self.c
        z = xv / yv
        if not isinstance(z, torch.Tensor):
            z = torch.as_tensor(z, dtype=self.dtype)
        if isinstance(ye, float) and ye == 0.0:
            prop = xe / _abs(yv)
        else:
            den = (_abs(yv) - ye) * (1.0 - 4.0 * c.u)
            num = xe + torch.abs(z) * (1.0 + c.u_ds) * ye
            ok = den > 0.0
            prop = torch.where(ok, num / torch.where(ok, den, 1.0), c.big)
        return self.finish(z, prop, c.u_ds)

    def certain(self, xv: Any, xe: Any, yv: Any, ye: Any) -> torch.Tensor:
        """Whether the order of ``x`` and ``y`` is the same for the exact values.

        True when the computed gap exceeds the combined error (the gap's and the
        tolerance's own roundings covered), or when both are exact.
        """
        tol = xe + ye
        gap = _abs(xv - yv)
        sure = gap > tol * self.c.grow * (1.0 + 2.0 * self.c.u)
        if isinstance(tol, float):
            return sure | (tol == 0.0) if isinstance(sure, torch.Tensor) else torch.tensor(sure)
        return sure | (tol == 0.0)

    # --------------------------------------------------------------- functions
    def where(self, cond: Any, a: Any, b: Any) -> Any:
        if isinstance(cond, bool):
            return a if cond else b
        if not isinstance(a, Tracked) and not isinstance(b, Tracked):
            # Integer codes and flags: the plain value (uncertainty is not tracked).
            return TORCH.where(cond.v if isinstance(cond, TrackedBool) else cond, a, b)
        like = a.v if isinstance(a, Tracked) else b.v
        av, ae = (_t(x, like) for x in self.operand(a))
        bv, be = (_t(x, like) for x in self.operand(b))
        cv = cond.v if isinstance(cond, TrackedBool) else cond
        v = torch.where(cv, av, bv)
        e_sel = torch.where(cv, ae, be)
        if not isinstance(cond, TrackedBool):
            return Tracked(v, e_sel, self)
        # Uncertain: the exact value may be the other branch's, |x^ - y| <= |x^ - y^| + e_y.
        gap = torch.abs(av - bv)
        gap = torch.where(torch.isnan(gap), self.c.big, gap)
        e_unsure = (gap + torch.maximum(ae, be)) * self.c.grow
        e = torch.where(cond.sure, e_sel, e_unsure)
        return Tracked(v, e, self)

    def _minmax(self, a: Any, b: Any, fn: Any) -> Any:
        if not isinstance(a, Tracked) and not isinstance(b, Tracked):
            return (TORCH.minimum if fn is torch.minimum else TORCH.maximum)(a, b)
        if not isinstance(a, Tracked):
            a, b = b, a
        bv, be = self.operand(b)
        bt = _t(bv, a.v)
        v = fn(a.v, bt)
        # |min(x, y) - min(x^, y^)| <= max(e_x, e_y); the selected operand's error
        # suffices when the order is certain.
        sure = self.certain(a.v, a.e, bv, be)
        be_t = _t(be, a.v)
        e_sel = torch.where(v == a.v, a.e, be_t)
        e = torch.where(sure, e_sel, torch.maximum(a.e, be_t))
        return Tracked(v, e, self)

    def minimum(self, a: Any, b: Any) -> Any:
        return self._minmax(a, b, torch.minimum)

    def maximum(self, a: Any, b: Any) -> Any:
        return self._minmax(a, b, torch.maximum)

    def sqrt(self, a: Any) -> Any:
        """``sqrt`` of a value whose exact counterpart is >= 0 (the definitions clamp first).

        ``|sqrt(x) - sqrt(x^)| <= min(sqrt(e), e / sqrt(x^))`` for ``x, x^ >= 0``.
        """
        if not isinstance(a, Tracked):
            return TORCH.sqrt(a)
        c = self.c
        z = torch.sqrt(a.v)
        e = _t(a.e, z)
        by_root = torch.sqrt(e) * (1.0 + c.u_ds)
        pos = z > 0.0
        by_slope = torch.where(pos, e / torch.where(pos, z, 1.0), c.big) * (1.0 + c.u_ds)
        return self.finish(z, torch.minimum(by_root, by_slope), c.u_ds)

    def abs(self, a: Any) -> Any:
        return abs(a) if isinstance(a, Tracked) else TORCH.abs(a)

    # The boolean ops are the plain backend's (they already handle TrackedBool).
    logical_and = staticmethod(_TorchOps.logical_and)
    logical_or = staticmethod(_TorchOps.logical_or)
    logical_not = staticmethod(_TorchOps.logical_not)
