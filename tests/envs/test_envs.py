import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from safe_joint_env.envs import ModelError, ReachEnv
from safe_joint_env.envs.models import (
    ASSETS,
    PANDA_DDQ_MAX,
    PANDA_JOINTS,
    panda_urdf,
    urdf_joint_limits,
)

from safe_joint_env import JointLimits, envs, is_viable, max_disturbance
from safe_joint_env.kinematics import step_extremes

IDS = list(envs.ENV_IDS)


@pytest.fixture(params=IDS)
def env_id(request):
    return request.param


def make(env_id, **kw):
    return gym.make(env_id, disable_env_checker=True, **kw)


def test_registered_with_time_limits():
    steps = {eid: gym.spec(eid).max_episode_steps for eid in IDS}
    assert steps == {
        "SafeJoint/SingleJoint-v0": 50,
        "SafeJoint/PlanarReach-v0": 100,
        "SafeJoint/PandaReach-v0": 100,
    }


@pytest.mark.parametrize("dynamics", ["kinematic", "torque"])
def test_gymnasium_and_sb3_env_checkers(env_id, dynamics):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, dynamics=dynamics).unwrapped
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(make(env_id, dynamics=dynamics), warn=False)


def test_contract(env_id):
    env = make(env_id, observation="raw")
    u = env.unwrapped
    n = u.joint_limits.n
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (n,), np.float32)
    assert isinstance(u.joint_limits, JointLimits)
    assert u.dt == pytest.approx(u.model.opt.timestep * u.frame_skip)
    env.reset(seed=0)
    q, _ = u.joint_state()
    q[:] = 99.0  # a copy
    assert not np.any(u.joint_state()[0] == 99.0)
    obs, *_ = env.step(np.zeros(n, np.float32))
    assert obs.shape == (2 * n + 9,) and obs.dtype == np.float64
    np.testing.assert_array_equal(obs[:n], u.joint_state()[0])
    np.testing.assert_array_equal(obs[n : 2 * n], u.joint_state()[1])
    np.testing.assert_allclose(obs[-3:], obs[-6:-3] - obs[-9:-6])


