"""The reaching task's design: observations, rewards, targets, action modes, end stops."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest
from safe_joint_env.envs._task import NEAR_LIMIT_BAND, contacts, in_self_collision

from safe_joint_env import (
    AccelerationDisturbance,
    JointLimitMonitor,
    JointLimitShield,
    envs,
    max_disturbance,
)

IDS = list(envs.ENV_IDS)
ARMS = ["SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0"]


@pytest.fixture(params=IDS)
def env_id(request):
    return request.param


def make(env_id, **kw):
    return gym.make(env_id, disable_env_checker=True, **kw)


def robust(env_id, **kw):
    env = make(env_id, **kw)
    u = env.unwrapped
    w = np.maximum(max_disturbance(u.joint_limits, u.dt), 0.0)
    maps = {}
    if u.action_map_state_dependent:
        maps = {"action_to_acc": u.action_to_acc, "acc_to_action": u.acc_to_action}
    env = AccelerationDisturbance(env, w, "uniform", **maps)
    return JointLimitMonitor(JointLimitShield(env, w_max=w, **maps))


# ----------------------------------------------------------------- observation
def test_normalized_observation_layout(env_id):
    env = make(env_id)
    u = env.unwrapped
    n = u.n_joints
    lim = u.joint_limits
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (3 * n + 6,) and obs.shape == (3 * n + 6,)
    np.testing.assert_array_equal(obs[-n:], 0.0)  # no previous action after reset
    a = np.linspace(-0.5, 0.5, n)
    obs, *_ = env.step(a)
    q, dq = u.joint_state()
    mid, half = 0.5 * (lim.q_min + lim.q_max), 0.5 * (lim.q_max - lim.q_min)
    np.testing.assert_allclose(obs[:n], (q - mid) / half)
    np.testing.assert_allclose(obs[n : 2 * n], dq / lim.dq_max)
    np.testing.assert_array_equal(obs[2 * n : 2 * n + 3], u.ee_position())
    np.testing.assert_allclose(obs[2 * n + 3 : 2 * n + 6], u.target - u.ee_position())
    np.testing.assert_array_equal(obs[-n:], a)
    assert np.abs(obs[:n]).max() <= 1.0 and np.abs(obs[n : 2 * n]).max() <= 1.0


def test_goal_observation_and_vectorised_compute_reward(env_id):
    env = make(env_id, observation="goal")
    u = env.unwrapped
    n = u.n_joints
    obs, _ = env.reset(seed=1)
    assert isinstance(env.observation_space, gym.spaces.Dict)
    assert env.observation_space["observation"].shape == (3 * n + 3,)
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    infos, ach, des, rews = [], [], [], []
    for _ in range(5):
        obs, r, _, _, info = env.step(rng.uniform(-1, 1, n))
        np.testing.assert_array_equal(obs["achieved_goal"], u.ee_position())
        np.testing.assert_array_equal(obs["desired_goal"], u.target)
        assert r == pytest.approx(u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        infos.append(info)
        ach.append(obs["achieved_goal"])
        des.append(obs["desired_goal"])
        rews.append(r)
    from stable_baselines3.common.env_checker import check_env

    check_env(make(env_id, observation="goal").unwrapped, warn=False)  # a valid goal env for SB3
    assert not hasattr(make(env_id).unwrapped, "compute_reward")  # flat envs are not goal envs
    batch = u.compute_reward(np.array(ach), np.array(des), np.array(infos, dtype=object))
    assert batch.shape == (5,)
    np.testing.assert_allclose(batch, rews)
    # Relabelled with the achieved goal: distance 0, so success bonus and no distance term.
    relabel = u.compute_reward(np.array(ach), np.array(ach), np.array(infos, dtype=object))
    ctrl = np.array([i["reward_ctrl"] for i in infos])
    np.testing.assert_allclose(relabel, u.success_bonus + ctrl)


@pytest.mark.parametrize("stop_speed", [None, 0.3])
@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_step_reward_equals_compute_reward_bitwise(env_id, reward_type, stop_speed):
    """SB3's goal-env check compares with ``==`` on unseeded resets: over many targets and
    steps (success or not), the step reward is compute_reward's, single and batched."""
    env = make(env_id, observation="goal", reward_type=reward_type, stop_speed=stop_speed)
    u = env.unwrapped
    rng = np.random.default_rng(7)
    ach, des, infos, rews = [], [], [], []
    for seed in range(20):
        obs, info0 = env.reset(seed=seed)
        if seed % 4 == 0:  # start on the target: the success branch
            env.reset(seed=seed, options={"q0": info0["target_q"], "dq0": np.zeros(u.n_joints)})
        for _ in range(10):
            obs, r, *_, info = env.step(rng.uniform(-1, 1, u.n_joints))
            assert r == u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            ach.append(obs["achieved_goal"])
            des.append(obs["desired_goal"])
            infos.append(info)
            rews.append(r)
    batch = u.compute_reward(np.array(ach), np.array(des), np.array(infos, dtype=object))
    np.testing.assert_array_equal(batch, rews)
    assert any(i["is_success"] for i in infos) and not all(i["is_success"] for i in infos)
    if stop_speed is not None:  # both kinds of success: stopped (an arrival) and moving
        stopped = [i["speed"] <= stop_speed for i in infos if i["is_success"]]
        assert any(stopped) and not all(stopped)


