"""A Ray worker killed during a training task: Ray restarts it, the run is retried, the
sweep completes with every run and nothing lost; a run whose worker dies on every try is
recorded as failed and the sweep goes on."""

import json
import os
import pathlib
import signal
import sys

import pytest
from safe_joint_env.train.compare import RAY_RETRIES, Sweep, run_sweep


def _kill_first_try(config, run_dir, hyperparams_file, command):
    """The run's first try kills its own worker process in mid-training (SIGKILL)."""
    from safe_joint_env.train.compare import _run_one

    marker = pathlib.Path(run_dir).parent / f".{pathlib.Path(run_dir).name}.killed"
    if not marker.exists():
        marker.write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return _run_one(config, run_dir, hyperparams_file, command)


def _always_die(config, run_dir, hyperparams_file, command):
    os.kill(os.getpid(), signal.SIGKILL)


def _sweep():
    return Sweep(algos=["ppo"], envs=["SafeJoint/SingleJoint-v0"], shields=["none", "robust"],
                 seeds=[0], disturbance="uniform", alpha=1.0, dynamics="kinematic", timesteps=64,
                 eval_episodes=1, hyperparams={"n_steps": 64, "batch_size": 32, "n_epochs": 1,
                                               "n_envs": 1})  # fmt: skip


@pytest.mark.slow
def test_a_killed_ray_worker_is_retried_and_the_sweep_completes(tmp_path):
    ray = pytest.importorskip("ray")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        results = run_sweep(
            _sweep(), tmp_path, backend="ray", progress=False, _worker=_kill_first_try
        )
        assert sorted(r["status"] for r in results) == ["ok", "ok"]
        assert len(list(tmp_path.glob("runs/.*.killed"))) == 2  # both first tries died
        for m in tmp_path.glob("runs/*/metrics.json"):
            assert json.loads(m.read_text())["status"] == "ok"
        assert len(list(tmp_path.glob("runs/*/model.zip"))) == 2
        out = tmp_path / "dead"
        results = run_sweep(_sweep(), out, backend="ray", progress=False, _worker=_always_die)
        assert [r["status"] for r in results] == ["failed", "failed"]
        assert all(f"every try ({RAY_RETRIES + 1})" in r["error"] for r in results)
        assert len(list(out.glob("runs/*/error.json"))) == 2
    finally:
        ray.shutdown()
