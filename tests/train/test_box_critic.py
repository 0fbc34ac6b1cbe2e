"""``shield_box_critic``: the box of applied actions in the observation, SAC's critic at it."""

import json

import gymnasium as gym
import numpy as np
import pytest
import safe_joint_env.envs  # noqa: F401 (registers the ids)
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from safe_joint_env.train.box_critic import (
    BoxCritic,
    BoxCriticSAC,
    BoxObservation,
    applied_action,
)
from safe_joint_env.train.compare import is_finished
from safe_joint_env.train.config import ConfigError, RunConfig, check_box_critic, shield_settings
from safe_joint_env.train.run import EnvSetting, make_env_fn

from safe_joint_env import JointLimitShield

PLANAR = "SafeJoint/PlanarReach-v0"
PANDA = "SafeJoint/PandaReach-v0"
SETTINGS = {
    PLANAR: {"stop_speed": 0.1, "distance_scale": 0.1},
    PANDA: {"action_mode": "joint_velocity", "distance_scale": 0.1},
}


def _env(env_id, shield, disturbance="uniform", observe_box=True):
    return make_env_fn(
        EnvSetting(env_id, shield, disturbance, 1.0, "kinematic",
                   env_kwargs=SETTINGS[env_id], observe_box=observe_box)
    )()  # fmt: skip


def _inner(env, cls):
    e = env
    while not isinstance(e, cls):
        e = e.env
    return e


@pytest.mark.parametrize("env_id", [PLANAR, PANDA])
@pytest.mark.parametrize("shield", ["naive", "nominal", "robust"])
@pytest.mark.parametrize("disturbance", ["uniform", "adversarial"])
def test_the_observed_box_is_the_box_of_the_next_step(env_id, shield, disturbance):
    """Every applied action lies in the observed box, and its ends are applied for +-1."""
    env = _env(env_id, shield, disturbance)
    plain = _env(env_id, shield, disturbance, observe_box=False)
    m = env.action_space.shape[0]
    assert env.observation_space.shape == (plain.observation_space.shape[0] + 2 * m,)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=3)
    ref, _ = plain.reset(seed=3)
    narrowed = 0
    for t in range(300):
        np.testing.assert_array_equal(obs[: -2 * m], ref)  # the env's own observation, unchanged
        lo, hi = obs[-2 * m : -m], obs[-m:]
        assert np.all(lo <= hi) and np.all(lo >= -1) and np.all(hi <= 1)
        narrowed += int(np.any(lo > -1 + 1e-9) or np.any(hi < 1 - 1e-9))
        kind = t % 3  # the lowest action, the highest, or a random one past the range
        a = (
            -np.ones(m) if kind == 0 else np.ones(m) if kind == 1 else rng.uniform(-3, 3, m)
        ).astype(np.float32)
        obs, _, term, trunc, info = env.step(a)
        ref, *_ = plain.step(a)
        # PandaReach's velocity targets can map back past the space: the box is clipped to it
        applied = np.clip(np.asarray(info["shield_action_applied"], dtype=np.float64), -1, 1)
        tol = 1e-6
        assert np.all(applied >= lo - tol) and np.all(applied <= hi + tol), (t, applied, lo, hi)
        if kind < 2:  # the ends of the box are what the shield applies to the ends
            np.testing.assert_allclose(applied, lo if kind == 0 else hi, rtol=0, atol=tol)
        elif env_id == PLANAR:  # actions in acceleration units: the shield is this clip
            np.testing.assert_allclose(applied, np.clip(a, lo, hi), rtol=0, atol=tol)
        if term or trunc:
            obs, _ = env.reset()
            ref, _ = plain.reset()
    assert narrowed > 10  # the box is not the whole range on these steps: the test can fail


def test_without_a_shield_the_box_is_the_whole_action_space():
    env = _env(PLANAR, "none")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[-6:], [-1, -1, -1, 1, 1, 1])
    obs, *_ = env.step(np.ones(3, dtype=np.float32))
    np.testing.assert_array_equal(obs[-6:], [-1, -1, -1, 1, 1, 1])


def test_box_observation_refuses_what_is_not_a_box():
    base = gym.make(PLANAR)
    with pytest.raises(ValueError, match="projection='clip' only, got projection='scale'"):
        BoxObservation(JointLimitShield(base, projection="scale"))
    with pytest.raises(TypeError, match="expected a flat Box observation space"):
        BoxObservation(JointLimitShield(gym.make(PLANAR, observation="goal")))

    class Unbounded(gym.Wrapper):
        action_space = spaces.Box(-np.inf, np.inf, (3,))

    with pytest.raises(ValueError, match="expected a bounded action space"):
        BoxObservation(Unbounded(base))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1, 1, width=32), min_size=6, max_size=6),
    st.lists(st.floats(-1e6, 1e6, width=32), min_size=3, max_size=3),
)
def test_applied_action_is_the_clip_with_a_straight_through_gradient(ends, proposal):
    lo = np.minimum(ends[:3], ends[3:])
    hi = np.maximum(ends[:3], ends[3:])
    obs = th.tensor(np.concatenate(([0.5, -2.0], lo, hi)), dtype=th.float32)[None]
    a = th.tensor(proposal, dtype=th.float32)[None].requires_grad_(True)
    out = applied_action(obs, a)
    np.testing.assert_array_equal(out.detach().numpy()[0], np.clip(np.float32(proposal), lo, hi))
    w = th.tensor([1.0, -2.0, 3.0])
    (out * w).sum().backward()
    np.testing.assert_array_equal(a.grad.numpy()[0], w.numpy())  # straight through


