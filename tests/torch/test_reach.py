"""Torch forward kinematics and the batched Panda reach task (envs/torch_reach.py)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
mujoco = pytest.importorskip("mujoco")

from safe_joint_env.envs.robots import PandaReachEnv, PlanarReachEnv  # noqa: E402
from safe_joint_env.envs.torch_reach import TorchReachEnv, make_torch_panda_reach  # noqa: E402

from safe_joint_env.torch import TorchJointLimitShield  # noqa: E402
from safe_joint_env.torch.kinematics import TorchChain  # noqa: E402


def _model(env_cls):
    env = env_cls()
    u = env.unwrapped
    return env, u.model, u.data, u.model.site(u._ee_site).name, list(u.joint_limits.names)


@pytest.mark.parametrize("env_cls", [PandaReachEnv, PlanarReachEnv])
def test_chain_matches_mujoco(env_cls):
    env, m, d, site, joints = _model(env_cls)
    chain = TorchChain.from_mujoco(m, joints, site, dtype=torch.float64)
    qadr = [m.jnt_qposadr[m.joint(j).id] for j in joints]
    sid = m.site(site).id
    rng = np.random.default_rng(0)
    qs = rng.uniform(-np.pi, np.pi, (64, len(joints)))
    got = chain.position(torch.as_tensor(qs)).numpy()
    for q, p in zip(qs, got, strict=True):
        d.qpos[:] = 0.0
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(p, d.site_xpos[sid], atol=1e-12)
    # batch shape kept
    assert chain.position(torch.zeros(2, 3, len(joints), dtype=torch.float64)).shape == (2, 3, 3)
    env.close()


def test_chain_errors():
    env, m, _, site, joints = _model(PandaReachEnv)
    with pytest.raises(ValueError, match="No joint named 'nope'"):
        TorchChain.from_mujoco(m, ["nope"], site)
    with pytest.raises(ValueError, match="Expected joints"):
        TorchChain.from_mujoco(m, joints[::-1], site)
    with pytest.raises(ValueError, match="has joints not listed"):
        TorchChain.from_mujoco(m, joints[1:], site)
    chain = TorchChain.from_mujoco(m, joints, site)
    with pytest.raises(ValueError, match=r"Expected q of shape \(\.\.\., 7\)"):
        chain.position(torch.zeros(4, 6))
    with pytest.raises(ValueError, match="unit joint axes"):
        TorchChain(np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)), [[0.0, 0.0, 2.0]])
    with pytest.raises(ValueError, match="Expected axis"):
        TorchChain(np.eye(3)[None], np.zeros((1, 3)), [[0.0, 0.0, 1.0]])
    env.close()


@pytest.fixture(scope="module")
def panda():
    return make_torch_panda_reach(256, seed=0, pool_size=4096)


def test_reach_env_observation_and_info(panda):
    env = panda
    obs, _ = env.reset(seed=1)
    assert obs.shape == (256, 20) and obs.dtype == torch.float32
    assert env.single_observation_space.shape == (20,)
    ee = env.chain.position(env.q)
    torch.testing.assert_close(obs[:, 14:17], ee)
    torch.testing.assert_close(obs[:, 17:20], env.target - ee)
    obs, rew, term, _, infos = env.step(torch.zeros(256, 7))
    ee = env.chain.position(env.q)
    keep = ~term  # a success ends the episode (the obs is then a fresh start)
    torch.testing.assert_close(obs[keep, 14:17], ee[keep])  # FK of the stepped state
    torch.testing.assert_close(term, infos["is_success"])
    dist = infos["distance"]
    torch.testing.assert_close(dist[keep], torch.linalg.vector_norm(env.target - ee, dim=-1)[keep])
    torch.testing.assert_close(rew, -dist + (dist < 0.05).float())
    assert infos["is_success"].dtype == torch.bool


def test_reach_env_resets_from_the_pool_with_matching_ee():
    env = make_torch_panda_reach(64, seed=0, pool_size=512, max_episode_steps=3)
    env.reset(seed=0)
    ended = torch.zeros(64, dtype=torch.bool)
    since = torch.zeros(64, dtype=env.steps.dtype)  # steps since each env's last reset
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        obs, _, term, trunc, _ = env.step(torch.rand(64, 7, generator=gen) * 2 - 1)
        done = term | trunc
        ended |= done
        since = torch.where(done, 0, since + 1)
    assert bool(ended.all()) and bool(trunc.any())
    torch.testing.assert_close(obs[:, 14:17], env.chain.position(env.q))  # fresh episodes
    # an env that ended (a success before the time limit too) starts again from step 0
    torch.testing.assert_close(env.steps, since, rtol=0, atol=0)
    # targets are reachable: the FK of a configuration inside the ranges
    assert bool(torch.isin(env.target[:, 0], env._pool_target[:, 0]).all())


def test_start_states_are_viable_and_central():
    from safe_joint_env import AccelerationBounds

    env = make_torch_panda_reach(8, seed=0, pool_size=4096, w_max=1.0)
    lim = env.joint_limits
    q, dq = env._pool_q.double().numpy(), env._pool_dq.double().numpy()
    mid, half = (lim.q_min + lim.q_max) / 2, (lim.q_max - lim.q_min) / 2
    assert np.all(np.abs(q - mid) <= 0.5 * half + 1e-6)
    assert np.all(np.abs(dq) <= 0.1 * lim.dq_max + 1e-6)
    d = AccelerationBounds(lim, 0.05, 1.0).detail(q, dq)
    assert bool(np.all(d.viable))


def test_reach_env_errors(panda):
    with pytest.raises(TypeError, match="Expected chain to be a TorchChain"):
        TorchReachEnv(4, object(), panda.joint_limits, 0.05)
    with pytest.raises(ValueError, match="target_fraction"):
        TorchReachEnv(4, panda.chain, panda.joint_limits, 0.05, target_fraction=0.0)
    with pytest.raises(ValueError, match=r"Expected init_fraction in \[0, 1\]"):
        TorchReachEnv(4, panda.chain, panda.joint_limits, 0.05, init_fraction=1.5)
    with pytest.raises(ValueError, match="pool_size"):
        TorchReachEnv(4, panda.chain, panda.joint_limits, 0.05, pool_size=0)


@pytest.mark.parametrize("compile", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_shielded_reach_never_violates(compile):
    """float32 state, uniform disturbance at w_max, random and bang-bang agents, tol 0."""
    if compile:
        pytest.importorskip("torch._inductor")
    w = 1.0
    env = make_torch_panda_reach(512, seed=3, w_max=w, disturbance="uniform", tol=0.0)
    sh = TorchJointLimitShield(env, w_max=w, compile=compile)
    sh.reset(seed=3)
    gen = torch.Generator().manual_seed(0)
    bare = make_torch_panda_reach(512, seed=3, w_max=w, disturbance="uniform", tol=0.0)
    bare.reset(seed=3)
    with torch.inference_mode():  # as rsl_rl collects (a compiled graph once broke here)
        for k in range(150):
            a = torch.rand(512, 7, generator=gen) * 2 - 1
            if k % 2:
                a = torch.sign(a)
            sh.step(a)
            bare.step(a)
    assert int(env.violations.sum()) == 0
    assert int(bare.violations.sum()) > 1000


def test_project_is_shield_and_detail(panda):
    from safe_joint_env.torch import AccelerationBounds

    b = AccelerationBounds(panda.joint_limits, 0.05, 1.0)
    panda.reset(seed=5)
    q, dq = panda.joint_state()
    acc = torch.randn(256, 7) * 30
    acc[0, 0] = float("nan")
    applied, d = b.project(q, dq, acc)
    torch.testing.assert_close(applied, b.shield(q, dq, acc), rtol=0, atol=0)
    ref = b.detail(q, dq)
    torch.testing.assert_close(d.lower, ref.lower, rtol=0, atol=0)
    torch.testing.assert_close(d.upper, ref.upper, rtol=0, atol=0)


def test_compile_flag_is_checked(panda):
    with pytest.raises(TypeError, match="Expected compile to be a bool"):
        TorchJointLimitShield(panda, compile="yes")


def test_assigned_bounds_are_used(panda):
    """Replacing ``bounds`` changes what the shield projects into."""
    from safe_joint_env.torch import AccelerationBounds

    env = make_torch_panda_reach(4, seed=0, pool_size=64)
    sh = TorchJointLimitShield(env)
    sh.reset(seed=0)
    lim = env.joint_limits
    env.q = torch.tensor(lim.q_max - 0.05, dtype=torch.float32).expand(4, 7).clone()
    env.dq = torch.full((4, 7), 0.5)  # moving into the upper limits: the box binds
    wide, _ = sh.shield(torch.ones(4, 7))
    sh.bounds = AccelerationBounds(panda.joint_limits, 0.05, 2.0)  # a larger w_max: narrower
    narrow, _ = sh.shield(torch.ones(4, 7))
    assert bool((narrow <= wide).all()) and bool((narrow < wide).any())
    with pytest.raises(TypeError, match="Expected an AccelerationBounds"):
        sh.bounds = None
