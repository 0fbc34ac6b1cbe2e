import pickle

import numpy as np
import pytest

from safe_joint_env import (
    AccBounds,
    AccelerationBounds,
    Constraint,
    DisturbanceError,
    JointLimits,
    SafeJointError,
    StateError,
    _kernel,
    acc_bounds,
    acc_bounds_detail,
    is_viable,
    max_disturbance,
)
from tests.core.cases import BAXTER, CONTINUOUS, PANDA, SINGLE
from tests.oracle import sample_viable


def test_returns_named_tuple_of_state_shape():
    mid = 0.5 * (PANDA.q_min + PANDA.q_max)
    out = acc_bounds(mid, np.zeros(7), PANDA, 0.1)
    assert isinstance(out, AccBounds)
    assert out.lower.shape == (7,) and out.upper.shape == (7,)
    np.testing.assert_array_equal(out.upper, PANDA.ddq_max)  # far from every limit
    lower, _upper = out
    np.testing.assert_array_equal(lower, -PANDA.ddq_max)


@pytest.mark.parametrize("batch", [(), (1,), (5,), (2, 3), (4, 1, 2)])
def test_batch_shapes_kept_and_equal_per_joint_scalar_calls(batch):
    rng = np.random.default_rng(0)
    w = 0.5 * max_disturbance(BAXTER, 0.05)
    q = rng.uniform(BAXTER.q_min, BAXTER.q_max, (*batch, 7))
    dq = rng.uniform(-BAXTER.dq_max, BAXTER.dq_max, (*batch, 7))
    lo, hi = acc_bounds(q, dq, BAXTER, 0.05, w)
    assert lo.shape == q.shape == hi.shape
    flat_q, flat_dq = q.reshape(-1, 7), dq.reshape(-1, 7)
    for i in range(flat_q.shape[0]):
        for j in range(7):
            one = BAXTER.select([j])
            l1, h1 = acc_bounds([flat_q[i, j]], [flat_dq[i, j]], one, 0.05, w[j])
            assert l1[0] == lo.reshape(-1, 7)[i, j] and h1[0] == hi.reshape(-1, 7)[i, j]


def test_large_batch_parallel_path_equals_serial():
    rng = np.random.default_rng(1)
    q, dq = sample_viable(rng, PANDA, 0.0, 20_000)
    bounds = AccelerationBounds(PANDA, 0.1)
    big = bounds(q, dq)  # 140k joint states: the multi-threaded kernel
    lo = np.empty_like(q)
    hi = np.empty_like(q)
    _kernel.bounds_loop(q, dq, bounds._kparams, 0.1, None, lo, hi)
    np.testing.assert_array_equal(big.lower, lo)
    np.testing.assert_array_equal(big.upper, hi)


def test_compiled_kernel_equals_pure_python_reference():
    rng = np.random.default_rng(2)
    qr = PANDA.q_max - PANDA.q_min
    q = rng.uniform(PANDA.q_min - 0.1 * qr, PANDA.q_max + 0.1 * qr, (300, 7))
    dq = rng.uniform(-1.2 * PANDA.dq_max, 1.2 * PANDA.dq_max, (300, 7))
    w = max_disturbance(PANDA, 0.1)
    for method in ("viability", "naive"):
        for recovery in ("safe", "paper"):
            obj = AccelerationBounds(PANDA, 0.1, w, method, recovery=recovery)
            d = obj.detail(q, dq)
            for i in range(0, 300, 7):
                for j in range(7):
                    ref = _kernel.py_joint_bounds(
                        q[i, j], dq[i, j], obj._kparams, j, 0.1, 10.0, method == "naive", True
                    )
                    got = (d.lower[i, j], d.upper[i, j], d.active_lower[i, j],
                           d.active_upper[i, j], d.viable[i, j], d.conflict[i, j])  # fmt: skip
                    assert got[:2] == ref[:2]  # bitwise: same definitions, same ops
                    assert tuple(int(x) for x in got[2:]) == tuple(int(x) for x in ref[2:])


