"""Tables from run records: stray files are skipped, one seed has no spread."""

import json
import pathlib
import subprocess

import pytest
from safe_joint_env.train.compare import collect, summarize, write_tables
from safe_joint_env.train.run import git_state, package_versions


def record(shield="robust", seed=0, rate=0.0):
    cfg = {"algo": "ppo", "env_id": "SafeJoint/SingleJoint-v0", "shield": shield, "disturbance": "uniform",
           "alpha": 1.0, "dynamics": "kinematic", "seed": seed, "n_timesteps": 64}  # fmt: skip
    ev = {"return_mean": -1.0, "success_rate": 0.5, "violation_episode_rate": rate, "cost_rate": rate / 10,
          "violations_position_per_episode": 0.0, "violations_velocity_per_episode": 0.0,
          "violations_acceleration_per_episode": 0.0, "intervention_rate": 0.1, "mean_correction": 0.2}  # fmt: skip
    train = {"cumulative_violation_steps": 3, "steps_per_second": 100.0}
    return {"status": "ok", "config": cfg, "train": train, "eval": ev}


def write(out, name, text):
    d = out / "runs" / name
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(text)


def test_stray_and_truncated_records_are_skipped_with_a_warning(tmp_path):
    write(tmp_path, "good", json.dumps(record()))
    write(tmp_path, "truncated", json.dumps(record("none"))[:40])
    write(tmp_path, "stray_list", "[1, 2]")
    write(tmp_path, "stray_dict", json.dumps({"status": "ok", "hello": 1}))
    with pytest.warns(UserWarning, match="skipping .*truncated.*metrics.json") as caught:
        rows = collect(tmp_path)
    assert len(caught) == 3
    assert [r["shield"] for r in rows] == ["robust"]
    with pytest.warns(UserWarning):
        paths = write_tables(tmp_path)
    assert "| ppo | SingleJoint-v0 | robust | 1 |" in paths[2].read_text()


def test_one_seed_prints_n_a_not_zero_spread(tmp_path):
    write(tmp_path, "a", json.dumps(record("robust", 0)))
    write(tmp_path, "b", json.dumps(record("none", 0, 0.2)))
    write(tmp_path, "c", json.dumps(record("none", 1, 0.4)))
    summary = {r["shield"]: r for r in summarize(collect(tmp_path))}
    assert (
        summary["robust"]["seeds"] == 1
        and summary["robust"]["eval_return_mean_std"] != summary["robust"]["eval_return_mean_std"]
    )  # NaN
    assert summary["none"]["eval_violation_episode_rate_std"] == pytest.approx(0.1414213, rel=1e-5)
    table = write_tables(tmp_path)[2].read_text()
    robust = next(line for line in table.splitlines() if "| robust |" in line)
    none = next(line for line in table.splitlines() if "| none |" in line)
    assert "± n/a" in robust and "± 0.00" not in robust
    assert "0.30 ± 0.14" in none


def test_versions_record_the_git_state():
    state = git_state()
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"],
        capture_output=True,
        text=True,
        cwd=pathlib.Path(__file__).parents[2],
    )
    if head.returncode != 0:
        assert state == {"git_commit": None, "git_dirty": None}
        return
    assert state["git_commit"] == head.stdout.strip() and isinstance(state["git_dirty"], bool)
    assert package_versions()["git_commit"] == state["git_commit"]


