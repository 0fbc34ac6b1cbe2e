"""The mjlab action terms on CPU worlds of MuJoCo Warp (run by `make test-mjlab`).

Each rollout is checked independently of the term: after every physics substep the
test reads ``qpos``/``qvel`` from MuJoCo Warp (float32, compared in float64 at zero
tolerance) and the applied command, against the Panda's limits.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mjlab")
torch = pytest.importorskip("torch")

from mjlab.envs import ManagerBasedRlEnv  # noqa: E402

from safe_joint_env import max_disturbance  # noqa: E402
from safe_joint_env.mjlab import (  # noqa: E402
    JointAccelerationActionCfg,
    ShieldedJointPositionActionCfg,
    joint_limit_cost,
    panda_reach_env_cfg,
    panda_reach_runner_cfg,
    register_tasks,
)

N_ENVS = 16
STEPS = 80  # policy steps per rollout: two episodes
W_USER = 0.3  # rad/s^2, the disturbance the tests inject (on top of the term's budget)


class Checker:
    """Counts limit violations from the simulator's state after every physics substep."""

    def __init__(self, env: ManagerBasedRlEnv, action: str = "joint_acc") -> None:
        self.term = env.action_manager.get_term(action)
        lim = self.term.limits
        self.q_min, self.q_max, self.dq_max = lim.q_min, lim.q_max, lim.dq_max
        self.ddq_max = lim.ddq_max
        self.violations = 0  # substep x env with some excess
        self.cmd_violations = 0
        self.excess = 0.0
        self.substeps = 0
        ent = env.scene["robot"]
        self._q_adr = ent.indexing.joint_q_adr[self.term._target_ids].cpu().numpy()
        self._v_adr = ent.indexing.joint_v_adr[self.term._target_ids].cpu().numpy()
        sim = env.sim
        orig = sim.step

        def step() -> None:
            orig()
            q = sim.data.qpos.cpu().numpy()[:, self._q_adr].astype(np.float64)
            dq = sim.data.qvel.cpu().numpy()[:, self._v_adr].astype(np.float64)
            e = np.maximum(q - self.q_max, self.q_min - q)
            e = np.maximum(e, np.abs(dq) - self.dq_max).max(axis=1)
            self.violations += int((e > 0).sum())
            self.excess = max(self.excess, float(e.max()))
            cmd = self.term.acc_command.cpu().numpy().astype(np.float64)
            self.cmd_violations += int((np.abs(cmd) > self.ddq_max).any(axis=1).sum())
            self.substeps += 1

        sim.step = step


def _agent(kind: str, term, gen: torch.Generator) -> torch.Tensor:
    n = (N_ENVS, term.action_dim)
    if kind == "random":
        return torch.rand(n, generator=gen) * 2 - 1
    if kind == "bang":
        return torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    # adversarial: full acceleration towards the nearest position limit
    q, _ = term._state()
    mid = torch.as_tensor((term.limits.q_min + term.limits.q_max) / 2, dtype=q.dtype)
    return torch.where(q >= mid, 1.0, -1.0)


def _inject(term, kind: str, gen: torch.Generator) -> None:
    """Disturb the realised acceleration by up to W_USER (uniform or towards the limit)."""
    apply = term.apply_actions

    def apply_disturbed() -> None:
        cmd = term.acc_command.clone()
        if kind == "uniform":
            w = (torch.rand(cmd.shape, generator=gen) * 2 - 1) * W_USER
        else:
            q, dq = term._state()
            mid = torch.as_tensor((term.limits.q_min + term.limits.q_max) / 2, dtype=q.dtype)
            w = torch.where(dq != 0, torch.sign(dq), torch.sign(q - mid)) * W_USER
        term.acc_command += w
        apply()
        term.acc_command[:] = cmd

    term.apply_actions = apply_disturbed


def _rollout(env, agent: str, disturbance: str | None, steps: int, seed: int) -> Checker:
    """``steps`` policy steps (episodes of 40: resets included) from a fresh monitor."""
    gen = torch.Generator().manual_seed(seed)
    env.reset(seed=seed)
    chk = Checker(env)
    term = chk.term
    term.violations.zero_()
    term.torque_saturated.zero_()
    sim_step, apply = env.sim.step, term.apply_actions
    if disturbance is not None:
        _inject(term, disturbance, gen)
    try:
        for _ in range(steps):
            env.step(_agent(agent, term, gen))
    finally:
        env.sim.step, term.apply_actions = sim_step, apply
    return chk


