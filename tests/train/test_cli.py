"""Subprocess smoke tests of `python -m safe_joint_env.train` (a few hundred steps into tmp_path)."""

import json
import os
import subprocess
import sys

import pytest
import yaml

from tests.train._cli import in_process

TINY = ["--hyperparams", "n_steps=64", "batch_size=32", "n_epochs=1"]


def run(*args, check=True, timeout=300):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    out = subprocess.run(
        [sys.executable, "-m", "safe_joint_env.train", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )
    if check and out.returncode != 0:
        raise AssertionError(f"exit {out.returncode}\n{out.stdout}\n{out.stderr}")
    return out


def test_train_writes_the_run_folder(tmp_path):
    d = tmp_path / "run"
    run("train", "--algo", "ppo", "--env", "SafeJoint/SingleJoint-v0", "--shield", "robust", "--timesteps", "256",
        "--n-envs", "2", "--eval-episodes", "2", "--seed", "3", "--out", str(d), "--no-progress", *TINY)  # fmt: skip
    for f in (
        "config.yaml",
        "command.txt",
        "versions.json",
        "model.zip",
        "progress.csv",
        "metrics.json",
    ):
        assert (d / f).is_file(), f
    assert list(d.glob("events.out.tfevents*")), "no TensorBoard log"
    assert list((d / "monitor").glob("*.monitor.csv"))
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    assert cfg["seed"] == 3 and cfg["n_envs"] == 2 and cfg["algo_kwargs"]["n_steps"] == 64
    assert (
        "python" in (d / "command.txt").read_text()
        and "--timesteps 256" in (d / "command.txt").read_text()
    )
    versions = json.loads((d / "versions.json").read_text())
    assert versions["torch"].startswith("2.13.0")
    assert "git_commit" in versions and "git_dirty" in versions
    m = json.loads((d / "metrics.json").read_text())
    assert m["status"] == "ok" and m["train"]["timesteps"] >= 256
    assert m["train"]["cumulative_violation_steps"] == 0  # robust shield, kinematic
    ev = m["eval"]
    assert ev["episodes"] == 2 and 0 < ev["steps"] <= 100  # 50-step episodes, end at success
    assert ev["violation_episode_rate"] == 0.0 and ev["cost_rate"] == 0.0
    assert 0.0 <= ev["intervention_rate"] <= 1.0 and ev["steps_per_second"] > 0
    header = (d / "progress.csv").read_text().splitlines()[0]
    assert "safety/cost_rate" in header and "safety/cumulative_violation_steps" in header


def test_sac_train_and_evaluate_under_another_setting(tmp_path):
    d = tmp_path / "sac"
    run("train", "--algo", "sac", "--env", "SafeJoint/SingleJoint-v0", "--shield", "none", "--timesteps", "200",
        "--eval-episodes", "1", "--out", str(d), "--no-progress",
        "--hyperparams", "learning_starts=100", "batch_size=32")  # fmt: skip
    out = tmp_path / "eval.json"
    res = run("evaluate", "--model", str(d / "model.zip"), "--shield", "robust", "--disturbance", "adversarial",
              "--episodes", "2", "--out", str(out))  # fmt: skip
    m = json.loads(out.read_text())
    assert (
        m["shield"] == "robust"
        and m["disturbance"] == "adversarial"
        and m["env_id"] == "SafeJoint/SingleJoint-v0"
    )
    assert m["eval"]["episodes"] == 2 and m["eval"]["violation_episode_rate"] == 0.0
    assert json.loads(res.stdout)["eval"]["steps"] == m["eval"]["steps"]
    assert 0 < m["eval"]["steps"] <= 100  # 50-step episodes that end at the first success
    # the run's env_kwargs (the YAML's terminate_on_success) reach the evaluation too
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    assert cfg["env_kwargs"] == {"terminate_on_success": True}


def test_compare_writes_tables_and_figures_and_resumes(tmp_path):
    out = tmp_path / "cmp"
    args = ["compare", "--envs", "SafeJoint/SingleJoint-v0", "--shields", "none", "robust", "--timesteps", "128",
            "--eval-episodes", "1", "--workers", "2", "--out", str(out), "--no-progress", *TINY, "n_envs=2"]  # fmt: skip
    first = run(*args)
    assert "2 (0 already finished, 0 failed)" in first.stdout
    for f in (
        "results.csv",
        "summary.csv",
        "summary.md",
        "command.txt",
        "eval_bars_ppo_SingleJoint-v0.png",
    ):
        assert (out / f).is_file(), f
    # One rollout per run: the learning-curve figure shows its one point per shield.
    assert (out / "learning_curves_ppo_SingleJoint-v0.png").is_file()
    summary = (out / "summary.md").read_text()
    assert "± n/a" in summary and "± 0.00 " not in summary  # one seed: no spread
    assert (
        "| ppo | SingleJoint-v0 | none |" in summary
        and "| ppo | SingleJoint-v0 | robust |" in summary
    )
    second = run(*args)
    assert "2 (2 already finished, 0 failed)" in second.stdout
    # Changed settings are not "finished": the runs are made again.
    third = run(*[("256" if a == "128" else a) for a in args])
    assert "2 (0 already finished, 0 failed)" in third.stdout


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    from safe_joint_env.train.compare import Sweep, run_sweep

    # An unknown policy keyword makes PPO fail at construction (the CLI refuses it up front,
    # see test_configuration_errors...); straight through run_sweep, the run fails in its
    # worker, error.json records it, and the sweep returns normally.
    sweep = Sweep(algos=["ppo"], envs=["SafeJoint/SingleJoint-v0"], shields=["robust"], seeds=[0],
                  timesteps=64, eval_episodes=0,
                  hyperparams={"n_steps": 64, "n_envs": 1, "policy_kwargs": {"bogus": 1}})  # fmt: skip
    results = run_sweep(sweep, tmp_path, workers=1, progress=False)
    assert [r["status"] for r in results] == ["failed"]
    err = json.loads(next(tmp_path.glob("runs/*/error.json")).read_text())
    assert err["status"] == "failed" and "bogus" in err["traceback"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["train", "--env", "SafeJoint/PlanarRech-v0"],
            "Unknown env id 'SafeJoint/PlanarRech-v0'; did you mean 'SafeJoint/PlanarReach-v0'",
        ),
        (["train", "--alpha", "1.5"], "alpha (fraction of max_disturbance) in [0, 1], got 1.5"),
        (
            ["train", "--hyperparams", "batch_size"],
            "Expected a hyperparameter override key=value, got 'batch_size'",
        ),
        (["train", "--hyperparams", "x=[1,"], "Cannot parse the value of 'x'"),
        (["evaluate", "--model", "nowhere.zip"], "No model at nowhere.zip"),
        (
            ["train", "--hyperparams", "seed=1"],
            "--hyperparams sets ['seed']: use the command's own options",
        ),
        (["train", "--hyperparams", "n_envs=abc"], "Expected integer n_timesteps and n_envs"),
        (["train", "--hyperparams", "foo=3"], "Unknown hyperparameter 'foo' for PPO"),
        (
            ["train", "--hyperparams", "n_step=3"],
            "Unknown hyperparameter 'n_step' for PPO; did you mean 'n_steps'",
        ),
        (
            ["train", "--hyperparams", "batch_size=-5"],
            "Expected batch_size to be an integer > 0, got -5",
        ),
        (
            ["train", "--algo", "sac", "--hyperparams", "gamma=1.5"],
            "Expected gamma to be a number in [0, 1], got 1.5",
        ),
        (
            ["train", "--hyperparams", "policy_kwargs=3"],
            "Expected policy_kwargs to be a mapping, got 3",
        ),
        (
            ["compare", "--hyperparams", "n_steps=1", "n_envs=1"],
            "`n_steps * n_envs` must be greater than 1",
        ),
        (
            ["train", "--hyperparams", "policy_kwargs={bogus: 1}", "--timesteps", "64"],
            "PPO rejects the hyperparameters",
        ),
        (["train", "--out", "/etc/hostname/run"], "Cannot write --out /etc/hostname/run"),
        (["compare", "--out", "/etc/hostname"], "--out /etc/hostname exists and is not a folder"),
        (["reproduce", "--out", "/etc/hostname/x"], "Cannot write --out /etc/hostname/x"),
    ],
)
def test_configuration_errors_exit_2_with_one_error_line(
    args, message, capsys, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # a run folder could only appear here
    code, _, err = in_process(args, capsys)
    assert code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err
    assert not list(tmp_path.rglob("model.zip"))


def test_evaluate_configuration_errors(tiny_run, tmp_path, capsys):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run, run_dir)
    model = str(run_dir / "model.zip")
    code, _, err = in_process(
        ["evaluate", "--model", model, "--env", "SafeJoint/PlanarReach-v0"], capsys
    )
    assert code == 2 and "was trained on a observation space of shape" in err, err
    # --out is checked before evaluating: a million episodes would not finish in time.
    code, _, err = in_process(["evaluate", "--model", model, "--episodes", "1000000",
                               "--out", "/etc/hostname/eval.json"], capsys)  # fmt: skip
    assert code == 2 and "Cannot write --out /etc/hostname/eval.json" in err, err
    code, _, err = in_process(["evaluate", "--model", model, "--out", str(tmp_path)], capsys)
    assert code == 2 and "is a folder; give a file name" in err, err
    (run_dir / "config.yaml").write_text("algo: [ppo\n")
    code, _, err = in_process(["evaluate", "--model", model], capsys)
    assert code == 2 and f"Cannot read {run_dir / 'config.yaml'}" in err and err.count("\n") == 1, (
        err
    )
    (run_dir / "config.yaml").write_text("- a list\n")
    code, _, err = in_process(["evaluate", "--model", model], capsys)
    assert code == 2 and "to hold a mapping" in err, err
    (run_dir / "config.yaml").write_text("algo: ppo\nenv_id: SafeJoint/SingleJoint-v0\n")
    (run_dir / "model.zip").write_text("just text")
    code, _, err = in_process(["evaluate", "--model", model], capsys)
    assert code == 2 and "is not a zip file" in err, err


