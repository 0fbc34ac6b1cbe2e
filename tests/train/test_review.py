"""Review R3: the CLI used as a new and as a hostile user (each test failed before its fix).

Every configuration error exits 2 with exactly one ``error:`` line and no traceback, before
anything is trained; nothing in a model file or a run folder runs code or crashes a sweep.
"""

import io
import json
import pathlib
import shutil
import zipfile

import pytest
import torch
import yaml
from safe_joint_env.train.cli import build_parser, main
from safe_joint_env.train.compare import Sweep, collect, write_tables
from safe_joint_env.train.config import ConfigError, RunConfig
from safe_joint_env.train.seeds import MAX_RUN_SEED

from tests.train._cli import in_process

TINY = ["--env", "SafeJoint/SingleJoint-v0", "--n-envs", "1", "--timesteps", "64"]
TINY_HP = ["n_steps=64", "batch_size=32", "n_epochs=1"]


def assert_config_error(args, capsys, message):
    code, _, err = in_process(args, capsys)
    assert code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert message in err, err
    return err


# ------------------------------------------------------------------- help and argparse
def test_help_shows_a_default_of_zero(capsys):
    """``--seed`` defaults to 0: hidden before (0 == False in the formatter's test)."""
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "seed of the run (default: 0)" in text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "error: the following arguments are required"),
        (["train", "--algo", "foo"], "error: argument --algo: invalid choice: 'foo'"),
        (["train", "--seed", "abc"], "error: argument --seed: invalid int value: 'abc'"),
        (["evaluate"], "error: the following arguments are required: --model"),
        (["train", "--bogus"], "error: unrecognized arguments: --bogus"),
    ],
)
def test_usage_errors_are_one_error_line(args, message, capsys):
    """argparse printed the usage block and ``prog: error: ...`` (not a line starting error:)."""
    assert_config_error(args, capsys, message)


@pytest.mark.parametrize(
    "args",
    [
        ["train", *TINY, "--algo", "ppo", "--algo", "sac"],
        ["train", *TINY, "--seed", "1", "--seed", "2"],
        ["evaluate", "--model", "a.zip", "--out", "x.json", "--out", "y.json"],
        ["compare", "--timesteps", "64", "--out", "a", "--out", "b"],
    ],
)
def test_an_option_given_twice_is_an_error(args, capsys, tmp_path, monkeypatch):
    """The last one silently won (``--algo ppo --algo sac`` trained SAC)."""
    monkeypatch.chdir(tmp_path)  # a run folder could only appear here
    assert_config_error(args, capsys, "given more than once")


def test_list_options_given_twice_add_up(capsys, tmp_path):
    """A second ``--hyperparams`` replaced the first (``a=1`` was lost); a key twice is an error."""
    args = build_parser().parse_args(
        ["train", "--hyperparams", "n_steps=64", "--hyperparams", "batch_size=32"]
    )
    assert args.hyperparams == ["n_steps=64", "batch_size=32"]
    args = build_parser().parse_args(["compare", "--seeds", "0", "--seeds", "1"])
    assert args.seeds == [0, 1]
    assert_config_error(
        [
            "train",
            *TINY,
            "--hyperparams",
            "gamma=0.9",
            "--hyperparams",
            "gamma=0.5",
            "--out",
            str(tmp_path),
        ],
        capsys,
        "--hyperparams gives 'gamma' twice",
    )


# ------------------------------------------------------------------- values
@pytest.mark.parametrize(
    ("hp", "message"),
    [
        ("n_timesteps=.inf", "n_timesteps = inf"),  # OverflowError traceback before
        ("n_envs=.inf", "n_envs = inf"),
        ("n_timesteps=64.7", "n_timesteps = 64.7"),  # silently 64 before
        ("n_timesteps=true", "n_timesteps = True"),  # silently 1 before
        ("max_grad_norm=.nan", "max_grad_norm = nan/inf"),  # NaN weights, crash mid-training
        ("policy_kwargs={net_arch: [.inf]}", "policy_kwargs.net_arch[0] = nan/inf"),
        ("max_grad_norm=-1", "Expected max_grad_norm to be a number > 0"),
        ("clip_range=-0.2", "Expected clip_range to be a number > 0"),
    ],
)
def test_bad_counts_and_non_finite_hyperparameters(hp, message, capsys, tmp_path):
    args = ["train", "--env", "SafeJoint/SingleJoint-v0", "--out", str(tmp_path / "run")]
    if not hp.startswith("n_timesteps"):
        args += ["--timesteps", "64"]
    if not hp.startswith("n_envs"):
        args += ["--n-envs", "1"]
    assert_config_error([*args, "--hyperparams", hp], capsys, message)
    assert not list(tmp_path.rglob("model.zip"))


