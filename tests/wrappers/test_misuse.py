"""The wrappers must not be silently misused (issue 9) nor shield torques as accelerations (11)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import re

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import (
    AccelerationDisturbance,
    JointLimitMonitor,
    JointLimits,
    JointLimitShield,
    max_disturbance,
)
from tests.wrappers.stubs import AccelerationControlStub, RecordingIntegratorEnv

LIM2 = JointLimits([-1.0, -1.0], [1.0, 1.0], 1.5, 4.0)
WRAPPERS = {
    "shield": lambda env, **kw: JointLimitShield(env, **kw),
    "disturbance": lambda env, **kw: AccelerationDisturbance(env, 0.0, "uniform", **kw),
}


# ------------------------------------------------------------------------------------ dt
@pytest.mark.parametrize("which", sorted(WRAPPERS))
@pytest.mark.parametrize(("env_id", "wrong"), [("SafeJoint/PandaReach-v0", 0.01),
                                               ("SafeJoint/SingleJoint-v0", 0.05)])  # fmt: skip
def test_explicit_dt_other_than_the_control_period_is_refused(which, env_id, wrong):
    env = gym.make(env_id)
    period = env.unwrapped.dt
    with pytest.raises(ValueError, match=rf"dt={wrong} s differs from the env's control period"):
        WRAPPERS[which](env, dt=wrong)
    assert WRAPPERS[which](env, dt=period).dt == period  # the same value is fine


def test_dt_of_a_gymnasium_mujoco_env_is_checked_too():
    with pytest.raises(ValueError, match=r"control period env.unwrapped.dt=0.02 s"):
        JointLimitShield(
            gym.make("Reacher-v5"), dq_max=10.0, ddq_max=50.0, dt=0.05,
            actions_are_accelerations=True,
        )  # fmt: skip


# -------------------------------------------------------------------------------- limits
@pytest.mark.parametrize("which", sorted(WRAPPERS))
@pytest.mark.parametrize("field", ["q_min", "q_max", "dq_max", "ddq_max"])
def test_limits_looser_than_the_env_own_are_refused(which, field):
    env = gym.make("SafeJoint/PandaReach-v0")
    own = env.unwrapped.joint_limits
    values = {f: getattr(own, f).copy() for f in ("q_min", "q_max", "dq_max", "ddq_max")}
    values[field][3] += -1e-6 if field == "q_min" else 1e-6  # looser on joint 3 only
    looser = JointLimits(**values, names=own.names)
    with pytest.raises(
        ValueError, match=rf"limits.{field}=.* for {re.escape(own.label(3))} is looser"
    ):
        WRAPPERS[which](env, limits=looser)
    with pytest.raises(
        ValueError, match="limits has 2 joints but the env's own joint_limits has 7"
    ):
        WRAPPERS[which](env, limits=LIM2)


def test_tighter_limits_are_a_margin_and_the_env_gets_the_boxed_acceleration():
    """ddq_max halved: the env's action map is still its own (acc = action * its ddq_max)."""
    env0 = gym.make("SafeJoint/PandaReach-v0")
    own = env0.unwrapped.joint_limits
    mid = 0.5 * (own.q_min + own.q_max)
    half = 0.5 * (own.q_max - own.q_min)
    tight = JointLimits(mid - 0.8 * half, mid + 0.8 * half, 0.7 * own.dq_max, 0.5 * own.ddq_max)
    env = JointLimitMonitor(JointLimitShield(env0, limits=tight), tight)
    env.reset(seed=0)
    for _ in range(300):
        a = np.where(env.unwrapped.joint_state()[1] >= 0, 1.0, -1.0)  # drive into the limits
        _, _, term, trunc, info = env.step(a)
        np.testing.assert_allclose(info["acc_command"], info["shield_acc_applied"], rtol=1e-12)
        assert (np.abs(info["acc_command"]) <= tight.ddq_max * (1 + 1e-12)).all()
        if term or trunc:
            env.reset()
    assert env.totals["violation_steps"] == 0, env.max_excess  # the tighter limits hold


# --------------------------------------------------------------------- custom action maps
def _foreign(wrapper, **kw):
    base = RecordingIntegratorEnv()
    common = {"limits": LIM2, "dt": 0.05, "state_fn": lambda e: e.unwrapped.state()}
    if wrapper == "shield":
        return base, JointLimitShield(base, **common, **kw)
    return base, AccelerationDisturbance(base, 0.5, "uniform", **common, **kw)


