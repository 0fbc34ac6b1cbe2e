"""The acceleration box in torch: any device, batched, float32 sound by construction."""

from __future__ import annotations

import builtins
import functools
import itertools
import sys
import types
import warnings
from typing import Any, NamedTuple

import numpy as np
import torch

from safe_joint_env import _formulas
from safe_joint_env import bounds as _np_bounds
from safe_joint_env.errors import Float32LimitWarning, SafeJointError, StateError
from safe_joint_env.limits import JointLimits
from safe_joint_env.torch import _screen
from safe_joint_env.torch._ops import TORCH

__all__ = ["AccelerationBounds", "Box", "BoxDetail", "instantiate"]

#: Largest magnitude the kernel's intermediate values may reach in float32 (rejects
#: limits/dt whose float32 evaluation could overflow; float32's max is 3.4e38).
_F32_MAX_MAGNITUDE = 1e30


_BOUND_MODULES = itertools.count()


def instantiate(xp: Any) -> Any:
    """The kernel's generic per-joint definitions bound to the elementwise ops of ``xp``.

    ``xp`` is `TORCH` (or another namespace of the same functions); the definitions are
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


@functools.cache
def _torch_formulas() -> Any:
    """The definitions bound to `TORCH`, once per process (every object shares them)."""
    return instantiate(TORCH)


def _joint_box(ns: Any, q: Any, dq: Any, p: list[Any], dt: float, inv_dt: float, naive: bool):
    """``(lower, upper, viable)`` of every joint: the kernel's ``joint_bounds`` wiring."""
    if naive:
        lo, hi, _, _ = ns.naive_box(q, dq, p[0], p[1], p[2], p[3], p[4], dt, inv_dt, False)
        up_ok, down_ok = ns.kernel_sides(q, dq, p[0], p[1], p[2], p[5], p[6], p[7], p[8])
        lo, hi, _ = ns.collapse(lo, hi, p[3])
        return lo, hi, up_ok & down_ok
    lo, hi, _, _, viable, _ = ns.viability_box(q, dq, *p, dt, inv_dt, False)
    return lo, hi, viable


class _Cols64(NamedTuple):
    """The float64 evaluation's parameters: kernel rows, float32 ``+-ddq_max``, limit scale.

    Columns ``(n, 1)`` against joint-major states ``(n, batch)``, or ``(k,)`` gathered
    per state (the screen's leftover states, flattened).
    """

    rows: list[torch.Tensor]
    a_out: torch.Tensor
    q_scale: torch.Tensor

    def at(self, joint: torch.Tensor) -> _Cols64:
        """The parameters of flattened states of the given joints ``(k,)``."""
        return _Cols64(
            [r[:, 0][joint] for r in self.rows], self.a_out[:, 0][joint], self.q_scale[:, 0][joint]
        )

    def tiled(self, width: int) -> _Cols64:
        """Rows ``(width,)`` against row-major states ``(rows, width)`` (`_screen.row`)."""
        row = _screen.row
        return _Cols64(
            [row(r, width) for r in self.rows], *(row(x, width) for x in (self.a_out, self.q_scale))
        )