def test_the_box_critic_rates_every_proposal_past_the_box_as_the_applied_action():
    env = _env(PLANAR, "robust")
    model = BoxCriticSAC("MlpPolicy", env, learning_starts=10, batch_size=8, seed=0)
    critic = model.policy.critic
    assert isinstance(critic, BoxCritic) and isinstance(model.policy.critic_target, BoxCritic)
    obs = th.zeros((4, env.observation_space.shape[0]))
    obs[:, -6:-3], obs[:, -3:] = -0.2, 0.3  # the box [-0.2, 0.3] on every joint
    inside = th.tensor([[-0.2, 0.3, 0.1]] * 4)
    past = th.tensor([[-1.0, 1.0, 0.1], [-0.5, 0.9, 0.1], [-0.2001, 0.31, 0.1], [-0.9, 0.3, 0.1]])
    with th.no_grad():
        for q_in, q_past in zip(critic(obs, inside), critic(obs, past), strict=True):
            th.testing.assert_close(q_in, q_past, rtol=0, atol=0)
        # the same network without the clip tells them apart: the test can fail
        plain = critic.q_networks[0](
            th.cat([critic.extract_features(obs, critic.features_extractor), past], 1)
        )
        assert not th.allclose(plain, critic(obs, inside)[0])


@pytest.mark.parametrize(
    ("value", "algo", "projection", "applied", "match"),
    [
        ("yes", "sac", "clip", False, "shield_box_critic to be true or false, got 'yes'"),
        (True, "ppo", "clip", False, "shield_box_critic is a SAC option, got algo 'ppo'"),
        (True, "sac", "scale", False, "needs shield_projection 'clip'"),
        (True, "sac", "clip", True, "shield_box_critic and train_on_applied exclude each other"),
    ],
)
def test_check_box_critic_names_what_came(value, algo, projection, applied, match):
    with pytest.raises(ConfigError, match=match):
        check_box_critic(value, algo, projection, applied)
    assert check_box_critic(False, algo, projection, applied) is False


def test_the_yaml_key_reaches_the_record_and_old_records_read_as_false(tmp_path):
    f = tmp_path / "hp.yml"
    f.write_text(
        "default: {n_timesteps: 100}\nSafeJoint/PlanarReach-v0: {shield_box_critic: true}\n"
    )
    r = RunConfig(algo="sac", env_id=PLANAR).resolved(f)
    assert r.box_critic and r.to_dict()["shield_box_critic"] is True
    assert "shield_box_critic" not in r.algo_kwargs  # not handed to SB3
    assert EnvSetting.of_run(r, None).observe_box
    with pytest.raises(ConfigError, match="is a SAC option"):
        RunConfig(algo="ppo", env_id=PLANAR).resolved(f)
    f.write_text("default: {n_timesteps: 100}\n")
    plain = RunConfig(algo="sac", env_id=PLANAR).resolved(f)
    record = plain.to_dict()
    assert record["shield_box_critic"] is False
    del record["shield_box_critic"]  # a run recorded before the key existed
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps({"status": "ok", "config": record}))
    assert is_finished(run, plain)
    assert not is_finished(run, r)  # turning it on means a re-run


def test_projection_scale_with_the_box_critic_is_refused_at_resolve(tmp_path):
    f = tmp_path / "hp.yml"
    f.write_text(
        "default: {n_timesteps: 100}\n"
        "SafeJoint/PlanarReach-v0: {shield_box_critic: true, shield_projection: scale}\n"
    )
    with pytest.raises(ConfigError, match="needs shield_projection 'clip'"):
        RunConfig(algo="sac", env_id=PLANAR).resolved(f)
    assert shield_settings("clip", 0.0).projection == "clip"


def test_a_box_critic_run_trains_saves_and_evaluates_from_its_folder(tmp_path, capsys):
    """Train, then evaluate the model and a checkpoint: both read the run's config.yaml."""
    from safe_joint_env.train.cli import main

    from tests.train._cli import in_process

    out = tmp_path / "run"
    rc = main(["train", "--algo", "sac", "--env", PLANAR, "-n", "64", "--n-envs", "1",
               "--save-freq", "64", "--eval-episodes", "1", "--out", str(out), "--no-progress",
               "--hyperparams", "shield_box_critic=true", "learning_starts=16",
               "batch_size=16"])  # fmt: skip
    assert rc == 0
    capsys.readouterr()
    assert (out / "config.yaml").read_text().count("shield_box_critic: true") == 2
    for model in (out / "model.zip", out / "checkpoints" / "model_64_steps.zip"):
        code, stdout, err = in_process(
            ["evaluate", "--model", str(model), "--episodes", "1"], capsys
        )
        assert code == 0, err
        result = json.loads(stdout)
        assert result["eval"]["episodes"] == 1 and result["shield_box_critic"] is True
    code, _, err = in_process(
        ["evaluate", "--model", str(out / "model.zip"), "--episodes", "1",
         "--projection", "scale"], capsys,
    )  # fmt: skip
    assert code == 2 and "--projection scale: shield_box_critic needs shield_projection" in err
