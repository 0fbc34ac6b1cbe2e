"""The generalised admissible disturbance (bound="multistep"), validated and refuted by sampling."""

import numpy as np
import pytest

from safe_joint_env import (
    AccelerationBounds,
    DisturbanceError,
    _kernel,
    acc_bounds,
    max_disturbance,
)
from safe_joint_env.bounds import kernel_params
from tests.core.cases import BAXTER, FIG2, PANDA, SINGLE
from tests.oracle import sample_viable, step_excess

CASES = [
    ("single", SINGLE, 0.1),
    ("fig2", FIG2, 0.1),
    ("baxter", BAXTER, 0.05),
    ("panda", PANDA, 0.1),
]


def raw_detail(lim, dt, w, q, dq):
    """The kernel without the w_max validation (to probe past the bound)."""
    params = kernel_params(lim, dt, np.broadcast_to(np.asarray(w, dtype=float), (lim.n,)))
    sh = q.shape
    out = [
        np.empty(sh),
        np.empty(sh),
        np.empty(sh, np.int8),
        np.empty(sh, np.int8),
        np.empty(sh, bool),
        np.empty(sh, bool),
    ]
    _kernel.detail_loop(q, dq, params, dt, None, *out)
    return out


def test_multistep_bound_values():
    np.testing.assert_allclose(max_disturbance(SINGLE, 0.1, bound="multistep"), [10 * 3.9 / 4.1])
    # Panda at dt = 0.1: joint 6 keeps alpha_2 = 0.305; joint 2 goes from 1/3 to alpha_1.
    new = max_disturbance(PANDA, 0.1, bound="multistep") / PANDA.ddq_max
    np.testing.assert_allclose(new[5], 0.305)
    assert new[1] > 0.9
    assert (max_disturbance(PANDA, 0.1, bound="multistep") >= max_disturbance(PANDA, 0.1)).all()
    with pytest.raises(
        ValueError, match=r"bound to be one of \('paper', 'multistep'\), got 'exact'"
    ):
        max_disturbance(SINGLE, 0.1, bound="exact")


@pytest.mark.parametrize(("name", "lim", "dt"), CASES, ids=[c[0] for c in CASES])
def test_sampling_validates_the_multistep_bound(name, lim, dt):
    rng = np.random.default_rng(11)
    w = max_disturbance(lim, dt, bound="multistep")
    q, dq = sample_viable(rng, lim, w, 50_000, boundary_share=0.4)
    lo, hi, _, _, viable, conflict = raw_detail(lim, dt, w, q, dq)
    assert viable.all() and not conflict.any()  # no empty box, boundary included
    worst = max(
        step_excess(q, dq, a, s * w + 0 * q, dt, lim, w).max()
        for a in (lo, hi)
        for s in (-1.0, 1.0)
    )
    assert worst <= 1e-10  # no violation under the worst-case disturbances
    # The validated API accepts it with the option, and refuses it without.
    AccelerationBounds(lim, dt, w, bound="multistep")
    if (w > max_disturbance(lim, dt) * (1 + 1e-9)).any():
        with pytest.raises(DisturbanceError, match="exceeds the admissible maximum"):
            acc_bounds(q[:1], dq[:1], lim, dt, w)


@pytest.mark.parametrize(("name", "lim", "dt"), CASES, ids=[c[0] for c in CASES])
def test_sampling_refutes_a_w_max_past_the_multistep_bound(name, lim, dt):
    rng = np.random.default_rng(12)
    w = np.minimum(1.02 * max_disturbance(lim, dt, bound="multistep"), 0.999 * lim.ddq_max)
    q, dq = sample_viable(rng, lim, w, 50_000, boundary_share=0.4)
    *_, viable, conflict = raw_detail(lim, dt, w, q, dq)
    assert viable.all() and conflict.any()  # empty boxes exist just past the bound