def test_help_shows_the_defaults(capsys):
    code, out, _ = in_process(["train", "--help"], capsys)
    assert code == 0
    flat = " ".join(out.split())
    for text in ("--algo {ppo,sac,td3} SB3 algorithm (default: ppo)", "(default: SafeJoint/PlanarReach-v0)",
                 "(default: robust)", "(default: uniform)", "(default: kinematic)", "(default: 1.0)"):  # fmt: skip
        assert text in flat, text
    code, out, _ = in_process(["compare", "--help"], capsys)
    flat = " ".join(out.split())
    assert (
        "quick: algos ppo; envs SafeJoint/PlanarReach-v0; shields none naive nominal robust" in flat
    )
    assert "full: algos ppo sac" in flat and "(default: quick)" in flat
    code, out, _ = in_process(["evaluate", "--help"], capsys)
    assert "load only model files you trust" in " ".join(out.split())


def test_console_script_is_the_same_cli(tmp_path):
    import pathlib
    import shutil

    script = shutil.which("safe-joint-env") or str(
        pathlib.Path(sys.executable).with_name("safe-joint-env")
    )
    if not pathlib.Path(script).exists():
        pytest.skip("console script not installed (pip install -e .)")
    res = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "{train,evaluate,compare,reproduce}" in res.stdout
    res = subprocess.run([script, "train", "--hyperparams", "foo=3"], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)  # fmt: skip
    same = run("train", "--hyperparams", "foo=3", check=False)
    assert res.returncode == same.returncode == 2
    assert res.stderr == same.stderr and res.stderr.startswith(
        "error: Unknown hyperparameter 'foo'"
    )