def test_git_state_of_a_checkout(tmp_path):
    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    f = tmp_path / "code.py"
    f.write_text("x = 1\n")
    git("add", "code.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    state = git_state(f)
    assert len(state["git_commit"]) == 40 and state["git_dirty"] is False
    (tmp_path / "untracked.txt").write_text("scratch")
    assert git_state(f)["git_dirty"] is False
    f.write_text("x = 2\n")
    assert git_state(f)["git_dirty"] is True
    (tmp_path / "loose.py").write_text("")
    assert git_state(tmp_path / "loose.py") == {"git_commit": None, "git_dirty": None}


def _progress(d, rows):
    lines = ["time/total_timesteps,rollout/ep_rew_mean,safety/cumulative_violation_steps"]
    lines += [f"{t},{r},{c}" for t, r, c in rows]
    (d / "progress.csv").write_text("\n".join(lines) + "\n")


def _figures(monkeypatch, out):
    """compare.plot(out) with the figures kept (savefig recorded) and warnings as errors."""
    import warnings

    from safe_joint_env.train import compare
    from safe_joint_env.train.compare import plot

    figs = []
    monkeypatch.setattr(
        compare, "_save_figure", lambda fig, path: figs.append((pathlib.Path(path).name, fig))
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot(out)
    return dict(figs)


def test_plots_use_one_colour_per_shield_and_skip_empty_curves(tmp_path, monkeypatch):
    from matplotlib.colors import to_hex

    from safe_joint_env.plotting import shield_color

    for shield, seed in (("none", 0), ("robust", 0), ("robust", 1)):
        name = f"{shield}{seed}"
        write(tmp_path, name, json.dumps(record(shield, seed, 0.5 if shield == "none" else 0.0)))
        _progress(tmp_path / "runs" / name, [(64, -5, 1), (128, -4, 2), (192, -3, 2 + seed)])
    figs = _figures(monkeypatch, tmp_path)
    curves, bars = (
        figs["learning_curves_ppo_SingleJoint-v0.png"],
        figs["eval_bars_ppo_SingleJoint-v0.png"],
    )
    for ax in curves.axes:
        assert ax.get_ylabel() and ax.get_lines()
        assert {line.get_label(): to_hex(line.get_color()) for line in ax.get_lines()} == {
            "none": shield_color("none").lower(), "robust": shield_color("robust").lower()}  # fmt: skip
    assert curves.axes[-1].get_legend() is not None
    for ax in bars.axes:
        assert ax.get_ylabel()
        assert [to_hex(p.get_facecolor()) for p in ax.patches] == [shield_color("none").lower(),
                                                                   shield_color("robust").lower()]  # fmt: skip
    # titles say what ran: 2 seeds of robust, 1 of none
    assert "2 seeds, mean ± std" in curves._suptitle.get_text()
    assert "1/2 seeds; error bars" in bars._suptitle.get_text()
    assert bars.axes[0].get_title() == "success (final step)"
    # A short run logs one point: still a learning-curve figure (one marker per shield).
    for name in ("none0", "robust0", "robust1"):
        _progress(tmp_path / "runs" / name, [(64, -5, 1)])
    figs = _figures(monkeypatch, tmp_path)
    assert sorted(figs) == [
        "eval_bars_ppo_SingleJoint-v0.png",
        "learning_curves_ppo_SingleJoint-v0.png",
    ]
    for ax in figs["learning_curves_ppo_SingleJoint-v0.png"].axes:
        assert all(
            len(line.get_xdata()) == 1 and line.get_marker() == "o" for line in ax.get_lines()
        )


def test_one_seed_figures_say_so_and_draw_no_error_bars(tmp_path, monkeypatch):
    for shield in ("none", "robust"):
        write(tmp_path, shield, json.dumps(record(shield, 0, 0.1)))
        _progress(tmp_path / "runs" / shield, [(64, -5, 1), (128, -4, 2)])
    figs = _figures(monkeypatch, tmp_path)
    curves, bars = (
        figs["learning_curves_ppo_SingleJoint-v0.png"],
        figs["eval_bars_ppo_SingleJoint-v0.png"],
    )
    assert "(1 seed)" in curves._suptitle.get_text() and "std" not in curves._suptitle.get_text()
    assert "(1 seed)" in bars._suptitle.get_text() and "error bars" not in bars._suptitle.get_text()
    for ax in bars.axes:
        assert not ax.containers or all(not getattr(c, "has_yerr", False) for c in ax.containers)


def test_compare_counts_only_its_own_runs_and_never_a_seed_twice(tmp_path):
    from safe_joint_env.train.compare import Sweep

    sweep = Sweep(algos=["ppo"], envs=["SafeJoint/SingleJoint-v0"], shields=["robust"], seeds=[0, 1],
                  disturbance="uniform", alpha=1.0, dynamics="kinematic", timesteps=64, eval_episodes=1)  # fmt: skip
    planned = sweep.configs()
    for cfg in planned:
        write(tmp_path, cfg.name, json.dumps(record("robust", cfg.seed)))
    write(tmp_path, "copy_of_seed_1", json.dumps(record("robust", 1)))  # a copied folder
    write(
        tmp_path, planned[0].name.replace("_s0", "_s7"), json.dumps(record("robust", 7))
    )  # another sweep's
    with pytest.warns(UserWarning) as caught:
        rows = collect(tmp_path, planned)
    assert sorted(r["seed"] for r in rows) == [0, 1]
    texts = " ".join(str(w.message) for w in caught)
    assert (
        "copy_of_seed_1: not a run of this sweep" in texts
        and "_s7: not a run of this sweep" in texts
    )
    # a folder named as a planned run but recording another run is left out too
    (tmp_path / "runs" / planned[1].name / "metrics.json").write_text(json.dumps(record("none", 1)))
    with pytest.warns(UserWarning, match="not a run of this sweep"):
        assert [r["seed"] for r in collect(tmp_path, planned)] == [0]
    # without a plan (tables of any folder): a copy is counted once
    (tmp_path / "runs" / planned[1].name / "metrics.json").write_text(
        json.dumps(record("robust", 1))
    )
    with pytest.warns(UserWarning, match="counted once"):
        rows = collect(tmp_path)
    assert sorted(r["seed"] for r in rows) == [0, 1, 7]
    _, summary, _ = write_tables(tmp_path, planned)
    assert "robust" in summary.read_text()


def evaluated(shield, seed, success, hold, adversarial, viol=0.0, episodes=50):
    rec = record(shield, seed, viol)
    rec["eval"].update(success_rate=success, episodes=episodes)
    for key, rate in (("eval_hold", hold), ("eval_adversarial", adversarial)):
        rec[key] = {**rec["eval"], "success_rate": rate, "violation_episode_rate": 2 * viol}
    return rec


def test_headline_gives_spread_lowest_seed_and_the_best_unshielded(tmp_path):
    from safe_joint_env.train.compare import HEADLINE_FILE, write_headline

    for shield, seed, s, h, a, v in (
        ("robust", 101, 0.80, 0.70, 0.75, 0.0),
        ("robust", 100, 1.00, 0.90, 0.95, 0.02),  # one violating episode of 50, x3 evaluations
        ("none", 100, 0.96, 0.50, 0.90, 0.5),
        ("none", 101, 0.94, 0.40, 0.80, 0.5),
        ("penalty", 100, 0.97, 0.60, 0.70, 0.3),  # the best unshielded mean on one seed
        ("nominal", 100, 0.99, 0.99, 0.99, 0.1),  # shielded: not a baseline of the gap
    ):
        write(tmp_path, f"{shield}_{seed}", json.dumps(evaluated(shield, seed, s, h, a, v)))
    path = write_headline(tmp_path)
    assert path.name == HEADLINE_FILE
    text = path.read_text()
    robust = next(line for line in text.splitlines() if "| **robust** |" in line)
    assert "| 2 | 0.90 ± 0.14 (0.80) | 0.80 ± 0.14 (0.70) | 0.85 ± 0.14 (0.75) |" in robust
    assert "| 0.01 / 0.02 |" in robust  # violating episode shares: uniform / adversarial
    penalty = next(line for line in text.splitlines() if "| penalty |" in line)
    assert "| 1 | 0.97 (0.97) | 0.60 (0.60) |" in penalty  # one seed: no spread
    gap = text.splitlines()[-1]
    assert gap.startswith("| PPO | SingleJoint-v0 | 1.00 (s100), 0.80 (s101) | 0.900 | penalty ")
    assert "| 0.970 | -0.070 | 5 / 6 |" in gap  # 1 + 2 + 2 violating episodes; 3 + 3 steps
