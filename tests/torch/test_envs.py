"""The reference batched env and the torch vector shield, end to end."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from safe_joint_env import max_disturbance
from safe_joint_env.errors import Float32LimitWarning
from safe_joint_env.torch import (
    AccelerationBounds,
    TorchDoubleIntegratorEnv,
    TorchJointLimitShield,
    continuous_excess,
)
from tests import oracle
from tests.core.cases import BAXTER, PANDA, SINGLE


def _sim_budget(lim, dt):
    """The disturbance bound a float32 simulator's rounding leaves (bounds.w_max).

    Below ``max_disturbance`` only where alpha_2 is at its cap (Baxter's joints 2-6 at
    dt = 0.05: 10 - 7.6e-5 rad/s^2), where the velocity margin costs disturbance.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Float32LimitWarning)
        b = AccelerationBounds(lim, dt, max_disturbance(lim, dt), sim_dtype=torch.float32)
    return b.w_max


def _adversarial(env):
    _, dq = env.joint_state()
    return torch.where(dq >= 0.0, 1.0, -1.0).to(env.dtype)  # full speed into the limits


def _random(env):
    return 2.0 * torch.rand(env.num_envs, env.joint_limits.n, dtype=env.dtype) - 1.0


def _run(env, venv, agent, steps):
    venv.reset(seed=3)
    cert, worst = True, -np.inf
    for _ in range(steps):
        _, _, _, _, info = venv.step(agent(env))
        worst = max(worst, float(info["violation_excess"].max()))
        if "shield_certified" in info:
            cert = cert and bool(info["shield_certified"].all())
    return int(env.violations.sum()), worst


FAST = [
    (torch.float32, "worst", _adversarial, PANDA, 0.05),
    (torch.float32, "uniform", _random, SINGLE, 0.1),
    (torch.float64, "worst", _adversarial, SINGLE, 0.1),
]
FULL = [
    pytest.param(dt_, d, a, lim, dt, marks=pytest.mark.slow)
    for dt_ in (torch.float32, torch.float64)
    for d in ("uniform", "worst")
    for a in (_adversarial, _random)
    for lim, dt in ((PANDA, 0.05), (BAXTER, 0.05), (SINGLE, 0.1))
]


@pytest.mark.parametrize("dtype,disturbance,agent,lim,dt", FAST + FULL)
def test_robust_shield_zero_violations_unshielded_many(dtype, disturbance, agent, lim, dt):
    w = _sim_budget(lim, dt) if dtype == torch.float32 else max_disturbance(lim, dt)
    kw = dict(w_max=w, disturbance=disturbance, dtype=dtype, seed=1, max_episode_steps=60)
    env = TorchDoubleIntegratorEnv(48, lim, dt, tol=0.0, **kw)
    shielded = TorchJointLimitShield(env, w_max=w)
    if dtype == torch.float64:  # float64 safe by construction too (default: numpy path's box)
        shielded.bounds = type(shielded.bounds)(lim, dt, w, dtype=dtype, certify=True)
    n_viol, worst = _run(env, shielded, agent, 120)
    assert n_viol == 0 and worst <= 0.0  # no excess at all, even of float rounding
    bare = TorchDoubleIntegratorEnv(64, lim, dt, **kw)
    n_bare, _ = _run(bare, bare, agent, 120)
    if agent is _adversarial:
        assert n_bare > 500
    nominal_env = TorchDoubleIntegratorEnv(64, lim, dt, **kw)
    nominal = TorchJointLimitShield(nominal_env, w_max=0.0)
    n_nom, _ = _run(nominal_env, nominal, agent, 120)
    if agent is _adversarial and disturbance == "worst":
        assert n_nom > 0  # the nominal shield does not hold under disturbance


def test_env_step_is_the_exact_zoh_and_counts_continuous_violations():
    env = TorchDoubleIntegratorEnv(4, SINGLE, 0.1, dtype=torch.float64, seed=0)
    env.reset(seed=0)
    env.q = torch.tensor([[0.0], [1.99], [0.0], [-1.99]], dtype=torch.float64)
    env.dq = torch.tensor([[1.0], [0.5], [-4.99], [-0.4]], dtype=torch.float64)
    q0, dq0 = env.q.clone(), env.dq.clone()
    a = torch.tensor([[0.5], [1.0], [-1.0], [1.0]], dtype=torch.float64)
    _, _, _, _, info = env.step(a)
    q1, dq1 = oracle.step(q0.numpy(), dq0.numpy(), a.numpy() * 10.0, 0.0, 0.1)
    assert np.allclose(env.q.numpy(), q1, atol=1e-15) and np.allclose(env.dq.numpy(), dq1)
    assert info["violation"].tolist() == [False, True, True, False]
    lo, hi = oracle.position_range(q0.numpy(), dq0.numpy(), a.numpy() * 10.0, 0.0, 0.1)
    exc = continuous_excess(q0, dq0, a * 10.0, 0.1, *(torch.tensor(x) for x in (
        SINGLE.q_min, SINGLE.q_max, SINGLE.dq_max)))  # fmt: skip
    expect = np.maximum(
        np.maximum(hi - 2.0, -2.0 - lo), np.maximum(np.abs(dq0.numpy()), np.abs(dq1)) - 5.0
    )
    assert np.allclose(exc.numpy(), expect)
    assert env.violations.tolist() == [0, 1, 1, 0]