def test_reproduce_subcommand_runs_reproduce_main(tmp_path, capsys, monkeypatch):
    import safe_joint_env.reproduce as reproduce

    seen = []
    monkeypatch.setattr(reproduce, "main", lambda argv: seen.append(argv) or 0)
    code, _, _ = in_process(
        ["reproduce", "--out", str(tmp_path / "paper"), "--steps", "300"], capsys
    )
    assert code == 0 and seen == [["--out", str(tmp_path / "paper"), "--steps", "300"]]
    code, _, err = in_process(["reproduce", "--steps", "0"], capsys)
    assert code == 2 and "Expected --steps >= 1" in err


def test_progress_bar_stops_at_100_percent():
    from safe_joint_env.train.run import EnvSetting, ProgressBar, make_env_fn
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    fn = make_env_fn(EnvSetting("SafeJoint/SingleJoint-v0", "robust", "uniform", 1.0, "kinematic"))
    model = PPO(
        "MlpPolicy", DummyVecEnv([fn, fn]), n_steps=64, batch_size=64, n_epochs=1, device="cpu"
    )
    bar = ProgressBar(100)
    model.learn(100, callback=bar)
    assert model.num_timesteps == 128  # SB3 overshoots by a rollout
    assert bar.bar.n == bar.bar.total == 100