def test_object_form_equals_functional_and_pickles():
    rng = np.random.default_rng(3)
    q, dq = sample_viable(rng, PANDA, 1.0, 50)
    obj = AccelerationBounds(PANDA, 0.1, w_max=1.0)
    a = obj(q, dq)
    b = acc_bounds(q, dq, PANDA, 0.1, 1.0)
    np.testing.assert_array_equal(a.lower, b.lower)
    np.testing.assert_array_equal(a.upper, b.upper)
    c = pickle.loads(pickle.dumps(obj))(q, dq)
    np.testing.assert_array_equal(a.upper, c.upper)
    assert obj.method == "viability" and obj.dt == 0.1 and obj.w_max.shape == (7,)
    assert "AccelerationBounds(n=7" in repr(obj)


def test_detail_matches_call_and_codes():
    rng = np.random.default_rng(4)
    q, dq = sample_viable(rng, SINGLE, 0.0, 1000)
    d = acc_bounds_detail(q, dq, SINGLE, 0.1)
    lo, hi = acc_bounds(q, dq, SINGLE, 0.1)
    np.testing.assert_array_equal(d.lower, lo)
    np.testing.assert_array_equal(d.upper, hi)
    assert d.viable.all() and not d.conflict.any()
    assert set(np.unique(d.active_upper)) <= {int(c) for c in Constraint}
    # Far from everything the acceleration limit is active, near the top the position/viability.
    far = acc_bounds_detail([0.0], [0.0], SINGLE, 0.1)
    assert far.active_upper[0] == Constraint.ACCELERATION
    fast = acc_bounds_detail([0.0], [4.9], SINGLE, 0.1)
    assert fast.active_upper[0] == Constraint.VELOCITY
    top = acc_bounds_detail([2.0], [0.0], SINGLE, 0.1)
    assert top.active_upper[0] in (Constraint.POSITION, Constraint.VIABILITY)
    assert top.upper[0] == pytest.approx(0.0, abs=1e-12)
    out = acc_bounds_detail([2.1], [0.0], SINGLE, 0.1)
    assert not out.viable[0] and out.active_upper[0] == Constraint.RECOVERY
    assert out.lower[0] == out.upper[0] == -10.0


def test_paper_recovery_box_is_alg4():
    lo, hi = acc_bounds(
        [[2.5], [1.0], [-2.5], [-1.0], [-2.5], [2.1]],
        [[0.0], [6.0], [0.0], [-6.0], [1.0], [-5.0]],
        SINGLE,
        0.1,
        recovery="paper",
    )
    np.testing.assert_array_equal(lo[:, 0], [-10, -10, 10, 10, 10, -10])
    np.testing.assert_array_equal(hi, lo)


def test_continuous_joints_have_no_position_constraint():
    _, hi = acc_bounds([[1e6, 1e6, 0.0]], [[2.9, 2.9, 0.0]], CONTINUOUS, 0.05)
    assert hi[0, 0] == pytest.approx((3.0 - 2.9) / 0.05)  # only the velocity limit
    assert is_viable([[1e6, 1e6, 0.0]], [[2.9, 2.9, 0.0]], CONTINUOUS).all()


def test_naive_is_eq2_clipped():
    lo, hi = acc_bounds([1.9], [2.0], SINGLE, 0.1, method="naive")
    # Eq. (2): upper = min(10, (5-2)/0.1, 2(2-1.9-0.2)/0.01) = -20, clipped to >= -10.
    assert hi[0] == -10.0
    assert lo[0] == pytest.approx(max(-10.0, (-5 - 2) / 0.1, 2 * (-2 - 1.9 - 0.2) / 0.01))
    lo, hi = acc_bounds([0.0], [0.0], SINGLE, 0.1, method="naive")
    assert (lo[0], hi[0]) == (-10.0, 10.0)


def test_is_viable_batch_and_w():
    q = np.array([[1.9], [1.9], [0.0]])
    dq = np.array([[1.4], [1.0], [5.1]])
    # Nominal: sqrt(2 * 10 * 0.1) = 1.41 rad/s is the fastest viable speed at q = 1.9.
    np.testing.assert_array_equal(is_viable(q, dq, SINGLE)[:, 0], [True, True, False])
    # Robust: sqrt(2 * (10 - 10/3) * 0.1) = 1.15 rad/s once w is accounted for.
    np.testing.assert_array_equal(is_viable(q, dq, SINGLE, 10 / 3)[:, 0], [False, True, False])


