"""rsl_rl PPO on the batched torch Panda reach task (run by `make test-mjlab`)."""

from __future__ import annotations

import argparse
import json

import pytest

pytest.importorskip("rsl_rl")
torch = pytest.importorskip("torch")

from safe_joint_env.train.rsl_rl import RslRlVecEnv, make_env, train  # noqa: E402


def test_vecenv_protocol():
    env = make_env(32, "robust", 1.0, 0, compile=False)
    vec = RslRlVecEnv(env)
    assert (vec.num_envs, vec.num_actions, vec.max_episode_length) == (32, 7, 100)
    obs = vec.get_observations()
    assert obs["actor"].shape == (32, 20) and obs["critic"].shape == (32, 20)
    ended = torch.zeros(32, dtype=torch.bool)
    for _ in range(100):
        obs, rew, done, extras = vec.step(torch.rand(32, 7) * 2 - 1)
        assert bool((extras["time_outs"] <= done).all())  # a time-out is a done
        assert bool((vec.last_infos["is_success"] <= done).all())  # success ends it
        ended |= done
    assert rew.shape == (32,) and done.dtype == torch.bool
    assert bool(ended.all()) and vec.episodes >= 32  # episodes of at most 100 steps
    assert vec.violations == 0 and extras["log"]["/shield/violations"] == 0.0


def test_random_episode_lengths_keep_the_observation_right():
    """rsl_rl's init_at_random_ep_len rewrites episode_length_buf; the FK must not care."""
    env = make_env(32, "none", 0.0, 0, compile=False)
    vec = RslRlVecEnv(env)
    vec.episode_length_buf = torch.randint(0, 100, (32,))
    vec.episode_length_buf[:4] = 0  # mid-episode states with a zero step count
    for _ in range(5):
        obs, *_ = vec.step(torch.rand(32, 7) * 2 - 1)
        base = env.unwrapped
        torch.testing.assert_close(obs["actor"][:, 14:17], base.chain.position(base.q))


def test_make_env_refuses_unknown_shield():
    with pytest.raises(ValueError, match="Expected shield to be one of"):
        make_env(4, "naive", 0.0, 0)


@pytest.mark.parametrize("shield", ["robust", "none"])
def test_ppo_iterations_write_the_run_folder(tmp_path, shield):
    args = argparse.Namespace(
        shield=shield, envs=64, iterations=2, w_max=1.0, seed=0, out=str(tmp_path), compile=False
    )
    m = train(args)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(m))
    assert m["env_steps"] == 2 * 24 * 64 and m["eval_episodes"] == 64
    assert "-m safe_joint_env.train.rsl_rl" in (tmp_path / "command.txt").read_text()
    assert (tmp_path / "config.json").exists()
    if shield == "robust":
        assert m["train_violations"] == 0 and m["eval_violations"] == 0
    else:
        assert m["train_violations"] > 0