#: Share of a batch's blocks of joint states the float32 screen may leave to the
#: float64 evaluation within its fixed-size gather; more take the whole batch in float64.
FALLBACK_SHARE = 1.0 / 128.0
#: Joint states per block of that gather: None is one row of the screen's row-major
#: layout (``lcm(n, 8)`` or ``n`` joint states). Blocks of 32 joint states, which cut
#: across the rows, made the compiled call 1.6-2.5x slower than rows (the "blocks of
#: 32" row of benchmarks/bench_torch.py).
BLOCK: int | None = None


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
        viable: The state is in the robust kernel (Eq. 11), as evaluated (float64 on
            the sound path, the dtype with ``certify=False``).
        certified: Every command of the box is exactly safe (see `AccelerationBounds`);
            False where it is the braking end at the kernel's edge or the recovery
            command; always True with ``certify=False``.
    """

    lower: torch.Tensor
    upper: torch.Tensor
    viable: torch.Tensor
    certified: torch.Tensor


def _to_f32(x: torch.Tensor, up: bool) -> torch.Tensor:
    """float64 ``x`` rounded to float32 upward (``up``) or downward: never past ``x``.

    The neighbour is taken on the float32 bit pattern (integer +-1; from +-0 the
    smallest subnormal), which compiles into the fused kernel where ``nextafter`` does not.
    """
    f = x.to(torch.float32)
    back = f.to(torch.float64)
    bits = f.view(torch.int32)
    if up:
        step = torch.where(f > 0.0, bits + 1, torch.where(f < 0.0, bits - 1, 1))
        return torch.where(back < x, step.view(torch.float32), f)
    step = torch.where(f > 0.0, bits - 1, torch.where(f < 0.0, bits + 1, _NEG_TINY_BITS))
    return torch.where(back > x, step.view(torch.float32), f)


#: The int32 bit pattern of the float32 -2^-149 (the smallest negative subnormal).
_NEG_TINY_BITS = -(2**31) + 1


def _f32_below(x: np.ndarray) -> np.ndarray:
    """The largest float32 values <= the float64 values ``x`` (as float64)."""
    f = x.astype(np.float32)
    f = np.where(f.astype(np.float64) > x, np.nextafter(f, np.float32(-np.inf)), f)
    return f.astype(np.float64)


#: Unit roundoff of float32.
_U32 = 2.0**-24
#: Eight units of float64 roundoff: the rounding of a few float64 operations.
_U64_8 = 8.0 * 2.0**-53


def _limit_scale(lim: JointLimits) -> np.ndarray:
    """The larger finite ``|q_min|``, ``|q_max|`` per joint (0 where both are infinite)."""
    return np.maximum(
        np.where(np.isfinite(lim.q_min), np.abs(lim.q_min), 0.0),
        np.where(np.isfinite(lim.q_max), np.abs(lim.q_max), 0.0),
    )


def _sim_margins(
    ref: _np_bounds.AccelerationBounds, bound: str
) -> tuple[JointLimits, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Limits tightened to cover a float32 simulator's rounding of one step.

    The simulator covered: the exact zero-order hold ``q1 = q + dt dq + dt^2 g / 2``,
    ``dq1 = dq + dt g`` evaluated in float32 (``g`` = command + disturbance, the command
    through the action map's float32 round trip). One step's end state is then within
    ``rho_q = 3u (Q + dt V + dt^2 G / 2) + dt^2 d_g / 2`` and ``rho_v = 2u (V + dt G) + dt
    d_g`` of the exact one (``u = 2^-24``, ``Q`` the largest finite ``|q_min|, |q_max|``
    plus ``dt V``, ``V = dq_max``, ``G = ddq_max + w_max``, ``d_g = 4u G`` the command's
    and the disturbance's rounding). The position limits move inward by ``4 rho_q`` and
    ``dq_max`` by ``4 rho_v``. The disturbance bound is capped at the tightened limits'
    ``max_disturbance`` (lower than the given limits' where ``dt (ddq_max + w_max) =
    dq_max``, alpha_2 at its cap: a velocity margin there costs disturbance one to one).

    Returns:
        ``(tightened limits, w_max for them, (position margin, velocity margin))``.
    """
    lim, dt, w = ref.limits, ref.dt, ref.w_max
    fin = _limit_scale(lim)
    v, g = lim.dq_max, lim.ddq_max + w
    d_g = 4.0 * _U32 * g
    rho_q = 3.0 * _U32 * (fin + 2.0 * dt * v + 0.5 * dt * dt * g) + 0.5 * dt * dt * d_g
    rho_v = 2.0 * _U32 * (v + dt * g) + dt * d_g
    e_q, e_v = 4.0 * rho_q, 4.0 * rho_v
    if ((lim.q_max - lim.q_min) <= 4.0 * e_q).any() or (lim.dq_max <= 4.0 * e_v).any():
        raise SafeJointError(
            "Expected limits wide enough for a float32 simulator's rounding "
            f"(position margin {e_q.max():.3g} rad, velocity margin {e_v.max():.3g} rad/s): "
            "use sim_dtype=torch.float64 or None"
        )
    tight = JointLimits(
        lim.q_min + e_q, lim.q_max - e_q, lim.dq_max - e_v, lim.ddq_max, names=lim.names
    )
    cap = _np_bounds.max_disturbance(tight, dt, bound=bound)  # type: ignore[arg-type]
    w_eff = np.minimum(w, np.maximum(cap, 0.0))
    if (w_eff < w).any():
        j = int(np.flatnonzero(w_eff < w)[0])
        warnings.warn(
            f"w_max={float(w[j])!r} of {lim.label(j)} exceeds what a float32 simulator's "
            f"rounding leaves admissible: the shield covers disturbances up to "
            f"{float(w_eff[j])!r} (bounds.w_max); see sim_dtype",
            Float32LimitWarning,
            stacklevel=3,
        )
    return tight, w_eff, (e_q, e_v)


