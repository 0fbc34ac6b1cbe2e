"""Runs with ``--dynamics torque``: the robust shield budgets MuJoCo's Euler integration.

Before the budget, the robust shield of a torque-mode run gave the injected disturbance
all of ``max_disturbance``; the substeps' semi-implicit Euler moved the joints further
(``timestep * dt * a / 2`` of position per step) and a constant disturbance drove
PlanarReach past its limits on 15-20 % of the steps (up to 4e-4 rad), unreported.
"""

import numpy as np
import pytest
from safe_joint_env.train.config import ConfigError
from safe_joint_env.train.run import EnvSetting, make_env_fn, torque_budget

from safe_joint_env import max_disturbance

PLANAR, PANDA = "SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0"


def test_the_budget_is_the_euler_term_of_the_largest_acceleration():
    env = make_env_fn(EnvSetting(PLANAR, "robust", "uniform", 0.5, "torque"))()
    u = env.unwrapped
    lim, dt = u.joint_limits, u.dt
    cap = max_disturbance(lim, dt)
    budget = (u.model.opt.timestep / dt) * (lim.ddq_max + cap)
    np.testing.assert_allclose(torque_budget(env, lim, dt), budget, rtol=1e-15)
    assert (budget > 0).all() and (budget < cap).all()
    injected = 0.5 * (cap - budget)
    np.testing.assert_allclose(env.get_wrapper_attr("w_max"), budget + injected, rtol=1e-12)
    # the disturbance wrapper below the shield injects only the rest
    from safe_joint_env import AccelerationDisturbance

    inner = env
    while not isinstance(inner, AccelerationDisturbance):
        inner = inner.env
    np.testing.assert_allclose(inner.w_max, injected, rtol=1e-12)
    env.close()


def test_kinematic_runs_keep_the_whole_budget_for_the_disturbance():
    env = make_env_fn(EnvSetting(PLANAR, "robust", "uniform", 1.0, "kinematic"))()
    u = env.unwrapped
    np.testing.assert_allclose(
        env.get_wrapper_attr("w_max"), max_disturbance(u.joint_limits, u.dt), rtol=1e-12
    )
    env.close()


@pytest.mark.parametrize(
    "env_id, disturbance",
    [
        (PLANAR, "constant"),
        (PLANAR, "adversarial"),
        pytest.param(PANDA, "constant", marks=pytest.mark.slow),
    ],
)
@pytest.mark.parametrize("agent", ["bang-bang", "uniform"])
def test_robust_torque_runs_never_violate(env_id, disturbance, agent):
    env = make_env_fn(EnvSetting(env_id, "robust", disturbance, 1.0, "torque"))()
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    violating = recovery = 0
    for _ in range(1500):
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        if agent == "bang-bang":
            a = np.sign(a)
        _, _, term, trunc, info = env.step(a)
        violating += info["cost"] > 0
        recovery += bool(info["shield_recovery"])
        if term or trunc:
            env.reset()
    env.close()
    assert violating == 0
    assert recovery == 0  # the states never left the robust kernel


def test_model_error_has_no_a_priori_budget():
    env = make_env_fn(
        EnvSetting(
            PLANAR,
            "robust",
            "uniform",
            1.0,
            "torque",
            env_kwargs={"model_error": {"mass_scale": 1.1}},
        )
    )
    with pytest.raises(
        ConfigError, match="model_error: the inverse-dynamics error has no a priori"
    ):
        env()


def test_without_the_budget_the_shield_reports_every_violating_step(monkeypatch):
    """The integration error is measured (``q_zoh_error``): an unbudgeted run is flagged."""
    import safe_joint_env.train.run as run

    monkeypatch.setattr(run, "torque_budget", lambda env, limits, dt: 0.0)
    env = make_env_fn(EnvSetting(PLANAR, "robust", "constant", 1.0, "torque"))()
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    violating = flagged = 0
    for _ in range(600):
        _, _, term, trunc, info = env.step(np.sign(rng.uniform(-1.0, 1.0, env.action_space.shape)))
        violating += info["cost"] > 0
        flagged += info["cost"] > 0 and info["disturbance_over_budget"]
        if term or trunc:
            env.reset()
    env.close()
    assert violating > 0 and flagged == violating


def test_a_budget_that_leaves_the_disturbance_nothing_is_refused():
    make = make_env_fn(
        EnvSetting(PLANAR, "robust", "uniform", 1.0, "torque", env_kwargs={"timestep": 0.025})
    )
    with pytest.raises(ConfigError, match=r"integration budget .* is not below max_disturbance"):
        make()
