"""The paper's simulations (Sec. IV), in joint space, for tests, the demo and figures.

Both tests hold the commanded acceleration and the disturbance constant over each
control step (Eq. 4) and measure violations in continuous time with
[`safe_joint_env.kinematics.zoh_step`][safe_joint_env.kinematics.zoh_step].
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from safe_joint_env.bounds import AccelerationBounds, Recovery
from safe_joint_env.kinematics import zoh_step
from safe_joint_env.limits import JointLimits

__all__ = [
    "BAXTER_DT",
    "BAXTER_LIMITS",
    "SINGLE_JOINT_DT",
    "SINGLE_JOINT_LIMITS",
    "Rollout",
    "ShieldMethod",
    "baxter_test",
    "make_bounds",
    "single_joint_test",
]

ShieldMethod = Literal["naive", "nominal", "robust"]
SHIELD_METHODS: tuple[str, ...] = ("naive", "nominal", "robust")

#: Sec. IV-A: q in [-2, 2] rad, dq_max 5 rad/s, ddq_max 10 rad/s^2, dt 0.1 s.
SINGLE_JOINT_LIMITS = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0, names=["joint"])
SINGLE_JOINT_DT = 0.1
#: Sec. IV-B, one Baxter arm (values in the README's errata section).
BAXTER_LIMITS = JointLimits(
    q_min=[-1.7016, -2.147, -3.0541, -0.05, -3.059, -1.5707, -3.059],
    q_max=[1.7016, 1.047, 3.0541, 2.618, 3.059, 2.094, 3.059],
    dq_max=[2, 2, 2, 2, 4, 4, 4],
    ddq_max=[12, 2, 30, 30, 30, 30, 30],
    names=["s0", "s1", "e0", "e1", "w0", "w1", "w2"],
)
BAXTER_DT = 0.05

#: Excess (rad, rad/s) below which a limit counts as kept: float rounding only.
VIOLATION_TOL = 1e-9


class Rollout(NamedTuple):
    """A simulated run; arrays have one row per control step (steps, n).

    ``q``/``dq`` are the states at the start of each step; ``q_lo``/``q_hi`` the
    continuous-time position range within it, ``dq_abs`` the peak speed.
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    acc: NDArray[np.float64]
    w: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    q_lo: NDArray[np.float64]
    q_hi: NDArray[np.float64]
    dq_abs: NDArray[np.float64]
    limits: JointLimits

    @property
    def position_excess(self) -> NDArray[np.float64]:
        """Per step and joint, how far past a position limit the joint went (rad, >= 0)."""
        lim = self.limits
        return np.maximum(np.maximum(self.q_hi - lim.q_max, lim.q_min - self.q_lo), 0.0)

    @property
    def velocity_excess(self) -> NDArray[np.float64]:
        """Per step and joint, how far past the velocity limit the joint went (rad/s, >= 0)."""
        return np.maximum(self.dq_abs - self.limits.dq_max, 0.0)

    def summary(self) -> dict[str, float]:
        """Steps with a position / velocity violation (excess > 1e-9) and the largest excess."""
        pos = self.position_excess
        vel = self.velocity_excess
        return {
            "steps": int(pos.shape[0]),
            "position_violation_steps": int((pos > VIOLATION_TOL).any(axis=1).sum()),
            "velocity_violation_steps": int((vel > VIOLATION_TOL).any(axis=1).sum()),
            "max_position_excess": float(pos.max()),
            "max_velocity_excess": float(vel.max()),
        }


@contextlib.contextmanager
def _paper_recovery_intended() -> Iterator[None]:
    """The reproductions use Alg. 4 on purpose: no PaperRecoveryWarning for them."""
    from safe_joint_env.errors import PaperRecoveryWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PaperRecoveryWarning)
        yield


def make_bounds(
    method: ShieldMethod,
    limits: JointLimits,
    dt: float,
    w_max: NDArray[np.float64] | float,
    *,
    recovery: Recovery = "paper",
) -> AccelerationBounds:
    """``naive`` = Eq. (2); ``nominal`` = viability with w_max 0; ``robust`` = with ``w_max``.

    ``recovery="paper"`` (default here: the reproductions) uses Alg. 4 verbatim outside
    the kernel, as the paper does; ``"safe"`` the library's default recovery box.
    """
    if method == "naive":
        return AccelerationBounds(limits, dt, 0.0, "naive")
    if method == "nominal":
        with _paper_recovery_intended():
            return AccelerationBounds(limits, dt, 0.0, "viability", recovery=recovery)
    if method == "robust":
        with _paper_recovery_intended():
            return AccelerationBounds(limits, dt, w_max, "viability", recovery=recovery)
    raise ValueError(f"Expected method to be one of {SHIELD_METHODS}, got {method!r}")


