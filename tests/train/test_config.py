import pytest
from safe_joint_env.train.config import ConfigError, RunConfig, load_hyperparams, parse_overrides


def test_default_then_env_entry():
    hp = load_hyperparams("ppo", "SafeJoint/PandaReach-v0")
    assert hp["n_timesteps"] == 300000 and hp["policy_kwargs"] == {"net_arch": [128, 128]}
    assert hp["n_steps"] == 128 and hp["n_epochs"] == 10  # the shared block, the default
    assert load_hyperparams("ppo", "Pendulum-v1")["n_timesteps"] == 100000  # default only


def test_exponent_floats_are_floats():
    assert parse_overrides(["learning_rate=3e-4", "x=[1e-3, 2]"]) == {
        "learning_rate": 3e-4,
        "x": [1e-3, 2],
    }


def test_overrides_are_yaml_values_never_eval():
    o = parse_overrides(
        ["batch_size=64", "policy_kwargs={net_arch: [32, 32]}", "lr=3e-4", "cmd=__import__('os')"]
    )
    assert o["batch_size"] == 64 and o["policy_kwargs"] == {"net_arch": [32, 32]}
    assert o["cmd"] == "__import__('os')"  # a plain string, not evaluated


def test_resolved_merges_file_overrides_and_cli():
    cfg = RunConfig(
        algo="sac", env_id="SafeJoint/PandaReach-v0", timesteps=500, hyperparams={"batch_size": 64}
    )
    r = cfg.resolved().to_dict()
    assert (
        r["n_timesteps"] == 500
        and r["algo_kwargs"]["batch_size"] == 64
        and r["algo_kwargs"]["tau"] == 0.02
    )
    assert "n_timesteps" not in r["algo_kwargs"] and r["policy"] == "MlpPolicy"
    assert cfg.name == "sac_PandaReach-v0_robust_uniform_a1_kinematic_s0"


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"algo": "a2c"}, "algo to be one of"),
        ({"shield": "magic"}, "shield to be one of"),
        ({"disturbance": "pink"}, "disturbance to be one of"),
        ({"dynamics": "pd"}, "dynamics to be one of"),
        ({"alpha": -0.1}, r"alpha \(fraction of max_disturbance\) in \[0, 1\]"),
        ({"timesteps": 0}, "timesteps > 0"),
    ],
)
def test_run_config_validation(kw, msg):
    args = {"algo": "ppo", "env_id": "SafeJoint/PlanarReach-v0", **kw}
    with pytest.raises(ConfigError, match=msg):
        RunConfig(**args)


def test_recorded_config_is_not_mutated_by_sb3(tmp_path):
    """SAC adds use_sde to policy_kwargs in place: the run must record the pristine config."""
    import json

    from safe_joint_env.train.compare import is_finished
    from safe_joint_env.train.run import train_run

    cfg = RunConfig(algo="sac", env_id="SafeJoint/SingleJoint-v0", timesteps=50, eval_episodes=0,
                    hyperparams={"learning_starts": 100, "policy_kwargs": {"net_arch": [8]}})  # fmt: skip
    train_run(cfg, tmp_path)
    stored = json.loads((tmp_path / "metrics.json").read_text())["config"]
    assert stored["algo_kwargs"]["policy_kwargs"] == {"net_arch": [8]}
    assert is_finished(tmp_path, cfg.resolved())


def _hp_file(tmp_path, text):
    path = tmp_path / "hp.yml"
    path.write_text(text)
    return str(path)


def test_env_kwargs_from_the_file_and_the_command_line(tmp_path):
    f = _hp_file(
        tmp_path,
        "default: {n_timesteps: 100}\n"
        "SafeJoint/PlanarReach-v0: {env_kwargs: {action_mode: joint_velocity, "
        "success_threshold: 0.1}}\n",
    )
    r = RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0").resolved(f).to_dict()
    assert r["env_kwargs"] == {"action_mode": "joint_velocity", "success_threshold": 0.1}
    assert "env_kwargs" not in r["algo_kwargs"]
    cli = RunConfig(
        algo="ppo", env_id="SafeJoint/PlanarReach-v0", env_kwargs={"success_threshold": 0.2}
    )
    assert cli.resolved(f).to_dict()["env_kwargs"] == {
        "action_mode": "joint_velocity",
        "success_threshold": 0.2,
    }
    other = RunConfig(algo="ppo", env_id="SafeJoint/PandaReach-v0").resolved(f).to_dict()
    assert other["env_kwargs"] == {}


@pytest.mark.parametrize(
    ("entry", "match"),
    [
        ("{env_kwargs: [1, 2]}", "env_kwargs to be a mapping"),
        ("{env_kwargs: {dynamics: torque}}", r"env_kwargs sets \['dynamics'\]"),
        ("{replay_buffer_class: MagicBuffer}", "replay_buffer_class to be one of"),
    ],
)
def test_bad_file_env_kwargs_and_buffers(tmp_path, entry, match):
    f = _hp_file(tmp_path, f"default: {entry}\n")
    with pytest.raises(ConfigError, match=match):
        RunConfig(algo="sac", env_id="SafeJoint/PlanarReach-v0").resolved(f)


