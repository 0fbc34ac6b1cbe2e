"""The reward-side and end-stop baselines as --shield choices (make_env_fn and the CLI)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from safe_joint_env.train.config import SHIELDS
from safe_joint_env.train.run import EnvSetting, make_env_fn


@pytest.mark.parametrize("shield", ["endstops", "penalty", "lagrangian"])
def test_baselines_are_shield_choices_and_build_unshielded_envs(shield):
    assert shield in SHIELDS
    env = make_env_fn(EnvSetting("SafeJoint/PlanarReach-v0", shield, "uniform", 1.0, "kinematic"))()
    env.reset(seed=0)
    names, e = [], env
    while hasattr(e, "env"):
        names.append(type(e).__name__)
        e = e.env
    assert "JointLimitShield" not in names and "JointLimitMonitor" in names
    assert ("CostPenalty" in names) == (shield in ("penalty", "lagrangian"))
    assert env.unwrapped.endstops == (shield == "endstops")
    cost = 0.0
    for _ in range(60):  # full acceleration: limits are hit, the cost is counted
        _, _, _, _, info = env.step(np.ones(3, dtype=np.float32))
        cost += info["cost"]
    assert cost > 0
    if shield == "endstops":  # the stops hold the joints: positions never pass the limits
        lim = env.unwrapped.joint_limits
        q, _ = env.unwrapped.joint_state()
        assert np.all(q <= lim.q_max) and np.all(q >= lim.q_min)


def test_endstops_refused_on_envs_without_them(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "safe_joint_env.train", "train", "--env", "Reacher-v5",
         "--shield", "endstops", "--timesteps", "64", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 2
    assert "error:" in out.stderr and "endstops" in out.stderr


@pytest.mark.slow
def test_lagrangian_run_logs_its_multiplier(tmp_path):
    d = tmp_path / "lag"
    subprocess.run(
        [sys.executable, "-m", "safe_joint_env.train", "train", "--env", "SafeJoint/PlanarReach-v0",
         "--shield", "lagrangian", "--timesteps", "256", "--eval-episodes", "1", "--out", str(d),
         "--no-progress", "--hyperparams", "n_steps=64", "batch_size=32", "n_epochs=1", "n_envs=2"],
        check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    header = (d / "progress.csv").read_text().splitlines()[0].split(",")
    assert "lagrangian/lambda" in header
    assert json.loads((d / "metrics.json").read_text())["status"] == "ok"
