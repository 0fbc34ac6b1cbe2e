"""Projector: the public shield call (box, action map, projection, inverse map)."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_joint_env import AccelerationBounds, JointLimits, max_disturbance
from safe_joint_env.bounds import Projector, ShieldResult, ShieldStep
from safe_joint_env.errors import SafeJointError, StateError

LIM = JointLimits(q_min=[-2.0, -1.0], q_max=[2.0, 0.5], dq_max=[5.0, 2.0], ddq_max=[10.0, 4.0])
DT = 0.1


def _bounds(method="viability"):
    w = 0.5 * max_disturbance(LIM, DT)
    return AccelerationBounds(LIM, DT, w if method == "viability" else 0.0, method)


@pytest.mark.parametrize("method", ["viability", "naive"])
@pytest.mark.parametrize("scale", [False, True])
@pytest.mark.parametrize("brake", [False, True])
def test_step_and_batch_agree_and_stay_in_the_box(method, scale, brake):
    b = _bounds(method)
    p = b.projector(center=0.25, half=2.0, scale=scale, brake=brake)
    rng = np.random.default_rng(0)
    m = 500
    q = rng.uniform(LIM.q_min - 0.2, LIM.q_max + 0.2, (m, 2))
    dq = rng.uniform(-1.2 * LIM.dq_max, 1.2 * LIM.dq_max, (m, 2))
    a = rng.uniform(-3, 3, (m, 2))
    if brake:
        a[::17, 1] = np.nan
    r = p(q, dq, a)
    assert isinstance(r, ShieldResult) and r.unbraked == 0
    lo, hi = b(q, dq)
    np.testing.assert_array_equal(r.lower, lo)
    np.testing.assert_array_equal(r.upper, hi)
    assert (r.applied >= lo).all() and (r.applied <= hi).all()
    np.testing.assert_array_equal(r.action, r.applied * 2.0 / LIM.ddq_max + 0.25)
    assert r.active_lower.dtype == np.int8 and r.viable.dtype == bool
    np.testing.assert_array_equal(r.recovery, ~r.viable & (method == "viability"))
    for i in range(0, m, 7):
        s = p.step(q[i], dq[i], a[i])
        assert isinstance(s, ShieldStep)
        np.testing.assert_array_equal(s.action, r.action[i])
        np.testing.assert_array_equal(p.last("applied"), r.applied[i])
        np.testing.assert_array_equal(p.last("active_upper"), r.active_upper[i])
        np.testing.assert_array_equal(p.applied_view(), r.applied[i])
        assert (s.correction, s.intervened, s.viable, s.recovery, s.invalid) == (
            r.correction[i], r.intervened[i], r.viable[i], r.recovery[i], r.invalid[i]
        )  # fmt: skip


def test_an_unbraked_invalid_action_is_reported_not_raised():
    p = _bounds().projector()
    q, dq = np.zeros(2), np.zeros(2)
    s = p.step(q, dq, np.array([np.nan, 0.0]))
    assert s.invalid and s.intervened
    r = p(np.zeros((3, 2)), np.zeros((3, 2)), np.array([[0.0, 0.0], [np.inf, 0.0], [0.0, 0.0]]))
    assert r.unbraked == 1 and r.invalid.tolist() == [False, True, False]


def test_a_non_finite_state_raises_the_bounds_error():
    p = _bounds().projector()
    with pytest.raises(StateError, match=r"joint 1"):
        p.step(np.array([0.0, np.nan]), np.zeros(2), np.zeros(2))
    with pytest.raises(StateError, match=r"joint 0"):
        p(np.array([[np.inf, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(StateError):  # also with a bad action beside it
        p.step(np.array([np.nan, 0.0]), np.zeros(2), np.array([np.nan, 0.0]))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"half": 0.0}, r"half to be finite and > 0, got 0.0 for joint 0"),
        ({"half": [1.0, -1.0]}, r"half to be finite and > 0, got -1.0 for joint 1"),
        ({"center": [0.0, np.nan]}, r"center to be finite, got nan for joint 1"),
    ],
)
def test_a_bad_map_is_refused_naming_the_joint(kwargs, message):
    with pytest.raises(SafeJointError, match=message):
        _bounds().projector(**kwargs)


def test_it_needs_bounds():
    with pytest.raises(TypeError, match="Expected bounds to be an AccelerationBounds, got dict"):
        Projector({})  # type: ignore[arg-type]


@pytest.mark.parametrize("copier", [copy.deepcopy, lambda p: pickle.loads(pickle.dumps(p))])
def test_a_copy_has_its_own_buffers(copier):
    p = _bounds().projector(half=1.0)
    twin = copier(p)
    q, dq = np.array([1.9, 0.0]), np.array([4.0, 0.0])
    s1 = p.step(q, dq, np.array([1.0, 1.0]))
    kept = p.last("applied")
    twin.step(np.zeros(2), np.zeros(2), np.array([-1.0, -1.0]))
    np.testing.assert_array_equal(p.last("applied"), kept)
    np.testing.assert_array_equal(twin.step(q, dq, np.array([1.0, 1.0])).action, s1.action)


def test_last_names_its_fields():
    p = _bounds().projector()
    with pytest.raises(ValueError, match=r"field to be one of \('applied', "):
        p.last("action")


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-3, 3), st.floats(-6, 6), st.floats(-1e6, 1e6, allow_nan=False),
    st.booleans(),
)  # fmt: skip
def test_any_finite_action_gives_a_command_in_the_box(q0, dq0, a0, scale):
    p = _bounds().projector(half=1.0, scale=scale)
    q, dq = np.array([q0, 0.0]), np.array([dq0, 0.0])
    s = p.step(q, dq, np.array([a0, 0.0]))
    lo, hi = (x[0] for x in p.bounds(q, dq))
    assert lo <= p.last("applied")[0] <= hi and np.isfinite(s.action).all()
