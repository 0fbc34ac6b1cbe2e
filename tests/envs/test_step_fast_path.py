"""The step's fast path for ordinary actions gives exactly the checked path's results."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import envs  # noqa: F401

IDS = ["SafeJoint/SingleJoint-v0", "SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0"]


def _pair(env_id, **kw):
    fast = gym.make(env_id, **kw).unwrapped
    slow = gym.make(env_id, **kw).unwrapped
    slow._quiet_action_norm = -1.0  # every action through the checked path
    fast.reset(seed=7)
    slow.reset(seed=7)
    return fast, slow


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("scale", [1.0, 1e-300, 1e3, 1e140])
def test_fast_and_checked_paths_agree_bitwise(env_id, scale) -> None:
    fast, slow = _pair(env_id, endstops=scale > 1.0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1, 1, fast.action_space.shape) * scale
        assert fast._check_action(a)[2] and not slow._check_action(a)[2]
        r1, r2 = fast.step(a), slow.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1] == r2[1] and r1[2:4] == r2[2:4]
        assert r1[4].keys() == r2[4].keys()
        for k, v in r1[4].items():
            np.testing.assert_array_equal(v, r2[4][k], err_msg=k)


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e308, -1.5e308])
def test_bad_actions_still_raise_without_warnings(env_id, bad) -> None:
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape)
    a[-1] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="finite"):
            env.step(a)


def test_the_fast_path_is_off_where_the_map_or_the_checks_differ() -> None:
    assert gym.make(IDS[1], action_mode="joint_velocity").unwrapped._quiet_action_norm < 0
    assert gym.make(IDS[1], dynamics="torque").unwrapped._quiet_action_norm < 0


def test_a_subclass_map_is_not_bypassed() -> None:
    """A subclass that overrides action_to_acc_at gets its map used, fast path or not."""
    from safe_joint_env.envs import ReachEnv

    base = gym.make(IDS[1]).unwrapped

    class Shifted(type(base)):
        def action_to_acc_at(self, action, q, dq):
            return super().action_to_acc_at(action, q, dq) + 1.0

    assert issubclass(Shifted, ReachEnv)
    env = Shifted()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3))
    np.testing.assert_array_equal(info["acc_command"], np.ones(3))
    np.testing.assert_array_equal(env.action_to_acc(np.zeros(3)), np.ones(3))