@pytest.mark.parametrize("limits", [SINGLE, PANDA, BAXTER], ids=["single", "panda", "baxter"])
@pytest.mark.parametrize("dt", [None, 0.002, 0.05])
def test_is_viable_reuses_exactly_the_parameters_it_would_derive(limits, dt):
    import safe_joint_env.bounds as B

    rng = np.random.default_rng(0)
    span = limits.q_max - limits.q_min
    q = rng.uniform(limits.q_min - 0.05 * span, limits.q_max + 0.05 * span, (2000, limits.n))
    dq = rng.uniform(-1.1 * limits.dq_max, 1.1 * limits.dq_max, (2000, limits.n))
    for w in (0.0, 0.3 * max_disturbance(limits, dt or 0.01)):
        B._PARAMS_CACHE.clear()
        cold = is_viable(q, dq, limits, w, dt=dt)
        warm = is_viable(q, dq, limits, w, dt=dt)  # from the cache
        np.testing.assert_array_equal(cold, warm)
        key = next(k for k in B._PARAMS_CACHE if k[0] is limits and k[1] == dt)
        w_arr = B._check_w_max(w, limits, None)
        np.testing.assert_array_equal(B._PARAMS_CACHE[key], B.kernel_params(limits, dt, w_arr))
        if dt is not None:  # and the object form, which derives its own
            np.testing.assert_array_equal(warm, AccelerationBounds(limits, dt, w).is_viable(q, dq))


def test_max_disturbance_values():
    np.testing.assert_allclose(max_disturbance(SINGLE, 0.1), [10 / 3])
    # alpha_2 = (dq_max - dt ddq_max) / (dt ddq_max), errata 4: Panda joint 6 at dt=0.1: 0.305.
    np.testing.assert_allclose(max_disturbance(PANDA, 0.1)[5] / 20.0, (2.61 - 2.0) / 2.0)
    # alpha_1 with a short range: (0.1 - 0.01*10) / (0.1 + 0.1) = 0 for q_r = 0.1 at dt=0.1.
    tight = JointLimits(0.0, 0.1, 5.0, 10.0)
    np.testing.assert_allclose(max_disturbance(tight, 0.1), [0.0], atol=1e-15)
    np.testing.assert_allclose(max_disturbance(CONTINUOUS, 0.05)[0], 10 / 3)  # alpha_1 -> 1
    assert max_disturbance(JointLimits(-1, 1, 0.5, 10), 0.1)[0] < 0  # dq_max < dt ddq_max


# --------------------------------------------------------------------- errors
@pytest.mark.parametrize("dt", [0.0, -0.1, np.nan, np.inf])
def test_bad_dt(dt):
    with pytest.raises(SafeJointError, match=r"Expected dt to be finite and > 0 \(s\), got dt="):
        acc_bounds([0.0], [0.0], SINGLE, dt)


def test_dt_type():
    with pytest.raises(TypeError, match="Expected dt to be a float"):
        acc_bounds([0.0], [0.0], SINGLE, "0.1")  # type: ignore[arg-type]


def test_limits_type():
    with pytest.raises(TypeError, match="Expected limits to be a JointLimits, got dict"):
        acc_bounds([0.0], [0.0], {"q_min": 0}, 0.1)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("q", "dq", "match"),
    [
        (np.zeros(6), np.zeros(6), r"Expected q to have shape \(\.\.\., 7\), got \(6,\)"),
        (
            np.zeros((3, 6)),
            np.zeros((3, 6)),
            r"Expected q to have shape \(\.\.\., 7\), got \(3, 6\)",
        ),
        (0.0, 0.0, r"Expected q to have shape \(\.\.\., 7\), got \(\)"),
        (np.zeros(7), np.zeros((2, 7)), r"Expected dq to have the shape of q \(7,\), got \(2, 7\)"),
    ],
)
def test_bad_state_shape(q, dq, match):
    with pytest.raises(StateError, match=match):
        acc_bounds(q, dq, PANDA, 0.1)


