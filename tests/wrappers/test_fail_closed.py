"""Safety checks fail closed: a measurement that is NaN, infinite, negative or malformed
never reads as "within budget" or "verified".

An env (or a wrapper below the shield) reports ``disturbance_w``, ``acc_error_max`` and
``acc_command`` in ``info``; these tests replace them by bad values on the way up.
"""

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import JointLimitMonitor, JointLimits, JointLimitShield, max_disturbance
from safe_joint_env.wrappers._budget import disturbance_over_budget
from tests.wrappers.stubs import AccelerationControlStub, RecordingIntegratorEnv

LIM = JointLimits(q_min=[-1.0, -2.0], q_max=[1.0, 2.0], dq_max=[2.0, 3.0], ddq_max=[10.0, 8.0])
BAD = [np.nan, np.inf, -np.inf]


class Tamper(gym.Wrapper):
    """Overwrites info keys after each step (a sensor or a layer reporting bad numbers)."""

    def __init__(self, env, **values):
        super().__init__(env)
        self.values = values

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        info.update(self.values)
        return obs, r, term, trunc, info


def _stack(**values):
    base = AccelerationControlStub(RecordingIntegratorEnv(n=2, dt=0.05), LIM)
    w = 0.5 * max_disturbance(LIM, 0.05)
    return JointLimitMonitor(JointLimitShield(Tamper(base, **values), w_max=w))


@pytest.mark.parametrize("bad", [*BAD, -5.0])
@pytest.mark.parametrize("where", [0, 1, None])
def test_a_bad_acc_error_max_is_over_budget_and_unverified(bad, where):
    e = np.zeros(2)
    e[slice(None) if where is None else where] = bad
    env = _stack(acc_error_max=e)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["disturbance_over_budget"] is True
    assert info["cost"] == 1.0 and env.totals["violation_steps"] == 1
    assert env.totals["disturbance_over_budget"] == 1


@pytest.mark.parametrize("bad", BAD)
def test_a_non_finite_disturbance_w_is_over_budget(bad):
    budget = np.array([1.0, 1.0])
    assert disturbance_over_budget({"disturbance_w": np.array([0.0, bad])}, budget) is True
    assert disturbance_over_budget({"disturbance_w": bad}, budget) is True
    assert disturbance_over_budget({"disturbance_w": np.array([0.5, -0.5])}, budget) is False
    assert disturbance_over_budget({"acc_error_max": np.array([0.5, 0.0])}, budget) is False
    assert disturbance_over_budget({"acc_error_max": np.array([-0.1, 0.0])}, budget) is True
    assert disturbance_over_budget({}, budget) is None


def test_the_integration_error_counts_as_the_acceleration_that_moves_as_far():
    """``q_zoh_error`` with the control period: ``2 |q_zoh_error| / dt^2`` on top of the rest."""
    budget, dt = np.array([1.0, 1.0]), 0.1
    z = np.array([0.0, -0.6 * dt * dt / 2])  # 0.6 rad/s^2 of joint 1, either sign
    info = {"acc_error_max": np.array([0.0, 0.3]), "q_zoh_error": z}
    assert disturbance_over_budget(info, budget, dt) is False  # 0.3 + 0.6 <= 1
    assert disturbance_over_budget(info, np.array([1.0, 0.85]), dt) is True
    assert disturbance_over_budget(info, np.array([1.0, 0.85])) is False  # no dt: not read
    assert disturbance_over_budget({**info, "disturbance_w": np.array([0.0, 0.2])}, budget, dt)
    for bad in BAD:
        bad_z = {**info, "q_zoh_error": np.array([bad, 0.0])}
        assert disturbance_over_budget(bad_z, budget, dt) is True
    assert disturbance_over_budget({"q_zoh_error": z}, budget, dt) is None  # not a budget report
    with pytest.raises(ValueError, match="info\\['q_zoh_error'\\]"):
        disturbance_over_budget({**info, "q_zoh_error": "0.1"}, budget, dt)


@pytest.mark.parametrize("key", ["disturbance_w", "acc_error_max"])
@pytest.mark.parametrize("value", ["0.1", ["a", "b"], np.zeros(3), {"x": 1}])
def test_malformed_measurements_are_errors_naming_the_key(key, value):
    with pytest.raises(ValueError, match=f"info\\['{key}'\\]"):
        disturbance_over_budget({key: value}, np.ones(2))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_acc_command_fails_the_executed_acceleration_check(bad):
    env = _stack(acc_command=np.array([0.0, bad]))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="the env executed acc_command"):
        env.step(np.zeros(2))


@pytest.mark.parametrize(
    ("key", "value"),
    [("joint_q_max", "high"), ("joint_q_max", np.zeros(5)), ("acc_error_max", "x"),
     ("joint_dq_abs_max", [None, None])],
)  # fmt: skip
def test_the_monitor_names_a_malformed_info_key(key, value):
    base = AccelerationControlStub(RecordingIntegratorEnv(n=2, dt=0.05), LIM)
    env = JointLimitMonitor(Tamper(base, **{key: value}))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"info\\['{key}'\\]"):
        env.step(np.zeros(2))


def test_the_vector_shield_fails_closed_too():
    from safe_joint_env import VectorJointLimitShield

    def make():
        return Tamper(AccelerationControlStub(RecordingIntegratorEnv(n=2, dt=0.05), LIM),
                      acc_error_max=np.array([np.nan, 0.0]))  # fmt: skip

    venv = gym.vector.SyncVectorEnv([make, make])
    venv = VectorJointLimitShield(venv, limits=LIM, dt=0.05, w_max=0.1,
                                  state_fn=lambda e: tuple(np.stack(x) for x in zip(*e.call("joint_state"), strict=True)))  # fmt: skip
    venv.reset(seed=0)
    _, _, _, _, infos = venv.step(np.zeros((2, 2)))
    assert infos["disturbance_over_budget"].tolist() == [True, True]


@pytest.mark.parametrize("value", [np.empty((0, 2)), [], np.zeros((3, 2))])
def test_empty_or_wider_measurements_are_errors(value):
    with pytest.raises(ValueError, match="info\\['acc_error_max'\\]"):
        disturbance_over_budget({"acc_error_max": value}, np.ones(2))


@pytest.mark.parametrize(
    "values",
    [
        {"joint_q_min": np.array([np.inf, 0.0]), "joint_q_max": np.array([-np.inf, 0.0])},
        {"joint_dq_abs_max": np.array([-np.inf, 0.0])},
        {"disturbance_w": np.array([np.inf, 0.0])},
        {"acc_realised_abs_max": np.array([np.nan, 0.0])},
    ],
)
def test_the_monitor_counts_infinite_reports_as_violations(values):
    from safe_joint_env.wrappers.monitor import step_excess

    base = AccelerationControlStub(RecordingIntegratorEnv(n=2, dt=0.05), LIM)
    env = JointLimitMonitor(Tamper(base, **values))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["cost"] == 1.0
    # the numpy reference agrees with the compiled step
    ex = step_excess({**info, **values}, LIM, None)
    for kind in ("position", "velocity", "acceleration"):
        np.testing.assert_array_equal(ex[kind], info[f"violation_{kind}"])
