"""The seeding protocol (train/seeds.py, docs/training.md "Seeds"): disjoint streams,
tuning and test seeds, paired evaluation episodes, the hold and adversarial evaluations."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st
from safe_joint_env.envs.reach import ReachEnv
from safe_joint_env.train import seeds as S
from safe_joint_env.train.compare import Sweep, collect, write_tables
from safe_joint_env.train.config import PRESETS, ConfigError, RunConfig, check_seed_use
from safe_joint_env.train.run import EVALUATIONS, EnvSetting, evaluations, train_run

from ._cli import in_process

run_seed = st.integers(0, S.MAX_RUN_SEED)


@given(run_seed, st.integers(0, S.MAX_ENVS - 1), run_seed, st.integers(0, S.MAX_ENVS - 1))
def test_training_streams_belong_to_one_run(s, i, t, j):
    """Two training envs share a stream only if they are the same env of the same run."""
    assert (S.train_env_seed(s, i) == S.train_env_seed(t, j)) == ((s, i) == (t, j))


@given(
    run_seed,
    st.integers(0, S.MAX_ENVS - 1),
    run_seed,
    st.integers(0, S.MAX_EVAL_EPISODES - 1),
    run_seed,
)
def test_evaluation_never_resets_from_a_training_stream(s, i, t, k, u):
    train = S.train_env_seed(s, i)
    episode = S.eval_seed(t) + k
    callback = S.callback_eval_seed(u)
    assert len({train, episode, callback}) == 3
    assert 0 <= train < S.EVAL_BASE <= episode < S.CALLBACK_BASE <= callback < 2**31
    # a seed's evaluation episodes are its own
    assert (S.eval_seed(t) + k - S.EVAL_BASE) // S.STREAMS == t


def test_the_extreme_seeds_stay_apart():
    top = S.MAX_RUN_SEED
    assert S.train_env_seed(top, S.MAX_ENVS - 1) == S.EVAL_BASE - 1
    assert S.eval_seed(top) + S.MAX_EVAL_EPISODES - 1 == S.CALLBACK_BASE - 1
    assert S.callback_eval_seed(top) < 2**31


def test_tuning_and_test_seeds_are_disjoint_and_the_presets_use_them():
    assert not set(S.TUNING_SEEDS) & set(S.TEST_SEEDS)
    assert PRESETS["full"]["seeds"] == list(S.TEST_SEEDS)
    assert PRESETS["tune"]["seeds"] == list(S.TUNING_SEEDS)
    for seeds in PRESETS["full"].get("shield_seeds", {}).values():
        assert set(seeds) <= set(S.TEST_SEEDS) and len(seeds) >= 3


def test_the_full_preset_gives_naive_and_nominal_three_test_seeds():
    p = PRESETS["full"]
    sweep = Sweep(algos=p["algos"], envs=p["envs"], shields=p["shields"], seeds=p["seeds"],
                  shield_seeds=p["shield_seeds"])  # fmt: skip
    per_shield: dict[str, set[int]] = {}
    for c in sweep.configs():
        per_shield.setdefault(c.shield, set()).add(c.seed)
    assert per_shield["naive"] == per_shield["nominal"] == set(S.TEST_SEEDS[:3])
    assert per_shield["robust"] == per_shield["none"] == set(S.TEST_SEEDS)
    assert len(sweep.configs()) == len({c.name for c in sweep.configs()})


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"hyperparams": {"learning_rate": 1e-4}}, "hyperparameters"),
        ({"timesteps": 1000}, "timesteps"),
        ({"n_envs": 2}, "n_envs"),
        ({"env_kwargs": {"success_bonus": 2.0}}, "env kwargs"),
    ],
)
@pytest.mark.parametrize("seed", S.TEST_SEEDS)
def test_a_test_seed_runs_the_packaged_config_only(changes, named, seed):
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0", seed=seed, **changes)
    with pytest.raises(ConfigError, match=rf"seed {seed} is a test seed .*changes {named}"):
        check_seed_use(cfg, None)
    check_seed_use(RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0", seed=seed), None)
    for other in (*S.TUNING_SEEDS, 7, seed + 100):  # any other seed may be tuned on
        check_seed_use(RunConfig(algo="ppo", env_id="SafeJoint/PlanarReach-v0", seed=other,
                                 **changes), "my.yml")  # fmt: skip


def test_a_test_seed_with_a_hyperparameters_file_is_refused(tmp_path):
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", seed=S.TEST_SEEDS[0])
    with pytest.raises(ConfigError, match="changes a hyperparameters file"):
        train_run(cfg, tmp_path / "run", hyperparams_file=str(tmp_path / "hp.yml"))
    assert not (tmp_path / "run").exists()  # refused before anything was written


@pytest.mark.parametrize("command", ["train", "compare"])
def test_the_cli_refuses_a_tuned_test_seed(command, capsys, tmp_path):
    args = [command, "--out", str(tmp_path / "out"), "--timesteps", "64"]
    args += ["--seed", "101"] if command == "train" else ["--seeds", "0", "101", "--envs",
                                                          "SafeJoint/SingleJoint-v0"]  # fmt: skip
    code, _, err = in_process(args, capsys)
    assert code == 2 and "seed 101 is a test seed" in err and "changes timesteps" in err
    assert not (tmp_path / "out").exists()


def test_evaluations_turn_termination_off_for_hold_only():
    kwargs = {"terminate_on_success": True, "distance_scale": 0.1}
    setting = EnvSetting("SafeJoint/PlanarReach-v0", env_kwargs=kwargs)
    ev = evaluations(setting)
    assert tuple(ev) == EVALUATIONS
    assert ev["eval"] == setting
    assert ev["eval_hold"] == setting.replace(
        env_kwargs={"terminate_on_success": False, "distance_scale": 0.1}
    )
    assert ev["eval_adversarial"] == setting.replace(disturbance="adversarial")
    assert setting.env_kwargs["terminate_on_success"] is True  # not modified
    plain = EnvSetting("SafeJoint/PlanarReach-v0")  # no termination: hold is the same env
    assert evaluations(plain)["eval_hold"] == plain


@pytest.fixture
def reset_seeds(monkeypatch):
    """Every ``seed`` a ReachEnv reset received, with the env's terminate_on_success."""
    seen: list[tuple[int | None, bool]] = []
    original = ReachEnv.reset

    def reset(self, *, seed=None, options=None):
        seen.append((seed, self.terminate_on_success))
        return original(self, seed=seed, options=options)

    monkeypatch.setattr(ReachEnv, "reset", reset)
    return seen