def test_an_integral_float_count_is_accepted():
    """RL Zoo files write ``n_timesteps: !!float 1e5``."""
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0",
                    hyperparams={"n_timesteps": 1.0e5, "n_envs": 2.0})  # fmt: skip
    r = cfg.resolved().to_dict()
    assert (r["n_timesteps"], r["n_envs"]) == (100_000, 2)
    assert type(r["n_timesteps"]) is int


def test_a_network_torch_refuses_is_a_configuration_error(capsys, tmp_path):
    """``net_arch: [-1]``: torch's RuntimeError came out as a traceback, exit 1."""
    assert_config_error(
        ["train", *TINY, "--out", str(tmp_path / "run"), "--hyperparams", *TINY_HP,
         "policy_kwargs={net_arch: [-1]}"],
        capsys, "PPO rejects the hyperparameters",
    )  # fmt: skip


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_a_negative_seed(command, capsys, tmp_path, tiny_run):
    """train blamed the hyperparameters; evaluate printed NumPy's traceback."""
    if command == "train":
        args = ["train", *TINY, "--out", str(tmp_path / "run"), "--seed", "-1"]
    else:
        args = ["evaluate", "--model", str(tiny_run / "model.zip"), "--seed", "-1"]
    err = assert_config_error(args, capsys, "seed")
    assert "hyperparameters" not in err
    with pytest.raises(ConfigError, match=r"seed to be an integer in \[0, 999999\]"):
        RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", seed=MAX_RUN_SEED + 1)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe\x00", "Cannot read hyperparameters from"),  # UnicodeDecodeError before
        (b"default: {1: 2}\n", "hyperparameter names in"),  # TypeError in difflib before
    ],
)
def test_bad_hyperparameter_files(content, message, capsys, tmp_path):
    path = tmp_path / "hp.yml"
    path.write_bytes(content)
    assert_config_error(
        ["train", *TINY, "--out", str(tmp_path / "run"), "--hyperparams-file", str(path)],
        capsys, message,
    )  # fmt: skip


def test_a_gym_package_that_exits_on_import(capsys, tmp_path, monkeypatch):
    """``sys.exit(3)`` at import ended the CLI with status 3 and no word."""
    (tmp_path / "exits_on_import.py").write_text("import sys\nsys.exit(3)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert_config_error(
        ["train", *TINY, "--out", str(tmp_path / "run"), "--gym-packages", "exits_on_import"],
        capsys, "Cannot import --gym-packages module 'exits_on_import': SystemExit(3)",
    )  # fmt: skip


def test_render_mode_is_not_an_env_kwarg(capsys, tmp_path):
    """``render_mode=human`` on a headless machine aborted in GLFW's C code (exit 134)."""
    assert_config_error(
        ["train", *TINY, "--out", str(tmp_path / "run"), "--env-kwargs", "render_mode=human"],
        capsys, "--env-kwargs sets ['render_mode']",
    )  # fmt: skip


