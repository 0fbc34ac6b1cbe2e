"""Sweeps: a matrix of runs on a process pool or a Ray cluster, resumable; tables and plots."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import io
import json
import multiprocessing as mp
import os
import pathlib
import traceback
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from safe_joint_env.train._files import write_bytes_atomic, write_text_atomic
from safe_joint_env.train.config import (
    DEFAULT_INTERVENTION_PENALTY,
    DEFAULT_SHIELD_PROJECTION,
    PRESETS,
    SHIELDS,
    UNSHIELDED,
    ResolvedRun,
    RunConfig,
)
from safe_joint_env.train.run import (
    ERROR_FILE,
    EVALUATIONS,
    METRICS_FILE,
    SUCCESS_TARGET,
    train_run,
    write_json_atomic,
)

__all__ = [
    "PRESETS",
    "Sweep",
    "collect",
    "headline",
    "plot",
    "run_sweep",
    "summarize",
    "write_headline",
    "write_tables",
]


@dataclasses.dataclass
class Sweep:
    """A matrix of runs: algos x envs x shields x seeds, one disturbance setting.

    ``shield_seeds`` gives some shields fewer (or other) seeds than ``seeds``.
    """

    algos: Sequence[str]
    envs: Sequence[str]
    shields: Sequence[str]
    seeds: Sequence[int]
    shield_seeds: Mapping[str, Sequence[int]] = dataclasses.field(default_factory=dict)
    disturbance: str = "uniform"
    alpha: float = 1.0
    dynamics: str = "kinematic"
    timesteps: int | None = None
    eval_episodes: int = 50
    hyperparams: dict[str, Any] = dataclasses.field(default_factory=dict)
    train_on_applied: bool = False
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    gym_packages: Sequence[str] = ()
    adapters_file: str | None = None

    def configs(self) -> list[RunConfig]:
        """The run configurations, in a stable order; an axis value given twice counts once.

        Seed by seed (every setting of the first seed, then the next), so a sweep stopped
        part way has whole seeds to compare. (Two equal configurations would be two
        processes training into one run folder.)
        """
        unique = lambda xs: list(dict.fromkeys(xs))  # noqa: E731 - keeps the order
        seeds = {s: unique(self.shield_seeds.get(s, self.seeds)) for s in self.shields}
        return [
            RunConfig(
                algo=a,
                env_id=e,
                shield=s,
                disturbance=self.disturbance,
                alpha=self.alpha,
                dynamics=self.dynamics,
                seed=seed,
                timesteps=self.timesteps,
                eval_episodes=self.eval_episodes,
                hyperparams=dict(self.hyperparams),
                train_on_applied=self.train_on_applied and a == "sac",
                env_kwargs=dict(self.env_kwargs),
                gym_packages=tuple(self.gym_packages),
                adapters_file=self.adapters_file,
            )
            for seed in unique([x for s in self.shields for x in seeds[s]])
            for a in unique(self.algos)
            for e in unique(self.envs)
            for s in unique(self.shields)
            if seed in seeds[s]
        ]


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=str)


def is_finished(
    run_dir: pathlib.Path, resolved: ResolvedRun | dict[str, Any] | None = None
) -> bool:
    """A run is finished when its ``metrics.json`` says ``status: ok``.

    With ``resolved`` (the run's resolved configuration), also when it was made with
    exactly that configuration: changed timesteps or hyperparameters mean a re-run.
    """
    try:
        m = json.loads((run_dir / METRICS_FILE).read_text())
    except (OSError, ValueError):
        return False
    if m.get("status") != "ok":
        return False
    if resolved is None:
        return True
    if isinstance(resolved, ResolvedRun):
        resolved = resolved.to_dict()
    stored = dict(m.get("config") or {})
    # An option added to RunConfig after the run was made counts as its default value.
    defaults = {
        f.name: f.default
        for f in dataclasses.fields(RunConfig)
        if f.default is not dataclasses.MISSING
    }
    # resolved keys added after RunConfig's fields
    defaults["shield_projection"] = DEFAULT_SHIELD_PROJECTION
    defaults["shield_intervention_penalty"] = DEFAULT_INTERVENTION_PENALTY
    defaults["shield_box_critic"] = False
    for key, value in resolved.items():
        if key not in stored and key in defaults and value == defaults[key]:
            stored[key] = value
    return _canonical(stored) == _canonical(resolved)


def _run_one(
    config: dict[str, Any], run_dir: str, hyperparams_file: str | None, command: str
) -> dict[str, Any]:
    """Worker: one run; never raises (a failure is returned and recorded in error.json)."""
    cfg = RunConfig(**config)
    try:
        m = train_run(cfg, run_dir, hyperparams_file=hyperparams_file, command=command)
        return {"run": cfg.name, "status": "ok", "eval": m.get("eval", {})}
    except Exception as exc:
        path = pathlib.Path(run_dir) / ERROR_FILE
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(
                path, {"status": "failed", "error": repr(exc), "traceback": traceback.format_exc()}
            )
        return {"run": cfg.name, "status": "failed", "error": repr(exc)}


#: Ray's retries of a run whose worker process died (Ray restarts the worker).
RAY_RETRIES = 2


def run_sweep(
    sweep: Sweep,
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    hyperparams_file: str | None = None,
    command: str = "",
    progress: bool = True,
    _worker: Any = None,
) -> list[dict[str, Any]]:
    """Run every unfinished run of ``sweep`` under ``out/runs/``; return their statuses.

    ``backend="local"``: a process pool (one process per core by default; each run in
    a fresh process). ``backend="ray"``: each run is a Ray task on the cluster at
    ``ray_address`` (a local Ray instance when None). Finished runs (``metrics.json``
    with ``status: ok``) are skipped, so an interrupted sweep resumes; a failing run
    records ``error.json`` and the sweep goes on.
    """
    out = pathlib.Path(out)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    todo, results = [], []
    for cfg in sweep.configs():
        run_dir = runs_dir / cfg.name
        if is_finished(run_dir, cfg.resolved(hyperparams_file)):
            results.append({"run": cfg.name, "status": "skipped"})
        else:
            todo.append((dataclasses.asdict(cfg), str(run_dir)))
    bar = _progress(len(todo), progress)
    if backend == "local":
        n = workers or os.cpu_count() or 1
        # A worker that dies (segfault, OOM kill) breaks the whole pool: the runs it took
        # down are retried one at a time, where only the culprit can fail again.
        worker = _worker or _run_one
        retry = _local_pool(todo, n, hyperparams_file, command, results, bar, worker)
        for item in retry:
            again = _local_pool([item], 1, hyperparams_file, command, results, bar, worker)
            for cfg_dict, run_dir in again:
                path = pathlib.Path(run_dir) / ERROR_FILE
                path.parent.mkdir(parents=True, exist_ok=True)
                err = "worker process died (BrokenProcessPool) twice"
                write_json_atomic(path, {"status": "failed", "error": err})
                results.append(
                    {"run": RunConfig(**cfg_dict).name, "status": "failed", "error": err}
                )
                bar.update(1)
    elif backend == "ray":
        import ray

        if not ray.is_initialized():
            ray.init(address=ray_address, include_dashboard=False, log_to_driver=False)
        # A worker process that dies (killed, OOM) is restarted and its run retried by Ray
        # (max_retries); a run whose worker died on every try is recorded as failed.
        remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(_worker or _run_one)
        runs = {remote.remote(c, d, hyperparams_file, command): (c, d) for c, d in todo}
        pending = list(runs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                results.append(ray.get(done[0]))
            except ray.exceptions.RayError as exc:  # worker crashed, OOM-killed, node died
                cfg_dict, run_dir = runs[done[0]]
                err = f"Ray worker died on every try ({RAY_RETRIES + 1}): {type(exc).__name__}"
                path = pathlib.Path(run_dir) / ERROR_FILE
                path.parent.mkdir(parents=True, exist_ok=True)
                write_json_atomic(path, {"status": "failed", "error": err})
                results.append(
                    {"run": RunConfig(**cfg_dict).name, "status": "failed", "error": err}
                )
            bar.update(1)
    else:
        raise ValueError(f"Expected backend 'local' or 'ray', got {backend!r}")
    bar.close()
    return results


def _local_pool(todo, workers, hyperparams_file, command, results, bar, worker=_run_one):  # type: ignore[no-untyped-def]
    """Run ``todo`` on a fresh process pool; return the items lost to a broken pool."""
    lost = []
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, max_tasks_per_child=1) as pool:
        futs = {pool.submit(worker, c, d, hyperparams_file, command): (c, d) for c, d in todo}
        for fut in cf.as_completed(futs):
            try:
                results.append(fut.result())
                bar.update(1)
            except cf.process.BrokenProcessPool:
                lost.append(futs[fut])
    return lost


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="runs", unit="run", disable=not enabled)


# ----------------------------------------------------------------- results
_ROW_KEYS = ("algo", "env_id", "shield", "disturbance", "alpha", "dynamics", "seed")


def collect(
    out: str | os.PathLike[str], planned: Sequence[RunConfig] | None = None
) -> list[dict[str, Any]]:
    """One flat row per finished run under ``out/runs`` (config, train and eval metrics).

    A ``metrics.json`` that is unreadable, truncated or not a run's record (a stray file)
    is skipped with a warning, so the tables of a finished sweep are always written.
    With ``planned`` (the sweep's configurations), only the planned runs count: a folder
    must have a planned run's name and record that run's algo, env, shield, setting and
    seed; any other folder is left out with a warning. A setting's seed is never counted
    twice (a copy of a run under another name is left out with a warning).
    """
    want = (
        None
        if planned is None
        else {p.name: (*(getattr(p, k) for k in _ROW_KEYS), p.train_on_applied) for p in planned}
    )
    seen: dict[tuple[Any, ...], str] = {}
    rows = []
    for path in sorted(pathlib.Path(out, "runs").glob(f"*/{METRICS_FILE}")):
        try:
            m = json.loads(path.read_text())
            if not isinstance(m, dict):
                raise ValueError(f"expected a JSON object, got {type(m).__name__}")
            if m.get("status") != "ok":
                continue
            c = m["config"]
            row = {k: c[k] for k in _ROW_KEYS}
            # null is "no number" (strict JSON has no NaN): never reached, no success info
            train = {k: float("nan") if v is None else v for k, v in dict(m["train"]).items()}
            ev = {
                f"{key}_{k}": float("nan") if v is None else v
                for key in EVALUATIONS
                for k, v in dict(m.get(key) or {}).items()
            }
            row["timesteps"] = c.get("n_timesteps")
            _check_record(row, {**train, **ev})
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
            warnings.warn(f"skipping {path}: not a readable run record ({exc!r})", stacklevel=2)
            continue
        ident = tuple(row[k] for k in _ROW_KEYS)
        key = (*ident, bool(c.get("train_on_applied")))
        name = path.parent.name
        if want is not None and want.get(name) != key:
            warnings.warn(
                f"{path.parent}: not a run of this sweep ({', '.join(f'{k}={row[k]!r}' for k in _ROW_KEYS)}); "
                "left out of the tables",
                stacklevel=2,
            )
            continue
        if key in seen:
            warnings.warn(
                f"{path.parent}: the same run as {seen[key]} (algo, env, shield, setting, seed); "
                "counted once",
                stacklevel=2,
            )
            continue
        seen[key] = str(path.parent)
        if c.get("train_on_applied"):  # its own group in tables and plots
            row["algo"] = f"{c['algo']}-applied"
        row.update({f"train_{k}": v for k, v in train.items()})
        row.update(ev)
        row["run_dir"] = str(path.parent)
        rows.append(row)
    return rows


def _check_record(row: dict[str, Any], metrics: dict[str, Any]) -> None:
    """ValueError unless the run's keys have their types and every metric is a number."""
    for k in ("algo", "env_id", "shield", "disturbance", "dynamics"):
        if not isinstance(row[k], str):
            raise ValueError(f"config {k} is {row[k]!r}, not a string")
    for k in ("alpha", "seed", "timesteps"):
        if k == "timesteps" and row[k] is None:
            continue
        if not isinstance(row[k], (int, float)) or isinstance(row[k], bool):
            raise ValueError(f"config {k} is {row[k]!r}, not a number")
    for k, v in metrics.items():
        if not isinstance(v, (int, float)):  # bool is an int: a rate of 0 or 1
            raise ValueError(f"metric {k} is {v!r}, not a number")


SUMMARY_METRICS = (
    "eval_return_mean",
    "eval_success_rate",
    "eval_success_any_rate",
    "eval_violation_episode_rate",
    "eval_cost_rate",
    "eval_violations_position_per_episode",
    "eval_violations_velocity_per_episode",
    "eval_violations_acceleration_per_episode",
    "eval_violations_torque_per_episode",
    "eval_intervention_rate",
    "eval_recovery_rate",
    "eval_disturbance_over_budget_rate",
    "eval_mean_correction",
    "eval_hold_success_rate",
    "eval_adversarial_success_rate",
    "eval_adversarial_violation_episode_rate",
    "eval_adversarial_violations_position_per_episode",
    "eval_adversarial_violations_velocity_per_episode",
    "train_cumulative_violation_steps",
    "train_steps_to_success",
    "train_steps_per_second",
)


def summarize(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and sample std over seeds per (algo, env, shield, disturbance, alpha, dynamics, timesteps)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        key = (
            r["algo"],
            r["env_id"],
            r["shield"],
            r["disturbance"],
            r["alpha"],
            r["dynamics"],
            r.get("timesteps"),
        )
        groups.setdefault(key, []).append(r)
    order = {s: i for i, s in enumerate(SHIELDS)}
    out = []
    for key in sorted(groups, key=lambda k: (k[0], k[1], order.get(k[2], 9), str(k[3:]))):
        rs = groups[key]
        row = dict(
            zip(
                ("algo", "env_id", "shield", "disturbance", "alpha", "dynamics", "timesteps"),
                key,
                strict=True,
            )
        )
        row["seeds"] = len(rs)
        for m in SUMMARY_METRICS:
            vals = [float(r[m]) for r in rs if m in r]
            if m == "train_steps_to_success":  # over the seeds that reached the target
                row["train_steps_to_success_runs"] = len(vals)  # runs that report it
                vals = [v for v in vals if np.isfinite(v)]
                row["train_steps_to_success_reached"] = len(vals)
            row[f"{m}_mean"] = float(np.mean(vals)) if vals else float("nan")
            row[f"{m}_min"] = float(np.min(vals)) if vals else float("nan")
            # sample standard deviation over seeds (undefined, NaN, for a single seed)
            row[f"{m}_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else float("nan")
        out.append(row)
    return out


def write_tables(
    out: str | os.PathLike[str], planned: Sequence[RunConfig] | None = None
) -> tuple[pathlib.Path, pathlib.Path, pathlib.Path]:
    """``results.csv`` (per run), ``summary.csv`` and ``summary.md`` (per shield) in ``out``.

    ``planned``: count only the sweep's own runs (see `collect`).
    """
    import csv

    out = pathlib.Path(out)
    rows = collect(out, planned)
    summary = summarize(rows)
    paths = (out / "results.csv", out / "summary.csv", out / "summary.md")
    for path, data in zip(paths[:2], (rows, summary), strict=True):
        keys = (
            sorted({k for r in data for k in r}, key=lambda k: (k not in data[0], k))
            if data
            else []
        )
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        w.writerows(data)
        write_text_atomic(path, buf.getvalue())
    # The recovery rate (steps on which the shield used its recovery box) where the
    # monitor reports it; torque violations where the env reports them (AccelerationControl).
    recovery = any(np.isfinite(r["eval_recovery_rate_mean"]) for r in summary)
    torque = any(np.isfinite(r["eval_violations_torque_per_episode_mean"]) for r in summary)
    kinds = "pos. / vel." + (" / torque" if torque else "")
    head = (
        "| algo | env | shield | seeds | eval return | success (min seed) | success (any step) "
        "| hold: success at the final step | episodes with violation | cost rate "
        f"| {kinds} violations per episode | acc. command violations per episode "
        "| adversarial: success / episodes with violation | interventions |"
        + (" recovery rate |" if recovery else "")
        + f" train violation steps | train steps to {SUCCESS_TARGET:.0%} success | train steps/s |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in summary:

        def pm(m: str, fmt: str = ".2f", r: dict[str, Any] = r) -> str:
            if not np.isfinite(r[m + "_mean"]):
                return "n/a"
            return f"{r[m + '_mean']:{fmt}} ± {_std_text(r[m + '_std'], fmt)}"

        per_kind = [r[f"eval_violations_{k}_per_episode_mean"] for k in ("position", "velocity")]
        if torque:
            per_kind.append(r["eval_violations_torque_per_episode_mean"])
        low = r["eval_success_rate_min"]
        lines.append(
            f"| {r['algo']} | {r['env_id'].split('/')[-1]} | {r['shield']} | {r['seeds']} "
            f"| {pm('eval_return_mean')} | {pm('eval_success_rate')} ({_num(low, '.2f')}) "
            f"| {pm('eval_success_any_rate')} | {pm('eval_hold_success_rate')} "
            f"| {pm('eval_violation_episode_rate')} "
            f"| {pm('eval_cost_rate', '.3f')} | {' / '.join(_num(v, '.1f') for v in per_kind)} "
            f"| {_num(r['eval_violations_acceleration_per_episode_mean'], '.1f')} "
            f"| {_num(r['eval_adversarial_success_rate_mean'], '.2f')} / "
            f"{_num(r['eval_adversarial_violation_episode_rate_mean'], '.2f')} "
            f"| {pm('eval_intervention_rate')} |"
            + (f" {pm('eval_recovery_rate', '.3f')} |" if recovery else "")
            + f" {pm('train_cumulative_violation_steps', '.0f')} | {_reached(r)} "
            f"| {pm('train_steps_per_second', '.0f')} |"
        )
    write_text_atomic(paths[2], "\n".join(lines) + "\n")
    return paths


HEADLINE_FILE = "headline.md"


def headline(rows: Sequence[dict[str, Any]]) -> str:
    """The README's table of a sweep's rows (`collect`): markdown text, two tables.

    The first has one line per algo, env and shield: success at the final step
    (episodes end at the first arrival), held to the final step (episodes that do not
    end on success), and under the adversarial disturbance, each as mean ± sample std
    over seeds with the lowest seed in brackets; the share of episodes with a violation
    (uniform, adversarial disturbance), position and velocity violating steps per
    episode, and violating training steps. The second compares, per algo and env, the
    robust shield's success with the best unshielded setting's (`UNSHIELDED`, by mean),
    seed by seed.
    """
    summary = summarize(rows)

    def cell(r: dict[str, Any], m: str) -> str:
        mean, std, low = r[m + "_mean"], r[m + "_std"], r[m + "_min"]
        if not np.isfinite(mean):
            return "n/a"
        spread = f" ± {_std_text(std, '.2f')}" if r["seeds"] > 1 else ""
        return f"{mean:.2f}{spread} ({low:.2f})"

    head = (
        "| algo | env | shield | seeds | success (lowest seed) | hold: success at the final "
        "step | adversarial: success | episodes with a violation: uniform / adversarial "
        "| position / velocity violating steps per episode (uniform) | training violation steps |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in summary:
        shield = f"**{r['shield']}**" if r["shield"] == "robust" else r["shield"]
        viol = " / ".join(
            _num(r[f"eval_{k}violation_episode_rate_mean"], ".2f") for k in ("", "adversarial_")
        )
        steps = " / ".join(
            _num(r[f"eval_violations_{k}_per_episode_mean"], ".1f")
            for k in ("position", "velocity")
        )
        lines.append(
            f"| {r['algo'].upper()} | {r['env_id'].split('/')[-1]} | {shield} | {r['seeds']} "
            f"| {cell(r, 'eval_success_rate')} | {cell(r, 'eval_hold_success_rate')} "
            f"| {cell(r, 'eval_adversarial_success_rate')} | {viol} | {steps} "
            f"| {_num(r['train_cumulative_violation_steps_mean'], '.0f')} |"
        )
    lines += [
        "",
        "| algo | env | robust: success per seed | mean | best unshielded | its mean "
        "| robust - best | robust: violating episodes (all evaluations) and training steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for algo, env_id in sorted({(r["algo"], r["env_id"]) for r in summary}):
        cells = {r["shield"]: r for r in summary if (r["algo"], r["env_id"]) == (algo, env_id)}
        robust = cells.get("robust")
        others = [cells[s] for s in UNSHIELDED if s in cells]
        if robust is None or not others:
            continue
        best = max(others, key=lambda r: r["eval_success_rate_mean"])
        runs = sorted(
            (r for r in rows if (r["algo"], r["env_id"], r["shield"]) == (algo, env_id, "robust")),
            key=lambda r: r["seed"],
        )
        per_seed = ", ".join(f"{r['eval_success_rate']:.2f} (s{r['seed']})" for r in runs)
        bad_eps = sum(
            r.get(f"{key}_violation_episode_rate", 0.0) * r.get(f"{key}_episodes", 0)
            for r in runs
            for key in EVALUATIONS
        )
        train_steps = sum(r["train_cumulative_violation_steps"] for r in runs)
        gap = robust["eval_success_rate_mean"] - best["eval_success_rate_mean"]
        lines.append(
            f"| {algo.upper()} | {env_id.split('/')[-1]} | {per_seed} "
            f"| {robust['eval_success_rate_mean']:.3f} | {best['shield']} "
            f"| {best['eval_success_rate_mean']:.3f} | {gap:+.3f} "
            f"| {bad_eps:.0f} / {train_steps:.0f} |"
        )
    return "\n".join(lines) + "\n"


def write_headline(
    out: str | os.PathLike[str], planned: Sequence[RunConfig] | None = None
) -> pathlib.Path:
    """`headline` of the runs under ``out`` (``planned``: see `collect`) to ``headline.md``."""
    path = pathlib.Path(out) / HEADLINE_FILE
    write_text_atomic(path, headline(collect(out, planned)))
    return path


def _reached(r: dict[str, Any]) -> str:
    """Mean steps to the success target over the seeds that reached it, and how many did.

    ``n/a`` when no run reports it (an env without ``is_success``, an older record).
    """
    k, n = r["train_steps_to_success_reached"], r["train_steps_to_success_runs"]
    if n == 0:
        return "n/a"
    if k == 0:
        return f"not reached (0/{n})"
    return f"{r['train_steps_to_success_mean']:.0f} ({k}/{n})"


def _num(x: float, fmt: str) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:{fmt}}"


def _std_text(std: float, fmt: str) -> str:
    """``n/a`` where the spread over seeds is undefined (one seed) or missing."""
    return "n/a" if not np.isfinite(std) else f"{std:{fmt}}"


def _curves(
    run_dirs: Sequence[str], column: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    import csv

    series = []
    for d in run_dirs:
        path = pathlib.Path(d) / "progress.csv"
        if not path.exists():
            continue
        with open(path) as f:
            rows = list(csv.DictReader(f))
        pts = [
            (float(r["time/total_timesteps"]), float(r[column]))
            for r in rows
            if r.get(column) not in (None, "")
        ]
        if pts:
            series.append(np.array(pts))
    if not series:
        return None
    if min(len(s) for s in series) < 2:  # a short run: its last logged point per seed
        last = np.array([s[-1] for s in series])
        return (
            last[:1, 0],
            last[:, 1].mean(keepdims=True),
            (last[:, 1].std(ddof=1, keepdims=True) if len(last) > 1 else np.zeros(1)),
        )
    x_max = min(s[-1, 0] for s in series)
    grid = np.linspace(max(s[0, 0] for s in series), x_max, 50)
    ys = np.stack([np.interp(grid, s[:, 0], s[:, 1]) for s in series])
    return grid, ys.mean(axis=0), ys.std(axis=0, ddof=1) if len(ys) > 1 else np.zeros_like(grid)


def _steps_formatter() -> Any:
    """Tick labels 0, 50k, 100k, 1.5M (no overlapping six-digit numbers)."""
    from matplotlib.ticker import FuncFormatter

    def fmt(x: float, _pos: int) -> str:
        if abs(x) >= 1e6:
            return f"{x / 1e6:g}M"
        return f"{x / 1e3:g}k" if abs(x) >= 1e3 else f"{x:g}"

    return FuncFormatter(fmt)


#: Eval bar panels: (metric, y label, title, is a fraction, number format).
EVAL_PANELS = (
    ("eval_success_rate", "share of episodes", "success (final step)", True, ".2f"),
    ("eval_violation_episode_rate", "share of episodes", "episodes with a violation", True, ".2f"),
    ("eval_cost_rate", "violating steps / steps", "cost rate", True, ".3f"),
    ("eval_return_mean", "episode return", "return", False, ".1f"),
    ("eval_intervention_rate", "share of steps", "shield interventions", True, ".2f"),
)
#: Learning-curve panels: (progress.csv column, y label, title).
CURVE_PANELS = (
    ("safety/success_rate", "success rate (last 100 episodes)", "training success"),
    # SB3's Monitor: the training reward, with each setting's penalty terms (the shield's
    # intervention penalty, the penalty and lagrangian baselines' cost)
    ("rollout/ep_rew_mean", "episode return (training reward)", "training return"),
    ("safety/cumulative_violation_steps", "steps with a violation", "cumulative violating steps"),
)


def _save_figure(fig: Any, path: pathlib.Path) -> None:
    """PNG through a new file renamed into place (a planted link is refused, not followed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_bytes_atomic(path, buf.getvalue())


def plot(
    out: str | os.PathLike[str], planned: Sequence[RunConfig] | None = None
) -> list[pathlib.Path]:
    """PNG figures in ``out``: learning curves (return, cumulative violations) and eval bars.

    Titles say how many seeds ran: error bars and bands (std over seeds) are drawn only
    for more than one. One colour per shield in every figure ([`safe_joint_env.plotting.shield_color`][safe_joint_env.plotting.shield_color]).
    A run too short for two logged points shows its one point per shield (a marker); a
    panel no run logged is left out, and the learning-curve figure only when none logged.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safe_joint_env.plotting import bar_chart, shield_color

    out = pathlib.Path(out)
    rows = collect(out, planned)
    files = []
    combos = sorted({(r["algo"], r["env_id"]) for r in rows})
    order = {s: i for i, s in enumerate(SHIELDS)}
    for algo, env_id in combos:
        sub = [r for r in rows if r["algo"] == algo and r["env_id"] == env_id]
        name = f"{algo}_{env_id.split('/')[-1]}"
        shields = sorted({r["shield"] for r in sub}, key=lambda s: (order.get(s, len(order)), s))
        panels = []
        for col, ylabel, title in CURVE_PANELS:
            curves = {}
            for shield in shields:
                c = _curves([r["run_dir"] for r in sub if r["shield"] == shield], col)
                if c is not None:
                    curves[shield] = c
            if curves:
                panels.append((col, ylabel, title, curves))
        if panels:
            fig, axes = plt.subplots(
                1, len(panels), figsize=(5.2 * len(panels) + 1.6, 3.8), squeeze=False
            )
            for ax, (_, ylabel, title, curves) in zip(axes[0], panels, strict=True):
                for shield, (x, m, s) in curves.items():
                    ax.plot(x, m, color=shield_color(shield), label=shield, lw=1.6,
                            marker="o" if len(x) == 1 else None)  # fmt: skip
                    if np.isfinite(s).all() and s.any():
                        ax.fill_between(
                            x, m - s, m + s, color=shield_color(shield), alpha=0.18, lw=0
                        )
                ax.set(title=title, xlabel="env steps", ylabel=ylabel)
                ax.xaxis.set_major_formatter(_steps_formatter())
                ax.grid(alpha=0.3)
            axes[0][-1].legend(
                title="shield", loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0
            )
            n_seeds = max(len({r["seed"] for r in sub if r["shield"] == s}) for s in shields)
            spread = f"{n_seeds} seeds, mean ± std" if n_seeds > 1 else "1 seed"
            fig.suptitle(f"{algo.upper()} {env_id}: learning curves ({spread})")
            fig.tight_layout()
            path = out / f"learning_curves_{name}.png"
            _save_figure(fig, path)
            plt.close(fig)
            files.append(path)

        summ = summarize(sub)
        labels = [s["shield"] for s in summ]
        fig, axes = plt.subplots(1, len(EVAL_PANELS), figsize=(3.4 * len(EVAL_PANELS), 3.6))
        seeds = sorted({s["seeds"] for s in summ})
        many = max(seeds) > 1
        for ax, (m, ylabel, title, fraction, fmt) in zip(axes, EVAL_PANELS, strict=True):
            stds = [s[m + "_std"] for s in summ] if many else None
            bar_chart(ax, labels, [s[m + "_mean"] for s in summ], stds,
                      fraction=fraction, ylabel=ylabel, title=title, fmt=fmt)  # fmt: skip
        what = (
            f"{'/'.join(map(str, seeds))} seeds; error bars: std over seeds" if many else "1 seed"
        )
        fig.suptitle(f"{algo.upper()} {env_id}: evaluation ({what})")
        fig.tight_layout()
        path = out / f"eval_bars_{name}.png"
        _save_figure(fig, path)
        plt.close(fig)
        files.append(path)
    return files
