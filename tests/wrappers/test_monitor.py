import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import (
    JointLimitMonitor,
    JointLimits,
    JointLimitShield,
    envs,  # noqa: F401
)
from safe_joint_env.wrappers import EPISODE_KEYS
from tests.wrappers.stubs import RecordingIntegratorEnv


def test_counts_a_crossing_between_steps():
    env = JointLimitMonitor(gym.make("SafeJoint/SingleJoint-v0"))
    # From 1.98 rad at 1 rad/s, commanding -20 rad/s^2 (action -2: applied as is) turns at
    # t = 0.05 s at 1.98 + 1 / 40 = 2.005 > 2 rad, and ends the 0.1 s step at 1.98 again.
    env.reset(seed=0, options={"q0": [1.98], "dq0": [1.0]})
    _, _, _, _, info = env.step(np.array([-2.0]))
    assert env.unwrapped.joint_state()[0][0] == pytest.approx(1.98)
    assert info["cost"] == 1.0
    assert info["violation_position"][0] == pytest.approx(0.005)
    assert info["violation_acceleration"][0] == pytest.approx(10.0)
    _, _, _, _, info = env.step(np.array([0.5]))
    assert info["cost"] == 0.0 and info["violation_position"][0] == 0.0


def test_velocity_and_acceleration_violations_and_episode_summary():
    env = JointLimitMonitor(gym.make("SafeJoint/SingleJoint-v0"))
    env.reset(seed=0, options={"q0": [0.0], "dq0": [0.0]})
    info = {}
    steps = 0
    done = False
    while not done:
        a = np.array([1.5]) if steps < 5 else np.array([0.0])  # 15 rad/s^2 > ddq_max, then coast
        _, _, term, trunc, info = env.step(a)
        steps += 1
        done = term or trunc
    assert steps == 50
    assert info["episode_steps"] == 50
    assert info["episode_violations_acceleration"] == 5
    assert info["episode_max_acceleration_excess"] == pytest.approx(5.0)
    assert info["episode_violations_velocity"] > 0  # 7.5 rad/s > 5
    assert info["episode_violations_position"] > 0
    assert info["episode_violation_steps"] == info["episode_cost"]
    assert set(EPISODE_KEYS) <= set(info)
    assert env.totals["episodes"] == 1 and env.totals["episodes_with_violation"] == 1
    assert env.totals["steps"] == 50 and env.totals["acceleration"] == 5


def test_disturbance_does_not_count_as_an_acceleration_violation():
    from safe_joint_env import AccelerationDisturbance

    env = JointLimitMonitor(
        AccelerationDisturbance(gym.make("SafeJoint/SingleJoint-v0"), 3.0, "constant")
    )
    env.reset(seed=0, options={"q0": [0.0], "dq0": [0.0]})
    _, _, _, _, info = env.step(np.array([1.0]))  # command 10 rad/s^2 = ddq_max, plus w = 3
    assert info["violation_acceleration"][0] == 0.0


def test_shield_interventions_counted():
    env = JointLimitMonitor(JointLimitShield(gym.make("SafeJoint/SingleJoint-v0")))
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0]))
        done = term or trunc
    assert info["episode_shield_interventions"] > 0 and info["episode_violation_steps"] == 0


def test_fallback_to_step_end_states_warns_once():
    base = RecordingIntegratorEnv(n=1, amax=10.0, dt=0.1)
    env = JointLimitMonitor(
        base, JointLimits(-0.5, 0.5, 1.0, 10.0), state_fn=lambda e: e.unwrapped.state()
    )
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="counting violations at step ends only"):
        env.step(np.array([0.0]))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        base.dq = np.array([5.0])
        _, _, _, _, info = env.step(np.array([0.0]))
    assert info["cost"] == 1.0 and info["violation_velocity"][0] == pytest.approx(4.0)


def test_sb3_monitor_picks_up_episode_keys(tmp_path):
    import csv

    from stable_baselines3.common.monitor import Monitor

    env = Monitor(
        JointLimitMonitor(JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"))),
        str(tmp_path / "run"),
        info_keywords=("episode_violation_steps", "episode_shield_interventions"),
    )
    env.reset(seed=0)
    for _ in range(100):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    lines = (tmp_path / "run.monitor.csv").read_text().splitlines()[1:]  # skip the JSON header
    rows = list(csv.DictReader(lines))
    assert len(rows) == 2 and all(float(r["episode_violation_steps"]) == 0 for r in rows)


def test_a_nan_state_counts_as_a_violation():
    env = JointLimitMonitor(gym.make("SafeJoint/SingleJoint-v0").unwrapped)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.array([1e307]))  # the state leaves sane values
    assert info["cost"] == 1.0 and info["physics_unstable"] and terminated
    env.reset(seed=0)
    env.unwrapped.data.qvel[:] = np.nan  # a NaN state, however it came
    _, _, _, _, info = env.step(np.array([0.0]))
    assert info["cost"] == 1.0 and info["physics_unstable"]


def test_end_stop_hits_and_drive_saturation_count_as_violations():
    env = JointLimitMonitor(gym.make("SafeJoint/SingleJoint-v0", endstops=True))
    env.reset(seed=0)
    hits = sat = 0
    for _ in range(40):  # full acceleration: the drive saturates, then the joint hits the stop
        _, _, _, _, info = env.step(np.array([1.0]))
        hits += int(info["endstop_hit"].any())
        sat += int(info["velocity_saturated"].any())
    assert hits > 0 and sat > 0
    assert env.totals["position"] >= hits and env.totals["velocity"] >= sat
    # the positions themselves never passed the stop: only the flags made these violations
    assert env.max_excess["position"] > 0