class AccelerationBounds:
    """The shield's acceleration box for batched torch states, on any device.

    Same mathematics as [`safe_joint_env.AccelerationBounds`][safe_joint_env.bounds.AccelerationBounds] (Alg. 3 with Alg. 4
    outside the kernel, or Eq. 2 for ``method="naive"``), evaluated elementwise with
    torch ops from the kernel's backend-generic per-joint definition: no Python loop
    over joints or states, no host-device synchronisation, usable inside
    ``torch.compile(fullgraph=True)`` and CUDA graphs.

    **float64**: the same numbers as the numpy path (to 1e-12 ddq_max).

    **float32 (sound, the default)**: the box is computed in float64 from the state as
    given (a float32 state converts exactly; a float64 state is not rounded) and then
    rounded inward to float32: ``lower = up32(lower64 + m)``, ``upper = down32(upper64 -
    m)``, inside ``+-ddq32`` (the largest float32 not above ``ddq_max``), with ``m`` the
    float64 kernel's own crossing tolerance plus the rounding of the step terms
    (``ctol + 2^-45 (|q| / dt^2 + |dq| / dt)``). Where that box is non-empty
    (``certified``), every command in it is exactly safe (docs/guarantees.md). At the
    kernel's edge the exact box shrinks to a point at its braking end ``+-ddq_max``;
    there (``certified`` False, still viable) the box is that end, ``+-ddq32``.
    Outside the kernel the box is the float32 neighbour of the float64 recovery command
    that breaks no limit the float64 command keeps.

    One case cannot be exact in float32: ``ddq_max`` that float32 does not represent
    (e.g. 0.9) at the very edge, where the exact box is narrower than one float32 step
    and holds no float32 value. The braking end ``ddq32`` then brakes weaker by
    ``ddq_max - ddq32`` (at most ``2^-24 ddq_max``), which a braking arc turns into at
    most `command_slack` of position; a float32 object warns (`Float32LimitWarning`)
    when a ``ddq_max`` is not a float32 value. Limits that are float32 values (e.g.
    ``ddq_max = 10``, or ``np.float32(0.9)``) have no such case.

    ``certify=False`` evaluates the formulas in float32 directly: faster, but not safe
    by construction (a box may exceed the exact one by rounding).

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
        sim_dtype: The precision the simulator integrates the state in. ``torch.float32``
            covers its rounding of one step: the position limits move inward by
            `sim_margin` (about ``2^-20`` of the largest limit; the velocity limit
            likewise), so that a float32 zero-order-hold simulator's recorded states
            never leave the limits (the default of `TorchJointLimitShield` for a float32
            env). None (default) or float64: commands applied exactly.
        certify: Sound evaluation (default True for float32, False for float64, whose
            boxes then equal the numpy path's). True for float64 moves the numpy box
            inward by the same margin (no rounding); False for float32 is the plain
            float32 evaluation.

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
        sim_dtype: torch.dtype | None = None,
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
        if sim_dtype not in (None, torch.float32, torch.float64):
            raise TypeError(
                f"Expected sim_dtype to be None, torch.float32 or torch.float64, got {sim_dtype}"
            )
        self._sim_dtype = sim_dtype
        self._sim_margin = (np.zeros(limits.n), np.zeros(limits.n))
        if sim_dtype == torch.float32:
            tight, w_eff, self._sim_margin = _sim_margins(ref, bound)
            ref = _np_bounds.AccelerationBounds(
                tight,
                ref.dt,
                w_eff,
                method,
                bound=bound,
                recovery=recovery,  # type: ignore[arg-type]
            )
        self._ref = ref
        self._limits = limits
        self._n = int(limits.n)  # a plain int: compiled graphs must not read the numpy limits
        self._dt = ref.dt
        self._inv_dt = 1.0 / ref.dt  # as the numpy path computes it
        self._method = method
        self._bound = bound
        self._naive = method == "naive"
        self._dtype = dtype
        self._device = torch.device("cpu") if device is None else torch.device(device)
        self._certify = dtype == torch.float32 if certify is None else bool(certify)
        p64 = self._params64(ref)
        if dtype == torch.float32 and not self._certify:
            self._check_f32_range(p64)  # the plain float32 graph (the sound one is float64)
        self._p = torch.as_tensor(p64, dtype=dtype, device=self._device)
        # Per-joint parameters as columns (n, 1): the evaluation runs on states laid out
        # joint-major, (n, batch), so that the fused kernel's inner loop runs over the
        # batch with full vectors (over the n = 7 joints of a row it masks 1 lane in 8).
        self._rows = [self._p[k][:, None] for k in range(p64.shape[0])]
        self._ns = _torch_formulas()
        f = _formulas
        ddq = p64[f.P_DDQMAX]
        # The largest command the box may return: ddq_max itself, or in float32 the
        # largest float32 not above it (== ddq_max when float32 represents it).
        a_out = _f32_below(ddq) if dtype == torch.float32 else ddq
        self._command_slack = self._slack_of(ref, a_out)
        if dtype == torch.float32 and self._certify and (a_out < ddq).any():
            j = int(np.flatnonzero(a_out < ddq)[0])
            warnings.warn(
                f"ddq_max={float(ddq[j])!r} of {limits.label(j)} is not a float32 value: at the "
                f"kernel's edge the float32 braking command {float(a_out[j])!r} may leave "
                f"the limits by up to command_slack={self._command_slack[j]:.3g} rad "
                "(pass float32 limits, e.g. np.float32(0.9), to remove this case)",
                Float32LimitWarning,
                stacklevel=2,
            )
        self._screen: _screen.ScreenParams | None = None
        self._fallback_share = FALLBACK_SHARE
        # Tests and benchmarks: 1 keeps every screened state's own box.
        self._block: int | None = BLOCK
        self._screen_always = False  # tests: the screen in eager mode too
        if self._certify:
            dev, f64 = self._device, torch.float64
            # The inward margin of the float64 box: ctol (crossings of the raw sides
            # and the kernel's slack, Guarantee 4 of docs/guarantees.md) plus the
            # rounding of the step terms of states far from the origin.
            self._k_q, self._k_dq = f.state_margin_coefficients(self._dt)
            self._cols = _Cols64(
                [torch.as_tensor(r, dtype=f64, device=dev)[:, None] for r in p64],
                torch.as_tensor(a_out, dtype=f64, device=dev)[:, None],
                torch.as_tensor(_limit_scale(ref.limits), dtype=f64, device=dev)[:, None],
            )
            if dtype == torch.float32 and not self._naive:
                self._screen = _screen.screen_params(p64, self._dt, self._inv_dt, a_out, dev)
            if self._screen is not None:
                # The screen's layouts: rows of lcm(n, 8) joint states, or of n (batch
                # sizes that do not fill the wider rows).
                self._wide = int(self._n * 8 // np.gcd(self._n, 8))
                self._layouts = {
                    w: (_screen.tiled(self._screen, w), self._cols.tiled(w))
                    for w in {self._wide, self._n}
                }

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
        """Whether boxes come from the sound evaluation (float64, rounded inward)."""
        return self._certify

    @property
    def sim_margin(self) -> tuple[np.ndarray, np.ndarray]:
        """``(position, velocity)`` margins (rad, rad/s, (n,)) the limits were tightened by.

        Zero unless ``sim_dtype=torch.float32`` (see `AccelerationBounds`).
        """
        return self._sim_margin

    @property
    def command_slack(self) -> np.ndarray:
        """Largest position excess (rad, (n,)) float32 commands can add, 0 where none.

        Nonzero only for a float32 object whose ``ddq_max`` float32 does not represent:
        braking from ``dq_max`` with ``ddq32 - w_max`` instead of ``ddq_max - w_max``
        stops ``dq_max^2 d / (2 (b - d) b)`` later (``b = ddq_max - w_max``, ``d =
        ddq_max - ddq32``), doubled to cover the discrete steps. Read-only.
        """
        return self._command_slack

    @staticmethod
    def _slack_of(ref: _np_bounds.AccelerationBounds, a_out: np.ndarray) -> np.ndarray:
        lim = ref.limits
        d = lim.ddq_max - a_out
        b = lim.ddq_max - ref.w_max
        with np.errstate(divide="ignore", invalid="ignore"):
            slack = np.where(d > 0.0, lim.dq_max**2 * d / ((b - d) * b), 0.0)
        slack = np.asarray(slack, dtype=np.float64)
        slack.flags.writeable = False
        return slack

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

    def _state(self, x: Any, name: str) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"Expected {name} to be a torch.Tensor, got {type(x).__name__}")
        n = self._n
        if x.ndim == 0 or x.shape[-1] != n:
            raise StateError(f"Expected {name} to have shape (..., {n}), got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise TypeError(f"Expected {name} to be a floating tensor, got {x.dtype}")
        if x.device != self._device:
            raise ValueError(
                f"Expected {name} on device {self._device} (the bounds' device), got {x.device}"
            )
        return x

    def _states(self, q: Any, dq: Any) -> tuple[torch.Tensor, torch.Tensor]:
        qv, dqv = self._state(q, "q"), self._state(dq, "dq")
        if dqv.shape != qv.shape:
            raise StateError(
                f"Expected dq to have the shape of q {tuple(qv.shape)}, got {tuple(dqv.shape)}"
            )
        return qv, dqv

    def check_state(self, q: torch.Tensor, dq: torch.Tensor) -> None:
        """Raise [`StateError`][safe_joint_env.errors.StateError] for a non-finite entry (synchronises)."""
        qv, dqv = self._states(q, dq)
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
    def _evaluate(self, q: torch.Tensor, dq: torch.Tensor, flags: bool = True) -> BoxDetail:
        """The box of states (..., n): evaluated joint-major, (n, batch), then laid back.

        ``flags=False`` leaves ``viable`` and ``certified`` out (None): the compiled
        screen then carries two outputs instead of four.
        """
        shape, n = q.shape, self._n
        if self._uses_screen(q):
            rows = q.numel() // n
            wide = self._wide
            width = wide if rows % (wide // n) == 0 else n
            d = self._screened(q.reshape(-1, width), dq.reshape(-1, width), width, flags)
            return BoxDetail(*(None if x is None else x.reshape(shape) for x in d))
        d = self._evaluate_cols(
            q.reshape(-1, n).t().contiguous(), dq.reshape(-1, n).t().contiguous(), flags
        )
        return BoxDetail(*(None if x is None else x.t().reshape(shape) for x in d))

    def _evaluate_cols(self, q: torch.Tensor, dq: torch.Tensor, flags: bool = True) -> BoxDetail:
        """`_evaluate` on joint-major states (n, batch) against the (n, 1) parameter columns."""
        if not self._certify:
            qv, dqv = q.to(self._dtype), dq.to(self._dtype)
            lo, hi, viable = _joint_box(
                self._ns, qv, dqv, self._rows, self._dt, self._inv_dt, self._naive
            )
            return BoxDetail(lo, hi, viable, torch.ones_like(viable))
        return self._evaluate64(q, dq, self._cols)

    def _screen_every_state(self) -> None:
        """Tests and benchmarks: the screen eagerly too, every state it leaves by itself.

        Blocks of one: each state the screen certifies keeps its own box (in a block with
        a state it leaves, it would get the float64 box).
        """
        self._screen_always, self._fallback_share, self._block = True, 1.0, 1

    def _uses_screen(self, q: torch.Tensor) -> bool:
        """Compiled float32 states of a sound float32 object take the screen."""
        use = self._screen_always or torch.compiler.is_compiling()
        return self._screen is not None and q.dtype == torch.float32 and use

    def _screened(self, q: torch.Tensor, dq: torch.Tensor, width: int, flags: bool) -> BoxDetail:
        """The float32 screen, and the float64 evaluation of the states it leaves.

        The states it leaves are gathered by blocks of consecutive joint states (`BLOCK`:
        by default one row of the layout, ``width`` joint states)
        (``torch.nonzero_static`` over the blocks: no data-dependent shapes, and a
        short index), at most `FALLBACK_SHARE` of the blocks; when more blocks hold a
        left state, the whole batch is evaluated in float64 (``torch.cond`` when
        compiling). Used in compiled graphs: eagerly, its many small operations cost
        more than the float64 ones.
        """
        screen, cols = self._layouts[width]
        low, high, ok = _screen.screened_box(q, dq, screen)
        rows, n = q.shape[0], self._n
        total = rows * width
        block = width if self._block is None else self._block
        blocks = -(-total // block)
        cap = min(blocks, max(1, int(np.ceil(blocks * self._fallback_share))))
        left = torch.nn.functional.pad(~ok.reshape(-1), (0, blocks * block - total))
        left = left.reshape(blocks, block).any(dim=1)
        first = torch.nonzero_static(left, size=cap, fill_value=0).reshape(-1, 1) * block
        idx = (first + torch.arange(block, device=q.device)).reshape(-1).clamp(max=total - 1)
        count = left.sum()

        k = 4 if flags else 2

        def whole(q, dq, low, high, ok, idx):
            d = self._evaluate64(q.reshape(rows, width), dq.reshape(rows, width), cols)
            return tuple(x.reshape(-1) for x in d[:k])

        def gathered(q, dq, low, high, ok, idx):
            # Blocks overlap (the fill, the clamped tail): their states get equal values.
            d = self._evaluate64(q[idx], dq[idx], self._cols.at(idx % n))
            pairs = ((low, d.lower), (high, d.upper), (ok, d.viable), (ok, d.certified))
            return tuple(fast.scatter(0, idx, slow) for fast, slow in pairs[:k])

        # Flat operands: torch.cond's compiled branches assume their inputs' strides.
        args = (*(x.reshape(-1) for x in (q, dq, low, high, ok)), idx)
        if torch.compiler.is_compiling():
            res = torch.cond(count > cap, whole, gathered, args)
        else:
            res = whole(*args) if int(count) > cap else gathered(*args)
        out = [x.reshape(rows, width) for x in res]
        return BoxDetail(*out) if flags else BoxDetail(out[0], out[1], None, None)  # type: ignore[arg-type]

    def _evaluate64(self, q: torch.Tensor, dq: torch.Tensor, c: _Cols64) -> BoxDetail:
        """The certified box by float64 arithmetic on the state as given, rounded inward."""
        f = _formulas
        f32 = self._dtype == torch.float32
        # float64 arithmetic on the state as given (a float32 state converts exactly).
        q64, dq64 = q.to(torch.float64), dq.to(torch.float64)
        lo, hi, viable = _joint_box(
            self._ns, q64, dq64, c.rows, self._dt, self._inv_dt, self._naive
        )
        m = c.rows[f.P_CTOL] + self._k_q * q64.abs() + self._k_dq * dq64.abs()
        a, a_out = c.rows[f.P_DDQMAX], c.a_out
        up = (lambda x: _to_f32(x, True).to(torch.float64)) if f32 else (lambda x: x)
        down = (lambda x: _to_f32(x, False).to(torch.float64)) if f32 else (lambda x: x)
        low = torch.maximum(up(lo + m), -a_out)
        high = torch.minimum(down(hi - m), a_out)
        cert = viable & (low <= high)
        # Viable but thinner than the margin (the kernel's edge): the exact box shrinks
        # to its braking end, the acceleration limit on the side it touches.
        at_lo, at_hi = lo <= m - a, hi >= a - m
        brake = torch.where(
            at_lo & ~at_hi,
            -a_out,
            torch.where(at_hi & ~at_lo, a_out, torch.where(dq64 > 0.0, -a_out, a_out)),
        )
        point = torch.where(
            viable, brake, self._recovery(q64, dq64, lo, up, down, c) if f32 else lo
        )
        nan = torch.isnan(lo) | torch.isnan(hi)
        lower = torch.where(nan, lo, torch.where(cert, low, point)).to(self._dtype)
        upper = torch.where(nan, hi, torch.where(cert, high, point)).to(self._dtype)
        return BoxDetail(lower, upper, viable, cert)

    def _recovery(self, q: Any, dq: Any, r: Any, up: Any, down: Any, c: _Cols64) -> torch.Tensor:
        """The float32 neighbour of the float64 recovery command ``r`` that keeps its limits.

        Of the float32 values just below and just above ``r`` (inside the float32
        ``+-ddq_max``), the one that breaks no position or velocity limit over the step
        (under the worst disturbance) that ``r`` keeps; the nearer one when both do; the
        one that breaks the kept limits by less when neither does.
        """
        a_out = c.a_out
        c_dn = torch.maximum(torch.minimum(down(r), a_out), -a_out)
        c_up = torch.minimum(torch.maximum(up(r), -a_out), a_out)
        # The excesses are float64 values: ``tau`` bounds their rounding, so a limit
        # counts as kept by r unless surely broken, and by a candidate only if surely kept.
        p, dt = c.rows, self._dt
        g = p[_formulas.P_DDQMAX] + p[_formulas.P_W]
        tau_q = _U64_8 * (q.abs() + dt * dq.abs() + dt * dt * g + c.q_scale)
        tau_v = _U64_8 * (dq.abs() + dt * g + p[_formulas.P_DQMAX])
        # Every limit is monotone in the command: the candidate above r can only break
        # the limits that push up (above q_max, above dq_max) more than r, the one below
        # only those that push down. r's kept limits need both sides; each candidate one.
        r_up, r_dn = self._excess_up(q, dq, r, p), self._excess_down(q, dq, r, p)
        kept_up = [e <= t for e, t in zip(r_up, (tau_q, tau_v), strict=True)]
        kept_dn = [e <= t for e, t in zip(r_dn, (tau_q, tau_v), strict=True)]
        scores = []
        for ex, kept in (
            (self._excess_down(q, dq, c_dn, p), kept_dn),
            (self._excess_up(q, dq, c_up, p), kept_up),
        ):
            bad = torch.zeros_like(q, dtype=torch.bool)
            score = torch.zeros_like(q)
            for e, t, ok, unit in zip(ex, (tau_q, tau_v), kept, (1.0, dt), strict=True):
                broken = ok & (e > -t)
                bad = bad | broken
                score = score + torch.where(broken, (e + t) * unit, 0.0)
            scores.append((bad, score))
        (bad_dn, s_dn), (bad_up, s_up) = scores
        nearer_up = (c_up - r) < (r - c_dn)
        take_up = torch.where(bad_dn & bad_up, s_up < s_dn, ~bad_up & (bad_dn | nearer_up))
        return torch.where(take_up, c_up, c_dn)

    def _excess_up(
        self, q: Any, dq: Any, a: Any, p: list[Any]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(above q_max, above dq_max)`` of one step at command ``a`` under ``+w_max``.

        Position over the continuous step (rad), velocity at its end (rad/s); float64,
        <= 0: kept. Both grow with ``a``.
        """
        q_top, v1 = self._extreme(q, dq, a + p[_formulas.P_W], upper=True)
        return q_top - p[_formulas.P_QMAX], v1 - p[_formulas.P_DQMAX]

    def _excess_down(
        self, q: Any, dq: Any, a: Any, p: list[Any]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(below q_min, below -dq_max)`` of one step at ``a`` under ``-w_max``; fall with ``a``."""
        q_bot, v1 = self._extreme(q, dq, a - p[_formulas.P_W], upper=False)
        return p[_formulas.P_QMIN] - q_bot, -p[_formulas.P_DQMAX] - v1

    def _extreme(self, q: Any, dq: Any, g: Any, upper: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Highest (``upper``) or lowest position over a step at acceleration ``g``, end velocity."""
        dt = self._dt
        q1 = q + dt * dq + (0.5 * dt * dt) * g
        v1 = dq + dt * g
        # The velocity crosses 0 inside the step: the parabola's vertex is on it.
        inner = (dq * v1 < 0.0) & (g != 0.0)
        vertex = torch.where(inner, q - dq * dq / (2.0 * torch.where(inner, g, 1.0)), q)
        if upper:
            return torch.maximum(torch.maximum(q, q1), vertex), v1
        return torch.minimum(torch.minimum(q, q1), vertex), v1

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
        d = self._evaluate(*self._states(q, dq), flags=False)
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
        return self.project(q, dq, acc)[0]

    def project(
        self, q: torch.Tensor, dq: torch.Tensor, acc: torch.Tensor
    ) -> tuple[torch.Tensor, BoxDetail]:
        """`shield` and `detail` from one evaluation of the box: ``(applied, detail)``."""
        qv, dqv = self._states(q, dq)
        d = self._evaluate(qv, dqv)
        if not isinstance(acc, torch.Tensor):
            raise TypeError(f"Expected acc to be a torch.Tensor, got {type(acc).__name__}")
        a = acc.to(self._dtype)
        clipped = torch.minimum(torch.maximum(a, d.lower), d.upper)
        rest = torch.minimum(torch.maximum(torch.zeros_like(d.lower), d.lower), d.upper)
        brake = torch.where(dqv > 0.0, d.lower, torch.where(dqv < 0.0, d.upper, rest))
        return torch.where(torch.isfinite(a), clipped, brake), d