def test_non_finite_state_names_joint_and_value():
    q = np.zeros((2, 7))
    q[1, 3] = np.nan
    with pytest.raises(
        StateError,
        match=r"Expected finite q for joint 3 \('panda_joint4'\) \(batch index \(1,\)\), got q=nan",
    ):
        acc_bounds(q, np.zeros((2, 7)), PANDA, 0.1)
    dq = np.zeros(7)
    dq[6] = np.inf
    with pytest.raises(StateError, match=r"finite dq for joint 6 \('panda_joint7'\), got dq=inf"):
        acc_bounds(np.zeros(7), dq, PANDA, 0.1)
    with pytest.raises(StateError, match="finite q"):
        is_viable(np.full(7, np.nan), np.zeros(7), PANDA)
    with pytest.raises(StateError, match="finite dq"):
        acc_bounds_detail(np.zeros(7), dq, PANDA, 0.1)


def test_negative_w_max():
    with pytest.raises(
        DisturbanceError,
        match=r"w_max to be finite and >= 0 \(rad/s\^2\) for joint 0, got w_max=-1.0",
    ):
        acc_bounds([0.0], [0.0], SINGLE, 0.1, w_max=-1.0)
    with pytest.raises(DisturbanceError, match=r"got w_max=nan"):
        acc_bounds([0.0], [0.0], SINGLE, 0.1, w_max=np.nan)


def test_w_max_shape():
    with pytest.raises(
        DisturbanceError, match=r"Expected w_max to be a scalar or of shape \(7,\), got \(3,\)"
    ):
        acc_bounds(np.zeros(7), np.zeros(7), PANDA, 0.1, w_max=[0.0, 0.0, 0.0])


def test_w_max_above_admissible_names_joint_and_maximum():
    w = 0.9 * max_disturbance(PANDA, 0.1)
    w[5] = 0.32 * 20.0  # alpha 0.32 > 0.305 for joint 6
    with pytest.raises(
        DisturbanceError,
        match=r"w_max=6.4 rad/s\^2 exceeds the admissible maximum max_disturbance=6.1 rad/s\^2 for joint 5 \('panda_joint6'\) at dt=0.1 s",
    ):
        acc_bounds(np.zeros(7), np.zeros(7), PANDA, 0.1, w)


def test_w_max_exactly_at_bound_is_accepted():
    acc_bounds([0.0], [0.0], SINGLE, 0.1, w_max=10.0 / 3.0)  # paper: alpha = 1/3


def test_is_viable_w_bound():
    with pytest.raises(
        DisturbanceError, match=r"w_max < ddq_max for joint 0, got w_max=10.0, ddq_max=10.0"
    ):
        is_viable([0.0], [0.0], SINGLE, w_max=10.0)


def test_bad_method():
    with pytest.raises(
        SafeJointError, match=r"method to be one of \('viability', 'naive'\), got 'robust'"
    ):
        acc_bounds([0.0], [0.0], SINGLE, 0.1, method="robust")  # type: ignore[arg-type]


def test_clip_helper():
    box = acc_bounds([1.9], [1.0], SINGLE, 0.1)
    assert box.clip([100.0])[0] == box.upper[0]
    assert box.clip([-100.0])[0] == box.lower[0]


def test_out_buffers_are_filled_and_validated():
    bounds = AccelerationBounds(PANDA, 0.1)
    q = np.tile(0.5 * (PANDA.q_min + PANDA.q_max), (3, 1))
    lo, hi = np.empty((3, 7)), np.empty((3, 7))
    res = bounds(q, np.zeros((3, 7)), out=(lo, hi))
    assert res.lower is lo and res.upper is hi
    np.testing.assert_array_equal(hi, np.tile(PANDA.ddq_max, (3, 1)))
    with pytest.raises(
        ValueError,
        match=r"out lower to be a C-contiguous float64 array of shape \(3, 7\), got float32",
    ):
        bounds(q, np.zeros((3, 7)), out=(np.empty((3, 7), np.float32), hi))
    with pytest.raises(TypeError, match="out upper to be a numpy array, got list"):
        bounds(q, np.zeros((3, 7)), out=(lo, [0.0]))


