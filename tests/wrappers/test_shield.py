import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import (
    AccelerationBounds,
    Constraint,
    JointLimits,
    JointLimitShield,
    envs,  # noqa: F401 - registers the ids
)
from tests.wrappers.stubs import RecordingIntegratorEnv

LIM2 = JointLimits([-1.0, -1.0], [1.0, 1.0], 1.5, 4.0)


def foreign(**kw):
    base = RecordingIntegratorEnv()
    return base, JointLimitShield(
        base, limits=LIM2, dt=0.05, state_fn=lambda e: e.unwrapped.state(), **kw
    )


def test_foreign_env_with_explicit_arguments_gets_the_clipped_action():
    base, env = foreign()
    env.reset(seed=0)
    bounds = AccelerationBounds(LIM2, 0.05)
    rng = np.random.default_rng(0)
    for _ in range(200):
        q, dq = base.state()
        lo, hi = bounds(q, dq)
        a = rng.uniform(-4, 4, 2).astype(np.float32)
        _, _, _, _, info = env.step(a)
        np.testing.assert_allclose(
            base.received[-1], np.clip(a.astype(np.float64), lo, hi), rtol=0, atol=1e-12
        )
        np.testing.assert_array_equal(info["shield_lower"], lo)
        assert ((base.q >= -1 - 1e-12) & (base.q <= 1 + 1e-12)).all()


def test_action_array_is_never_modified():
    _, env = foreign()
    env.reset(seed=0)
    a = np.array([4.0, -4.0], dtype=np.float32)
    before = a.copy()
    for _ in range(30):
        env.step(a)
    np.testing.assert_array_equal(a, before)


def test_project_env_discovered_without_arguments():
    env = JointLimitShield(gym.make("SafeJoint/PandaReach-v0"))
    u = env.unwrapped
    assert env.joint_limits is u.joint_limits and env.dt == u.dt
    assert env.action_space == u.action_space  # the agent keeps the env's space


def test_info_keys_and_constraint_codes():
    env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), w_max=1.0)
    env.reset(seed=0, options={"q0": [1.9], "dq0": [0.5]})
    _, r, _, _, info = env.step(np.array([1.0]))
    for k in ("shield_acc_proposed", "shield_acc_applied", "shield_lower", "shield_upper", "shield_action_applied",
              "shield_active_lower", "shield_active_upper"):  # fmt: skip
        assert info[k].shape == (1,), k
    assert info["shield_intervened"] is True
    assert (
        info["shield_acc_proposed"][0] == 10.0
        and info["shield_acc_applied"][0] == info["shield_upper"][0] < 10.0
    )
    assert info["shield_action_applied"][0] == pytest.approx(info["shield_acc_applied"][0] / 10.0)
    assert info["shield_correction"] == pytest.approx((10.0 - info["shield_acc_applied"][0]) / 10.0)
    assert info["shield_viable"] is True and info["shield_recovery"] is False
    assert info["shield_invalid_action"] is False
    assert JointLimitShield.constraint_names(info["shield_active_upper"])[0] in (
        "position",
        "viability",
    )
    assert r == info["reward_task"] and info["shield_penalty"] == 0.0


def test_no_intervention_far_from_limits():
    env = JointLimitShield(gym.make("SafeJoint/PlanarReach-v0"))
    env.reset(seed=0, options={"q0": [0.0, 0.0, 0.0], "dq0": [0.0, 0.0, 0.0]})
    _, _, _, _, info = env.step(np.array([0.1, -0.1, 0.2], np.float32))
    assert info["shield_intervened"] is False and info["shield_correction"] == 0.0
    assert (info["shield_active_upper"] == Constraint.ACCELERATION).all()


def test_scale_projection_maps_the_action_box_onto_the_safe_box():
    for a, side in ((1.0, "shield_upper"), (-1.0, "shield_lower")):
        env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), projection="scale")
        env.reset(seed=0, options={"q0": [1.8], "dq0": [1.0]})
        _, _, _, _, info = env.step(np.array([a]))
        assert info["shield_acc_applied"][0] == pytest.approx(info[side][0])
    env.reset(seed=0, options={"q0": [1.8], "dq0": [1.0]})
    _, _, _, _, info = env.step(np.array([0.0]))
    mid = 0.5 * (info["shield_lower"][0] + info["shield_upper"][0])
    assert info["shield_acc_applied"][0] == pytest.approx(mid)


def test_scale_projection_on_the_whole_range_leaves_commands_unchanged():
    """At rest mid-range the box is [-ddq_max, ddq_max]: scale is the identity, exactly."""
    env = JointLimitShield(gym.make("SafeJoint/PlanarReach-v0"), projection="scale")
    rng = np.random.default_rng(0)
    ddq = env.joint_limits.ddq_max
    for _ in range(200):
        env.reset(seed=0, options={"q0": [0.0, 0.0, 0.0], "dq0": [0.0, 0.0, 0.0]})
        a = rng.uniform(-1.5, 1.5, 3)
        _, info = env.shield(a)
        assert (info["shield_lower"] == -ddq).all() and (info["shield_upper"] == ddq).all()
        np.testing.assert_array_equal(info["shield_acc_applied"], np.clip(a * ddq, -ddq, ddq))
        assert info["shield_intervened"] == bool((np.abs(a) > 1.0).any())