@pytest.mark.parametrize("scale", [0.3, -1.0, 2.5])
def test_kinematic_step_is_exact_zero_order_hold_without_clipping(env_id, scale):
    env = make(env_id)
    u = env.unwrapped
    env.reset(seed=1)
    q, dq = u.joint_state()
    n = u.joint_limits.n
    action = np.full(n, scale)
    _, _, _, _, info = env.step(action)
    a = scale * u.joint_limits.ddq_max
    q1, dq1 = u.joint_state()
    dt = u.dt
    np.testing.assert_allclose(q1, q + dt * dq + 0.5 * dt * dt * a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dq1, dq + dt * a, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(info["acc_command"], a)
    ext = step_extremes(q, dq, a, dt)
    np.testing.assert_array_equal(info["joint_q_min"], ext.q_min)
    np.testing.assert_array_equal(info["joint_q_max"], ext.q_max)
    np.testing.assert_array_equal(info["joint_dq_abs_max"], ext.dq_abs_max)


def test_overshoot_inside_a_step_is_reported():
    env = make("SafeJoint/SingleJoint-v0")
    env.reset(seed=0, options={"q0": [1.5], "dq0": [4.0]})
    # Braking at -10 rad/s^2 from 4 rad/s turns at t = 0.4 s: one 0.1 s step ends moving up.
    _, _, _, _, info = env.step(np.array([-1.0]))
    assert info["joint_q_max"][0] == pytest.approx(1.5 + 0.4 - 0.05)
    # Turn within the step: dq = 0.5, a = -10: vertex at t = 0.05 s, q = 1.5 + 0.0125.
    env.reset(seed=0, options={"q0": [1.5], "dq0": [0.5]})
    _, _, _, _, info = env.step(np.array([-1.0]))
    assert info["joint_q_max"][0] == pytest.approx(1.5125)
    assert env.unwrapped.joint_state()[0][0] < 1.5125


def test_no_end_stops_violations_are_visible(env_id):
    env = make(env_id)
    u = env.unwrapped
    env.reset(seed=0)
    for _ in range(40):
        env.step(np.ones(u.joint_limits.n))
    q, _ = u.joint_state()
    assert (q > u.joint_limits.q_max).any()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(env_id, bad):
    env = make(env_id)
    env.reset(seed=0)
    n = env.unwrapped.joint_limits.n
    a = np.zeros(n)
    a[-1] = bad
    with pytest.raises(ValueError, match=rf"Expected a finite action, got {bad} for joint {n - 1}"):
        env.step(a)


def test_wrong_action_shape_raises(env_id):
    env = make(env_id)
    env.reset(seed=0)
    n = env.unwrapped.joint_limits.n
    with pytest.raises(ValueError, match=rf"Expected action of shape \({n},\), got \({n + 1},\)"):
        env.step(np.zeros(n + 1))


def test_reward_is_sum_of_terms_and_success(env_id):
    env = make(env_id)
    u = env.unwrapped
    _, info0 = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        _, r, _, _, info = env.step(rng.uniform(-1, 1, u.joint_limits.n))
        assert r == pytest.approx(
            info["reward_dist"] + info["reward_ctrl"] + info["reward_success"]
        )
        assert info["reward_dist"] == pytest.approx(-info["distance"])
        assert info["is_success"] == (info["distance"] < u.success_threshold)
    # Put the arm on the target configuration: success and the bonus.
    env.reset(seed=3, options={"q0": info0["target_q"], "dq0": np.zeros(u.joint_limits.n)})
    _, r, _, _, info = env.step(np.zeros(u.joint_limits.n))
    assert info["is_success"] and info["reward_success"] == u.success_bonus


def test_reset_seeded_reproducible_and_viable(env_id):
    env = make(env_id)
    u = env.unwrapped
    o1, _ = env.reset(seed=42)
    o2, _ = env.reset(seed=42)
    np.testing.assert_array_equal(o1, o2)
    o3, _ = env.reset(seed=43)
    assert not np.array_equal(o1, o3)
    w = np.maximum(max_disturbance(u.joint_limits, u.dt), 0)
    for s in range(50):
        env.reset(seed=s)
        q, dq = u.joint_state()
        assert is_viable(q, dq, u.joint_limits, w).all()
    _, info = env.reset(seed=5)
    np.testing.assert_allclose(u.target, u.ee_position_at(info["target_q"]))


def test_legacy_targets_often_need_joints_near_limits(env_id):
    env = make(env_id, near_limit_fraction=None)
    near = np.mean([env.reset(seed=s)[1]["near_limit_target"] for s in range(300)])
    n = env.unwrapped.joint_limits.n
    assert near == pytest.approx(1 - 0.8**n, abs=0.1)  # uniform draws over the full ranges


def test_render_rgb_array_headless(env_id):
    env = make(env_id, render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image
    env.close()


@pytest.mark.parametrize("env_id_t", IDS)
def test_torque_mode_exact_inverse_dynamics_and_euler_position_error(env_id_t):
    env = make(env_id_t, dynamics="torque")
    u = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, u.joint_limits.n)
    _, dq = u.joint_state()
    _, _, _, _, info = env.step(a)
    assert info["acc_error_max"].max() < 1e-8
    # Semi-implicit Euler: end position error = dt * h * acc / 2 exactly.
    acc = a * u.joint_limits.ddq_max
    np.testing.assert_allclose(
        info["q_zoh_error"], u.dt * u.model.opt.timestep * acc / 2, atol=1e-9
    )
    _, dq1 = u.joint_state()
    np.testing.assert_allclose(dq1, dq + u.dt * acc, atol=1e-8)


def test_torque_mode_model_error_is_a_disturbance():
    env = make(
        "SafeJoint/PandaReach-v0",
        dynamics="torque",
        model_error=ModelError(mass_scale=1.2, inertia_scale=1.2),
    )
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(7))
    assert info["acc_error_max"].max() > 0.1  # gravity compensation is now wrong
    with pytest.raises(ValueError, match="model_error only applies to dynamics='torque'"):
        make("SafeJoint/PandaReach-v0", model_error={"mass_scale": 1.1})
    with pytest.raises(ValueError, match=r"ModelError.mass_scale to be finite and > 0, got -1"):
        ModelError(mass_scale=-1)