@pytest.mark.parametrize("observation", ["goal", "normalized"])
def test_goal_reward_needs_the_speed_with_stop_speed(observation):
    """HER's buffer passes empty infos unless copy_info_dict=True: with stop_speed the
    reward cannot be computed without ``speed``, so it raises instead of paying a bonus
    to moving arms; without stop_speed empty infos are fine."""
    env = make("SafeJoint/PlanarReach-v0", observation=observation, stop_speed=0.1)
    u = env.unwrapped
    goals = np.zeros((2, 3))
    for info in ({}, None, [{}, {}], [{"speed": 0.0}, {}]):
        with pytest.raises(ValueError, match=r"Expected info with 'speed'.*copy_info_dict=True"):
            u.goal_reward(goals, goals, info)
    r = u.goal_reward(goals, goals, [{"speed": 0.0}, {"speed": 0.2}])
    np.testing.assert_array_equal(r, [u.success_bonus, 0.0])
    free = make("SafeJoint/PlanarReach-v0", observation=observation).unwrapped
    np.testing.assert_array_equal(free.goal_reward(goals, goals, {}), [1.0, 1.0])


def test_stop_speed_takes_the_fastest_joint():
    """Any one joint above stop_speed (not only the first) keeps the step from arriving."""
    env = make("SafeJoint/PlanarReach-v0", terminate_on_success=True, stop_speed=0.1)
    u = env.unwrapped
    _, info0 = env.reset(seed=1)
    target = info0["target_q"]
    dq_max = u.joint_limits.dq_max
    for j in range(u.n_joints):
        dq0 = np.zeros(u.n_joints)
        dq0[j] = 0.11 * dq_max[j]
        q0 = target - dq0 * u.dt  # ends the step on the target, joint j still moving
        env.reset(seed=1, options={"q0": q0, "dq0": dq0, "target_q": target})
        _, _, term, _, info = env.step(np.zeros(u.n_joints))
        assert info["is_success"] and not term and info["reward_success"] == 0.0
        assert info["speed"] == pytest.approx(0.11, rel=1e-12)


def test_sparse_reward_is_panda_gym_convention():
    env = make("SafeJoint/PlanarReach-v0", reward_type="sparse", effort_weight=0.0)
    u = env.unwrapped
    _, info0 = env.reset(seed=3)
    _, r, _, _, info = env.step(np.zeros(3))
    assert not info["is_success"] and r == -1.0
    env.reset(seed=3, options={"q0": info0["target_q"], "dq0": np.zeros(3)})
    _, r, _, _, info = env.step(np.zeros(3))
    assert info["is_success"] and r == 0.0
    d = np.array([0.0, 0.049, 0.051, 1.0])
    goals = np.zeros((4, 3))
    ach = np.stack([d, np.zeros(4), np.zeros(4)], axis=1)
    np.testing.assert_array_equal(u.goal_reward(ach, goals, None), [0.0, 0.0, -1.0, -1.0])