def test_intervention_penalty_reported_separately():
    env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), intervention_penalty=2.0)
    env.reset(seed=0, options={"q0": [1.9], "dq0": [1.0]})
    _, r, _, _, info = env.step(np.array([1.0]))
    assert (
        info["shield_penalty"] == pytest.approx(2.0 * info["shield_correction"] ** 2)
        and info["shield_penalty"] > 0
    )
    assert r == pytest.approx(info["reward_task"] - info["shield_penalty"])


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_action_raise_or_brake(bad):
    base, env = foreign()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"Expected a finite action, got {bad} for joint 1"):
        env.step(np.array([0.0, bad]))
    assert base.received == []  # never reached the env
    base, env = foreign(on_invalid_action="brake")
    env.reset(seed=0)
    base.dq = np.array([1.0, -1.0])
    q, dq = base.state()
    lo, hi = AccelerationBounds(LIM2, 0.05)(q, dq)
    _, _, _, _, info = env.step(np.array([bad, 0.0]))
    assert info["shield_invalid_action"] is True
    np.testing.assert_array_equal(base.received[-1], [lo[0], hi[1]])  # oppose each velocity
    assert np.isfinite(base.received[-1]).all()


def test_step_before_reset_raises():
    _, env = foreign()
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        env.step(np.zeros(2))


def test_wrong_action_shape_raises():
    _, env = foreign()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"Expected action of shape \(2,\), got \(3,\)"):
        env.step(np.zeros(3))


def test_discrete_action_space_is_a_type_error():
    with pytest.raises(TypeError, match="JointLimitShield needs a Box action space, got Discrete"):
        JointLimitShield(gym.make("CartPole-v1"))


def test_missing_information_errors():
    base = RecordingIntegratorEnv()
    with pytest.raises(
        ValueError, match=r"cannot find the joint limits .* pass limits=JointLimits"
    ):
        JointLimitShield(base)
    with pytest.raises(ValueError, match=r"cannot find the control period .* pass dt="):
        JointLimitShield(base, limits=LIM2)
    with pytest.raises(ValueError, match=r"cannot read the joint state .* pass state_fn="):
        JointLimitShield(base, limits=LIM2, dt=0.05)
    with pytest.raises(TypeError, match="Expected limits to be a JointLimits, got dict"):
        JointLimitShield(base, limits={"q_min": 0}, dt=0.05)
    with pytest.raises(TypeError, match="Expected state_fn to be callable"):
        JointLimitShield(base, limits=LIM2, dt=0.05, state_fn=3)
    with pytest.raises(ValueError, match=r"Expected the action space to have shape \(1,\)"):
        JointLimitShield(base, limits=JointLimits(-1, 1, 1, 1), dt=0.05, state_fn=lambda e: (0, 0))
    with pytest.raises(
        ValueError, match=r"projection to be one of \('clip', 'scale'\), got 'project'"
    ):
        foreign(projection="project")
    with pytest.raises(
        ValueError, match=r"on_invalid_action to be one of \('raise', 'brake'\), got 'ignore'"
    ):
        foreign(on_invalid_action="ignore")
    with pytest.raises(ValueError, match="Pass both action_to_acc and acc_to_action"):
        foreign(action_to_acc=lambda a: a)
    with pytest.raises(ValueError, match="exceeds the admissible maximum"):
        foreign(w_max=10.0)


def test_torque_driven_mujoco_env_is_refused_naming_acceleration_control():
    pytest.importorskip("mujoco")
    for kwargs in ({}, {"dq_max": 10.0, "ddq_max": 50.0}):
        with pytest.raises(TypeError, match=r"Reacher-v5.*joint forces.*AccelerationControl"):
            JointLimitShield(gym.make("Reacher-v5"), **kwargs)
    with pytest.raises(TypeError, match="actions_are_accelerations=True"):
        JointLimitShield(
            gym.make("Reacher-v5"), limits=JointLimits([-3, -3], [3, 3], 10, 50), dt=0.02,
            state_fn=lambda e: (e.unwrapped.data.qpos[:2], e.unwrapped.data.qvel[:2]),
        )  # fmt: skip


def test_opt_in_mujoco_env_needs_dq_and_ddq_max_and_unlimited_joints_are_infinite():
    pytest.importorskip("mujoco")
    with pytest.raises(
        ValueError, match="dq_max and ddq_max are required for a MuJoCo env without joint_limits"
    ):
        JointLimitShield(gym.make("Reacher-v5"), actions_are_accelerations=True)
    env = JointLimitShield(
        gym.make("Reacher-v5"), dq_max=10.0, ddq_max=50.0, actions_are_accelerations=True
    )
    lim = env.joint_limits
    assert lim.names == ("joint0", "joint1")
    assert np.isinf(lim.q_min[0]) and np.isinf(lim.q_max[0])  # joint0 is unlimited
    np.testing.assert_allclose([lim.q_min[1], lim.q_max[1]], [-3.0, 3.0])
    assert env.dt == gym.make("Reacher-v5").unwrapped.dt
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(env.action_space.sample())
    assert info["shield_lower"].shape == (2,)


def test_custom_action_mapping():
    base = RecordingIntegratorEnv(amax=1.0)  # action = acc / 4 would be the user's convention
    env = JointLimitShield(
        base, limits=LIM2, dt=0.05, state_fn=lambda e: e.unwrapped.state(),
        action_to_acc=lambda a: 4.0 * a, acc_to_action=lambda acc: acc / 4.0,
    )  # fmt: skip
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, -1.0]))
    np.testing.assert_allclose(info["shield_acc_proposed"], [4.0, -4.0])
    np.testing.assert_allclose(base.received[-1], info["shield_acc_applied"] / 4.0)


def test_record_constructor_args_and_env_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = JointLimitShield(gym.make("SafeJoint/PlanarReach-v0"), w_max=0.5, projection="scale")
    spec = env.spec
    assert spec is not None
    kwargs = spec.additional_wrappers[-1].kwargs
    assert kwargs["w_max"] == 0.5 and kwargs["projection"] == "scale"
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
