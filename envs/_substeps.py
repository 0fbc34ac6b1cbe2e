"""Torque mode's physics substeps in one compiled loop (numba calling MuJoCo's C API).

Each 2 ms substep runs ``mj_step1`` (position and velocity stages), computes the joint
forces ``M(q) a + bias - passive`` (or, with a perturbed controller model,
``mj_inverse`` of that model), then ``mj_step2``, and updates the step's extremes
(position range, peak speed, largest realised-minus-commanded acceleration). From Python
that costs about 2 us of interpreter time per substep on top of the physics; compiled,
about nothing. The C functions come from the ``libmujoco`` shared library that the
``mujoco`` package ships, called through ctypes from numba; pointers are passed as
64-bit integers. Where any piece is missing (no numba, no library, not a 64-bit
platform, no ``_address`` on the model) `AVAILABLE` is False and the env uses its
plain Python loop, which computes the same thing.

The C signatures used here (``void f(const mjModel*, mjData*)`` and ``mj_mulM``'s) are
those of MuJoCo's major version 3 (`SUPPORTED_MAJOR`, the range the package
metadata allows: ``mujoco>=3.2,<4``). Any other major version, or a version string that
cannot be read, disables the compiled loop (`REASON` says why) instead of calling
a C ABI that may have changed, which could corrupt memory.
"""

from __future__ import annotations

import ctypes
import glob
import os
from typing import Any

import mujoco

__all__ = [
    "AVAILABLE",
    "REASON",
    "SUPPORTED_MAJOR",
    "exact_substeps",
    "inverse_substeps",
    "version_supported",
]

#: MuJoCo major version whose C ABI the compiled loop calls.
SUPPORTED_MAJOR = 3

AVAILABLE = False
#: Why the compiled loop is unavailable ("" when it is available).
REASON = "not loaded"
exact_substeps: Any = None
inverse_substeps: Any = None


def version_supported(version: str) -> bool:
    """Whether ``version`` (e.g. ``mujoco.__version__``) has the supported major version.

    >>> version_supported("3.2.7"), version_supported("4.0.0"), version_supported("dev")
    (True, False, False)
    """
    head = str(version).split(".", 1)[0]
    return head.isdigit() and int(head) == SUPPORTED_MAJOR


def _load() -> None:
    global AVAILABLE, REASON, exact_substeps, inverse_substeps
    version = getattr(mujoco, "__version__", "unknown")
    if not version_supported(version):
        REASON = (
            f"mujoco {version} is not major version {SUPPORTED_MAJOR}: its C ABI is not "
            "known to match (Python loop used)"
        )
        return
    if ctypes.sizeof(ctypes.c_void_p) != 8:
        REASON = "not a 64-bit platform"
        return
    try:
        import numba
    except ImportError:
        REASON = "numba is not installed"
        return
    libs = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    libs += sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco*.dylib")))
    if not libs:
        REASON = "libmujoco not found next to the mujoco package"
        return
    try:
        lib = ctypes.CDLL(libs[0])
    except OSError as exc:
        REASON = f"libmujoco could not be loaded: {exc}"
        return
    u64 = ctypes.c_uint64
    fns = {}
    for name, nargs in (
        ("mj_step1", 2),
        ("mj_step2", 2),
        ("mj_mulM", 4),
        ("mj_inverse", 2),
        ("mj_step", 2),
    ):
        fn = getattr(lib, name, None)
        if fn is None:
            REASON = f"libmujoco has no {name}"
            return
        fn.argtypes = [u64] * nargs
        fn.restype = None
        fns[name] = fn
    step1, step2, mul_m, inverse, step = (
        fns[k] for k in ("mj_step1", "mj_step2", "mj_mulM", "mj_inverse", "mj_step")
    )

    # The ctypes function pointers are baked into the machine code: no on-disk cache.
    @numba.njit(cache=False)
    def _track(qpos, qvel, qa, da, acc, inv_h, lo, hi, vmax, err, vprev):  # pragma: no cover
        for j in range(qa.shape[0]):
            q = qpos[qa[j]]
            v = qvel[da[j]]
            lo[j] = min(q, lo[j])
            hi[j] = max(q, hi[j])
            vmax[j] = max(abs(v), vmax[j])
            err[j] = max(abs((v - vprev[j]) * inv_h - acc[da[j]]), err[j])
            vprev[j] = v

    @numba.njit(cache=False)
    def _clamp(applied, lim, demand):  # pragma: no cover
        # The actuators' torque limits: the force applied is the demand clipped to
        # +-lim; the largest |demand| per dof is kept (above lim: saturated).
        for i in range(applied.shape[0]):
            x = applied[i]
            demand[i] = max(abs(x), demand[i])
            applied[i] = min(max(x, -lim[i]), lim[i])

    @numba.njit(cache=False)
    def _exact(m_ptr, d_ptr, n_sub, tau, acc, bias, passive, applied, qpos, qvel, qa, da, inv_h,
               lo, hi, vmax, err, vprev, lim, demand):  # pragma: no cover  # fmt: skip
        for _ in range(n_sub):
            step1(m_ptr, d_ptr)
            mul_m(m_ptr, d_ptr, tau.ctypes.data, acc.ctypes.data)
            for i in range(tau.shape[0]):
                applied[i] = tau[i] + bias[i] - passive[i]
            _clamp(applied, lim, demand)
            step2(m_ptr, d_ptr)
            _track(qpos, qvel, qa, da, acc, inv_h, lo, hi, vmax, err, vprev)

    @numba.njit(cache=False)
    def _inverse(m_ptr, d_ptr, cm_ptr, cd_ptr, n_sub, acc, applied, qpos, qvel, c_qpos, c_qvel, c_qacc, c_frc,
                 qa, da, inv_h, lo, hi, vmax, err, vprev, lim, demand):  # pragma: no cover  # fmt: skip
        for _ in range(n_sub):
            for i in range(qpos.shape[0]):
                c_qpos[i] = qpos[i]
            for i in range(qvel.shape[0]):
                c_qvel[i] = qvel[i]
                c_qacc[i] = acc[i]
            inverse(cm_ptr, cd_ptr)
            for i in range(qvel.shape[0]):
                applied[i] = c_frc[i]
            _clamp(applied, lim, demand)
            step(m_ptr, d_ptr)
            _track(qpos, qvel, qa, da, acc, inv_h, lo, hi, vmax, err, vprev)

    exact_substeps = _exact
    inverse_substeps = _inverse
    AVAILABLE = True
    REASON = ""


try:  # pragma: no cover - depends on the platform
    _load()
except Exception as exc:
    AVAILABLE = False
    REASON = f"loading failed: {exc!r}"
