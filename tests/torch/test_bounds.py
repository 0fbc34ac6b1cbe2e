"""safe_joint_env.torch.AccelerationBounds: float64 equals the numpy path; API and errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from safe_joint_env import (
    AccelerationBounds as NpBounds,
)
from safe_joint_env import (
    DisturbanceError,
    JointLimits,
    SafeJointError,
    StateError,
    max_disturbance,
)
from safe_joint_env.torch import AccelerationBounds, Box
from tests.torch._states import cases, states, w_levels

CASES = cases()


def _t(x: np.ndarray, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("method", ["viability", "naive"])
@pytest.mark.parametrize("bound", ["paper", "multistep"])
@pytest.mark.parametrize("recovery", ["safe", pytest.param("paper", marks=pytest.mark.slow)])
def test_float64_equals_numpy_path(case, method, bound, recovery):
    _, lim, dt = case
    rng = np.random.default_rng(7)
    for w in w_levels(lim, dt, bound):
        q, dq = states(rng, lim, w, 800)
        ref = NpBounds(lim, dt, w, method, bound=bound, recovery=recovery)  # type: ignore[arg-type]
        lo, hi = ref(q, dq)
        tb = AccelerationBounds(
            lim, dt, w, method, bound=bound, recovery=recovery, dtype=torch.float64
        )
        box = tb(_t(q), _t(dq))
        tol = 1e-12 * lim.ddq_max
        assert isinstance(box, Box)
        assert box.lower.dtype == torch.float64 and box.lower.shape == q.shape
        assert (np.abs(box.lower.numpy() - lo) <= tol).all()
        assert (np.abs(box.upper.numpy() - hi) <= tol).all()
        d = tb.detail(_t(q), _t(dq))
        assert np.array_equal(d.viable.numpy(), ref.is_viable(q, dq))
        assert bool(d.certified.all())  # nothing to certify without the analysis


def test_batch_shapes_and_broadcasting():
    _, lim, dt = CASES[3]  # baxter
    tb = AccelerationBounds(lim, dt, dtype=torch.float64)
    rng = np.random.default_rng(0)
    q, dq = states(rng, lim, np.zeros(lim.n), 24)
    lo, hi = tb(_t(q).reshape(2, 3, 4, lim.n), _t(dq).reshape(2, 3, 4, lim.n))
    assert lo.shape == (2, 3, 4, lim.n)
    lo1, hi1 = tb(_t(q[5]), _t(dq[5]))
    assert torch.equal(lo1, lo.reshape(-1, lim.n)[5]) and torch.equal(hi1, hi.reshape(-1, lim.n)[5])


def test_shield_clips_and_brakes_on_non_finite_commands():
    lim = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
    tb = AccelerationBounds(lim, 0.1, 10 / 3, dtype=torch.float64)
    q = torch.tensor([[1.9], [1.9], [0.0], [0.0], [0.0]], dtype=torch.float64)
    dq = torch.tensor([[2.0], [2.0], [1.0], [-1.0], [0.0]], dtype=torch.float64)
    acc = torch.tensor([[10.0], [-100.0], [float("nan")], [float("inf")], [float("nan")]])
    acc = acc.double()
    before = acc.clone()
    out = tb.shield(q, dq, acc)
    lo, hi = tb(q, dq)
    assert torch.equal(acc.isnan(), before.isnan()) and torch.equal(
        torch.nan_to_num(acc), torch.nan_to_num(before)
    )  # not modified
    assert out[0, 0] == hi[0, 0] and out[1, 0] == lo[1, 0]
    assert out[2, 0] == lo[2, 0] and out[3, 0] == hi[3, 0]  # strongest deceleration
    assert lo[4, 0] <= out[4, 0] <= hi[4, 0] and out[4, 0] == 0.0
    assert torch.isfinite(out).all()


def test_certified_float32_default_and_float64_option():
    _, lim, dt = CASES[0]
    assert AccelerationBounds(lim, dt).certified
    assert AccelerationBounds(lim, dt).dtype == torch.float32
    assert not AccelerationBounds(lim, dt, dtype=torch.float64).certified
    assert AccelerationBounds(lim, dt, dtype=torch.float64, certify=True).certified
    assert not AccelerationBounds(lim, dt, certify=False).certified


def test_non_finite_state_gives_nan_and_check_state_names_the_joint():
    lim = JointLimits(q_min=-1.0, q_max=1.0, dq_max=2.0, ddq_max=5.0, names=["a", "b"])
    tb = AccelerationBounds(lim, 0.05)
    q = torch.tensor([[0.0, 0.0], [0.0, float("nan")]])
    dq = torch.zeros(2, 2)
    lo, _ = tb(q, dq)
    assert torch.isnan(lo[1, 1]) and torch.isfinite(lo[0]).all()
    with pytest.raises(StateError, match=r"finite q for joint 1 \('b'\) \(batch index \(1,\)\)"):
        tb.check_state(q, dq)
    tb.check_state(q[:1], dq[:1])


def test_errors_name_the_argument():
    lim = JointLimits(q_min=-1.0, q_max=1.0, dq_max=2.0, ddq_max=5.0)
    with pytest.raises(TypeError, match="Expected limits to be a JointLimits"):
        AccelerationBounds("no", 0.1)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"Expected dtype to be torch\.float32 or torch\.float64"):
        AccelerationBounds(lim, 0.1, dtype=torch.float16)
    with pytest.raises(SafeJointError, match="Expected dt to be finite and > 0"):
        AccelerationBounds(lim, -0.1)
    with pytest.raises(SafeJointError, match="Expected method"):
        AccelerationBounds(lim, 0.1, method="magic")
    with pytest.raises(DisturbanceError, match="exceeds the admissible maximum"):
        AccelerationBounds(lim, 0.1, w_max=4.9)
    huge = JointLimits(-1e30, 1e30, 2.0, 5.0)
    with pytest.raises(SafeJointError, match="float32 evaluation cannot overflow"):
        AccelerationBounds(huge, 0.1, certify=False)
    # the sound float32 path computes in float64: no overflow (at |q| = 1e29 float64 cannot
    # resolve a step, so the box is the braking end, not certified)
    d = AccelerationBounds(huge, 0.1).detail(torch.tensor([[1e29]]), torch.tensor([[1.0]]))
    assert not bool(d.certified.any()) and float(d.lower) == float(d.upper) == -5.0
    with pytest.raises(TypeError, match=r"Expected sim_dtype to be None, torch\.float32"):
        AccelerationBounds(lim, 0.1, sim_dtype=torch.float16)
    with pytest.raises(SafeJointError, match="wide enough for a float32 simulator"):
        AccelerationBounds(JointLimits(1e6, 1e6 + 1e-3, 2.0, 5.0), 1e-3, sim_dtype=torch.float32)
    tb = AccelerationBounds(lim, 0.1)
    with pytest.raises(TypeError, match=r"Expected q to be a torch\.Tensor"):
        tb(np.zeros((2, 1)), torch.zeros(2, 1))  # type: ignore[arg-type]
    with pytest.raises(StateError, match=r"Expected q to have shape \(\.\.\., 1\), got \(2, 3\)"):
        tb(torch.zeros(2, 3), torch.zeros(2, 3))
    with pytest.raises(StateError, match="Expected dq to have the shape of q"):
        tb(torch.zeros(2, 1), torch.zeros(3, 1))
    with pytest.raises(TypeError, match="Expected q to be a floating tensor"):
        tb(torch.zeros(2, 1, dtype=torch.int64), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="Expected q on device cpu"):
        tb(torch.zeros(2, 1, device="meta"), torch.zeros(2, 1))
    with pytest.raises(TypeError, match=r"Expected acc to be a torch\.Tensor"):
        tb.shield(torch.zeros(2, 1), torch.zeros(2, 1), [0.0, 0.0])  # type: ignore[arg-type]


def test_repr_and_properties():
    _, lim, dt = CASES[0]
    w = max_disturbance(lim, dt)
    tb = AccelerationBounds(lim, dt, w)
    assert "float32" in repr(tb) and "certify=True" in repr(tb)
    assert tb.dt == dt and tb.limits is lim and np.array_equal(tb.w_max, w)
    assert tb.method == "viability" and tb.device == torch.device("cpu")
    assert isinstance(tb.numpy_bounds, NpBounds)


def test_importing_the_package_does_not_import_torch_but_the_subpackage_does():
    code = (
        "import sys, safe_joint_env; a = 'torch' in sys.modules; "
        "import safe_joint_env.torch; print(a, 'torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]
