"""info="lean": the same applied actions as the full shield, only the scalar keys (issue 13)."""

import copy
import os
import pickle

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

from safe_joint_env import AccelerationDisturbance, JointLimitShield, max_disturbance
from safe_joint_env.wrappers.shield import LEAN_KEYS

ENVS = ["SafeJoint/SingleJoint-v0", "SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0"]


@pytest.mark.parametrize("projection", ["clip", "scale"])
@pytest.mark.parametrize("env_id", ENVS)
def test_lean_applies_the_same_actions_as_full(env_id, projection):
    u = gym.make(env_id).unwrapped
    w = max_disturbance(u.joint_limits, u.dt)

    def make(info):
        env = AccelerationDisturbance(gym.make(env_id), w, "adversarial")
        return JointLimitShield(env, w_max=w, projection=projection, info=info,
                                intervention_penalty=0.5)  # fmt: skip

    full, lean = make("full"), make("lean")
    full.reset(seed=3)
    lean.reset(seed=3)
    rng = np.random.default_rng(0)
    n = u.joint_limits.n
    own = set(full.env.step(np.zeros(n))[4]) | {"disturbance_over_budget"}  # the env's own keys
    full.reset(seed=3)
    intervened = 0
    for _ in range(300):
        a = rng.uniform(-1.5, 1.5, n)
        _, rf, tf, uf, info_f = full.step(a)
        _, rl, tl, ul, info_l = lean.step(a)
        np.testing.assert_array_equal(
            info_f["shield_action_applied"], info_l["shield_action_applied"]
        )
        assert rf == rl and (tf, uf) == (tl, ul)
        for k in LEAN_KEYS:
            assert np.array_equal(info_f[k], info_l[k]), k
        assert set(info_l) - own == set(LEAN_KEYS)
        intervened += info_l["shield_intervened"]
        if tf or uf:
            full.reset()
            lean.reset()
    assert intervened > 0


def test_action_of_a_lean_shield_and_its_shield_method_give_the_full_info():
    env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), info="lean")
    env.reset(seed=0, options={"q0": [1.9], "dq0": [1.0]})
    applied, info = env.shield(np.array([1.0]))
    np.testing.assert_array_equal(env.action(np.array([1.0])), applied)
    assert info["shield_upper"][0] < 10.0 and info["shield_active_upper"].dtype == np.int8
    with pytest.raises(ValueError, match=r"info to be one of \('full', 'lean'\), got 'none'"):
        JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), info="none")


def test_the_action_passed_to_the_env_is_a_fresh_array_every_step():
    from safe_joint_env import JointLimits
    from tests.wrappers.stubs import RecordingIntegratorEnv

    base = RecordingIntegratorEnv()

    class Keep(gym.Wrapper):  # keeps the arrays it was given, without copying
        kept: list = []  # noqa: RUF012

        def step(self, action):
            self.kept.append(action)
            return self.env.step(action)

    env = JointLimitShield(
        Keep(base), limits=JointLimits([-1, -1], [1, 1], 1.5, 4.0), dt=0.05,
        state_fn=lambda e: e.unwrapped.state(), info="lean",
    )  # fmt: skip
    env.reset(seed=0)
    env.step(np.array([1.0, 1.0]))
    env.step(np.array([-1.0, -1.0]))
    assert Keep.kept[0] is not Keep.kept[1] and Keep.kept[0][0] > 0 > Keep.kept[1][0]


@pytest.mark.parametrize("projection", ["clip", "scale"])
@pytest.mark.parametrize("env_id", ["SafeJoint/SingleJoint-v0", "SafeJoint/PandaReach-v0"])
def test_the_shield_step_is_the_batched_projector_and_the_bounds(env_id, projection):
    """The per-env shield, `Projector.step`, the batched `Projector` call and
    `AccelerationBounds` agree bit for bit on random states, some outside the kernel.

    (A stale compiled copy of the kernel inside the shield would differ.)
    """
    sh = JointLimitShield(gym.make(env_id), w_max=0.5, projection=projection, info="full")
    lim, b = sh.joint_limits, sh.bounds
    proj = b.projector(half=1.0, scale=projection == "scale")  # the envs' Box(-1, 1)
    rng = np.random.default_rng(1)
    m, n = 4000, lim.n
    span = lim.q_max - lim.q_min
    q = rng.uniform(lim.q_min - 0.1 * span, lim.q_max + 0.1 * span, (m, n))  # some outside
    dq = rng.uniform(-1.2 * lim.dq_max, 1.2 * lim.dq_max, (m, n))
    a = rng.uniform(-1.5, 1.5, (m, n))
    lo, hi = b(q, dq)
    batch = proj(q, dq, a)
    assert batch.unbraked == 0
    np.testing.assert_array_equal(batch.lower, lo)
    np.testing.assert_array_equal(batch.upper, hi)
    sh.reset(seed=0)
    base = sh.unwrapped
    for i in range(0, m, 7 if n > 1 else 1):
        r = proj.step(q[i], dq[i], a[i])
        for field in ("applied", "proposed", "lower", "upper", "active_lower", "active_upper"):
            np.testing.assert_array_equal(proj.last(field), getattr(batch, field)[i])
        np.testing.assert_array_equal(r.action, batch.action[i])
        assert r.correction == batch.correction[i] and r.intervened == batch.intervened[i]
        assert r.viable == batch.viable[i] and r.recovery == batch.recovery[i] == (not r.viable)
        assert not r.invalid and not batch.invalid[i]
        if i % 49 == 0:  # the wrapper, from the same state
            base.set_joint_state(q[i], dq[i])
            applied, info = sh.shield(a[i])
            np.testing.assert_array_equal(applied, r.action)
            np.testing.assert_array_equal(info["shield_lower"], lo[i])
            np.testing.assert_array_equal(info["shield_acc_applied"], batch.applied[i])
            assert info["shield_correction"] == r.correction