def test_success_any_and_terminate_on_success():
    env = make("SafeJoint/SingleJoint-v0")
    u = env.unwrapped
    env.reset(seed=0, options={"q0": [0.0], "dq0": [0.0], "target_q": [0.25]})
    # 2 rad/s^2 from rest: q = 0.01 k^2 after k steps passes the target at k = 5, no stop.
    seen = []
    for _ in range(8):
        _, _, term, _, info = env.step(np.array([0.2]))
        seen.append(info["is_success"])
        assert not term
        assert info["is_success_any"] == any(seen)
    assert seen == [False] * 4 + [True] + [False] * 3 and not info["is_success"]
    env.reset(seed=0)
    assert u._task.ever_success is False
    stop = make("SafeJoint/SingleJoint-v0", terminate_on_success=True)
    stop.reset(seed=0, options={"q0": [0.3], "dq0": [0.0], "target_q": [0.3]})
    _, _, term, _, info = stop.step(np.zeros(1))
    assert term and info["is_success"]


@pytest.mark.parametrize("k", [1, 2, 5])
def test_success_steps_end_the_episode_after_k_successes_in_a_row(k):
    """A pass through the target does not end the episode; k successful steps in a row do."""
    passing = make("SafeJoint/SingleJoint-v0", terminate_on_success=True, success_steps=2)
    passing.reset(seed=0, options={"q0": [0.0], "dq0": [0.0], "target_q": [0.25]})
    steps = [passing.step(np.array([0.2])) for _ in range(8)]  # one successful step only
    assert [s[4]["is_success"] for s in steps] == [False] * 4 + [True] + [False] * 3
    assert not any(s[2] for s in steps)
    env = make("SafeJoint/SingleJoint-v0", terminate_on_success=True, success_steps=k)
    for _ in range(2):  # the streak restarts at reset
        env.reset(seed=0, options={"q0": [0.3], "dq0": [0.0], "target_q": [0.3]})
        for step in range(1, k + 1):
            _, _, term, _, info = env.step(np.zeros(1))  # at rest on the target
            assert info["is_success"] and term == (step == k)
    # a streak broken by leaving the target starts again
    env.reset(seed=0, options={"q0": [0.3], "dq0": [0.0], "target_q": [0.3]})
    if k > 1:
        env.unwrapped.set_joint_state([0.3], [0.0])
        env.step(np.zeros(1))
        env.unwrapped.set_joint_state([1.0], [0.0])  # away: a failed step
        _, _, term, _, info = env.step(np.zeros(1))
        assert not info["is_success"] and not term
        env.unwrapped.set_joint_state([0.3], [0.0])
        terms = [env.step(np.zeros(1))[2] for _ in range(k)]
        assert terms == [False] * (k - 1) + [True]


@pytest.mark.parametrize("stop_speed", [0.05, 0.5])
def test_stop_speed_success_needs_the_arm_stopped(stop_speed):
    """With stop_speed a pass through the target at speed is a success (``is_success``,
    the distance test) without the bonus or the end of the episode; arriving slowly (or
    at rest) earns both. ``info["speed"]`` is the largest |dq| / dq_max."""
    kw = {"terminate_on_success": True, "success_bonus": 2.0, "effort_weight": 0.0}
    free = make("SafeJoint/SingleJoint-v0", **kw)
    env = make("SafeJoint/SingleJoint-v0", stop_speed=stop_speed, **kw)
    dq_max = float(env.unwrapped.joint_limits.dq_max[0])
    assert env.unwrapped.stop_speed == stop_speed and free.unwrapped.stop_speed is None
    for e in (free, env):
        e.reset(seed=0, options={"q0": [0.0], "dq0": [0.0], "target_q": [0.25]})
    # 2 rad/s^2 from rest: the joint passes the target at step 5 with dq = 1 rad/s
    for _ in range(5):
        _, _, term_free, _, info_free = free.step(np.array([0.2]))
        _, r, term, _, info = env.step(np.array([0.2]))
    dq = float(env.unwrapped.data.qvel[0])
    assert info["speed"] == pytest.approx(abs(dq) / dq_max, rel=1e-12)
    assert info_free["is_success"] and term_free and info_free["reward_success"] == 2.0
    moving = info["speed"] > stop_speed
    assert info["is_success"] and term is not moving
    assert info["reward_success"] == (0.0 if moving else 2.0)
    assert r == info["reward_dist"] + info["reward_success"]
    env.reset(seed=0, options={"q0": [0.3], "dq0": [0.0], "target_q": [0.3]})
    _, _, term, _, info = env.step(np.zeros(1))  # at rest on the target
    assert info["speed"] == 0.0 and info["is_success"] and term
    # just above and just below the threshold, at the target
    for speed, ok in ((stop_speed * 1.01, False), (stop_speed * 0.99, True)):
        q0 = 0.3 - speed * dq_max * env.unwrapped.dt  # ends the step on the target
        env.reset(seed=0, options={"q0": [q0], "dq0": [speed * dq_max], "target_q": [0.3]})
        _, _, term, _, info = env.step(np.zeros(1))  # no acceleration: the speed is kept
        assert info["distance"] < 1e-9 and np.isclose(info["speed"], speed, rtol=1e-12)
        assert info["is_success"] and term is ok and info["reward_success"] == 2.0 * ok


