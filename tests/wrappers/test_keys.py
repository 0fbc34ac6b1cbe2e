"""The info keys are a contract: every key the stack writes is documented in wrappers.keys."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import AccelerationDisturbance, JointLimitMonitor, JointLimitShield
from safe_joint_env.wrappers import keys as K
from safe_joint_env.wrappers.monitor import EPISODE_KEYS

#: The envs' own task keys (reward terms, success), documented in docs/tasks.md.
TASK_KEYS = {"distance", "is_success", "is_success_any", "reward_ctrl", "reward_dist",
             "reward_success", "q_zoh_error", "speed"}  # fmt: skip
DOCUMENTED = set().union(
    *(
        c.__annotations__
        for c in (K.EnvStepInfo, K.DisturbanceInfo, K.ShieldInfo, K.MonitorInfo, K.EpisodeInfo)
    )
)


@pytest.mark.parametrize("info", ["full", "lean"])
@pytest.mark.parametrize("kw", [{}, {"endstops": True}, {"dynamics": "torque"}])
def test_every_key_of_the_stack_is_documented(kw, info):
    env = JointLimitMonitor(
        JointLimitShield(
            AccelerationDisturbance(gym.make("SafeJoint/PlanarReach-v0", **kw), 0.5, "uniform"),
            w_max=0.5, info=info,
        )
    )  # fmt: skip
    env.reset(seed=0)
    seen: set[str] = set()
    rng = np.random.default_rng(0)
    for _ in range(120):
        *_, term, trunc, step_info = env.step(rng.uniform(-1, 1, 3))
        seen |= set(step_info)
        if term or trunc:
            env.reset()
    assert seen - TASK_KEYS <= DOCUMENTED, sorted(seen - TASK_KEYS - DOCUMENTED)
    shield_keys = {k for k in seen if k.startswith("shield_")} | {K.REWARD_TASK}
    want = set(K.LEAN_KEYS) | (set(K.FULL_ONLY_KEYS) if info == "full" else set())
    assert shield_keys == want
    assert set(EPISODE_KEYS) <= seen


def test_the_constants_name_their_own_keys():
    for name in K.__all__:
        value = getattr(K, name)
        if isinstance(value, str):
            assert value == name.lower() and value in DOCUMENTED
    assert tuple(K.EpisodeInfo.__annotations__) == EPISODE_KEYS == K.EPISODE_KEYS
    assert set(K.LEAN_KEYS) | set(K.FULL_ONLY_KEYS) | {K.DISTURBANCE_OVER_BUDGET} == set(
        K.ShieldInfo.__annotations__
    )
