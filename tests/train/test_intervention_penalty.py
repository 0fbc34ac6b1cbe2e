"""The shields' intervention penalty as a training option: the YAML's ``shield_intervention_penalty``."""

import json

import numpy as np
import pytest
import yaml
from safe_joint_env.train.config import ConfigError, RunConfig, shield_settings
from safe_joint_env.train.run import EnvSetting, make_env_fn, train_run

from safe_joint_env import JointLimitShield
from tests.train._cli import in_process, spy_make_env_fn

ENV = "SafeJoint/PlanarReach-v0"


def _levels(env):
    out = [env]
    while hasattr(out[-1], "env"):
        out.append(out[-1].env)
    return out


def _shield(env):
    return next(e for e in _levels(env) if isinstance(e, JointLimitShield))


@pytest.mark.parametrize("shield", ["naive", "nominal", "robust"])
def test_make_env_fn_gives_the_shields_the_penalty(shield):
    settings = shield_settings("scale", 0.2)
    env = make_env_fn(EnvSetting(ENV, shield, "uniform", 1.0, "kinematic", settings=settings))()
    sh = _shield(env)
    assert sh.intervention_penalty == 0.2
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    charged = 0
    for _ in range(200):
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        c = info["shield_correction"]
        k = 0.2 * c * c  # the shield's arithmetic
        assert info["shield_penalty"] == k
        assert r == pytest.approx(info["reward_task"] - k, rel=1e-12, abs=1e-12)
        charged += k > 0
        if term or trunc:
            env.reset()
    assert charged > 0  # the random agent pushes into the box: the term is not idle


@pytest.mark.parametrize("shield", ["none", "endstops", "penalty", "lagrangian"])
def test_settings_without_a_shield_have_no_shield_to_charge(shield):
    settings = shield_settings("clip", 0.2)
    env = make_env_fn(EnvSetting(ENV, shield, "uniform", 1.0, "kinematic", settings=settings))()
    assert not any(isinstance(e, JointLimitShield) for e in _levels(env))


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "0.2", True, None])
def test_a_bad_penalty_is_refused_with_its_value(bad):
    with pytest.raises(ConfigError, match="Expected shield_intervention_penalty to be"):
        shield_settings("clip", bad)
    cfg = RunConfig(algo="ppo", env_id=ENV, hyperparams={"shield_intervention_penalty": bad})
    with pytest.raises(ConfigError, match=r"shield_intervention_penalty to be .*, got"):
        cfg.resolved()


def test_the_yaml_and_the_overrides_set_the_penalty(tmp_path):
    f = tmp_path / "hp.yml"
    f.write_text(f"default: {{n_timesteps: 100}}\n{ENV}: {{shield_intervention_penalty: 0.2}}\n")
    r = RunConfig(algo="ppo", env_id=ENV).resolved(f).to_dict()
    assert r["shield_intervention_penalty"] == 0.2
    assert "shield_intervention_penalty" not in r["algo_kwargs"]
    assert RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0").resolved(f).to_dict()[
        "shield_intervention_penalty"
    ] == 0.0  # fmt: skip
    cli = RunConfig(algo="ppo", env_id=ENV, hyperparams={"shield_intervention_penalty": 1})
    assert cli.resolved(f).to_dict()["shield_intervention_penalty"] == 1.0


def test_a_run_trains_evaluates_and_records_its_penalty(tmp_path, capsys, monkeypatch):
    """The YAML's penalty reaches training and evaluation; the reported return is the task's."""
    seen = spy_make_env_fn(monkeypatch, "intervention_penalty", 0.0)
    d = tmp_path / "run"
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=64, n_envs=2,
                    eval_episodes=2, hyperparams={"n_steps": 32, "batch_size": 32, "n_epochs": 1,
                                                  "shield_intervention_penalty": 5.0})  # fmt: skip
    m = train_run(cfg, d)
    assert m["config"]["shield_intervention_penalty"] == 5.0
    assert yaml.safe_load((d / "config.yaml").read_text())["shield_intervention_penalty"] == 5.0
    assert seen == [5.0] * 5  # two training envs and the evaluation envs (EVALUATIONS)
    seen.clear()
    video = tmp_path / "ep.gif"
    code, out, err = in_process(
        ["evaluate", "--model", str(d / "model.zip"), "--episodes", "2", "--video", str(video)],
        capsys,
    )
    assert code == 0, err
    res = json.loads(out)
    assert res["shield_intervention_penalty"] == 5.0 and video.is_file()
    assert len(seen) >= 3 and set(seen) == {5.0}  # model loading, evaluation, video
    assert res["eval"]["return_mean"] == pytest.approx(m["eval"]["return_mean"], abs=1e-9)


def test_a_run_recorded_before_the_option_counts_as_no_penalty(tmp_path):
    from safe_joint_env.train.compare import is_finished

    hp = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=64, n_envs=1,
                    eval_episodes=0, hyperparams=hp)  # fmt: skip
    train_run(cfg, tmp_path)
    path = tmp_path / "metrics.json"
    m = json.loads(path.read_text())
    del m["config"]["shield_intervention_penalty"]
    path.write_text(json.dumps(m))
    assert is_finished(tmp_path, cfg.resolved())
    other = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=64, n_envs=1,
                      eval_episodes=0, hyperparams={**hp, "shield_intervention_penalty": 0.2})  # fmt: skip
    assert not is_finished(tmp_path, other.resolved())


def test_an_int_beyond_float_range_is_a_config_error():
    from safe_joint_env.train.config import check_intervention_penalty

    with pytest.raises(ConfigError, match="finite and >= 0"):
        check_intervention_penalty(10**400)
    assert check_intervention_penalty(2) == 2.0
