"""Model files are code: loading must not unpickle anything; saving is atomic."""

import base64
import contextlib
import json
import pathlib
import shutil
import zipfile

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from safe_joint_env.train.cli import main
from safe_joint_env.train.config import ConfigError
from safe_joint_env.train.model_io import load_model, read_model_data, save_model
from safe_joint_env.train.run import EnvSetting, make_env_fn


class _Payload:
    """Unpickling this creates ``marker`` (stands in for any code a crafted file runs)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def craft(src: pathlib.Path, dst: pathlib.Path, marker: pathlib.Path, key: str) -> None:
    """Copy ``src`` with the pickled entry ``key`` (new or existing) replaced by the payload."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            blob = zin.read(name)
            if name == "data":
                data = json.loads(blob)
                entry = data.get(key) if isinstance(data.get(key), dict) else {}
                entry = {":type:": "<class 'builtins.function'>", **entry}  # keep the hints
                entry[":serialized:"] = base64.b64encode(
                    cloudpickle.dumps(_Payload(marker))
                ).decode()
                data[key] = entry
                blob = json.dumps(data).encode()
            zout.writestr(name, blob)


def env():
    return make_env_fn(
        EnvSetting("SafeJoint/SingleJoint-v0", "robust", "uniform", 1.0, "kinematic")
    )()


def test_the_crafted_payload_runs_under_sb3s_own_loader(tiny_run, tmp_path):
    """The test's payload is real: SB3's plain load executes it."""
    from stable_baselines3 import PPO

    marker, bad = tmp_path / "pwned", tmp_path / "model.zip"
    craft(tiny_run / "model.zip", bad, marker, "lr_schedule")
    with contextlib.suppress(Exception):  # whatever happens after unpickling, it has run
        PPO.load(bad, device="cpu")
    assert marker.exists()


@pytest.mark.parametrize(
    "key", ["lr_schedule", "policy_class", "observation_space", "clip_range", "_last_obs"]
)
def test_load_model_never_unpickles_a_known_entry(tiny_run, tmp_path, key):
    marker, bad = tmp_path / "pwned", tmp_path / "model.zip"
    craft(tiny_run / "model.zip", bad, marker, key)
    model = load_model(bad, "ppo", env(), policy_kwargs={"net_arch": [64, 64]})
    assert not marker.exists()
    action, _ = model.predict(np.zeros(model.observation_space.shape), deterministic=True)
    assert action.shape == (1,)


def test_load_model_refuses_an_unknown_pickled_entry(tiny_run, tmp_path):
    marker, bad = tmp_path / "pwned", tmp_path / "model.zip"
    craft(tiny_run / "model.zip", bad, marker, "something_new")
    with pytest.raises(ConfigError, match=r"pickled entry 'something_new'.*refusing to unpickle"):
        load_model(bad, "ppo", env())
    assert not marker.exists()


def test_evaluate_cli_on_crafted_files(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    marker = tmp_path / "pwned"
    craft(tiny_run / "model.zip", run / "model.zip", marker, "lr_schedule")
    assert main(["evaluate", "--model", str(run / "model.zip"), "--episodes", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["eval"]["episodes"] == 1
    craft(tiny_run / "model.zip", run / "model.zip", marker, "evil")
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(run / "model.zip"), "--episodes", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "'evil'" in err
    assert not marker.exists()


def test_load_model_predicts_like_sb3(tiny_run):
    from stable_baselines3 import PPO

    ours = load_model(tiny_run / "model.zip", "ppo", env(), policy_kwargs={"net_arch": [64, 64]})
    theirs = PPO.load(tiny_run / "model.zip", device="cpu")
    obs = np.random.default_rng(0).normal(size=(16, *ours.observation_space.shape))
    np.testing.assert_array_equal(ours.predict(obs, deterministic=True)[0],
                                  theirs.predict(obs, deterministic=True)[0])  # fmt: skip


def test_read_model_data_rejects_non_models(tmp_path):
    (tmp_path / "a.zip").write_text("not a zip")
    with pytest.raises(ConfigError, match="is not a zip file"):
        read_model_data(tmp_path / "a.zip")
    with zipfile.ZipFile(tmp_path / "b.zip", "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(ConfigError, match="is not an SB3 model"):
        read_model_data(tmp_path / "b.zip")


def test_load_model_rejects_other_spaces(tiny_run):
    other = gym.make("SafeJoint/PlanarReach-v0")
    with pytest.raises(ConfigError, match=r"observation space of shape \(\d+,\); 'X' has"):
        load_model(tiny_run / "model.zip", "ppo", other, env_id="X")


class _FailingModel:
    def save(self, f):
        f.write(b"PK partial")
        raise OSError("disk full")


class _GoodModel:
    def save(self, f):
        f.write(b"new model")


def test_save_model_is_atomic(tmp_path):
    path = tmp_path / "model.zip"
    path.write_bytes(b"old model")
    with pytest.raises(OSError, match="disk full"):
        save_model(_FailingModel(), path)
    assert path.read_bytes() == b"old model"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temp file left
    save_model(_GoodModel(), path)
    assert path.read_bytes() == b"new model"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]


def test_evaluate_records_a_video_with_the_joint_panel(tiny_run, tmp_path, capsys):
    pytest.importorskip("imageio_ffmpeg", reason="the video extra")
    import imageio.v2 as iio

    video = tmp_path / "ep.mp4"
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(tiny_run / "model.zip"),
                "--episodes",
                "1",
                "--video",
                str(video),
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out)
    steps = res["video"]["steps"]  # the episode: up to SingleJoint's 50 steps
    assert 1 <= steps <= 50 and res["video"]["frames"] == steps + 1
    with iio.get_reader(video) as reader:
        frames = [frame for frame in reader]  # list() would trust its infinite length hint
    assert len(frames) == steps + 1
    assert frames[0].shape[1] > frames[0].shape[0]  # render + side panel
    with pytest.raises(SystemExit) as exc:
        main(
            ["evaluate", "--model", str(tiny_run / "model.zip"), "--video", str(tmp_path / "x.avi")]
        )
    assert exc.value.code == 2
    assert "Expected a video file ending in .mp4 or .gif" in capsys.readouterr().err


def test_record_video_gif_marks_joints_past_a_limit(tmp_path):
    iio = pytest.importorskip("imageio.v2", reason="the video extra")
    from safe_joint_env.train.video import episode_frames, record_video, toward_the_limits

    kw = {"disturbance": "constant", "size": 96, "max_steps": 30}
    agent = toward_the_limits(1, period=1000)
    f_none, none = episode_frames(agent, "SafeJoint/SingleJoint-v0", shield="none", **kw)
    f_rob, robust = episode_frames(agent, "SafeJoint/SingleJoint-v0", shield="robust", **kw)
    assert none["violation_steps"] > 0 and robust["violation_steps"] == 0

    def red(frame):  # pixels in the limit colour (#D55E00) in the side panel
        return int((np.abs(frame[:, 96:].astype(int) - [0xD5, 0x5E, 0x00]).sum(axis=2) < 40).sum())

    # Both panels draw the dashed limit lines; only the unshielded one a joint past a limit.
    assert red(f_none[-1]) > red(f_rob[-1]) + 10
    out = record_video(
        tmp_path / "ep.gif", toward_the_limits(1), "SafeJoint/SingleJoint-v0", size=64, max_steps=5
    )
    assert out["frames"] == 6 and len(iio.mimread(tmp_path / "ep.gif")) == 6
