"""torch.compile(fullgraph=True): no graph break means no host synchronisation, no
data-dependent Python branching and no boolean indexing in the box computation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safe_joint_env import max_disturbance
from safe_joint_env.torch import AccelerationBounds
from tests.core.cases import PANDA
from tests.torch._states import states


def _data(dtype):
    rng = np.random.default_rng(0)
    w = max_disturbance(PANDA, 0.05)
    q, dq = states(rng, PANDA, w, 256)
    return w, torch.as_tensor(q, dtype=dtype), torch.as_tensor(dq, dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["viability", "naive"])
def test_traces_as_one_graph(dtype, method):
    w, q, dq = _data(dtype)
    b = AccelerationBounds(PANDA, 0.05, w, method, dtype=dtype)
    torch._dynamo.reset()
    f = torch.compile(b.detail, fullgraph=True, backend="eager")
    got = f(q, dq)
    b._screen_always = True  # compiled graphs take the float32 screen: the same eagerly
    ref = b.detail(q, dq)
    b._screen_always = False
    for x, y in zip(got, ref, strict=True):
        assert torch.equal(x, y)
    if dtype == torch.float64 or method == "naive":  # (tracing the certified path twice is slow)
        acc = torch.zeros_like(q)
        s = torch.compile(b.shield, fullgraph=True, backend="eager")
        assert torch.equal(s(q, dq, acc), b.shield(q, dq, acc))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_inductor_compiled_box_is_still_certified(dtype):
    """Inductor (C++ on CPU) fuses and may round differently: still inside the exact box."""
    w, q, dq = _data(dtype)
    b = AccelerationBounds(PANDA, 0.05, w, dtype=dtype)
    f = torch.compile(b.detail, fullgraph=True)
    d = f(q, dq)
    ref = AccelerationBounds(PANDA, 0.05, w, dtype=torch.float64, certify=True)
    r = ref.detail(q.double(), dq.double())
    if dtype == torch.float64:
        exact = b.numpy_bounds(q.numpy(), dq.numpy())
        assert np.allclose(d.lower.numpy(), exact.lower, rtol=0, atol=1e-12 * 20)
        return
    ok = d.certified & r.certified & r.viable
    assert bool((d.lower.double()[ok] >= r.lower[ok]).all())
    assert bool((d.upper.double()[ok] <= r.upper[ok]).all())


@pytest.mark.parametrize("backend", ["eager", pytest.param("inductor", marks=pytest.mark.slow)])
@pytest.mark.parametrize("share", [1.0, 1.0 / 32.0])
def test_compiled_screen_gathers_or_takes_the_whole_batch(share, backend):
    """Few states left by the screen: gathered; more than it holds: the whole batch in
    float64 (torch.cond). Traced, the box is the eager screen's bit for bit; fused by
    inductor (which may round differently), certified boxes stay inside the float64
    evaluation's."""
    rng = np.random.default_rng(4)
    w = max_disturbance(PANDA, 0.05)
    q, dq = states(rng, PANDA, w, 512)  # a quarter outside the kernel, half on its edge
    tq, tdq = torch.as_tensor(q, dtype=torch.float32), torch.as_tensor(dq, dtype=torch.float32)
    b = AccelerationBounds(PANDA, 0.05, w)
    b._fallback_share = share
    torch._dynamo.reset()
    got = torch.compile(b.detail, fullgraph=True, backend=backend)(tq, tdq)
    plain = b.detail(tq, tdq)  # eager: the float64 evaluation
    assert torch.equal(got.viable, plain.viable)
    both = got.certified & plain.certified
    assert bool((got.lower[both] >= plain.lower[both]).all())
    assert bool((got.upper[both] <= plain.upper[both]).all())
    assert bool((got.lower <= got.upper).all())
    if backend == "eager":
        b._screen_always = True
        ref = b.detail(tq, tdq)
        for x, y in zip(got, ref, strict=True):
            assert torch.equal(x, y)
