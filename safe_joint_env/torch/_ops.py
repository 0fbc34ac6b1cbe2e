"""The kernel's backend-generic per-joint definitions bound to torch's elementwise ops.

The per-joint math is written once (`safe_joint_env._formulas`), with arithmetic
operators and a small namespace ``xp`` of elementwise functions (``where``,
``minimum``, ``maximum``, ``sqrt``, ``abs``, logical ``&``/``|``/``~``). `TORCH` is
that namespace in plain torch ops; Python scalars are accepted on either side.
"""

from __future__ import annotations

import math
from typing import Any

import torch

__all__ = ["TORCH"]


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
        return (not a) if isinstance(a, bool) else ~a


#: Plain torch namespace for the generic definitions.
TORCH = _TorchOps()