def test_input_arrays_are_not_modified():
    q = np.array([1.9])
    dq = np.array([2.0])
    q0, dq0 = q.copy(), dq.copy()
    acc_bounds(q, dq, SINGLE, 0.1)
    np.testing.assert_array_equal(q, q0)
    np.testing.assert_array_equal(dq, dq0)


def test_subnormal_distance_to_a_limit_stays_within_the_acceleration_limit():
    """Found by hypothesis: 5e-324 rad above q_min, moving down on the kernel's edge.

    Subnormal rounding made dq^2 / (2 (q - q_min)) exceed ddq_max; the box must still
    lie inside [-ddq_max, ddq_max] and not be reported as a conflict.
    """
    lim = JointLimits(0.0, 1.0, 1.0, 1.75)
    q = np.array([5e-324])
    dq = -np.sqrt(2 * 1.75 * q)
    d = acc_bounds_detail(q, dq, lim, 0.002)
    assert d.viable[0] and not d.conflict[0]
    assert -1.75 <= d.lower[0] <= d.upper[0] <= 1.75


def test_naive_method_is_not_held_to_max_disturbance():
    lim = JointLimits(-1, 1, 0.5, 10)  # dq_max < dt ddq_max at dt = 0.1: max_disturbance < 0
    assert max_disturbance(lim, 0.1)[0] < 0
    acc_bounds([0.0], [0.0], lim, 0.1, method="naive")
    with pytest.raises(DisturbanceError, match="exceeds the admissible maximum"):
        acc_bounds([0.0], [0.0], lim, 0.1)  # the viability method's guarantee is void here


@pytest.mark.parametrize("method", ["viability", "naive"])
def test_box_always_inside_the_acceleration_limits(method):
    rng = np.random.default_rng(9)
    qr = PANDA.q_max - PANDA.q_min
    q = rng.uniform(PANDA.q_min - 0.5 * qr, PANDA.q_max + 0.5 * qr, (20_000, 7))
    dq = rng.uniform(-2 * PANDA.dq_max, 2 * PANDA.dq_max, (20_000, 7))
    lo, hi = acc_bounds(q, dq, PANDA, 0.1, max_disturbance(PANDA, 0.1), method)
    assert (-PANDA.ddq_max <= lo).all() and (lo <= hi).all() and (hi <= PANDA.ddq_max).all()


# ------------------------------------------------------------------ API edges (issue 9)
def _bounds_and_state():
    bounds = AccelerationBounds(PANDA, 0.1)
    q = np.tile(0.5 * (PANDA.q_min + PANDA.q_max), (3, 1))
    return bounds, q, np.zeros((3, 7))


def test_out_aliasing_each_other_is_refused():
    bounds, q, dq = _bounds_and_state()
    buf = np.empty((3, 7))
    with pytest.raises(ValueError, match="out lower and upper to be distinct, non-overlapping"):
        bounds(q, dq, out=(buf, buf))


def test_out_overlapping_views_are_refused_and_untouched():
    bounds, q, dq = _bounds_and_state()
    big = np.full(3 * 7 + 7, 7.0)
    lo = big[: 3 * 7].reshape(3, 7)
    hi = big[7:].reshape(3, 7)  # overlaps lo by two rows
    with pytest.raises(ValueError, match="non-overlapping"):
        bounds(q, dq, out=(lo, hi))
    assert (big == 7.0).all()  # nothing written before the error


@pytest.mark.parametrize("which", ["q", "dq"])
def test_out_aliasing_an_input_is_refused(which):
    bounds, q, dq = _bounds_and_state()
    other = np.empty((3, 7))
    state = {"q": q, "dq": dq}
    with pytest.raises(ValueError, match=f"out lower not to overlap the input {which}"):
        bounds(q, dq, out=(state[which], other))