@pytest.mark.parametrize(
    "bad", [0, -0.1, float("nan"), float("inf"), True, np.bool_(True), "0.1", np.array(0.1)]
)
def test_stop_speed_must_be_a_positive_share(bad):
    with pytest.raises(ValueError, match=r"stop_speed > 0 \(a share of dq_max\) or None"):
        make("SafeJoint/SingleJoint-v0", stop_speed=bad)


@pytest.mark.parametrize("good", [1, np.int64(1), np.float32(0.25), 0.1])
def test_stop_speed_takes_any_real_number(good):
    assert make("SafeJoint/SingleJoint-v0", stop_speed=good).unwrapped.stop_speed == float(good)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_success_steps_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match=rf"success_steps to be an integer >= 1, got {bad!r}"):
        make("SafeJoint/SingleJoint-v0", success_steps=bad)


def test_task_argument_errors():
    with pytest.raises(
        ValueError, match=r"observation to be one of \('normalized', 'raw', 'goal'\)"
    ):
        make("SafeJoint/PlanarReach-v0", observation="pixels")
    with pytest.raises(ValueError, match=r"reward_type to be one of \('dense', 'sparse'\)"):
        make("SafeJoint/PlanarReach-v0", reward_type="shaped")
    with pytest.raises(ValueError, match=r"action_mode to be one of"):
        make("SafeJoint/PlanarReach-v0", action_mode="velocity")
    with pytest.raises(ValueError, match=r"near_limit_fraction in \[0, 1\] or None, got 1.5"):
        make("SafeJoint/PlanarReach-v0", near_limit_fraction=1.5)
    with pytest.raises(ValueError, match=r"target_fraction in \(0, 0.8\], got 0.9"):
        make("SafeJoint/PlanarReach-v0", target_fraction=0.9)
    with pytest.raises(ValueError, match=r"endstops=True needs dynamics='kinematic'"):
        make("SafeJoint/PlanarReach-v0", endstops=True, dynamics="torque")
    with pytest.raises(ValueError, match=r"pd_gains kp > 0 and kd >= 0"):
        make("SafeJoint/PlanarReach-v0", action_mode="joint_target", pd_gains=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"success_threshold > 0"):
        make("SafeJoint/PlanarReach-v0", success_threshold=0.0)
    with pytest.raises(RuntimeError, match="No acceptable target in 1000 draws"):
        make("SafeJoint/PlanarReach-v0", min_target_height=5.0).reset(seed=0)


# ---------------------------------------------------------------------- targets
@pytest.mark.parametrize("p", [0.0, 0.25, 1.0])
def test_near_limit_share_is_the_configured_fraction(env_id, p):
    env = make(env_id, near_limit_fraction=p)
    lim = env.unwrapped.joint_limits
    near, count = [], 400
    for s in range(count):
        _, info = env.reset(seed=s)
        tq = info["target_q"]
        assert ((tq >= lim.q_min) & (tq <= lim.q_max)).all()
        frac = (tq - lim.q_min) / (lim.q_max - lim.q_min)
        n_near = int(((frac < NEAR_LIMIT_BAND) | (frac > 1 - NEAR_LIMIT_BAND)).sum())
        assert n_near <= 1  # at most one joint near a limit
        near.append(info["near_limit_target"])
    sd = np.sqrt(p * (1 - p) / count)
    assert np.mean(near) == pytest.approx(p, abs=4 * sd + 1e-12)


def test_target_fraction_bounds_the_other_joints():
    env = make("SafeJoint/PlanarReach-v0", target_fraction=0.4, near_limit_fraction=0.0)
    lim = env.unwrapped.joint_limits
    mid, half = 0.5 * (lim.q_min + lim.q_max), 0.5 * (lim.q_max - lim.q_min)
    dev = np.array([np.abs(env.reset(seed=s)[1]["target_q"] - mid) / half for s in range(200)])
    assert dev.max() <= 0.4 and dev.max() > 0.35


