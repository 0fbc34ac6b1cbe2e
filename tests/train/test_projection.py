"""The shields' projection as a training option: the YAML's ``shield_projection``."""

import json

import numpy as np
import pytest
import yaml
from safe_joint_env.train.config import ConfigError, RunConfig, shield_settings
from safe_joint_env.train.run import EnvSetting, make_env_fn, train_run

from safe_joint_env import JointLimitShield
from tests.train._cli import in_process, spy_make_env_fn


def _shield(env):
    e = env
    while not isinstance(e, JointLimitShield):
        e = e.env
    return e


@pytest.mark.parametrize("shield", ["naive", "nominal", "robust"])
@pytest.mark.parametrize("projection", ["clip", "scale"])
def test_make_env_fn_builds_the_shields_with_the_projection(shield, projection):
    env = make_env_fn(
        EnvSetting("SafeJoint/PlanarReach-v0", shield, "uniform", 1.0, "kinematic",
                   settings=shield_settings(projection, 0.0))
    )()  # fmt: skip
    sh = _shield(env)
    assert sh.projection == projection and sh.info_mode == "lean"
    env.reset(seed=0)
    a = np.array([0.5, -1.0, 0.0], dtype=np.float32)
    _, info = sh.shield(a)
    lo, hi, acc = info["shield_lower"], info["shield_upper"], info["shield_acc_applied"]
    u = np.clip(info["shield_acc_proposed"] / sh.joint_limits.ddq_max, -1.0, 1.0)
    expected = (
        lo + 0.5 * (u + 1.0) * (hi - lo)
        if projection == "scale"
        else np.clip(info["shield_acc_proposed"], lo, hi)
    )
    np.testing.assert_allclose(acc, expected, rtol=0, atol=1e-12)


def test_default_projection_is_clip_and_a_bad_one_is_refused():
    env = make_env_fn(
        EnvSetting("SafeJoint/PlanarReach-v0", "robust", "uniform", 1.0, "kinematic")
    )()
    assert _shield(env).projection == "clip"
    with pytest.raises(
        ConfigError, match=r"shield_projection to be one of \['clip', 'scale'\], got 'squash'"
    ):
        shield_settings("squash", 0.0)


def test_the_yaml_and_the_overrides_set_the_projection(tmp_path):
    f = tmp_path / "hp.yml"
    f.write_text(
        "default: {n_timesteps: 100}\nSafeJoint/PlanarReach-v0: {shield_projection: scale}\n"
    )
    r = RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0").resolved(f).to_dict()
    assert r["shield_projection"] == "scale" and "shield_projection" not in r["algo_kwargs"]
    other = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0").resolved(f).to_dict()
    assert other["shield_projection"] == "clip"
    cli = RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0",
                    hyperparams={"shield_projection": "clip"})  # fmt: skip
    assert cli.resolved(f).to_dict()["shield_projection"] == "clip"
    bad = RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0",
                    hyperparams={"shield_projection": "tanh"})  # fmt: skip
    with pytest.raises(
        ConfigError, match=r"shield_projection to be one of \['clip', 'scale'\], got 'tanh'"
    ):
        bad.resolved(f)


def test_a_scale_run_trains_evaluates_and_records_with_scale(tmp_path, capsys, monkeypatch):
    """The YAML's projection reaches every env stack: training, its evaluation, evaluate, video."""
    seen = spy_make_env_fn(monkeypatch, "projection", "clip")
    d = tmp_path / "run"
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=64, n_envs=2,
                    eval_episodes=1, hyperparams={"n_steps": 32, "batch_size": 32, "n_epochs": 1,
                                                  "shield_projection": "scale"})  # fmt: skip
    m = train_run(cfg, d)
    assert m["config"]["shield_projection"] == "scale"
    assert yaml.safe_load((d / "config.yaml").read_text())["shield_projection"] == "scale"
    assert seen == ["scale"] * 5  # two training envs and the evaluation envs (EVALUATIONS)
    seen.clear()
    video = tmp_path / "ep.gif"
    code, out, err = in_process(
        ["evaluate", "--model", str(d / "model.zip"), "--episodes", "1", "--video", str(video)],
        capsys,
    )
    assert code == 0, err
    assert json.loads(out)["shield_projection"] == "scale" and video.is_file()
    assert len(seen) >= 3 and set(seen) == {"scale"}  # model loading, evaluation, video


def test_a_run_recorded_before_the_option_counts_as_clip(tmp_path):
    """compare resumes: a finished run whose config has no shield_projection was a clip run."""
    from safe_joint_env.train.compare import is_finished

    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=64, n_envs=1,
                    eval_episodes=0, hyperparams={"n_steps": 64, "batch_size": 32, "n_epochs": 1})  # fmt: skip
    train_run(cfg, tmp_path)
    path = tmp_path / "metrics.json"
    m = json.loads(path.read_text())
    del m["config"]["shield_projection"]
    path.write_text(json.dumps(m))
    assert is_finished(tmp_path, cfg.resolved())
    scale = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", timesteps=64, n_envs=1,
                      eval_episodes=0, hyperparams={"n_steps": 64, "batch_size": 32, "n_epochs": 1,
                                                    "shield_projection": "scale"})  # fmt: skip
    assert not is_finished(tmp_path, scale.resolved())


def test_evaluate_can_override_the_runs_projection(tiny_run, capsys):
    model = str(tiny_run / "model.zip")
    code, out, err = in_process(["evaluate", "--model", model, "--episodes", "1"], capsys)
    assert code == 0, err
    assert json.loads(out)["shield_projection"] == "clip"  # the run's
    code, out, err = in_process(
        ["evaluate", "--model", model, "--episodes", "1", "--projection", "scale"], capsys
    )
    assert code == 0, err
    assert json.loads(out)["shield_projection"] == "scale"
    code, _, err = in_process(["evaluate", "--model", model, "--projection", "tanh"], capsys)
    assert code == 2 and "invalid choice: 'tanh'" in err
