import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safe_joint_env.errors import SafeJointError, StateError
from safe_joint_env.kinematics import integrate, step_extremes, zoh_step

finite = st.floats(-10.0, 10.0)


@given(q=finite, dq=finite, a=finite, dt=st.floats(0.001, 0.5))
def test_extremes_bracket_a_dense_sampling_of_the_step(q, dq, a, dt):
    ext = step_extremes([q], [dq], [a], dt)
    t = np.linspace(0.0, dt, 2001)
    traj = q + t * dq + 0.5 * t * t * a
    vel = dq + t * a
    assert ext.q_min[0] <= traj.min() + 1e-12 and ext.q_max[0] >= traj.max() - 1e-12
    # and they are attained (up to the grid's resolution)
    assert ext.q_max[0] - traj.max() <= abs(a) * (dt / 2000) ** 2 + 1e-12
    assert ext.q_min[0] - traj.min() >= -(abs(a) * (dt / 2000) ** 2 + 1e-12)
    assert np.isclose(ext.dq_abs_max[0], np.abs(vel).max())


def test_integrate_is_exact_zero_order_hold():
    q1, dq1 = integrate(np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.array([2.0, 4.0]), 0.1)
    np.testing.assert_allclose(q1, [1.0 + 0.05 + 0.01, 2.0 - 0.1 + 0.02])
    np.testing.assert_allclose(dq1, [0.7, -0.6])


def test_overshoot_inside_the_step_is_seen():
    # Ends below the start but peaks above it: a discrete-time check would miss it.
    ext = step_extremes([0.0], [2.0], [-40.0], 0.1)
    assert ext.q_max[0] == 2.0**2 / 80.0


@pytest.mark.parametrize("fn", [integrate, step_extremes, zoh_step])
@pytest.mark.parametrize(
    ("args", "exc", "match"),
    [
        (
            ([0.0], [1.0], [np.nan], 0.5),
            StateError,
            r"Expected finite acc, got acc\[0\] \(joint 0\)=nan",
        ),
        (([[0.0, 1.0]], [[1.0, np.inf]], 0.0, 0.1), StateError, r"dq\[0, 1\] \(joint 1\)=inf"),
        (
            (np.array([0, 0, np.nan]), np.zeros((2, 3)), 0.0, 0.1),
            StateError,
            r"q\[2\] \(joint 2\)=nan",
        ),
        ((np.inf, 0.0, 0.0, 0.1), StateError, r"Expected finite q, got q=inf"),
        (
            ([0.0, 1.0], [1.0, 2.0, 3.0], [2.0], 0.1),
            StateError,
            r"broadcast together, got q \(2,\), dq \(3,\)",
        ),
        (
            ([0.0], [1.0], [2.0], -1.0),
            SafeJointError,
            r"dt to be finite and > 0 \(s\), got dt=-1.0",
        ),
        (([0.0], [1.0], [2.0], float("nan")), SafeJointError, r"dt to be finite and > 0"),
        (([0.0], [1.0], [2.0], "0.1"), TypeError, r"Expected dt to be a float \(s\), got str"),
        (([1j], [1.0], [2.0], 0.1), TypeError, r"Expected q to be real numbers"),
        (([0.0], [None], [2.0], 0.1), TypeError, r"Expected dq to be real numbers"),
        (([0.0], [1.0], ["a"], 0.1), TypeError, r"Expected acc to be real numbers"),
    ],
)
def test_bad_input_is_refused_with_the_argument_named(fn, args, exc, match):
    with pytest.raises(exc, match=match):
        fn(*args)
