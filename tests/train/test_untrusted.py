"""Untrusted run folders and model files: nothing in them runs code or redirects a write.

Each test builds the tampered file itself: a plain JSON ``env`` id in model.zip's
``data`` (SB3's load hands it to ``gym.make``, which imports the id's module), a
``gym_packages`` list in config.yaml, and run files planted as symbolic links.
"""

import json
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest
import yaml
from safe_joint_env.train.cli import main
from safe_joint_env.train.run import RUN_FILES, write_json_atomic

PLANTED = """
import pathlib
pathlib.Path({marker!r}).write_text("ran")
import gymnasium as gym
gym.register(id="Nothing-v0", entry_point="gymnasium.envs.classic_control:CartPoleEnv")
"""


def _copy_run(tiny_run, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(tiny_run, d)
    return d


def _set_data(model: pathlib.Path, **entries):
    with zipfile.ZipFile(model) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    data.update(entries)
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(model, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)


def test_an_env_id_in_the_model_file_is_never_imported(tiny_run, tmp_path, monkeypatch, capsys):
    d = _copy_run(tiny_run, tmp_path)
    marker = tmp_path / "marker"
    (d / "plantedmod_a1.py").write_text(PLANTED.format(marker=str(marker)))
    _set_data(d / "model.zip", env="plantedmod_a1:Nothing-v0")
    monkeypatch.syspath_prepend(str(d))  # as `python -m` run from the folder would
    monkeypatch.chdir(d)
    assert main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"]) == 0
    assert not marker.exists()
    assert "plantedmod_a1" not in sys.modules
    assert json.loads(capsys.readouterr().out)["eval"]["episodes"] == 1


def test_allocation_sizes_in_the_model_file_are_not_used(tiny_run, tmp_path, capsys):
    d = _copy_run(tiny_run, tmp_path)
    _set_data(d / "model.zip", n_steps=10**13, n_envs=10**9, buffer_size=10**13)
    assert main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"]) == 0


def test_gym_packages_named_by_the_run_folder_are_imported_only_when_named(
    tiny_run, tmp_path, monkeypatch, capsys
):
    d = _copy_run(tiny_run, tmp_path)
    marker = tmp_path / "marker"
    (d / "evilpkg_b2.py").write_text(PLANTED.format(marker=str(marker)))
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    cfg["gym_packages"] = ["evilpkg_b2"]
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    monkeypatch.syspath_prepend(str(d))
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert "add --gym-packages evilpkg_b2" in err
    assert not marker.exists() and "evilpkg_b2" not in sys.modules
    # named on the command line: the user's choice, imported
    rc = main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1",
               "--gym-packages", "evilpkg_b2"])  # fmt: skip
    assert rc == 0 and marker.read_text() == "ran"


def test_the_console_script_and_python_m_do_not_let_the_folder_shadow_modules(tiny_run, tmp_path):
    """Modules the CLI imports after it starts come from the installation, not the folder.

    (``python -m`` itself imports ``safe_joint_env`` and numba, which imports ``yaml``,
    before any of the CLI's code runs: from an untrusted folder, use the console script,
    whose ``sys.path`` never holds the folder; docs/training.md says so.)
    """
    script = pathlib.Path(sys.executable).with_name("safe-joint-env")
    args = ["evaluate", "--model", str(tiny_run / "model.zip"), "--episodes", "1"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    for cmd, names in (
        ([str(script)], ("yaml", "stable_baselines3", "torch")),
        ([sys.executable, "-m", "safe_joint_env.train"], ("stable_baselines3", "torch")),
    ):
        folder = tmp_path / cmd[-1].replace("/", "_")
        folder.mkdir()
        for name in names:
            (folder / f"{name}.py").write_text(
                f"import pathlib; pathlib.Path({str(folder / name)!r}).touch()\n"
            )
        out = subprocess.run([*cmd, *args], cwd=folder, capture_output=True, text=True,
                             timeout=300, env=env)  # fmt: skip
        assert out.returncode == 0, out.stderr
        assert [n for n in names if (folder / n).exists()] == []


TRAIN = ["train", "--env", "SafeJoint/SingleJoint-v0", "--timesteps", "64", "--n-envs", "1",
         "--eval-episodes", "0", "--no-progress", "--hyperparams", "n_steps=64", "batch_size=32",
         "n_epochs=1"]  # fmt: skip


@pytest.mark.parametrize("name", ["config.yaml", "command.txt", "progress.csv", "metrics.json"])
def test_train_refuses_a_run_file_planted_as_a_link(tmp_path, capsys, name):
    out = tmp_path / "run"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / name).symlink_to(victim)
    with pytest.raises(SystemExit) as exc:
        main([*TRAIN, "--out", str(out)])
    assert exc.value.code == 2
    assert "symbolic link" in capsys.readouterr().err
    assert victim.read_text() == "precious"


