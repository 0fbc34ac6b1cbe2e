"""benchmarks/aliasing_critic.py: its returns, and its analysis of a real (tiny) SAC run."""

import math

import numpy as np
import pytest

from benchmarks.aliasing_critic import analyse, critic_loss_curve, discounted_returns


def test_discounted_returns_match_the_definition() -> None:
    rng = np.random.default_rng(0)
    r = rng.normal(size=17)
    g = discounted_returns(r, 0.9, tail=2.5)
    for t in range(len(r)):
        want = sum(0.9**k * r[t + k] for k in range(len(r) - t)) + 0.9 ** (len(r) - t) * 2.5
        assert g[t] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("applied", [False, True])
def test_analyse_a_tiny_sac_run(tmp_path, applied) -> None:
    from safe_joint_env.train.config import RunConfig
    from safe_joint_env.train.run import train_run

    d = tmp_path / "run"
    cfg = RunConfig(algo="sac", env_id="SafeJoint/PlanarReach-v0", timesteps=500, n_envs=1,
                    eval_episodes=0, train_on_applied=applied,
                    hyperparams={"learning_starts": 100, "batch_size": 32})  # fmt: skip
    train_run(cfg, d)
    r = analyse(d, episodes=2)
    assert r["steps"] == 200  # two full 100-step episodes: no success this early
    assert 0.0 <= r["out_of_box"] <= 1.0
    assert math.isfinite(r["over_app_all"])
    curve = critic_loss_curve(d, points=3)  # SB3 logs SAC every 4 episodes: 400 steps
    assert len(curve) == 3 and all(math.isfinite(c) for _, c in curve)


def test_analyse_refuses_a_ppo_run(tiny_run) -> None:
    with pytest.raises(SystemExit, match="not a SAC run"):
        analyse(tiny_run, episodes=1)