def test_panda_targets_above_the_table_and_free_of_self_collision():
    env = make("SafeJoint/PandaReach-v0")
    u = env.unwrapped
    assert u.min_target_height == 0.05 and u.reject_self_collision
    pairs = u._collision_pairs
    for s in range(100):
        _, info = env.reset(seed=s)
        assert u.target[2] >= 0.05
        hits = [c for c in contacts(u.model, u._qadr, info["target_q"]) if pairs[c]]
        assert not hits
    # The filter is not vacuous: folded configurations are caught.
    rng = np.random.default_rng(0)
    lim = u.joint_limits
    caught = 0
    for _ in range(300):
        q = rng.uniform(lim.q_min, lim.q_max)
        caught += any(pairs[c] for c in contacts(u.model, u._qadr, q))
    assert 0.02 < caught / 300 < 0.3


def joint_space_reach(u):
    """A joint-space controller to target_q (time-optimal-like velocity profile)."""
    lim = u.joint_limits
    q, dq = u.joint_state()
    e = u._target_q - q
    v = np.sign(e) * np.minimum(np.sqrt(2 * 0.8 * lim.ddq_max * np.abs(e)), lim.dq_max)
    return np.clip(10 * (v - dq) / lim.ddq_max, -1, 1)


@pytest.mark.parametrize("env_id_arm", ARMS)
def test_every_target_is_reached_well_within_the_episode_under_the_robust_shield(env_id_arm):
    """Every sampled target is reachable within the limits and the 100-step episode is long enough."""
    env = robust(env_id_arm)
    u = env.unwrapped
    first = []
    for s in range(40):
        env.reset(seed=s)
        hit = None
        for t in range(100):
            _, _, _, trunc, info = env.step(joint_space_reach(u))
            assert info["cost"] == 0.0
            if hit is None and info["is_success"]:
                hit = t
        assert trunc and info["is_success"] and info["is_success_any"]
        first.append(hit)
    assert max(first) <= 60