def test_every_run_file_is_checked_and_writers_replace_links_never_follow(tmp_path):
    assert {"config.yaml", "command.txt", "progress.csv", "metrics.json", "monitor"} <= set(
        RUN_FILES
    )
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / "metrics.json").symlink_to(victim)
    from safe_joint_env.train.config import ConfigError

    with pytest.raises(ConfigError, match="symbolic link"):
        write_json_atomic(tmp_path / "metrics.json", {"a": 1})
    os.unlink(tmp_path / "metrics.json")
    write_json_atomic(tmp_path / "metrics.json", {"a": float("nan")})
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"a": None}  # strict JSON
    assert victim.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "victim.txt"]


def test_a_run_folder_that_is_a_link_is_refused(tmp_path, capsys):
    real = tmp_path / "elsewhere"
    real.mkdir()
    (tmp_path / "run").symlink_to(real)
    with pytest.raises(SystemExit):
        main([*TRAIN, "--out", str(tmp_path / "run")])
    assert "symbolic link" in capsys.readouterr().err
    assert list(real.iterdir()) == []


def _rewrite(model: pathlib.Path, **members):
    with zipfile.ZipFile(model) as z:
        old = {n: z.read(n) for n in z.namelist()}
    old.update(members)
    with zipfile.ZipFile(model, "w", zipfile.ZIP_DEFLATED) as z:
        for n, b in old.items():
            z.writestr(n, b)


@pytest.mark.parametrize(
    ("members", "message"),
    [
        ({"data": b" " * (17 * 2**20)}, "more than 16777216: refusing to read it"),  # zip bomb
        ({"data": b"[" * 200_000 + b"]" * 200_000}, "nested too deeply"),
        ({"policy.pth": b"\0" * 16}, "has a weights file"),
    ],
)
def test_resource_bombs_and_broken_members_are_one_error_line(
    tiny_run, tmp_path, capsys, members, message
):
    d = _copy_run(tiny_run, tmp_path)
    _rewrite(d / "model.zip", **members)
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1 and message in err, err


def test_a_weights_tensor_of_the_wrong_shape_is_refused_before_evaluation(
    tiny_run, tmp_path, capsys
):
    import io

    import torch

    d = _copy_run(tiny_run, tmp_path)
    with zipfile.ZipFile(d / "model.zip") as z:
        state = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    key = next(k for k, v in state.items() if v.ndim == 2)
    state[key] = torch.zeros(state[key].shape[0] + 3, state[key].shape[1])
    buf = io.BytesIO()
    torch.save(state, buf)
    _rewrite(d / "model.zip", **{"policy.pth": buf.getvalue()})
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "size mismatch" in err and err.count("\n") == 1


def test_a_sac_entropy_coefficient_of_the_wrong_shape_is_refused(tmp_path, capsys):
    import io

    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make("SafeJoint/SingleJoint-v0"), learning_starts=5, batch_size=8,
                buffer_size=100, seed=0)  # fmt: skip
    model.learn(10)
    model.save(tmp_path / "sac.zip")
    buf = io.BytesIO()
    torch.save({"log_ent_coef": torch.zeros(1000)}, buf)
    _rewrite(tmp_path / "sac.zip", **{"pytorch_variables.pth": buf.getvalue()})
    with pytest.raises(SystemExit):
        main(["evaluate", "--model", str(tmp_path / "sac.zip"), "--algo", "sac",
              "--env", "SafeJoint/SingleJoint-v0", "--episodes", "1"])  # fmt: skip
    assert "log_ent_coef to a tensor of shape (1000,)" in capsys.readouterr().err