def _rollout(bounds, limits, dt, q0, dq0, steps, desired, disturbance) -> Rollout:
    n = limits.n
    rows = {
        k: np.empty((steps, n)) for k in ("q", "dq", "acc", "w", "lo", "hi", "qlo", "qhi", "dqa")
    }
    q = np.asarray(q0, dtype=np.float64).copy()
    dq = np.asarray(dq0, dtype=np.float64).copy()
    for i in range(steps):
        lo, hi = bounds(q, dq)
        acc = np.minimum(np.maximum(desired(q, dq, lo, hi), lo), hi)
        w = disturbance(i, q, dq)
        q1, dq1, ext = zoh_step(q, dq, acc + w, dt)
        for k, v in (("q", q), ("dq", dq), ("acc", acc), ("w", w), ("lo", lo), ("hi", hi),
                     ("qlo", ext.q_min), ("qhi", ext.q_max), ("dqa", ext.dq_abs_max)):  # fmt: skip
            rows[k][i] = v
        q, dq = q1, dq1
    return Rollout(
        np.arange(steps) * dt, rows["q"], rows["dq"], rows["acc"], rows["w"], rows["lo"],
        rows["hi"], rows["qlo"], rows["qhi"], rows["dqa"], limits,
    )  # fmt: skip


def single_joint_test(
    method: ShieldMethod,
    disturbance: Literal["uniform", "constant"] = "uniform",
    *,
    alpha: float = 1.0 / 3.0,
    steps: int = 10_000,
    seed: int = 0,
    q0: float = 0.0,
    dq0: float = 0.0,
    recovery: Recovery = "paper",
) -> Rollout:
    """Sec. IV-A: always command the upper bound of ``method``'s box.

    Args:
        method: ``"naive"``, ``"nominal"`` or ``"robust"`` (bounds with ``w_max``).
        disturbance: ``"uniform"`` (i.i.d. in [-w_max, w_max]) or ``"constant"``
            (+w_max, the worst case when pushing toward q_max).
        alpha: Disturbance bound as a fraction of ddq_max (the paper: 1/3).
        steps: Control steps of dt = 0.1 s.
        seed: Seed of the uniform disturbance.
        q0: Initial position, rad.
        dq0: Initial velocity, rad/s.
        recovery: ``"paper"`` (Alg. 4, as in the paper) or ``"safe"`` outside the kernel.
    """
    lim, dt = SINGLE_JOINT_LIMITS, SINGLE_JOINT_DT
    w_max = alpha * lim.ddq_max
    bounds = make_bounds(method, lim, dt, w_max, recovery=recovery)
    rng = np.random.default_rng(seed)
    if disturbance == "uniform":
        dist = lambda i, q, dq: rng.uniform(-w_max, w_max)  # noqa: E731
    elif disturbance == "constant":
        dist = lambda i, q, dq: w_max  # noqa: E731
    else:
        raise ValueError(f"Expected disturbance 'uniform' or 'constant', got {disturbance!r}")
    return _rollout(bounds, lim, dt, [q0], [dq0], steps, lambda q, dq, lo, hi: hi, dist)


def baxter_test(
    method: ShieldMethod,
    *,
    alpha: float = 0.33,
    duration: float = 3.0,
    recovery: Recovery = "paper",
) -> Rollout:
    """Sec. IV-B: a PD controller (Eq. 36) drives joint 0 to 0.5 rad past q_max.

    ``kp = 1000``, ``kd = 2 sqrt(kp)``, ``dt = 0.05 s``, the disturbance is
    ``+alpha * ddq_max`` on every joint at every step (worst case), and the desired
    acceleration is clipped into ``method``'s box (Alg. 4 outside the kernel, as in the
    paper, unless ``recovery="safe"``).
    """
    lim, dt = BAXTER_LIMITS, BAXTER_DT
    w_max = alpha * lim.ddq_max
    bounds = make_bounds(method, lim, dt, w_max, recovery=recovery)
    kp = 1000.0
    kd = 2.0 * np.sqrt(kp)
    q_des = 0.5 * (lim.q_min + lim.q_max)
    q_des[0] = lim.q_max[0] + 0.5
    q0 = np.array([0.0, -0.1, 0.0, 0.5, 0.0, 0.0, 0.0])
    steps = round(duration / dt)
    return _rollout(
        bounds, lim, dt, q0, np.zeros(7), steps,
        lambda q, dq, lo, hi: kp * (q_des - q) - kd * dq,
        lambda i, q, dq: w_max,
    )  # fmt: skip