# ------------------------------------------------------------------ action modes
@pytest.mark.parametrize("mode", ["joint_target", "joint_delta", "joint_velocity"])
def test_pd_action_modes_map_and_round_trip(mode):
    env = make("SafeJoint/PandaReach-v0", action_mode=mode)
    u = env.unwrapped
    assert u.action_map_state_dependent
    env.reset(seed=0)
    kp, kd = u.pd_gains
    rng = np.random.default_rng(1)
    for _ in range(5):
        a = rng.uniform(-1, 1, 7)
        q, dq = u.joint_state()
        lim = u.joint_limits
        if mode == "joint_target":
            acc = kp * (u._mid + a * u._half - q) - kd * dq
        elif mode == "joint_delta":
            acc = kp * (a * u.target_delta * lim.dq_max) - kd * dq
        else:  # velocity target a * dq_max tracked with gain ddq_max / dq_max
            acc = lim.ddq_max / lim.dq_max * (a * lim.dq_max - dq)
        np.testing.assert_allclose(u.action_to_acc(a), acc, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(u.acc_to_action(u.action_to_acc(a)), a, rtol=0, atol=1e-12)
        _, _, _, _, info = env.step(a)
        np.testing.assert_allclose(info["acc_command"], acc, rtol=1e-12, atol=1e-9)
    # The pure maps take batches of states (what a vector shield has).
    qs, dqs, acts = rng.uniform(-1, 1, (3, 4, 7))
    batch = u.action_to_acc_at(acts, qs, dqs)
    assert batch.shape == (4, 7)
    for i in range(4):
        np.testing.assert_allclose(batch[i], u.action_to_acc_at(acts[i], qs[i], dqs[i]))
    np.testing.assert_allclose(u.acc_to_action_at(batch, qs, dqs), acts, atol=1e-12)
    if mode == "joint_velocity":  # a held action settles at its velocity, within the limits
        env.reset(seed=0)
        for _ in range(100):
            env.step(np.full(7, 0.5))
        np.testing.assert_allclose(u.joint_state()[1], 0.5 * u.joint_limits.dq_max, rtol=1e-6)


def test_acceleration_mode_maps_are_the_linear_map():
    u = make("SafeJoint/PlanarReach-v0").unwrapped
    u.reset(seed=0)
    assert not u.action_map_state_dependent
    np.testing.assert_array_equal(u.action_to_acc(np.ones(3)), u.joint_limits.ddq_max)
    np.testing.assert_array_equal(u.acc_to_action(u.joint_limits.ddq_max), np.ones(3))


@pytest.mark.parametrize("mode", ["joint_target", "joint_delta", "joint_velocity"])
def test_robust_shield_with_state_dependent_pd_maps_has_no_violation(mode):
    env = robust("SafeJoint/PlanarReach-v0", action_mode=mode)
    rng = np.random.default_rng(0)
    for ep in range(3):
        env.reset(seed=ep)
        for _ in range(100):
            _, _, _, _, info = env.step(rng.uniform(-1, 1, 3))
            assert info["cost"] == 0.0
    assert env.totals["violation_steps"] == 0


@pytest.mark.parametrize("env_id", ARMS)
@pytest.mark.parametrize("mode", ["joint_target", "joint_delta", "joint_velocity"])
def test_wrappers_discover_the_pd_maps(env_id, mode):
    """Without maps, the shield and the disturbance use the env's own state-dependent maps:
    the same applied accelerations as with explicit maps, and inside the box."""
    from safe_joint_env.wrappers import make_shielded_env

    u = make(env_id, action_mode=mode).unwrapped
    w = np.maximum(max_disturbance(u.joint_limits, u.dt), 0.0)
    auto = make_shielded_env(env_id, w_max=w, disturbance="uniform", action_mode=mode)
    explicit = robust(env_id, action_mode=mode)
    rng = np.random.default_rng(3)
    n = u.n_joints
    for ep in range(2):
        auto.reset(seed=ep)
        explicit.reset(seed=ep)
        for _ in range(100):
            a = rng.uniform(-1.5, 1.5, n)
            *_, ia = auto.step(a)
            *_, ie = explicit.step(a)
            np.testing.assert_array_equal(ia["shield_acc_applied"], ie["shield_acc_applied"])
            assert (ia["shield_acc_applied"] <= ia["shield_upper"]).all()
            assert (ia["shield_acc_applied"] >= ia["shield_lower"]).all()
            assert ia["cost"] == 0.0
    assert auto.totals["violation_steps"] == 0


# --------------------------------------------------------------------- end stops
def test_endstops_clamp_position_and_saturate_velocity():
    env = JointLimitMonitor(make("SafeJoint/SingleJoint-v0", endstops=True))
    u = env.unwrapped
    lim = u.joint_limits
    env.reset(seed=0, options={"q0": [0.0], "dq0": [0.0]})
    hits, sats = [], []
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([1.0]))
        q, dq = u.joint_state()
        assert lim.q_min[0] <= q[0] <= lim.q_max[0] and abs(dq[0]) <= lim.dq_max[0]
        assert info["joint_q_max"][0] <= lim.q_max[0]
        assert info["joint_dq_abs_max"][0] <= lim.dq_max[0]
        hits.append(bool(info["endstop_hit"][0]))
        sats.append(bool(info["velocity_saturated"][0]))
    # 10 rad/s^2 reaches 5 rad/s after 0.5 s (saturation), then q_max = 2 at about 0.65 s.
    assert sats.index(True) in (4, 5) and hits.index(True) in (6, 7)
    assert all(hits[hits.index(True) :])  # still pushing into the stop: still a hit
    q, dq = u.joint_state()
    assert q[0] == lim.q_max[0] and dq[0] == 0.0
    first = hits.index(True)
    assert info["endstop_impact_speed"][0] > 0 or first < 29
    # Pulling away leaves the stop: no hit.
    _, _, _, _, info = env.step(np.array([-1.0]))
    assert not info["endstop_hit"][0] and u.joint_state()[0][0] < lim.q_max[0]


def test_endstops_impact_speed_is_the_speed_at_the_stop():
    env = make("SafeJoint/SingleJoint-v0", endstops=True)
    env.reset(seed=0, options={"q0": [1.9], "dq0": [4.0]})
    _, _, _, _, info = env.step(np.array([0.0]))  # 4 rad/s into the stop 0.1 rad away
    assert info["endstop_hit"][0]
    assert info["endstop_impact_speed"][0] == pytest.approx(4.0)
    q, dq = env.unwrapped.joint_state()
    assert q[0] == 2.0 and dq[0] == 0.0


