"""A missing optional extra is one line naming it, for every entry point that needs one."""

import pytest
import safe_joint_env.train as train_pkg

from safe_joint_env import errors


@pytest.mark.parametrize(
    ("argv", "missing", "extra"),
    [
        (["--help"], "yaml", "train"),
        (["train", "--algo", "ppo"], "stable_baselines3", "train"),
        (["evaluate", "--model", "m.zip", "--video", "e.mp4"], "imageio_ffmpeg", "video"),
        (["compare", "--backend", "ray"], "ray", "ray"),
    ],
)
def test_the_cli_names_the_missing_extra_in_one_line(monkeypatch, capsys, argv, missing, extra):
    real = errors.importlib.util.find_spec
    monkeypatch.setattr(
        errors.importlib.util, "find_spec", lambda name: None if name == missing else real(name)
    )
    assert train_pkg.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: safe-joint-env")
    assert f"needs the {extra!r} extra (no module named {missing!r})" in err
    assert f'pip install "safe-joint-env[{extra}]"' in err


def test_nothing_is_missing_here_and_options_named_ray_do_not_ask_for_it():
    assert train_pkg.missing_extras(["train", "--out", "ray"]) is None
    assert train_pkg.missing_extras(["evaluate", "--model", "m.zip"]) is None


def test_the_envs_error_is_gymnasiums_and_an_import_error(monkeypatch):
    from gymnasium.error import DependencyNotInstalled

    exc = errors.ExtraNotInstalled("safe_joint_env.envs", "envs", "mujoco")
    assert isinstance(exc, DependencyNotInstalled) and isinstance(exc, ImportError)
    assert str(exc) == (
        "safe_joint_env.envs needs the 'envs' extra (no module named 'mujoco'): "
        'pip install "safe-joint-env[envs]"'
    )
    monkeypatch.setitem(errors.EXTRA_MODULES, "envs", ("no_such_module_q7",))
    with pytest.raises(errors.ExtraNotInstalled, match="no module named 'no_such_module_q7'"):
        errors.require_extra("the envs", "envs")