def test_panda_limits_urdf_match_datasheet():
    """Position and velocity limits from the URDF agree with the Franka datasheet."""
    urdf = urdf_joint_limits(panda_urdf(), PANDA_JOINTS)
    np.testing.assert_allclose(
        urdf["lower"], [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
    )
    np.testing.assert_allclose(
        urdf["upper"], [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
    )
    np.testing.assert_allclose(urdf["velocity"], [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(urdf["effort"], [87] * 4 + [12] * 3)
    lim = gym.make("SafeJoint/PandaReach-v0").unwrapped.joint_limits
    np.testing.assert_array_equal(lim.ddq_max, PANDA_DDQ_MAX)
    assert lim.names == PANDA_JOINTS
    u = gym.make("SafeJoint/PandaReach-v0").unwrapped
    assert u.model.nq == 7 and u.model.nv == 7  # fingers welded


def test_panda_takes_the_users_limits():
    """``limits=`` replaces the datasheet limits, and the action scale follows them."""
    lim = envs.panda_limits()
    slow = JointLimits(lim.q_min, lim.q_max, 0.1 * lim.dq_max, 0.05 * lim.ddq_max, names=lim.names)
    u = gym.make("SafeJoint/PandaReach-v0", limits=slow).unwrapped
    assert u.joint_limits == slow
    u.reset(seed=0)
    _, _, _, _, info = u.step(np.ones(7, dtype=np.float32))
    np.testing.assert_allclose(info["acc_command"], slow.ddq_max)


def test_generic_reach_env_from_mjcf(tmp_path):
    xml = tmp_path / "two_link.xml"
    xml.write_text(
        """<mujoco><worldbody><body name="a"><joint name="j1" axis="0 0 1" range="-1 1"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
        <body name="b" pos="0.3 0 0"><joint name="j2" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/><body name="tip" pos="0.2 0 0"/>
        </body></body></worldbody></mujoco>"""
    )
    env = ReachEnv(
        xml, ["j1", "j2"], "tip", dq_max=[1.0, 2.0], ddq_max=5.0, control_dt=0.04, timestep=0.004
    )
    lim = env.joint_limits
    np.testing.assert_array_equal(lim.q_min, [-1.0, -np.inf])  # j2 is unlimited
    assert env.frame_skip == 10 and env.dt == pytest.approx(0.04)
    gym_check_env(env, skip_render_check=True)
    with pytest.raises(ValueError, match="dq_max and ddq_max required when limits is None"):
        ReachEnv(xml, ["j1", "j2"], "tip")
    with pytest.raises(
        ValueError, match=r"No joint named 'j3' in the model; joints are \['j1', 'j2'\]"
    ):
        ReachEnv(xml, ["j3"], "tip", dq_max=1, ddq_max=1)
    with pytest.raises(ValueError, match="No site or body named 'hand'"):
        ReachEnv(xml, ["j1"], "hand", dq_max=1, ddq_max=1)
    with pytest.raises(
        ValueError, match=r"control_dt to be a multiple of timestep=0.004 s, got 0.01"
    ):
        ReachEnv(xml, ["j1"], "tip", dq_max=1, ddq_max=1, control_dt=0.01, timestep=0.004)
    with pytest.raises(
        ValueError, match=r"dynamics to be one of \('kinematic', 'torque'\), got 'pd'"
    ):
        ReachEnv(xml, ["j1"], "tip", dq_max=1, ddq_max=1, dynamics="pd")
    with pytest.raises(ValueError, match=r"Expected limits for 1 joints"):
        ReachEnv(xml, ["j1"], "tip", limits=JointLimits([-1, -1], [1, 1], 1, 1))
    with pytest.raises(FileNotFoundError, match="No robot model at"):
        ReachEnv(tmp_path / "missing.xml", ["j1"], "tip", dq_max=1, ddq_max=1)


def test_assets_exist():
    assert (ASSETS / "single_joint.xml").is_file() and (ASSETS / "planar_arm.xml").is_file()


def test_action_overflowing_to_inf_raises():
    env = make("SafeJoint/SingleJoint-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"Expected action \* ddq_max to be finite"):
        env.step(np.array([1.7e308]))


@pytest.mark.parametrize("model_error", [None, ModelError(1.05, 1.05)])
def test_compiled_torque_substeps_equal_the_python_loop(model_error):
    from safe_joint_env.envs import _substeps

    if not _substeps.AVAILABLE:
        pytest.skip("compiled substeps unavailable on this platform")
    a, b = (
        make("SafeJoint/PandaReach-v0", dynamics="torque", model_error=model_error).unwrapped
        for _ in range(2)
    )
    assert a._physics.compiled
    b._physics.compiled = False
    a.reset(seed=3)
    b.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(20):
        act = rng.uniform(-1, 1, 7)
        _, _, _, _, ia = a.step(act)
        _, _, _, _, ib = b.step(act)
        np.testing.assert_allclose(a.joint_state()[0], b.joint_state()[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ia["acc_error_max"], ib["acc_error_max"], rtol=0, atol=1e-9)


# --------------------------------------------------------------- hardening (issue 9)
@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("how", ["acceleration", "velocity"])
def test_torque_instability_terminates_with_flag_not_silent_reset(
    tmp_path, monkeypatch, compiled, how
):
    from safe_joint_env.envs import _substeps

    from safe_joint_env import JointLimitMonitor

    if compiled and not _substeps.AVAILABLE:
        pytest.skip("compiled substeps unavailable on this platform")
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    env = JointLimitMonitor(make("SafeJoint/PlanarReach-v0", dynamics="torque", action_limit=1e12))
    u = env.unwrapped
    u._physics.compiled = compiled and u._physics.compiled
    env.reset(seed=0)
    for _ in range(3):  # away from t = 0 and from the default pose
        _, _, term, _, info = env.step(np.full(3, 0.5))
        assert not term and not info["physics_unstable"]
    if how == "acceleration":
        action = np.array([1e11, 0.0, 0.0])  # qacc 8e11 > MuJoCo's 1e10
    else:
        q, _ = u.joint_state()
        u.set_joint_state(q, [2e10, 0.0, 0.0])  # qvel past MuJoCo's 1e10
        action = np.zeros(3)
    _, _, term, trunc, info = env.step(action)
    assert term and not trunc and info["physics_unstable"]
    assert np.isnan(info["joint_q_max"]).all() and np.isnan(info["acc_error_max"]).all()
    assert info["cost"] == 1.0 and info["episode_violation_steps"] == 1  # counted, not hidden
    with pytest.raises(gym.error.ResetNeeded, match="became unstable"):
        env.step(np.zeros(3))
    env.reset(seed=1)
    _, _, term, _, info = env.step(np.zeros(3))
    assert not term and not info["physics_unstable"]


def test_torque_instability_can_raise(tmp_path, monkeypatch):
    from safe_joint_env.envs.reach import PhysicsUnstableError

    monkeypatch.chdir(tmp_path)
    env = make(
        "SafeJoint/SingleJoint-v0", dynamics="torque", action_limit=1e12, on_unstable="raise"
    )
    env.reset(seed=0)
    with pytest.raises(PhysicsUnstableError, match="MuJoCo reset the simulation"):
        env.step(np.array([1e11]))


def test_torque_instability_detected_on_the_first_substep_after_reset(tmp_path, monkeypatch):
    # The clock alone cannot see this one (the reset lands where the step would end).
    monkeypatch.chdir(tmp_path)
    env = make("SafeJoint/SingleJoint-v0", dynamics="torque", action_limit=1e12)
    env.reset(seed=0)
    *_, term, _, info = env.step(np.array([1e11]))
    assert term and info["physics_unstable"]


def test_no_instability_flag_in_ordinary_torque_episodes(env_id):
    env = make(env_id, dynamics="torque")
    n = env.unwrapped.n_joints
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        _, _, term, _, info = env.step(rng.uniform(-1.5, 1.5, n))
        assert not term and info["physics_unstable"] is False


def test_kinematic_overflow_is_flagged():
    env = make("SafeJoint/SingleJoint-v0")
    u = env.unwrapped
    env.reset(seed=0)
    u.set_joint_state([0.0], [1.7e308])
    *_, term, _, info = env.step(np.array([1e307]))
    assert term and info["physics_unstable"]


def test_torque_mode_refuses_accelerations_far_beyond_ddq_max():
    env = make("SafeJoint/PlanarReach-v0", dynamics="torque")
    env.reset(seed=0)
    env.step(np.array([0.0, -10.0, 10.0]))  # at the limit: accepted
    with pytest.raises(
        ValueError,
        match=r"Expected \|action\| <= action_limit=10 \(x ddq_max\) in torque mode, got -11.0 "
        r"for joint 1 \('joint2'\)",
    ):
        env.step(np.array([0.0, -11.0, 0.0]))
    kin = make("SafeJoint/PlanarReach-v0")
    kin.reset(seed=0)
    kin.step(np.array([0.0, -11.0, 0.0]))  # kinematic mode is exact for any finite command
    with pytest.raises(ValueError, match=r"Expected action_limit >= 1"):
        make("SafeJoint/PlanarReach-v0", action_limit=0.5)
    with pytest.raises(ValueError, match=r"on_unstable to be one of \('terminate', 'raise'\)"):
        make("SafeJoint/PlanarReach-v0", on_unstable="ignore")


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"q0": [0.0, 0.0]}, r"Expected options\['q0'\] to have shape \(3,\), got \(2,\)"),
        ({"dq0": [[0.0, 0.0, 0.0]]}, r"options\['dq0'\] to have shape \(3,\), got \(1, 3\)"),
        (
            {"dq0": [0.0, np.nan, 0.0]},
            r"Expected options\['dq0'\] to be finite, got nan for joint 1 \('joint2'\)",
        ),
        (
            {"q0": [0.0, 0.0, np.inf]},
            r"Expected options\['q0'\] to be finite, got inf for joint 2 \('joint3'\)",
        ),
        (
            {"target_q": [0.0, 2.5, 0.0]},
            r"options\['target_q'\] within the position limits, got 2.5 for joint 1 \('joint2'\), "
            r"limits \[-2.2, 2.2\]",
        ),
        ({"target_q": ["a", 0, 0]}, r"Expected options\['target_q'\] to be an array of 3 floats"),
        ({"q_0": [0.0, 0.0, 0.0]}, r"Unknown reset option\(s\) \['q_0'\]"),
    ],
)
def test_reset_options_are_validated(options, match):
    env = make("SafeJoint/PlanarReach-v0")
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_reset_options_outside_limits_allowed_for_state_but_bounded_in_torque_mode():
    env = make("SafeJoint/PlanarReach-v0")
    env.reset(seed=0, options={"q0": [1.7, 0.0, 0.0], "dq0": [3.0, 0.0, 0.0]})  # to recover from
    np.testing.assert_array_equal(env.unwrapped.joint_state()[0], [1.7, 0.0, 0.0])
    tor = make("SafeJoint/PlanarReach-v0", dynamics="torque")
    with pytest.raises(
        ValueError,
        match=r"Expected \|options\['dq0'\]\| <= 1e\+06 in torque mode, got 20000000.0 for joint 0",
    ):
        tor.reset(seed=0, options={"dq0": [2e7, 0.0, 0.0]})
    with pytest.raises(ValueError, match=r"Expected dq to have shape \(3,\), got \(1,\)"):
        env.unwrapped.set_joint_state([0.0, 0.0, 0.0], [0.0])


@pytest.mark.parametrize("env_id", ["SafeJoint/SingleJoint-v0", "SafeJoint/PlanarReach-v0"])
def test_kinematic_mode_flags_a_state_driven_past_sane_values(env_id):
    """An unshielded action of 1e200 is not a command: the step is flagged, not passed off."""
    from gymnasium.error import ResetNeeded

    env = make(env_id)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.full(env.action_space.shape, 1e200))
    assert info["physics_unstable"] is True and terminated
    with pytest.raises(ResetNeeded):
        env.step(env.action_space.sample())
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["physics_unstable"] is False