def test_env_autoreset_same_step_and_seeding():
    env = TorchDoubleIntegratorEnv(3, PANDA, 0.05, max_episode_steps=2, seed=5)
    obs, _ = env.reset(seed=9)
    assert obs.shape == (3, 21) and obs.dtype == torch.float32
    a = torch.zeros(3, 7)
    env.step(a)
    _, _, term, trunc, info = env.step(a)
    assert trunc.all() and not term.any() and info["_final_obs"].all()
    assert (env.steps == 0).all()
    assert bool(
        oracle.kernel_excess(env.q.double().numpy(), env.dq.double().numpy(), PANDA, 0.0).max() <= 0
    )
    other = TorchDoubleIntegratorEnv(3, PANDA, 0.05, max_episode_steps=2, seed=5)
    obs2, _ = other.reset(seed=9)
    assert torch.equal(obs, obs2)


def test_wrapper_infos_and_agent_tensor_untouched():
    w = max_disturbance(PANDA, 0.05)
    env = TorchDoubleIntegratorEnv(16, PANDA, 0.05, w_max=w, disturbance="worst", seed=2)
    venv = TorchJointLimitShield(env, w_max=w)
    venv.reset(seed=1)
    a = torch.ones(16, 7)
    a[0, 0] = float("nan")
    before = a.clone()
    _, _, _, _, info = venv.step(a)
    assert torch.equal(a.isnan(), before.isnan())
    assert torch.equal(torch.nan_to_num(a), torch.nan_to_num(before))
    for k in ("shield_intervened", "shield_correction", "shield_viable", "shield_certified"):
        assert info[k].shape == (16,)
    assert bool(info["shield_intervened"][0])
    out, _ = venv.shield(torch.zeros(16, 7))
    lo, hi = venv.bounds(*env.joint_state())
    back = env.action_to_acc(out)
    assert bool(((back >= lo) & (back <= hi)).all())  # the env applies an acceleration in the box


class _DiscreteStub(gym.vector.VectorEnv):
    def __init__(self):
        self.num_envs = 2
        self.single_action_space = gym.spaces.Discrete(3)
        self.action_space = gym.spaces.MultiDiscrete([3, 3])
        self.single_observation_space = gym.spaces.Box(-1, 1, (1,))
        self.observation_space = gym.spaces.Box(-1, 1, (2, 1))


def test_wrapper_errors():
    with pytest.raises(TypeError, match="needs a Box action space, got Discrete"):
        TorchJointLimitShield(_DiscreteStub())
    env = TorchDoubleIntegratorEnv(2, PANDA, 0.05)
    venv = TorchJointLimitShield(env)
    with pytest.raises(ValueError, match=r"Expected actions of shape \(2, 7\), got \(2, 6\)"):
        venv.step(torch.zeros(2, 6))
    with pytest.raises(TypeError, match=r"Expected actions to be a torch\.Tensor"):
        venv.step(np.zeros((2, 7)))
    with pytest.raises(ValueError, match="Expected disturbance to be one of"):
        TorchDoubleIntegratorEnv(2, PANDA, 0.05, disturbance="gusty")


def _bang_bang(env):
    """Random full-scale commands, a new sign every step."""
    return torch.where(torch.rand(env.num_envs, env.joint_limits.n) < 0.5, -1.0, 1.0).to(env.dtype)


def _float32_violations(lim, dt, disturbance, agent, num_envs, steps, sim_dtype="env"):
    w = _sim_budget(lim, dt)
    env = TorchDoubleIntegratorEnv(
        num_envs, lim, dt, w_max=w, disturbance=disturbance, dtype=torch.float32, seed=5,
        max_episode_steps=100, tol=0.0,
    )  # fmt: skip
    venv = TorchJointLimitShield(env, w_max=w, sim_dtype=sim_dtype)
    torch.manual_seed(7)
    return _run(env, venv, agent, steps)


@pytest.mark.parametrize("disturbance", ["none", "uniform", "worst"])
@pytest.mark.parametrize("agent", [_adversarial, _random, _bang_bang])
@pytest.mark.parametrize("lim,dt", [(PANDA, 0.05), (SINGLE, 0.1)])
def test_float32_simulator_records_no_violation(disturbance, agent, lim, dt):
    """A float32 env (its own rounding of every step) with the float32 shield: 0 at tol 0."""
    n_viol, worst = _float32_violations(lim, dt, disturbance, agent, 256, 200)
    assert n_viol == 0 and worst <= 0.0


def test_float32_simulator_rounding_needs_the_margin():
    """Without sim_dtype the float32 env's rounding of a step does break the limits."""
    n_viol, worst = _float32_violations(PANDA, 0.05, "worst", _adversarial, 256, 200, None)
    assert n_viol > 0 and 0.0 < worst < 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("disturbance", ["none", "uniform", "worst"])
@pytest.mark.parametrize("agent", [_adversarial, _random, _bang_bang])
def test_float32_simulator_a_million_steps(disturbance, agent):
    """10^6 env steps (1000 envs x 1000 steps) of the Panda in float32: 0 violations."""
    n_viol, worst = _float32_violations(PANDA, 0.05, disturbance, agent, 1000, 1000)
    assert n_viol == 0 and worst <= 0.0


def test_float32_budget_at_the_velocity_cap_warns():
    """Baxter at dt = 0.05 (alpha_2 at 1/3): the float32 margin lowers the admissible w_max."""
    w = max_disturbance(BAXTER, 0.05)
    with pytest.warns(Float32LimitWarning, match=r"exceeds what a float32 simulator's rounding"):
        b = AccelerationBounds(BAXTER, 0.05, w, sim_dtype=torch.float32)
    assert (b.w_max <= w).all() and (b.w_max < w).any()
    assert (w - b.w_max).max() < 1e-4
    with warnings.catch_warnings():
        warnings.simplefilter("error", Float32LimitWarning)
        AccelerationBounds(PANDA, 0.05, max_disturbance(PANDA, 0.05), sim_dtype=torch.float32)