def test_a_run_resets_from_its_own_streams_and_pairs_its_evaluations(reset_seeds, tmp_path):
    seed, n_envs, episodes = 3, 2, 3
    cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", seed=seed, timesteps=64,
                    n_envs=n_envs, eval_episodes=episodes,
                    hyperparams={"n_steps": 32, "batch_size": 32, "n_epochs": 1})  # fmt: skip
    m = train_run(cfg, tmp_path / "run")
    given = [s for s, _ in reset_seeds if s is not None]
    train = given[:n_envs]
    assert train == [S.train_env_seed(seed, i) for i in range(n_envs)] == [3000, 3001]
    episodes_seen = given[n_envs:]
    first = S.eval_seed(seed)
    # three evaluations (SingleJoint's YAML ends episodes at the first success: hold re-runs)
    assert episodes_seen == [first + k for k in range(episodes)] * 3
    hold = [t for s, t in reset_seeds if s is not None][n_envs + episodes : n_envs + 2 * episodes]
    assert hold == [False] * episodes
    for key in EVALUATIONS:
        assert m[key]["episodes"] == episodes
    stored = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert set(EVALUATIONS) <= set(stored)


def test_tables_carry_the_hold_and_adversarial_columns(tmp_path):
    runs = tmp_path / "runs"
    for seed, (succ, hold) in enumerate([(1.0, 0.5), (0.8, 0.25)]):
        cfg = RunConfig(algo="ppo", env_id="SafeJoint/SingleJoint-v0", seed=seed)
        d = runs / cfg.name
        d.mkdir(parents=True)
        ev = {"success_rate": succ, "violation_episode_rate": 0.0}
        record = {
            "status": "ok", "run": cfg.name,
            "config": {**cfg.__dict__, "n_timesteps": 64},
            "train": {"timesteps": 64},
            "eval": ev, "eval_hold": {**ev, "success_rate": hold},
            "eval_adversarial": {**ev, "success_rate": succ / 2, "violation_episode_rate": 0.1},
        }  # fmt: skip
        (d / "metrics.json").write_text(json.dumps(record, default=list))
    rows = collect(tmp_path)
    assert [r["eval_hold_success_rate"] for r in rows] == [0.5, 0.25]
    assert [r["eval_adversarial_success_rate"] for r in rows] == [0.5, 0.4]
    md = write_tables(tmp_path)[2].read_text()
    assert "success (min seed)" in md and "hold: success at the final step" in md
    line = md.splitlines()[2]
    assert "0.90 ± 0.14 (0.80)" in line  # mean ± std (minimum seed)
    assert "| 0.38 ± 0.18 |" in line  # hold
    assert "| 0.45 / 0.10 |" in line  # adversarial success / episodes with violation