def _cfg(**kw):
    """The task with 5 substeps (the default is 10) and 2 s episodes, to keep tests short."""
    return panda_reach_env_cfg(num_envs=N_ENVS, decimation=5, episode_length_s=2.0, **kw)


@pytest.fixture(scope="module")
def shielded():
    env = ManagerBasedRlEnv(_cfg(w_max=W_USER), device="cpu")
    yield env
    env.close()


@pytest.fixture(scope="module")
def unshielded():
    env = ManagerBasedRlEnv(_cfg(shield=False), device="cpu")
    yield env
    env.close()


@pytest.mark.parametrize("disturbance", [None, "uniform", "worst"])
@pytest.mark.parametrize("agent", ["random", "bang", "adversarial"])
def test_shielded_panda_never_violates(shielded, agent, disturbance):
    chk = _rollout(shielded, agent, disturbance, steps=STEPS, seed=3)
    assert chk.substeps == STEPS * shielded.cfg.decimation
    assert chk.violations == 0, f"{chk.violations} violations, max excess {chk.excess}"
    assert chk.cmd_violations == 0
    term = chk.term
    assert int(term.violations.sum()) == 0  # the term's own monitor agrees
    assert int(term.torque_saturated.sum()) == 0


@pytest.mark.parametrize("agent", ["random", "bang", "adversarial"])
def test_unshielded_panda_violates(unshielded, agent):
    chk = _rollout(unshielded, agent, None, steps=STEPS, seed=3)
    assert chk.violations > 50
    # the term's monitor sees them too (it also checks the realised acceleration)
    assert int(chk.term.violations.sum()) >= chk.violations


def test_realised_acceleration_is_the_command(shielded):
    """Inverse dynamics through the motors reproduces the command to the budget."""
    env = shielded
    env.reset(seed=0)
    term = env.action_manager.get_term("joint_acc")
    errs = []
    sim = env.sim
    orig = sim.step

    def step() -> None:
        cmd = term.acc_command.clone()
        orig()
        errs.append(float((sim.data.qacc[:, term._v_adr] - cmd).abs().max()))

    sim.step = step
    gen = torch.Generator().manual_seed(1)
    try:
        for _ in range(20):
            env.step(torch.rand(N_ENVS, 7, generator=gen) * 2 - 1)
    finally:
        sim.step = orig
    acc_error = 1e-3 * term.limits.ddq_max
    assert max(errs) < acc_error.min()
    assert max(errs) > 0.0  # float32: not exact, hence the budget


def test_budget_and_limits(shielded):
    term = shielded.action_manager.get_term("joint_acc")
    lim = term.limits
    assert term.dt == pytest.approx(0.05)
    assert term.decimation == 5
    np.testing.assert_allclose(lim.q_min[3], -3.0718, atol=1e-6)  # from jnt_range
    expected = W_USER + lim.ddq_max / 5 + 1e-3 * lim.ddq_max
    assert np.all(term.w_budget >= expected)
    assert np.all(term.w_budget <= expected * 1.01)
    assert np.all(term.w_budget <= max_disturbance(lim, term.dt))
    assert term.bounds is not None and term.bounds.dtype == torch.float32


def test_log_and_cost(shielded):
    env = shielded
    env.reset(seed=0)
    _, _, _, _, extras = env.step(torch.zeros(N_ENVS, 7))
    assert float(extras["log"]["Shield/violation_rate"]) == 0.0
    assert float(extras["log"]["Shield/excess_max"]) == 0.0
    cost = joint_limit_cost(env, "joint_acc")
    assert cost.shape == (N_ENVS,) and float(cost.max()) == 0.0


def test_too_large_disturbance_is_refused():
    cfg = panda_reach_env_cfg(num_envs=2, w_max=2.0)  # joint 2: 2 + 0.1 x 7.5 > 7.5 / 3
    with pytest.raises(ValueError, match="w_max"):
        ManagerBasedRlEnv(cfg, device="cpu")


def test_bad_limits_are_refused():
    cfg = panda_reach_env_cfg(num_envs=2)
    term = cfg.actions["joint_acc"]
    cfg.actions["joint_acc"] = dataclasses.replace(term, dq_max=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"Expected dq_max to have shape \(7,\)"):
        ManagerBasedRlEnv(cfg, device="cpu")


def test_position_actuators_are_refused_for_acceleration():
    import mjlab.tasks  # noqa: F401
    from mjlab.tasks.registry import load_env_cfg

    cfg = load_env_cfg("Mjlab-Lift-Cube-Yam")
    cfg.scene.num_envs = 2
    cfg.actions = {
        "joint_acc": JointAccelerationActionCfg(
            entity_name="robot", actuator_names=("joint[1-6]",), dq_max=3.0, ddq_max=20.0
        )
    }
    cfg.metrics = {}
    with pytest.raises(ValueError, match="motor actuator"):
        ManagerBasedRlEnv(cfg, device="cpu")