@pytest.mark.parametrize("wrapper", ["shield", "disturbance"])
def test_custom_maps_that_do_not_round_trip_are_refused(wrapper):
    with pytest.raises(
        ValueError, match=r"action_to_acc\(acc_to_action\(-4.0\)\) = -8.0 for joint 0"
    ):
        _foreign(wrapper, action_to_acc=lambda a: 4.0 * a, acc_to_action=lambda acc: acc / 2.0)
    with pytest.raises(
        ValueError, match=r"acc_to_action\(-4.0\) gave nan for joint 0 at construction"
    ):
        _foreign(wrapper, action_to_acc=lambda a: a, acc_to_action=lambda acc: acc * np.nan)
    with pytest.raises(
        ValueError, match=r"expected acc_to_action to return shape \(2,\), got \(\)"
    ):
        _foreign(wrapper, action_to_acc=lambda a: a, acc_to_action=lambda acc: 0.0)
    with pytest.raises(TypeError, match="Expected action_to_acc to be callable"):
        _foreign(wrapper, action_to_acc=3, acc_to_action=lambda acc: acc)


@pytest.mark.parametrize("wrapper", ["shield", "disturbance"])
def test_a_non_finite_applied_action_never_reaches_the_env(wrapper):
    def to_action(acc):  # fine at the probes (-4, 0, 4), NaN in between
        acc = np.asarray(acc, dtype=np.float64)
        return np.where((np.abs(acc) > 0.5) & (np.abs(acc) < 3.0), np.nan, acc / 4.0)

    base, env = _foreign(
        wrapper, action_to_acc=lambda a: 4.0 * np.asarray(a), acc_to_action=to_action
    )
    env.reset(seed=0)
    with pytest.raises(
        ValueError, match=r"acc_to_action\(.*\) gave nan for joint 0: the action passed"
    ):
        env.step(np.array([0.25, 0.0]))  # 1 rad/s^2 (within the box, no disturbance beyond 0.5)
    assert base.received == []


# ---------------------------------------------------- disturbance budget and recovery rate
def _stub_stack(error, w_shield, acc_cap=np.inf):
    base = RecordingIntegratorEnv()
    ctrl = AccelerationControlStub(base, LIM2, error=error, acc_cap=acc_cap)
    return JointLimitMonitor(JointLimitShield(ctrl, w_max=w_shield))


@pytest.mark.parametrize(("error", "w_shield", "over"), [(0.3, 0.3, False), (0.3, 0.2, True),
                                                         (0.0, 0.0, False), (0.1, 0.0, True)])  # fmt: skip
def test_realised_error_over_the_budget_is_reported(error, w_shield, over):
    env = _stub_stack([0.0, error], w_shield)
    env.reset(seed=0)
    for _ in range(10):
        _, _, _, _, info = env.step(np.array([0.3, -0.2]))
        assert info["disturbance_over_budget"] is over
    assert env.totals["disturbance_over_budget"] == (10 if over else 0)


def test_disturbance_wrapper_beyond_the_shield_budget_counts_per_episode():
    base = gym.make("SafeJoint/SingleJoint-v0")
    u = base.unwrapped
    w = max_disturbance(u.joint_limits, u.dt)
    nominal = JointLimitMonitor(JointLimitShield(AccelerationDisturbance(base, w, "constant")))
    robust = JointLimitMonitor(
        JointLimitShield(
            AccelerationDisturbance(gym.make("SafeJoint/SingleJoint-v0"), w, "constant"), w_max=w
        )
    )
    for env, expected in ((nominal, 50), (robust, 0)):
        env.reset(seed=0)
        done = False
        while not done:
            _, _, term, trunc, info = env.step(env.action_space.sample())
            done = term or trunc
        assert info["episode_disturbance_over_budget"] == expected
    # Without any disturbance report the flag is absent (nothing to compare).
    env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"))
    env.reset(seed=0)
    assert "disturbance_over_budget" not in env.step(np.zeros(1))[4]


