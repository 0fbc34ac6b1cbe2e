"""`Projector.step_widened`: a state's own acceleration limit, the kernel's braking kept.

Exact arithmetic (tests/oracle.py) at the kernel's edge and over extreme limit sets:
every command of the widened box keeps the limits over the step and lands in the
kernel of the *unwidened* braking capability, for every disturbance within w_max.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_joint_env import AccelerationBounds, JointLimits, _kernel
from tests.core.test_extreme import assert_box_exactly_safe, extreme_case


def _widened(lim, dt, w, bound, q, dq, factor):
    b = AccelerationBounds(lim, dt, w, bound=bound)
    p = b.projector()
    clip = np.array([float(lim.ddq_max[0]) * factor])
    p.step_widened(np.array([q]), np.array([dq]), np.zeros(1), clip)
    return b, p, float(clip[0])


#: An extreme case, the clip as a multiple of ddq_max, a disturbance share.
WIDENED_CASES = {
    "case": extreme_case(),
    "factor": st.sampled_from([1.0, 1.0 + 2.0**-40, 2.0, 1e3]) | st.floats(1.0, 50.0),
    "uw": st.floats(-1.0, 1.0),
}


@settings(max_examples=300, deadline=None)
@given(**WIDENED_CASES)
def test_widened_box_is_exactly_safe_and_contains_the_box(case, factor, uw):
    _check(case, factor, uw)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None)
@given(**WIDENED_CASES)
def test_widened_box_is_exactly_safe_many(case, factor, uw):
    _check(case, factor, uw)


def _check(case, factor, uw):
    lim, dt, bound, w, q, dq = case
    b, p, clip = _widened(lim, dt, w, bound, q, dq, factor)
    lo, hi = float(p.last("lower")[0]), float(p.last("upper")[0])
    base = b.detail([q], [dq])
    # Contains the ddq_max box, but where that one collapsed crossed bounds (rounding at
    # the kernel's edge) to a point: the raw bound may lie a rounding error past it.
    ctol = float(b._kparams[_kernel.P_CTOL][0])
    assert -clip <= lo <= hi <= clip
    assert lo <= float(base.lower[0]) + ctol and hi >= float(base.upper[0]) - ctol
    eps_q = float(b.position_slack[0])
    eps_v = float(b._kparams[_kernel.P_EPSV][0])
    assert_box_exactly_safe(case, lo, hi, uw, eps_q, eps_v)


@settings(max_examples=100, deadline=None)
@given(case=extreme_case(), action=st.floats(-1e6, 1e6))
def test_clip_equal_to_ddq_max_is_step(case, action):
    """``ddq_clip == ddq_max`` gives exactly `step` (box and applied action)."""
    lim, dt, bound, w, q, dq = case
    b = AccelerationBounds(lim, dt, w, bound=bound)
    p = b.projector(scale=True)
    qa, dqa, a = np.array([q]), np.array([dq]), np.array([action])
    r1 = p.step(qa, dqa, a)
    o1 = p.last_all()
    r2 = p.step_widened(qa, dqa, a, lim.ddq_max.copy())
    o2 = p.last_all()
    assert r1.action.tobytes() == r2.action.tobytes()
    assert o1.lower.tobytes() == o2.lower.tobytes() and o1.upper.tobytes() == o2.upper.tobytes()


def test_widened_interior_box_and_map():
    """Far from the limits the box is +-ddq_clip; the action map stays the same."""
    lim = JointLimits(-2.0, 2.0, 5.0, 10.0)
    p = AccelerationBounds(lim, 0.05, 1.0).projector(half=1.0)  # actions in [-1, 1]
    r = p.step_widened(np.zeros(1), np.zeros(1), np.array([1.5]), np.array([20.0]))
    assert p.last("lower")[0] == -20.0 and p.last("upper")[0] == 20.0
    assert r.action[0] == pytest.approx(1.5) and p.last("applied")[0] == pytest.approx(15.0)
    # and the next plain step is the ddq_max box again
    p.step(np.zeros(1), np.zeros(1), np.array([1.5]))
    assert p.last("upper")[0] == 10.0 and p.last("applied")[0] == 10.0


@pytest.mark.parametrize(
    ("clip", "match"),
    [
        (np.array([9.0]), r"ddq_clip finite and >= ddq_max \(10.0\), got 9.0 for joint 0"),
        (np.array([np.nan]), "got nan for joint 0"),
        (np.array([20.0, 20.0]), r"Expected ddq_clip to have shape \(1,\), got \(2,\)"),
    ],
)
def test_widened_errors(clip, match):
    p = AccelerationBounds(JointLimits(-2.0, 2.0, 5.0, 10.0), 0.05).projector()
    with pytest.raises(ValueError, match=match):
        p.step_widened(np.zeros(1), np.zeros(1), np.zeros(1), clip)
