"""The paper's experiments (Sec. IV): only the robust method keeps every bound."""

import numpy as np
import pytest

from safe_joint_env import max_disturbance
from safe_joint_env.paper import (
    BAXTER_DT,
    BAXTER_LIMITS,
    SINGLE_JOINT_DT,
    SINGLE_JOINT_LIMITS,
    baxter_test,
    single_joint_test,
)


def test_paper_parameters_are_admissible():
    np.testing.assert_allclose(max_disturbance(SINGLE_JOINT_LIMITS, SINGLE_JOINT_DT), [10 / 3])
    assert (0.33 * BAXTER_LIMITS.ddq_max <= max_disturbance(BAXTER_LIMITS, BAXTER_DT)).all()


@pytest.mark.parametrize("disturbance", ["uniform", "constant"])
def test_single_joint_robust_never_violates_nominal_does(disturbance):
    robust = single_joint_test("robust", disturbance, steps=10_000, seed=1).summary()
    assert robust["position_violation_steps"] == 0
    assert robust["velocity_violation_steps"] == 0
    assert robust["max_position_excess"] <= 1e-9
    nominal = single_joint_test("nominal", disturbance, steps=10_000, seed=1).summary()
    assert nominal["position_violation_steps"] > 0
    naive = single_joint_test("naive", disturbance, steps=10_000, seed=1).summary()
    assert naive["position_violation_steps"] > 0


def test_single_joint_robust_comes_close_to_the_limit():
    """Fig. 4/6: the robust joint approaches q_max (it is not trivially conservative)."""
    r = single_joint_test("robust", "constant", steps=200)
    assert r.q_hi.max() > 2.0 - 0.05
    np.testing.assert_array_less(r.q_hi, 2.0 + 1e-12)


def test_baxter_robust_keeps_every_bound_nominal_and_naive_do_not():
    robust = baxter_test("robust").summary()
    assert robust["position_violation_steps"] == 0 and robust["velocity_violation_steps"] == 0
    for method in ("nominal", "naive"):
        s = baxter_test(method).summary()
        assert s["position_violation_steps"] > 0, method
        assert s["velocity_violation_steps"] > 0, method  # Fig. 7-8: both limits broken


def test_baxter_only_joint_zero_is_driven_past_its_limit():
    r = baxter_test("naive")
    assert r.position_excess[:, 0].max() > 0.1
    assert r.position_excess[:, 1:].max() == 0.0


def test_bad_arguments():
    with pytest.raises(
        ValueError, match="Expected disturbance 'uniform' or 'constant', got 'pink'"
    ):
        single_joint_test("robust", "pink")  # type: ignore[arg-type]
    with pytest.raises(
        ValueError, match=r"Expected method to be one of \('naive', 'nominal', 'robust'\)"
    ):
        single_joint_test("safe")  # type: ignore[arg-type]