def test_recovery_steps_are_reported_per_step_and_per_episode():
    env = JointLimitMonitor(
        JointLimitShield(gym.make("SafeJoint/SingleJoint-v0", max_episode_steps=5))
    )
    env.reset(seed=0, options={"q0": [1.9], "dq0": [4.0]})  # cannot stop before q_max: not viable
    _, _, _, _, info = env.step(np.zeros(1))
    assert info["shield_recovery"] is True and info["shield_viable"] is False
    n_rec = 1
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(1))
        n_rec += int(info["shield_recovery"])
        done = term or trunc
    assert info["episode_recovery_steps"] == n_rec >= 1
    assert env.totals["recovery_steps"] == n_rec
    env.reset(seed=0, options={"q0": [0.0], "dq0": [0.0]})
    for _ in range(5):
        _, _, _, _, info = env.step(np.zeros(1))
    assert info["episode_recovery_steps"] == 0


# ------------------------------------------------------ contract on a wrapper, realised acc
def test_contract_is_found_on_a_wrapper_of_the_stack():
    base = RecordingIntegratorEnv()
    ctrl = AccelerationControlStub(base, LIM2)
    env = JointLimitShield(gym.wrappers.TimeLimit(ctrl, 20))  # contract below a Gymnasium wrapper
    assert env.joint_limits is LIM2 and env.dt == 0.05
    env.reset(seed=0)
    base.q = np.array([0.95, -0.95])
    base.dq = np.array([1.0, -1.0])
    _, _, _, _, info = env.step(np.array([1.0, -1.0]))
    assert info["shield_intervened"] is True
    np.testing.assert_allclose(base.received[-1], info["shield_acc_applied"], rtol=1e-12)
    mon = JointLimitMonitor(env)
    assert mon.joint_limits is LIM2


def test_monitor_checks_the_realised_acceleration_and_counts_torque_saturation():
    env = _stub_stack([0.0, 0.5], 0.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 1.0]))  # joint 1 commanded at ddq_max, realised +0.5
    assert info["acc_command"][1] == 4.0
    np.testing.assert_allclose(info["violation_acceleration"], [0.0, 0.5])
    assert info["cost"] == 1.0 and info["violation_torque"].tolist() == [0.0, 0.0]

    env = _stub_stack(0.0, 0.0, acc_cap=2.0)  # the actuators reach only 2 of 4 rad/s^2
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.25, -0.75]))  # 1 rad/s^2 is fine, -3 saturates
    assert info["violation_torque"].tolist() == [0.0, 1.0] and info["cost"] == 1.0
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["cost"] == 0.0
    assert env.totals["torque"] == 1 and env.totals["violation_steps"] == 1


def test_monitor_torque_kind_in_the_episode_summary():
    base = RecordingIntegratorEnv()
    env = JointLimitMonitor(
        gym.wrappers.TimeLimit(AccelerationControlStub(base, LIM2, acc_cap=1.0), 3)
    )
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, trunc, info = env.step(np.array([0.5, 0.0]))
    assert trunc and info["episode_violations_torque"] == 3 and info["episode_violation_steps"] == 3


# ----------------------------------------------------------------- refusal of torque envs
@pytest.mark.parametrize("env_id", ["Reacher-v5", "Pusher-v5"])
def test_every_shield_refuses_a_torque_env(env_id):
    pytest.importorskip("mujoco")
    with pytest.raises(TypeError, match=rf"{env_id}.*AccelerationControl"):
        JointLimitShield(gym.make(env_id), dq_max=10.0, ddq_max=50.0)
    with pytest.raises(TypeError, match=rf"{env_id}.*AccelerationControl"):
        AccelerationDisturbance(gym.make(env_id), 1.0, dq_max=10.0, ddq_max=50.0)
    # The monitor only watches: it needs the limits, not the action semantics.
    mon = JointLimitMonitor(gym.make(env_id), dq_max=10.0, ddq_max=50.0)
    assert mon.joint_limits.n == gym.make(env_id).action_space.shape[0]


def test_deepcopied_shield_reads_its_own_env_through_an_overridden_joint_state():
    import copy

    from safe_joint_env.envs import SingleJointEnv

    class Offset(SingleJointEnv):  # no live views: the shield reads joint_state() copies
        def joint_state(self):
            q, dq = super().joint_state()
            return q + 0.0, dq

    sh = JointLimitShield(Offset())
    sh.reset(seed=0, options={"q0": [0.0], "dq0": [0.0]})
    clone = copy.deepcopy(sh)
    clone.unwrapped.set_joint_state([1.99], [3.0])
    assert clone.shield(np.array([1.0]))[1]["shield_upper"][0] == -10.0
    assert sh.shield(np.array([1.0]))[1]["shield_upper"][0] == 10.0