def test_her_by_name_trains_on_the_goal_observation(tmp_path):
    """``replay_buffer_class: HerReplayBuffer`` in YAML: SAC with HER on observation=goal."""
    import json

    from safe_joint_env.train.run import train_run

    f = _hp_file(
        tmp_path,
        "default: {policy: MultiInputPolicy, learning_starts: 100, batch_size: 32, "
        "policy_kwargs: {net_arch: [16]}, replay_buffer_class: HerReplayBuffer, "
        "replay_buffer_kwargs: {n_sampled_goal: 4, goal_selection_strategy: future}, "
        "env_kwargs: {observation: goal}}\n",
    )
    cfg = RunConfig(algo="sac", env_id="SafeJoint/SingleJoint-v0", timesteps=200, eval_episodes=2)
    m = train_run(cfg, tmp_path / "run", hyperparams_file=f)
    assert m["status"] == "ok" and m["eval"]["episodes"] == 2
    stored = json.loads((tmp_path / "run" / "metrics.json").read_text())["config"]
    assert stored["env_kwargs"] == {"observation": "goal"}
    assert stored["algo_kwargs"]["replay_buffer_class"] == "HerReplayBuffer"
    # the saved HER model evaluates (its buffer settings are inert for prediction)
    from safe_joint_env.train.cli import main

    assert (
        main(["evaluate", "--model", str(tmp_path / "run" / "model.zip"), "--episodes", "1"]) == 0
    )


@pytest.mark.parametrize("shield", ["penalty", "lagrangian"])
def test_her_is_refused_with_reward_side_baselines(tmp_path, shield):
    f = _hp_file(tmp_path, "default: {replay_buffer_class: HerReplayBuffer}\n")
    with pytest.raises(ConfigError, match=rf"--shield {shield} subtracts the violation cost"):
        RunConfig(algo="sac", env_id="SafeJoint/PlanarReach-v0", shield=shield).resolved(f)
    RunConfig(algo="sac", env_id="SafeJoint/PlanarReach-v0", shield="robust").resolved(f)


@pytest.mark.parametrize("algo, key", [("ppo", "learning_rate"), ("ppo", "clip_range"),
                                       ("sac", "learning_rate")])  # fmt: skip
def test_linear_schedules_are_accepted_and_decay_to_zero(algo, key):
    from safe_joint_env.train.config import check_algo_kwargs, schedules

    check_algo_kwargs(algo, {key: "lin_1e-3"})
    s = schedules({key: "lin_1e-3", "gamma": 0.98})
    assert s["gamma"] == 0.98
    assert [s[key](p) for p in (1.0, 0.5, 0.0)] == pytest.approx([1e-3, 5e-4, 0.0], abs=1e-15)


@pytest.mark.parametrize("value", ["lin_0", "lin_-1e-3", "lin_x", "lin_nan", "lin_inf",
                                   "linear_1e-3", "1e-3", "lin_"])  # fmt: skip
def test_malformed_linear_schedules_are_refused(value):
    from safe_joint_env.train.config import check_algo_kwargs

    with pytest.raises(ConfigError, match=r"Expected learning_rate to be a number > 0 or 'lin_"):
        check_algo_kwargs("ppo", {"learning_rate": value})


def test_a_run_with_linear_schedules_trains_saves_and_loads(tmp_path):
    # The schedule objects are pickled into model.zip by SB3; the safe loader never
    # unpickles them (it rebuilds a constant schedule: prediction needs none).
    import gymnasium as gym
    import numpy as np
    from safe_joint_env.train.config import RunConfig
    from safe_joint_env.train.model_io import load_model
    from safe_joint_env.train.run import train_run
    from stable_baselines3 import PPO

    hp = {"n_steps": 64, "batch_size": 32, "n_epochs": 1, "learning_rate": "lin_1e-3",
          "clip_range": "lin_0.2"}  # fmt: skip
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=128, n_envs=1,
                    eval_episodes=0, hyperparams=hp)  # fmt: skip
    train_run(cfg, tmp_path / "run")
    theirs = PPO.load(tmp_path / "run" / "model.zip", device="cpu")
    assert theirs.learning_rate(0.5) == pytest.approx(5e-4)  # the schedule SB3 trained with
    assert theirs.clip_range(0.5) == pytest.approx(0.1)
    env = gym.make("SafeJoint/SingleJoint-v0")
    ours = load_model(tmp_path / "run" / "model.zip", "ppo", env, policy_kwargs=None)
    obs = np.random.default_rng(0).normal(size=(8, *env.observation_space.shape))
    np.testing.assert_array_equal(ours.predict(obs, deterministic=True)[0],
                                  theirs.predict(obs, deterministic=True)[0])  # fmt: skip