# ------------------------------------------------------------------- evaluate
@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("algo_kwargs: 5", "Expected algo_kwargs in"),
        ("algo_kwargs: {policy_kwargs: 5}", "Expected algo_kwargs.policy_kwargs in"),
        ("env_kwargs: 5", "Expected env_kwargs in"),
        ("gym_packages: os", "Expected gym_packages in"),  # imported 'o' and 's' before
        ("alpha: abc", "Expected alpha"),
        ("train_on_applied: 3", "Expected train_on_applied in"),
    ],
)
def test_evaluate_a_run_folder_with_a_corrupt_config(entry, message, tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    (run / "config.yaml").write_text(f"algo: ppo\nenv_id: SafeJoint/SingleJoint-v0\n{entry}\n")
    assert_config_error(["evaluate", "--model", str(run / "model.zip")], capsys, message)


class _Payload:
    """Unpickling this creates ``marker`` (stands in for any code a crafted file runs)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


@pytest.mark.parametrize("entry", ["policy.pth", "pytorch_variables.pth", "extra.pth"])
def test_a_pickled_payload_in_a_weights_file(entry, tiny_run, tmp_path, capsys):
    """torch.load(weights_only=True) refused it, but as an UnpicklingError traceback (exit 1)."""
    run, marker = tmp_path / "run", tmp_path / "pwned"
    shutil.copytree(tiny_run, run)
    buf = io.BytesIO()
    torch.save({"x": _Payload(marker)}, buf)
    src = tmp_path / "orig.zip"
    shutil.copy(run / "model.zip", src)
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(run / "model.zip", "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, buf.getvalue() if name == entry else zin.read(name))
        if entry not in zin.namelist():
            zout.writestr(entry, buf.getvalue())
    err = assert_config_error(
        ["evaluate", "--model", str(run / "model.zip"), "--episodes", "1"], capsys,
        "has a weights file (*.pth) with objects other than tensors",
    )  # fmt: skip
    assert "\x1b[" not in err
    assert not marker.exists()


def test_a_model_of_another_algorithm(tiny_run, tmp_path, capsys):
    """A PPO model under a config.yaml saying sac: AttributeError traceback in SAC's setup."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["algo"] = "sac"
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert_config_error(
        ["evaluate", "--model", str(run / "model.zip"), "--episodes", "1"], capsys,
        "it was saved by another algorithm",
    )  # fmt: skip


def test_evaluate_video_empty_name(tiny_run, capsys):
    """``--video ''`` evaluated and silently recorded nothing."""
    assert_config_error(
        ["evaluate", "--model", str(tiny_run / "model.zip"), "--video", ""], capsys,
        "Expected a video file ending in .mp4 or .gif, got ''",
    )  # fmt: skip


# ------------------------------------------------------------------- compare
def test_a_value_given_twice_is_one_run():
    """``--shields robust robust`` started two processes training into one run folder."""
    sweep = Sweep(algos=["ppo", "ppo"], envs=["SafeJoint/SingleJoint-v0"] * 2,
                  shields=["robust", "none", "robust"], seeds=[0, 0, 1])  # fmt: skip
    names = [c.name for c in sweep.configs()]
    assert len(names) == len(set(names)) == 4
    # seed by seed, each axis in its given order
    assert [(c.seed, c.shield) for c in sweep.configs()] == [
        (0, "robust"), (0, "none"), (1, "robust"), (1, "none")
    ]  # fmt: skip


@pytest.mark.parametrize("workers", ["0", "-1"])
def test_compare_workers_below_one(workers, capsys, tmp_path):
    """``--workers -1`` trained nothing and ended in ProcessPoolExecutor's traceback."""
    assert_config_error(
        ["compare", "--workers", workers, "--out", str(tmp_path)], capsys,
        f"Expected --workers >= 1, got {workers}",
    )  # fmt: skip


def _record(**changes):
    config = {"algo": "ppo", "env_id": "SafeJoint/SingleJoint-v0", "shield": "robust",
              "disturbance": "uniform", "alpha": 1.0, "dynamics": "kinematic", "seed": 0,
              "n_timesteps": 64}  # fmt: skip
    m = {"status": "ok", "config": config, "train": {"timesteps": 64},
         "eval": {"return_mean": -1.0, "cost_rate": 0.0}}  # fmt: skip
    for path, value in changes.items():
        part, key = path.split("__")
        m[part][key] = value
    return m


@pytest.mark.parametrize(
    "changes",
    [
        {"eval__return_mean": "abc"},  # ValueError in summarize before
        {"eval__cost_rate": [1.0]},  # not a number (null is one: strict JSON's NaN)
        {"config__alpha": [1]},  # unhashable
        {"config__env_id": 5},  # sort of int and str
        {"config__shield": None},
        {"config__algo": 3},
        {"config__n_timesteps": [64]},
    ],
)
def test_a_run_record_with_wrong_types_is_skipped(changes, tmp_path):
    good, bad = tmp_path / "runs" / "good", tmp_path / "runs" / "bad"
    good.mkdir(parents=True)
    bad.mkdir()
    (good / "metrics.json").write_text(json.dumps(_record()))
    (bad / "metrics.json").write_text(json.dumps(_record(**changes)))
    with pytest.warns(UserWarning, match="skipping .*bad.*not a readable run record"):
        rows = collect(tmp_path)
    assert [r["run_dir"] for r in rows] == [str(good)]
    with pytest.warns(UserWarning):
        write_tables(tmp_path)
    assert "robust" in (tmp_path / "summary.md").read_text()


def test_compare_reports_a_skipped_record_once_on_one_line(tmp_path, capsys, monkeypatch):
    """Each skipped file was reported twice (tables, then figures), two lines each."""
    import safe_joint_env.train.compare as compare
    import safe_joint_env.train.run as run

    monkeypatch.setattr(compare, "run_sweep", lambda *a, **k: [])
    monkeypatch.setattr(run, "preflight", lambda *a, **k: None)
    stray = tmp_path / "runs" / "stray"
    stray.mkdir(parents=True)
    (stray / "metrics.json").write_text('{"status": "ok"')
    code, _, err = in_process(["compare", "--out", str(tmp_path), "--no-progress"], capsys)
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if "stray" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: skipping "), err