def test_a_state_fn_of_the_wrong_shape_is_a_clear_error():
    base = RecordingIntegratorEnv()
    env = JointLimitShield(
        base, limits=LIM2, dt=0.05, state_fn=lambda e: (np.zeros(3), np.zeros(3))
    )
    with pytest.raises(
        ValueError, match=r"joint state \(q, dq\) to have shape \(2,\) each, got \(3,\)"
    ):
        env.reset(seed=0)


def test_explicit_limits_with_unlimited_joints_compare_without_warnings():
    import warnings

    from safe_joint_env import JointLimits
    from safe_joint_env.wrappers._contract import check_not_looser

    own = JointLimits([-np.inf, -1.0], [np.inf, 1.0], 2.0, 10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_not_looser(JointLimits([-np.inf, -0.5], [np.inf, 0.5], 2.0, 10.0), own, "shield")
        with pytest.raises(ValueError, match="q_max=inf for joint 1"):
            check_not_looser(JointLimits([-np.inf, -1.0], [np.inf, np.inf], 2.0, 10.0), own, "s")


def test_custom_maps_that_disagree_with_the_env_are_refused_at_the_first_step():
    # A consistent round trip, but the env maps actions linearly: the box would be meaningless.
    env = JointLimitShield(
        gym.make("SafeJoint/SingleJoint-v0"),
        action_to_acc=lambda a: 10 * a**3,
        acc_to_action=lambda x: np.cbrt(x / 10),
    )
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"applied 7\.29.* executed acc_command=9\.0"):
        env.step(np.array([0.9]))


def test_the_executed_command_check_accepts_a_disturbance_below_the_shield():
    base = gym.make("SafeJoint/PlanarReach-v0")
    w = max_disturbance(base.unwrapped.joint_limits, base.unwrapped.dt)
    env = JointLimitShield(AccelerationDisturbance(base, w_max=w, kind="uniform"), w_max=w)
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())


@pytest.mark.parametrize("info_mode", ["full", "lean"])
@pytest.mark.parametrize("method", ["viability", "naive"])
def test_recovery_is_reported_only_by_the_viability_method(method, info_mode):
    # The same non-viable state: the viability shield recovers, the naive clip does not.
    env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), method=method, info=info_mode)
    env.reset(seed=0, options={"q0": [1.9], "dq0": [4.0]})
    info = env.step(np.zeros(1))[4]
    assert info["shield_viable"] is False
    assert info["shield_recovery"] is (method == "viability")


@pytest.mark.parametrize("bad", ["0.05", b"0.05", True, [0.05]])
def test_dt_of_the_wrong_type_is_a_type_error_in_every_wrapper(bad):
    from safe_joint_env import VectorJointLimitShield

    lim = JointLimits(-1.0, 1.0, 2.0, 10.0)
    env = RecordingIntegratorEnv(n=1)
    with pytest.raises(TypeError, match="expected dt to be a float"):
        JointLimitShield(env, limits=lim, dt=bad, state_fn=lambda e: e.unwrapped.state())
    venv = gym.vector.SyncVectorEnv([lambda: RecordingIntegratorEnv(n=1)])
    with pytest.raises(TypeError, match="expected dt to be a float"):
        VectorJointLimitShield(
            venv, limits=lim, dt=bad, state_fn=lambda e: (np.zeros((1, 1)), np.zeros((1, 1)))
        )


def test_a_stale_state_fn_is_refused_where_the_env_reads_its_own_state():
    lim = JointLimits([-1.0, -2.0], [1.0, 2.0], [2.0, 3.0], [10.0, 8.0])
    env = AccelerationControlStub(RecordingIntegratorEnv(n=2, dt=0.05), lim)
    frozen = (np.zeros(2), np.zeros(2))
    sh = JointLimitShield(env, w_max=0.1, state_fn=lambda e: frozen)  # always the same state
    sh.reset(seed=0)
    with pytest.raises(ValueError, match="state_fn must return the env's current state"):
        sh.step(np.full(2, 0.5))
    live = JointLimitShield(env, w_max=0.1, state_fn=lambda e: e.get_wrapper_attr("joint_state")())
    live.reset(seed=0)
    for _ in range(5):
        live.step(np.full(2, 0.5))  # the env's own state: accepted