def test_a_yaml_alias_bomb_in_a_run_folder_is_refused_at_once(tiny_run, tmp_path, capsys):
    import time

    d = _copy_run(tiny_run, tmp_path)
    levels = "".join(
        f"{c}: &{c} [" + ",".join(["*" + p] * 9) + "]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    )
    (d / "config.yaml").write_text("a: &a [x,x,x,x,x,x,x,x,x]\n" + levels + "algo: ppo\n")
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"])
    assert time.perf_counter() - t0 < 30
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "alias bomb" in err


def test_the_bounded_yaml_reader_keeps_merge_keys_and_limits_size(tmp_path):
    from safe_joint_env.train.config import YAML_MAX_BYTES, ConfigError, load_yaml_text, read_yaml

    assert load_yaml_text("d: &d {a: 1}\nx: {<<: *d, b: 2}\n") == {
        "d": {"a": 1},
        "x": {"a": 1, "b": 2},
    }
    big = tmp_path / "big.yml"
    big.write_text("a: " + "x" * (YAML_MAX_BYTES + 1))
    with pytest.raises(ConfigError, match="bytes, more than"):
        read_yaml(big)
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_yaml_text("[" * 50_000 + "]" * 50_000)


def test_a_self_referencing_alias_is_refused_not_looped():
    from safe_joint_env.train.config import ConfigError, load_yaml_text

    for text in ("&a [*a]", "a: &a {b: *a}", "x: &x [1, [2, *x]]"):
        with pytest.raises(ConfigError, match="refers to a node that holds it"):
            load_yaml_text(text)
    long = 'a: &a "' + "x" * 10_000 + '"\nb: [' + ",".join(["*a"] * 5000) + "]"
    with pytest.raises(ConfigError, match="100 characters of a scalar count as one"):
        load_yaml_text(long)


def test_network_sizes_in_the_model_file_are_bounded_or_replaced(tiny_run, tmp_path, capsys):
    d = _copy_run(tiny_run, tmp_path)
    _set_data(d / "model.zip", policy_kwargs={"net_arch": [100_000, 100_000]})
    # the run's config names its policy_kwargs: those are built, not the file's
    assert main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"]) == 0
    capsys.readouterr()
    (d / "config.yaml").unlink()  # a plain model: the file's kwargs would be built
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(d / "model.zip"), "--algo", "ppo",
              "--env", "SafeJoint/SingleJoint-v0", "--episodes", "1"])  # fmt: skip
    assert exc.value.code == 2 and "layer widths in [1, 8192]" in capsys.readouterr().err
    _set_data(d / "model.zip", policy_kwargs={"net_arch": [8192] * 8})  # wide enough in total
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--model", str(d / "model.zip"), "--algo", "ppo",
              "--env", "SafeJoint/SingleJoint-v0", "--episodes", "1"])  # fmt: skip
    assert exc.value.code == 2 and "would hold more than" in capsys.readouterr().err


def test_extra_tensors_the_algorithm_does_not_have_are_refused(tiny_run, tmp_path, capsys):
    import io

    import torch

    d = _copy_run(tiny_run, tmp_path)
    buf = io.BytesIO()
    torch.save({"policy.action_net.weight": torch.zeros(3)}, buf)
    _rewrite(d / "model.zip", **{"pytorch_variables.pth": buf.getvalue()})
    with pytest.raises(SystemExit):
        main(["evaluate", "--model", str(d / "model.zip"), "--episodes", "1"])
    assert "that PPO does not have" in capsys.readouterr().err


def test_run_files_get_the_usual_mode_and_figures_refuse_links(tmp_path):
    from safe_joint_env.train.compare import _save_figure
    from safe_joint_env.train.config import ConfigError

    write_json_atomic(tmp_path / "m.json", {"a": 1})
    mask = os.umask(0o022)
    os.umask(mask)
    assert (tmp_path / "m.json").stat().st_mode & 0o777 == 0o666 & ~mask
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    victim = tmp_path / "victim.png"
    victim.write_bytes(b"precious")
    (tmp_path / "eval_bars_x.png").symlink_to(victim)
    with pytest.raises(ConfigError, match="symbolic link"):
        _save_figure(fig, tmp_path / "eval_bars_x.png")
    assert victim.read_bytes() == b"precious"
    _save_figure(fig, tmp_path / "fresh.png")
    assert (tmp_path / "fresh.png").read_bytes()[:4] == b"\x89PNG"
    plt.close(fig)