def test_read_only_out_is_a_clear_error():
    bounds, q, dq = _bounds_and_state()
    lo, hi = np.empty((3, 7)), np.full((3, 7), 3.0)
    hi.setflags(write=False)
    with pytest.raises(ValueError, match="out upper to be writeable, got a read-only array"):
        bounds(q, dq, out=(lo, hi))
    assert (hi == 3.0).all()


def test_out_must_be_a_pair():
    bounds, q, dq = _bounds_and_state()
    with pytest.raises(TypeError, match=r"out to be a tuple \(lower, upper\)"):
        bounds(q, dq, out=np.empty((3, 7)))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "bad", [np.zeros(7, complex), np.array([0.0] * 6 + [None], dtype=object), np.array(["0"] * 7)]
)
@pytest.mark.parametrize("which", ["q", "dq"])
def test_complex_object_or_string_state_is_a_type_error(bad, which):
    args = {"q": np.zeros(7), "dq": np.zeros(7)}
    args[which] = bad
    with pytest.raises(TypeError, match=f"Expected {which} to be real numbers"):
        acc_bounds(args["q"], args["dq"], PANDA, 0.1)
    with pytest.raises(TypeError, match=f"Expected {which} to be real numbers"):
        is_viable(args["q"], args["dq"], PANDA)


def test_integer_states_are_accepted():
    lo, hi = acc_bounds(np.zeros(1, int), np.zeros(1, np.int32), SINGLE, 0.1)
    assert (lo[0], hi[0]) == (-10.0, 10.0)


def test_validation_errors_leave_out_untouched():
    bounds, q, dq = _bounds_and_state()
    lo, hi = np.full((3, 7), 5.0), np.full((3, 7), 5.0)
    with pytest.raises(StateError):
        bounds(q[:, :6], dq[:, :6], out=(lo, hi))
    with pytest.raises(TypeError):
        bounds(q.astype(complex), dq, out=(lo, hi))
    assert (lo == 5.0).all() and (hi == 5.0).all()


def test_generic_definitions_numpy_backend_equals_the_compiled_kernel():
    """One source of truth: the numpy instantiation gives the kernel's numbers bitwise."""
    from safe_joint_env import _formulas

    rng = np.random.default_rng(5)
    qr = PANDA.q_max - PANDA.q_min
    q = rng.uniform(PANDA.q_min - 0.2 * qr, PANDA.q_max + 0.2 * qr, (5000, 7))
    dq = rng.uniform(-1.3 * PANDA.dq_max, 1.3 * PANDA.dq_max, (5000, 7))
    for recovery in ("safe", "paper"):
        obj = AccelerationBounds(PANDA, 0.1, max_disturbance(PANDA, 0.1), recovery=recovery)
        d = obj.detail(q, dq)
        lo, hi, viable = _kernel.joint_bounds_generic(
            np, q, dq, *obj._kparams[:5], 0.1, 10.0, False,
            brake=obj._kparams[_kernel.P_BRAKE], eps_q=obj._kparams[_kernel.P_EPSQ],
            eps_v2=obj._kparams[_kernel.P_EPSV2], eps_v=obj._kparams[_kernel.P_EPSV],
            paper=obj._kparams[_kernel.P_PAPER], ctol=obj._kparams[_kernel.P_CTOL],
        )  # fmt: skip
        np.testing.assert_array_equal(lo, d.lower)
        np.testing.assert_array_equal(hi, d.upper)
        np.testing.assert_array_equal(viable, d.viable)
    with pytest.raises(ValueError, match="missing"):
        _formulas.instantiate({"minimum": min})


@pytest.mark.parametrize("bad", [1.0 + 2.0j, np.array([1.0], dtype=object), "2", True])
def test_complex_or_object_limits_and_w_max_are_type_errors(bad):
    with pytest.raises(TypeError, match="Expected dq_max to be a float or an array of floats"):
        JointLimits(-1.0, 1.0, bad, 10.0)
    with pytest.raises(TypeError, match="Expected w_max to be a float or an array of floats"):
        acc_bounds([0.0], [0.0], SINGLE, 0.1, w_max=bad)
