"""VecJointLimitShield: the shield as an SB3 VecEnvWrapper, the same as per-env shields."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from safe_joint_env import (
    AccelerationDisturbance,
    JointLimitShield,
    max_disturbance,
)
from safe_joint_env.wrappers.sb3 import VecJointLimitShield
from safe_joint_env.wrappers.settings import ShieldConfig

KEYS = ("shield_action_applied", "shield_intervened", "shield_correction", "shield_viable",
        "shield_recovery", "shield_invalid_action", "shield_penalty", "reward_task")  # fmt: skip
FULL = ("shield_acc_proposed", "shield_acc_applied", "shield_lower", "shield_upper",
        "shield_active_lower", "shield_active_upper")  # fmt: skip


def _disturbed(env_id, kind, seed):
    def make():
        env = gym.make(env_id)
        u = env.unwrapped
        return AccelerationDisturbance(env, max_disturbance(u.joint_limits, u.dt), kind)

    return make


def _agents(kind, m, n, rng):
    if kind == "random":
        return lambda t: rng.uniform(-1.5, 1.5, (m, n)).astype(np.float32)
    if kind == "bang":
        return lambda t: np.where(rng.random((m, n)) < 0.5, -1.0, 1.0).astype(np.float32)
    return lambda t: np.full((m, n), 1.0 if (t // 25) % 2 == 0 else -1.0, dtype=np.float32)


@pytest.mark.parametrize("penalty", [0.0, 0.3])
@pytest.mark.parametrize("info", ["lean", "full"])
@pytest.mark.parametrize("projection", ["clip", "scale"])
@pytest.mark.parametrize("agent", ["random", "bang", "toward_limits"])
@pytest.mark.parametrize(
    ("env_id", "disturbance"),
    [("SafeJoint/PlanarReach-v0", "uniform"), ("SafeJoint/SingleJoint-v0", "adversarial")],
)
def test_the_sb3_shield_is_the_per_env_shield_bit_for_bit(
    env_id, disturbance, agent, projection, info, penalty
):
    """Same observations, rewards and shield keys as a DummyVecEnv of per-env shields,
    across episode ends (SB3 resets a finished sub-env inside the step).

    The one difference: the adapter sees the VecEnv's float32 rewards, so
    ``reward_task`` is that float32 value, and with a penalty the reward is rounded twice
    (float32 reward, less the penalty, to float32): within one float32 ulp of each.
    """
    m = 3
    probe = gym.make(env_id).unwrapped
    w = max_disturbance(probe.joint_limits, probe.dt)
    cfg = ShieldConfig(w_max=w, projection=projection, intervention_penalty=penalty, info=info)
    ours = VecJointLimitShield(
        DummyVecEnv([_disturbed(env_id, disturbance, i) for i in range(m)]), cfg
    )
    makers = [_disturbed(env_id, disturbance, i) for i in range(m)]
    ref = DummyVecEnv([(lambda f=f: JointLimitShield(f(), cfg)) for f in makers])
    ours.seed(7)
    ref.seed(7)
    o1, o2 = ours.reset(), ref.reset()
    np.testing.assert_array_equal(o1, o2)
    act = _agents(agent, m, probe.joint_limits.n, np.random.default_rng(3))
    ends = 0
    for t in range(250):
        a = act(t)
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        if penalty:  # one rounding of the env's reward to float32 before the subtraction
            task = np.array([y["reward_task"] for y in i2], dtype=np.float32)
            tol = np.spacing(np.abs(task)) + np.spacing(np.abs(r2))
            assert (np.abs(r1.astype(np.float64) - r2) <= tol).all()
        else:
            np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        ends += int(d1.sum())
        for x, y in zip(i1, i2, strict=True):
            for key in KEYS + (FULL if info == "full" else ()):
                want = np.float32(y[key]) if key == "reward_task" else y[key]
                np.testing.assert_array_equal(x[key], want, err_msg=key)
            if info == "lean":
                assert not any(k in x for k in FULL)
    assert ends > 0  # the comparison crossed resets


def _excess(infos, lim):
    """Largest position/velocity excess of a step over the sub-envs (continuous-time extremes)."""
    worst = 0.0
    for i in infos:
        worst = max(worst, float(np.max(i["joint_q_max"] - lim.q_max)),
                    float(np.max(lim.q_min - i["joint_q_min"])),
                    float(np.max(i["joint_dq_abs_max"] - lim.dq_max)))  # fmt: skip
    return worst


def test_zero_violations_under_the_adversarial_disturbance():
    m, env_id = 4, "SafeJoint/PlanarReach-v0"
    probe = gym.make(env_id).unwrapped
    lim, w = probe.joint_limits, max_disturbance(probe.joint_limits, probe.dt)
    make = _disturbed(env_id, "adversarial", 0)
    runs = {}
    for shielded in (True, False):
        venv = DummyVecEnv([make] * m)
        venv = VecJointLimitShield(venv, w_max=w) if shielded else venv
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        worst, steps = 0.0, 0
        for _ in range(400):
            _, _, _, infos = venv.step(np.where(rng.random((m, 3)) < 0.5, -1.0, 1.0))
            worst = max(worst, _excess(infos, lim))
            steps += m
        runs[shielded] = worst
    assert runs[True] <= 0.0 < runs[False]


def test_subprocess_sub_envs_read_through_env_method():
    m = 2
    ref = VecJointLimitShield(
        DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")] * m), w_max=0.3
    )
    sub = VecJointLimitShield(
        SubprocVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")] * m, start_method="fork"),
        w_max=0.3,
    )
    try:
        for v in (ref, sub):
            v.seed(1)
        np.testing.assert_array_equal(ref.reset(), sub.reset())
        rng = np.random.default_rng(1)
        for _ in range(30):
            a = rng.uniform(-1, 1, (m, 3))
            o1, r1, _, i1 = ref.step(a)
            o2, r2, _, i2 = sub.step(a)
            np.testing.assert_array_equal(o1, o2)
            np.testing.assert_array_equal(r1, r2.astype(np.float32))  # SubprocVecEnv: float64
            np.testing.assert_array_equal(
                i1[0]["shield_action_applied"], i2[0]["shield_action_applied"]
            )
    finally:
        sub.close()


def test_it_stacks_under_vecnormalize():
    venv = VecNormalize(
        VecJointLimitShield(
            DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")] * 2), w_max=0.3
        )
    )
    venv.reset()
    _, _, _, infos = venv.step(np.ones((2, 3)))
    assert "shield_correction" in infos[0]


def test_invalid_actions_raise_or_brake():
    venv = VecJointLimitShield(DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")] * 2))
    venv.reset()
    a = np.zeros((2, 3))
    a[1, 2] = np.nan
    with pytest.raises(
        ValueError, match=r"Expected finite actions, got nan for sub-env 1, joint 2"
    ):
        venv.step(a)
    brake = VecJointLimitShield(
        DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")] * 2), on_invalid_action="brake"
    )
    brake.reset()
    _, _, _, infos = brake.step(a)
    assert infos[1]["shield_invalid_action"] and not infos[0]["shield_invalid_action"]
    assert np.isfinite(infos[1]["shield_action_applied"]).all()
    with pytest.raises(ValueError, match=r"Expected actions of shape \(2, 3\), got \(2, 2\)"):
        brake.step(np.zeros((2, 2)))


def test_what_it_refuses():
    with pytest.raises(TypeError, match="wraps an SB3 VecEnv, got SyncVectorEnv"):
        VecJointLimitShield(
            gym.vector.SyncVectorEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")])
        )
    with pytest.raises(ValueError, match="actions map to accelerations through their state"):
        VecJointLimitShield(
            DummyVecEnv([lambda: gym.make("SafeJoint/PandaReach-v0", action_mode="joint_velocity")])
        )
    with pytest.raises(TypeError, match=r"got a config and the settings \['w_max'\]"):
        VecJointLimitShield(
            DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")]), ShieldConfig(), w_max=1.0
        )
    with pytest.raises(TypeError, match=r"actions_are_accelerations"):
        VecJointLimitShield(DummyVecEnv([lambda: gym.make("Reacher-v5")]))
    lean = VecJointLimitShield(DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")]))
    assert lean.config.info == "lean"
    full = VecJointLimitShield(
        DummyVecEnv([lambda: gym.make("SafeJoint/PlanarReach-v0")]), ShieldConfig(info="full")
    )
    assert full.config.info == "full"