def _yam_cfg(shield: bool):
    import mjlab.tasks  # noqa: F401
    from mjlab.envs.mdp.actions import JointPositionActionCfg
    from mjlab.managers.metrics_manager import MetricsTermCfg
    from mjlab.tasks.registry import load_env_cfg

    from safe_joint_env.mjlab import joint_limit_excess

    cfg = load_env_cfg("Mjlab-Lift-Cube-Yam")
    cfg.scene.num_envs = N_ENVS
    scale = cfg.actions["joint_pos"].scale
    arm = [f"joint{i}" for i in range(1, 7)]
    cfg.actions = {
        "arm": ShieldedJointPositionActionCfg(
            entity_name="robot",
            actuator_names=tuple(arm),
            scale={k: scale[k] for k in arm},
            dq_max=3.0,
            ddq_max=30.0,
            shield=shield,
        ),
        "gripper": JointPositionActionCfg(
            entity_name="robot", actuator_names=("left_finger",), scale=scale["left_finger"]
        ),
    }
    cfg.metrics = {
        "joint_limit_excess": MetricsTermCfg(
            func=joint_limit_excess, params={"action_name": "arm"}, per_substep=True
        )
    }
    return cfg


def test_position_targets_on_the_yam_arm():
    """The shielded targets' reference stays in the box; the simulator is measured."""
    from safe_joint_env.torch import continuous_excess

    env = ManagerBasedRlEnv(_yam_cfg(True), device="cpu")
    term = env.action_manager.get_term("arm")
    lim = term.limits
    f = torch.float64
    env.reset(seed=0)
    gen = torch.Generator().manual_seed(0)
    ref_excess, clipped = 0.0, 0
    for _ in range(50):
        q, dq = (x.clone() for x in term._state())
        # targets far outside the range: the shield must cut them back
        env.step(torch.rand(N_ENVS, 7, generator=gen) * 20 - 10)
        box = term.bounds(q, dq)
        a = term.acc_command
        assert bool(((a >= box.lower) & (a <= box.upper)).all())
        t = term.dt
        np.testing.assert_allclose(term._target, q + t * dq + 0.5 * t * t * a, atol=1e-5)
        clipped += int((term._processed_actions - term._target).abs().gt(1e-3).sum())
        e = continuous_excess(
            q.to(f), dq.to(f), a.to(f), t,
            torch.as_tensor(lim.q_min), torch.as_tensor(lim.q_max), torch.as_tensor(lim.dq_max),
        )  # fmt: skip
        ref_excess = max(ref_excess, float(e.max()))
    env.close()
    assert ref_excess <= 0.0, ref_excess
    assert clipped > 0


def test_rsl_rl_ppo_iterations_with_the_shield(tmp_path):
    from mjlab.rl import MjlabOnPolicyRunner, RslRlVecEnvWrapper

    register_tasks()
    env = ManagerBasedRlEnv(_cfg(), device="cpu")
    chk = Checker(env)
    vec = RslRlVecEnvWrapper(env)
    runner = MjlabOnPolicyRunner(
        vec, dataclasses.asdict(panda_reach_runner_cfg(2)), str(tmp_path), "cpu"
    )
    runner.learn(num_learning_iterations=2)
    assert chk.substeps == 2 * 24 * env.cfg.decimation
    assert chk.violations == 0
    env.close()


def test_the_blocks_of_docs_mjlab_run(tmp_path):
    """docs/mjlab.md's Python blocks run as written (training shortened to 1 iteration)."""
    import pathlib
    import re

    doc = pathlib.Path(__file__).resolve().parents[2] / "docs" / "mjlab.md"
    blocks = re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)
    assert len(blocks) == 2
    ns: dict = {"cfg": panda_reach_env_cfg(num_envs=2)}
    exec(compile(blocks[0], "docs/mjlab.md block 0", "exec"), ns)
    env = ManagerBasedRlEnv(ns["cfg"], device="cpu")
    assert env.action_manager.get_term("joint_acc").limits.dq_max.tolist() == [2.0] * 7
    env.close()
    train = (
        blocks[1]
        .replace("num_learning_iterations=200", "num_learning_iterations=1")
        .replace("num_envs=64", "num_envs=4")
        .replace('"runs/mjlab"', repr(str(tmp_path)))
    )
    exec(compile(train, "docs/mjlab.md block 1", "exec"), {})