@pytest.mark.parametrize("copier", [copy.deepcopy, lambda s: pickle.loads(pickle.dumps(s))])
def test_a_copied_shield_returns_its_own_actions(copier) -> None:
    """A copy has its own buffers: stepping one never changes what the other returns."""
    env = gym.make("SafeJoint/PlanarReach-v0").unwrapped
    sh = JointLimitShield(env, w_max=0.0, info="lean")
    sh.reset(seed=3)
    twin = copier(sh)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, env.action_space.shape)
        _, _, _, _, i1 = sh.step(a)
        kept = i1["shield_action_applied"].copy()
        twin.step(-a)  # the other copy's step must not write into sh's result
        np.testing.assert_array_equal(i1["shield_action_applied"], kept)
    twin2 = copier(sh)
    for _ in range(20):
        a = rng.uniform(-1, 1, env.action_space.shape)
        _, _, _, _, i1 = sh.step(a)
        _, _, _, _, i2 = twin2.step(a)
        np.testing.assert_array_equal(i1["shield_action_applied"], i2["shield_action_applied"])


@pytest.mark.parametrize("invalid", ["raise", "brake"])
@pytest.mark.parametrize("projection", ["clip", "scale"])
@pytest.mark.parametrize("info", ["full", "lean"])
def test_float32_actions_take_the_float64_result(info, projection, invalid) -> None:
    """SB3's float32 actions (read by the kernel as they are) give exactly what their float64
    values give: applied action, every info entry, observation and reward, for actions in
    and far out of the box (up to float32's largest), strided arrays included."""
    make = lambda: JointLimitShield(  # noqa: E731
        gym.make("SafeJoint/PlanarReach-v0"), w_max=0.5, info=info, projection=projection,
        on_invalid_action=invalid, intervention_penalty=0.3,
    )  # fmt: skip
    s32, s64 = make(), make()
    s32.reset(seed=1)
    s64.reset(seed=1)
    rng = np.random.default_rng(2)
    big = float(np.finfo(np.float32).max)
    for k in range(300):
        scale = (1.5, 1e3, big)[k % 3]
        a = rng.uniform(-1, 1, 3).astype(np.float32) * np.float32(scale)
        if k % 7 == 0:
            a = np.repeat(a, 2)[::2]  # not contiguous: the converting path
        if invalid == "brake" and k % 11 == 0:
            a[rng.integers(3)] = (np.nan, np.inf, -np.inf)[k % 3]
        kept = a.copy()
        o32, r32, *_, i32 = s32.step(a)
        o64, r64, *_, i64 = s64.step(a.astype(np.float64))
        np.testing.assert_array_equal(a, kept)  # the agent's array is untouched
        assert i32["shield_action_applied"].dtype == np.float64
        assert i32.keys() == i64.keys()
        for key, v in i32.items():
            np.testing.assert_array_equal(v, i64[key], err_msg=key)
        np.testing.assert_array_equal(o32, o64)
        assert r32 == r64
    if invalid == "brake":
        return
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="Expected a finite action"):
            s32.step(np.array([0.0, bad, 0.0], np.float32))
    with pytest.raises(ValueError, match=r"Expected action of shape \(3,\)"):
        s32.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("action", [np.array(0.5), np.float32(0.5), np.float64(0.5), 0.5])
def test_a_0d_action_is_refused_with_its_shape(action) -> None:
    """Not silently taken as shape (1,): the action space holds (1,) arrays only."""
    env = JointLimitShield(gym.make("SafeJoint/SingleJoint-v0"), w_max=0.5)
    env.reset(seed=0)
    assert not env.action_space.contains(np.asarray(action, dtype=np.float32))
    with pytest.raises(ValueError, match=r"Expected action of shape \(1,\), got \(\)"):
        env.step(action)
