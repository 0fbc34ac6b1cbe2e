"""benchmarks/diagnose_pressed.py: the critic's gradient, and the analysis of real (tiny) runs."""

import numpy as np
import pytest

from benchmarks.aliasing_critic import critic_q
from benchmarks.diagnose_pressed import _span, analyse, critic_grad


@pytest.fixture(scope="module")
def tiny_sac(tmp_path_factory):
    from safe_joint_env.train.config import RunConfig
    from safe_joint_env.train.run import train_run

    d = tmp_path_factory.mktemp("sac") / "run"
    cfg = RunConfig(algo="sac", env_id="SafeJoint/PlanarReach-v0", timesteps=400, n_envs=1,
                    eval_episodes=0, hyperparams={"learning_starts": 100, "batch_size": 32})  # fmt: skip
    train_run(cfg, d)
    return d


def test_critic_grad_matches_finite_differences(tiny_sac) -> None:
    from benchmarks.aliasing_critic import load_run

    _, env, model = load_run(tiny_sac)
    rng = np.random.default_rng(0)
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)])
    act = rng.uniform(-0.9, 0.9, size=(4, env.action_space.shape[0]))
    model.critic.double()  # float64: a central difference with a step small enough for ReLU kinks
    g = critic_grad(model, obs, act)
    assert g.shape == act.shape
    h = 1e-6
    for k in range(act.shape[1]):
        e = np.zeros_like(act)
        e[:, k] = h
        fd = (critic_q(model, obs, act + e) - critic_q(model, obs, act - e)) / (2 * h)
        np.testing.assert_allclose(g[:, k], fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("min_pressed", [0, 10**6])
def test_analyse_a_tiny_sac_run(tiny_sac, min_pressed) -> None:
    r = analyse(tiny_sac, episodes=2, near=0.02, min_pressed=min_pressed)
    assert r["episodes"] == 2
    assert r["failures"] == [0, 1]  # 400 steps: no success this early
    pf = r["pressed_failures"]
    if min_pressed:
        assert pf == [] and "gap_median" not in r
        return
    assert [p[0] for p in pf] == [0, 1]  # every failure counts with min_pressed 0
    for _, pressed, distance, gap_to_end, at_end, pressed_all in pf:
        assert 0 <= pressed <= at_end <= 100 and pressed <= pressed_all
        assert distance >= 0.05 and 0.0 <= gap_to_end <= 1.0
    if "gap_median" in r:  # the critic part runs only when some step was pressed
        # one critic row per pressed joint and step of the pressed failures, no other
        assert r["pressed_steps"] == sum(p[5] for p in pf)
        assert 0.0 <= r["gap_positive"] <= 1.0 and 0.0 <= r["grad_into"] <= 1.0


def test_analyse_a_ppo_run_has_no_critic_figures(tiny_run) -> None:
    r = analyse(tiny_run, episodes=1, near=0.02, min_pressed=0)
    assert "gap_median" not in r and r["episodes"] == 1


def test_span() -> None:
    assert _span([], 0, "d") == "-"
    assert _span([(3, 0.5), (1, 0.25)], 0, "d") == "1-3"
    assert _span([(3, 0.5), (1, 0.25)], 1, ".2f") == "0.25-0.50"