def test_bad_hyperparams_file(tmp_path):
    f = tmp_path / "hp.yml"
    f.write_text("- just\n- a list\n")
    res = run("train", "--hyperparams-file", str(f), check=False)
    assert res.returncode == 2 and "to hold a mapping keyed by env id" in res.stderr
    f.write_text("default: {n_steps: [\n")
    res = run("train", "--hyperparams-file", str(f), check=False)
    assert res.returncode == 2 and "Cannot read hyperparameters" in res.stderr


@pytest.mark.slow
def test_ray_backend_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    res = run("compare", "--backend", "ray", "--envs", "SafeJoint/SingleJoint-v0", "--shields", "none", "robust",
              "--timesteps", "64", "--eval-episodes", "1", "--out", str(out), "--no-progress",
              "--hyperparams", "n_steps=64", "batch_size=32", "n_epochs=1", "n_envs=1", timeout=600)  # fmt: skip
    assert "2 (0 already finished, 0 failed)" in res.stdout
    assert len(list(out.glob("runs/*/metrics.json"))) == 2


def test_sac_train_on_applied_action_stores_what_the_env_received(tmp_path):
    import numpy as np
    from safe_joint_env.train.config import ConfigError, RunConfig
    from safe_joint_env.train.run import EnvSetting, _applied_action_sac, make_env_fn

    with pytest.raises(ConfigError, match="train_on_applied needs an off-policy algo"):
        RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", train_on_applied=True)
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv(
        [make_env_fn(EnvSetting("SafeJoint/SingleJoint-v0", "robust", "uniform", 1.0, "kinematic"))]
    )
    from stable_baselines3.common.callbacks import BaseCallback

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.applied, self.proposed = [], []

        def _on_step(self):
            self.applied.append(float(self.locals["infos"][0]["shield_action_applied"][0]))
            # the policy's action as SB3 sent it to the env (the training shield is lean)
            self.proposed.append(float(self.locals["actions"][0][0]))
            return True

    rec = Record()
    model = _applied_action_sac()("MlpPolicy", venv, learning_starts=10_000, seed=0, device="cpu")
    model.learn(300, callback=rec)
    stored = model.replay_buffer.actions[: model.replay_buffer.pos, 0, 0]
    np.testing.assert_allclose(stored, rec.applied[: len(stored)], rtol=1e-6, atol=1e-6)
    assert not np.allclose(
        stored, rec.proposed[: len(stored)], atol=1e-6
    )  # the shield did intervene
    d = tmp_path / "run"
    run("train", "--algo", "sac", "--train-on-applied", "--env", "SafeJoint/SingleJoint-v0", "--timesteps", "150",
        "--eval-episodes", "1", "--out", str(d), "--no-progress", "--hyperparams", "learning_starts=100")  # fmt: skip
    assert yaml.safe_load((d / "config.yaml").read_text())["train_on_applied"] is True
    res = run("evaluate", "--model", str(d / "model.zip"), "--episodes", "1")
    assert json.loads(res.stdout)["eval"]["episodes"] == 1


def test_sac_safety_rates_cover_many_steps(tmp_path):
    """Off-policy rollouts are one step long: the logged rates must still be averages."""
    import csv

    d = tmp_path / "sac"
    run("train", "--algo", "sac", "--env", "SafeJoint/SingleJoint-v0", "--shield", "none", "--timesteps", "400",
        "--eval-episodes", "0", "--out", str(d), "--no-progress", "--hyperparams", "learning_starts=100000",
        "learning_rate=3e-4")  # fmt: skip
    rows = list(csv.DictReader((d / "progress.csv").read_text().splitlines()))
    rates = [float(r["safety/cost_rate"]) for r in rows if r.get("safety/cost_rate")]
    assert rates and all(0.0 < x < 1.0 for x in rates), rates
    cum = [
        float(r["safety/cumulative_violation_steps"])
        for r in rows
        if r.get("safety/cumulative_violation_steps")
    ]
    assert cum == sorted(cum) and cum[-1] > 0


def test_evaluate_out_into_a_new_folder(tiny_run, tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "eval.json"
    code, _, err = in_process(["evaluate", "--model", str(tiny_run / "model.zip"), "--episodes", "1",
                               "--out", str(out)], capsys)  # fmt: skip
    assert code == 0, err
    assert json.loads(out.read_text())["eval"]["episodes"] == 1
