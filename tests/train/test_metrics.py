"""Training metrics: evaluation seeds, success at any step, steps to the success target,
and the cheap deep copy of step infos."""

import copy
import os
import types

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from safe_joint_env.train.run import (
    SUCCESS_TARGET,
    EnvSetting,
    SafetyCallback,
    StepInfo,
    eval_seed,
    evaluate_model,
    make_env_fn,
)


def test_evaluation_episodes_are_disjoint_between_seeds():
    episodes = [set(range(eval_seed(s), eval_seed(s) + 1000)) for s in range(10)]
    for i in range(10):
        for j in range(i + 1, 10):
            assert not episodes[i] & episodes[j], (i, j)
    assert min(eval_seed(s) for s in range(10)) >= 10_000  # not a training reset seed


class _Logger:
    def __init__(self):
        self.values = {}

    def record(self, key, value):
        self.values[key] = value


def _episode_end(success, success_any=None):
    info = {"cost": 0.0, "episode_violation_steps": 0, "is_success": success}
    info["is_success_any"] = success if success_any is None else success_any
    return info


def test_steps_to_success_is_the_first_step_count_at_the_target():
    cb = SafetyCallback(episode_window=10, min_episodes=5)
    cb.model = types.SimpleNamespace(logger=_Logger())
    outcomes = [False] * 5 + [True] * 12
    reached = []
    for i, ok in enumerate(outcomes):
        cb.num_timesteps = 100 * (i + 1)
        cb.locals = {"infos": [_episode_end(ok, success_any=True)]}
        cb._on_step()
        reached.append(cb.steps_to_success)
    rates = [np.mean(outcomes[max(0, i - 9) : i + 1]) for i in range(len(outcomes))]
    first = next(i for i, r in enumerate(rates) if i + 1 >= 5 and r >= SUCCESS_TARGET)
    assert reached[first - 1] is None and reached[first] == 100 * (first + 1)
    assert reached[-1] == 100 * (first + 1)  # recorded once, never moved
    assert cb.logger.values["safety/success_any_rate"] == 1.0
    assert cb.logger.values["safety/success_rate"] == pytest.approx(np.mean(outcomes[-10:]))


def test_steps_to_success_needs_min_episodes():
    cb = SafetyCallback(episode_window=100, min_episodes=20)
    cb.model = types.SimpleNamespace(logger=_Logger())
    for i in range(19):
        cb.num_timesteps = i + 1
        cb.locals = {"infos": [_episode_end(True)]}
        cb._on_step()
    assert cb.steps_to_success is None  # 19 perfect episodes are not enough
    cb.num_timesteps = 20
    cb.locals = {"infos": [_episode_end(True)]}
    cb._on_step()
    assert cb.steps_to_success == 20


def test_step_info_deep_copy_is_deep():
    inner = {"r": [1.0, 2.0]}
    info = StepInfo(a=np.arange(3.0), b=True, c=1.5, d=np.float64(2.0), e=inner, f="x", g=None)
    dup = copy.deepcopy([info])[0]
    assert type(dup) is StepInfo and dup.keys() == info.keys()
    info["a"][0] = 99.0
    inner["r"].append(3.0)
    assert dup["a"][0] == 0.0 and dup["e"] == {"r": [1.0, 2.0]}
    assert dup["b"] is True and dup["c"] == 1.5 and dup["d"] == 2.0 and dup["f"] == "x"


def test_the_training_stack_returns_step_infos():
    env = make_env_fn(
        EnvSetting("SafeJoint/PlanarReach-v0", "robust", "uniform", 1.0, "kinematic")
    )()
    env.reset(seed=0)
    *_, info = env.step(np.zeros(3, dtype=np.float32))
    assert isinstance(info, StepInfo) and "shield_intervened" in info and "cost" in info


def test_evaluation_reports_success_at_any_step_and_the_final_step():
    class Model:  # full speed one way: passes through some targets, stops at none
        def predict(self, obs, deterministic=True):
            return np.array([1.0], dtype=np.float32), None

    args = ("SafeJoint/SingleJoint-v0", "robust", "none", 1.0, "kinematic")
    ev = evaluate_model(Model(), EnvSetting(*args), episodes=30, seed=eval_seed(0))
    env = make_env_fn(EnvSetting(*args))()
    final, anywhere = [], []
    for ep in range(30):
        env.reset(seed=eval_seed(0) + ep)
        hits, done = [], False
        while not done:
            *_, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
            hits.append(bool(info["is_success"]))
            done = term or trunc
        final.append(hits[-1])
        anywhere.append(any(hits))
    assert ev["success_rate"] == pytest.approx(np.mean(final))
    assert ev["success_any_rate"] == pytest.approx(np.mean(anywhere))
    assert ev["success_any_rate"] > ev["success_rate"]  # this policy passes through targets


def test_step_info_deep_copies_object_arrays():
    inner = {"k": 1}
    info = StepInfo(o=np.array([inner, None], dtype=object))
    dup = copy.deepcopy(info)
    inner["k"] = 2
    assert dup["o"][0] == {"k": 1}


def _record(seed, steps_to_success="absent"):
    train = {"cumulative_violation_steps": 0, "steps_per_second": 1.0}
    if steps_to_success != "absent":
        train["steps_to_success"] = steps_to_success
    cfg = {"algo": "ppo", "env_id": "E-v0", "shield": "robust", "disturbance": "uniform",
           "alpha": 1.0, "dynamics": "kinematic", "seed": seed, "n_timesteps": 64}  # fmt: skip
    return {"status": "ok", "config": cfg, "train": train, "eval": {"success_rate": 0.5}}


@pytest.mark.parametrize(
    ("values", "cell"),
    [
        (["absent", "absent"], "| n/a |"),  # no run reports it (an env without is_success)
        ([None, None], "| not reached (0/2) |"),
        ([5000, None], "| 5000 (1/2) |"),
        ([5000, "absent"], "| 5000 (1/1) |"),  # an older record without the key
        ([4000, 6000], "| 5000 (2/2) |"),
    ],
)
def test_steps_to_success_cell(tmp_path, values, cell):
    import json

    from safe_joint_env.train.compare import write_tables

    for seed, v in enumerate(values):
        d = tmp_path / "runs" / f"r{seed}"
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps(_record(seed, v)))
    table = write_tables(tmp_path)[2].read_text()
    assert "train steps to 80% success" in table.splitlines()[0]
    assert cell in table.splitlines()[2], table


def test_evaluate_defaults_to_the_runs_episodes_and_merges_env_kwargs(tiny_run, capsys):
    import json

    from safe_joint_env.train.cli import main

    assert main(["evaluate", "--model", str(tiny_run / "model.zip"), "--episodes", "2",
                 "--env-kwargs", "success_threshold=0.05"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["seed"] == eval_seed(0)
    # the run's env kwargs (the YAML's terminate_on_success) stay, updated key by key
    assert out["env_kwargs"] == {"terminate_on_success": True, "success_threshold": 0.05}
