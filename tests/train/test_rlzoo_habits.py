"""What SB3 and RL Zoo users type and expect: their flags, models, envs and wrappers."""

import json

import gymnasium as gym
import numpy as np
import pytest
from safe_joint_env.train.cli import build_parser, main
from safe_joint_env.train.config import ConfigError, RunConfig, check_algo_kwargs

from safe_joint_env import JointLimitMonitor, JointLimitShield, max_disturbance

TINY = ["--hyperparams", "n_steps=64", "batch_size=32", "n_epochs=1"]


def _error(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_a_plain_sb3_model_evaluates_with_algo_and_env(tmp_path, capsys):
    from stable_baselines3 import PPO

    env = gym.make("SafeJoint/SingleJoint-v0")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    model.save(tmp_path / "mine.zip")  # the user's own script: no run folder
    path = str(tmp_path / "mine.zip")
    assert "give --algo" in _error(["evaluate", "--model", path, "--episodes", "1"], capsys)
    assert main(["evaluate", "--model", path, "--algo", "ppo", "--env", "SafeJoint/SingleJoint-v0",
                 "--episodes", "2", "--shield", "robust"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["eval"]["episodes"] == 2 and out["eval"]["violation_episode_rate"] == 0.0


def test_a_plain_sb3_model_on_a_dict_observation_picks_multi_input_policy(tmp_path, capsys):
    from stable_baselines3 import SAC

    env = gym.make("SafeJoint/PlanarReach-v0", observation="goal")
    model = SAC("MultiInputPolicy", env, learning_starts=10, batch_size=16, buffer_size=200, seed=0)
    model.learn(20)
    model.save(tmp_path / "goal.zip")
    assert main(["evaluate", "--model", str(tmp_path / "goal.zip"), "--algo", "sac",
                 "--env", "SafeJoint/PlanarReach-v0", "--env-kwargs", "observation=goal",
                 "--episodes", "1"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["eval"]["episodes"] == 1


def test_the_policy_follows_the_observation_space_and_a_wrong_one_is_one_error_line(capsys):
    goal = RunConfig(
        algo="sac", env_id="SafeJoint/PlanarReach-v0", env_kwargs={"observation": "goal"}
    )
    assert goal.resolved().to_dict()["policy"] == "MultiInputPolicy"
    assert (
        RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0").resolved().to_dict()["policy"]
        == "MlpPolicy"
    )
    err = _error(["train", "--env", "SafeJoint/SingleJoint-v0", "--timesteps", "64",
                  "--hyperparams", "policy=MultiInputPolicy", "--no-progress"], capsys)  # fmt: skip
    assert "policy MultiInputPolicy does not fit the Box observation space" in err


def test_a_users_env_kwargs_win_over_file_defaults_that_do_not_apply():
    cfg = RunConfig(
        algo="sac", env_id="SafeJoint/PandaReach-v0", env_kwargs={"observation": "goal"}
    )
    with pytest.warns(
        UserWarning, match="dropped the hyperparameter file's env_kwargs distance_scale"
    ):
        r = cfg.resolved().to_dict()
    assert r["env_kwargs"]["observation"] == "goal" and "distance_scale" not in r["env_kwargs"]
    assert r["env_kwargs"]["action_mode"] == "joint_velocity"  # the other defaults stay
    assert r["policy"] == "MultiInputPolicy"
    # a user's own bad kwarg is not dropped: it is an error naming it
    with pytest.raises(ConfigError, match="observation"):
        RunConfig(algo="sac", env_id="SafeJoint/PandaReach-v0",
                  env_kwargs={"observation": "nonsense"}).resolved()  # fmt: skip


def _goal_stack():
    env = gym.make("SafeJoint/PandaReach-v0", observation="goal")
    w = max_disturbance(env.unwrapped.joint_limits, env.unwrapped.dt)
    return JointLimitMonitor(JointLimitShield(env, w_max=w))


def test_sb3_check_env_passes_on_the_monitored_shielded_goal_env():
    from stable_baselines3.common.env_checker import check_env

    env = _goal_stack()
    check_env(env, warn=False)
    obs, info = env.reset(seed=0)
    r = env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert r == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)


def test_public_settings_are_reachable_with_get_wrapper_attr():
    env = _goal_stack()
    shield = env.env
    np.testing.assert_array_equal(env.get_wrapper_attr("w_max"), shield.bounds.w_max)
    assert env.get_wrapper_attr("method") == "viability"
    assert env.get_wrapper_attr("bound") == "paper"
    assert env.get_wrapper_attr("projection") == "clip"


def test_make_vec_env_with_the_monitor_as_wrapper_class_says_what_to_do():
    from stable_baselines3.common.env_util import make_vec_env

    from safe_joint_env.wrappers.monitor import EPISODE_KEYS

    with pytest.raises(ValueError, match="build the monitor inside the env factory"):
        make_vec_env("SafeJoint/SingleJoint-v0", 1, wrapper_class=JointLimitMonitor,
                     monitor_kwargs={"info_keywords": ("episode_steps",)})  # fmt: skip

    def factory():
        env = gym.make("SafeJoint/SingleJoint-v0")
        return JointLimitMonitor(
            JointLimitShield(
                env, w_max=max_disturbance(env.unwrapped.joint_limits, env.unwrapped.dt)
            )
        )

    venv = make_vec_env(factory, 1, monitor_kwargs={"info_keywords": EPISODE_KEYS})
    venv.reset()
    for _ in range(60):  # 50-step episodes
        _, _, dones, infos = venv.step(np.zeros((1, 1)))
        if dones[0]:
            assert infos[0]["episode"]["episode_steps"] == 50
            assert infos[0]["episode"]["episode_violation_steps"] == 0
            break
    else:
        raise AssertionError("no episode ended")


def test_rl_zoo_training_flags(tmp_path, capsys):
    out = tmp_path / "run"
    tb = tmp_path / "tb"
    rc = main(["train", "--env", "SafeJoint/SingleJoint-v0", "-n", "128", "--n-envs", "1",
               "--eval-freq", "64", "--save-freq", "64", "-tb", str(tb), "--eval-episodes", "1",
               "--device", "cpu", "--seed", "3", "--out", str(out), "--no-progress", *TINY])  # fmt: skip
    assert rc == 0
    capsys.readouterr()
    assert (out / "evaluations.npz").is_file() and (out / "best_model.zip").is_file()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "model_128_steps.zip", "model_64_steps.zip",
    ]  # fmt: skip
    assert any(
        (tb / RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", seed=3).name).iterdir()
    )
    assert json.loads((out / "metrics.json").read_text())["train"]["timesteps"] == 128


def test_rl_zoo_flags_are_in_the_help_with_defaults():
    text = build_parser()._subparsers._group_actions[0].choices["train"].format_help()
    for flag in ("-n TIMESTEPS, --n-timesteps TIMESTEPS", "--device DEVICE", "(default: cpu)",
                 "--eval-freq EVAL_FREQ", "--save-freq SAVE_FREQ", "-tb DIR, --tensorboard-log DIR",
                 "--seed SEED"):  # fmt: skip
        assert flag in " ".join(text.split()), flag


def test_bad_rl_zoo_flag_values_are_one_error_line(capsys):
    import torch

    base = ["train", "--env", "SafeJoint/SingleJoint-v0", "--no-progress"]
    assert "--eval-freq > 0" in _error([*base, "--eval-freq", "0"], capsys)
    assert "device" in _error([*base, "--device", "tpu"], capsys)
    if not torch.cuda.is_available():
        assert "torch sees no CUDA device" in _error([*base, "--device", "cuda"], capsys)


def test_td3_trains_evaluates_and_checks_its_noise(tmp_path, capsys):
    out = tmp_path / "td3"
    assert main(["train", "--algo", "td3", "--env", "SafeJoint/SingleJoint-v0", "-n", "200",
                 "--eval-episodes", "1", "--out", str(out), "--no-progress",
                 "--hyperparams", "learning_starts=50", "batch_size=32"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["evaluate", "--model", str(out / "model.zip"), "--episodes", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["eval"]["episodes"] == 1
    with pytest.raises(ConfigError, match="noise_type"):
        check_algo_kwargs("td3", {"noise_type": "pink"})
    with pytest.raises(ConfigError, match="noise_std"):
        check_algo_kwargs("td3", {"noise_std": -1.0})
    with pytest.raises(ConfigError, match="Unknown hyperparameter 'noise_type'"):
        check_algo_kwargs("ppo", {"noise_type": "normal"})