def test_endstops_free_steps_are_the_exact_zero_order_hold(env_id):
    a = make(env_id, endstops=True)
    b = make(env_id)
    n = a.unwrapped.n_joints
    a.reset(seed=2)
    b.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(3):
        act = rng.uniform(-0.2, 0.2, n)
        _, _, _, _, ia = a.step(act)
        _, _, _, _, ib = b.step(act)
        assert not ia["endstop_hit"].any() and not ia["velocity_saturated"].any()
        np.testing.assert_array_equal(a.unwrapped.joint_state()[0], b.unwrapped.joint_state()[0])
        np.testing.assert_array_equal(ia["joint_q_max"], ib["joint_q_max"])


def test_endstops_put_a_state_outside_the_limits_on_the_stop():
    env = make("SafeJoint/PlanarReach-v0", endstops=True)
    env.reset(seed=0, options={"q0": [1.7, 0.0, 0.0], "dq0": [0.5, 3.0, 0.0]})
    _, _, _, _, info = env.step(np.zeros(3))
    np.testing.assert_array_equal(info["endstop_hit"], [True, False, False])
    np.testing.assert_array_equal(info["velocity_saturated"], [False, True, False])
    q, dq = env.unwrapped.joint_state()
    assert q[0] == 1.6 and dq[0] == 0.0 and dq[1] == 2.5


def test_endstops_robust_shield_never_hits():
    env = robust("SafeJoint/PlanarReach-v0", endstops=True)
    rng = np.random.default_rng(0)
    for ep in range(3):
        env.reset(seed=ep)
        for _ in range(100):
            _, _, _, _, info = env.step(rng.choice([-1.0, 1.0], 3))
            assert not info["endstop_hit"].any() and not info["velocity_saturated"].any()


# --------------------------------------------------------------------- learning
@pytest.mark.slow
def test_her_sac_runs_on_the_goal_observation():
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer

    torch.set_num_threads(1)
    env = make("SafeJoint/PlanarReach-v0", observation="goal", max_episode_steps=20)
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=50,
        batch_size=32,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
        device="cpu",
    )
    model.learn(120)
    buf = model.replay_buffer
    assert buf.size() > 0
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


@pytest.mark.parametrize("scale", [0.1, 0.05, 2.0])
def test_distance_scale_divides_only_the_relative_target_slice(env_id, scale):
    base, scaled = make(env_id), make(env_id, distance_scale=scale)
    n = base.unwrapped.n_joints
    o1, _ = base.reset(seed=3)
    o2, _ = scaled.reset(seed=3)
    a = np.full(n, 0.3, dtype=np.float32)
    for _ in range(3):
        rel = slice(2 * n + 3, 2 * n + 6)
        np.testing.assert_allclose(o2[rel], o1[rel] / scale, rtol=1e-12, atol=1e-15)
        rest = np.r_[0 : 2 * n + 3, 2 * n + 6 : 3 * n + 6]
        np.testing.assert_array_equal(o2[rest], o1[rest])
        assert scaled.observation_space.contains(o2)
        o1, r1, *_ = base.step(a)
        o2, r2, *_ = scaled.step(a)
        assert r1 == r2  # the reward is in metres, whatever the observation's scale


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf"), True, "0.1"])
def test_distance_scale_must_be_a_positive_length(bad):
    with pytest.raises(ValueError, match=r"Expected distance_scale > 0 \(m\), got"):
        make("SafeJoint/PlanarReach-v0", distance_scale=bad)


@pytest.mark.parametrize("observation", ["raw", "goal"])
def test_distance_scale_is_refused_where_there_is_no_relative_slice(observation):
    with pytest.raises(ValueError, match="distance_scale applies to observation='normalized'"):
        make("SafeJoint/PlanarReach-v0", observation=observation, distance_scale=0.1)


def test_the_reused_collision_query_equals_a_fresh_one():
    # The target filter reuses one scratch MjData; a query after a colliding one (and
    # after the env's own stepping) must give what a fresh MjData gives.
    import mujoco

    env = make("SafeJoint/PandaReach-v0")
    u = env.unwrapped
    env.reset(seed=0)
    env.step(np.ones(7, dtype=np.float32))
    scratch = mujoco.MjData(u.model)
    lim, pairs = u.joint_limits, u._collision_pairs
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(400):
        q = rng.uniform(lim.q_min, lim.q_max)
        fresh = any(pairs[c] for c in contacts(u.model, u._qadr, q))
        assert in_self_collision(u.model, pairs, u._qadr, q, scratch) == fresh
        seen += fresh
    assert seen > 10  # colliding queries were among them
