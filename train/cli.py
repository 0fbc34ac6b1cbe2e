"""safe-joint-env (or python -m safe_joint_env.train): train, evaluate and compare SB3 agents with and without the joint-limit shield; reproduce the paper's figures."""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shlex
import sys
import warnings
from collections.abc import Sequence
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from safe_joint_env.train.config import (
    ALGOS,
    DEFAULT_INTERVENTION_PENALTY,
    DEFAULT_SHIELD_PROJECTION,
    DISTURBANCES,
    DYNAMICS,
    ENV_RESERVED,
    MAX_SEED,
    PRESETS,
    SHIELD_HELP,
    SHIELD_PROJECTIONS,
    SHIELDS,
    ConfigError,
    RunConfig,
    check_box_critic,
    check_env_id,
    check_output_path,
    check_seed_use,
    default_policy,
    parse_overrides,
    shield_settings,
)


def _command(argv: Sequence[str] | None) -> str:
    args = list(sys.argv[1:] if argv is None else argv)
    return shlex.join([sys.executable, "-m", "safe_joint_env.train", *args])


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` for options with a real default, keeps epilog line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        # identity, not ==: a default of 0 (--seed) is a real default, False is not
        if d is None or d is False or d is argparse.SUPPRESS or d == [] or "default" in text:
            return text
        return super()._get_help_string(action) or text

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "".join(indent + line for line in text.splitlines(keepends=True))


class _StoreOnce(argparse.Action):
    """``store``, but an option given twice is an error (not silently the last one)."""

    def __call__(self, parser, namespace, values, option_string=None):  # type: ignore[no-untyped-def]
        seen = getattr(namespace, "_given", set())
        if self.dest in seen:
            raise argparse.ArgumentError(self, "given more than once")
        namespace._given = seen | {self.dest}
        setattr(namespace, self.dest, values)


class _Parser(argparse.ArgumentParser):
    """Usage errors as one ``error:`` line (exit 2), as every configuration error.

    Options taking one value may be given once; list options (``--hyperparams``, ``--seeds``,
    ...) given again add to the list.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.register("action", None, _StoreOnce)
        self.register("action", "store", _StoreOnce)

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        if kwargs.get("nargs") in ("*", "+") and kwargs.get("action") is None:
            kwargs["action"] = "extend"
        return super().add_argument(*args, **kwargs)

    def error(self, message: str) -> Any:
        self.exit(2, f"error: {' '.join(message.split())} (see {self.prog} --help)\n")

    def parse_args(self, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        ns = super().parse_args(*args, **kwargs)
        ns.__dict__.pop("_given", None)
        return ns


def _shield_help() -> str:
    return "; ".join(f"{k}: {v}" for k, v in SHIELD_HELP.items())


def _setting_args(p: argparse.ArgumentParser, defaults: bool = True) -> None:
    d = (lambda v: v) if defaults else (lambda v: None)
    run = "" if defaults else " (default: the run's, from its config.yaml)"
    p.add_argument("--shield", choices=SHIELDS, default=d("robust"), help=_shield_help() + run)
    p.add_argument("--disturbance", choices=DISTURBANCES, default=d("uniform"),
                   help="added acceleration disturbance, bounded by alpha * max_disturbance" + run)  # fmt: skip
    p.add_argument("--alpha", type=float, default=d(1.0),
                   help="disturbance bound as a fraction of max_disturbance" + run)  # fmt: skip
    p.add_argument("--dynamics", choices=DYNAMICS, default=d("kinematic"),
                   help="SafeJoint envs: ideal acceleration or simulated torque control" + run)  # fmt: skip


def _env_args(p: argparse.ArgumentParser, run: str = "") -> None:
    p.add_argument("--env-kwargs", nargs="*", default=None, metavar="KEY=VALUE",
                   help="keyword arguments of gym.make (values parsed as YAML)"
                   + (" (update the run's, key by key)" if run else ""))  # fmt: skip
    p.add_argument("--gym-packages", nargs="*", default=None, metavar="MODULE",
                   help="modules to import first: they register their env ids (as RL Zoo's)" + run)  # fmt: skip
    p.add_argument("--adapters-file", default=None,
                   help="YAML keyed by env id: AccelerationControl settings for torque-driven envs "
                   "(dq_max, ddq_max, w_max: calibrate or numbers; default: the package's "
                   "configs/adapters.yml)")  # fmt: skip


TRUST = (
    "Model files are code: an SB3 model.zip carries pickled Python objects. evaluate never\n"
    "unpickles them (each is replaced by a trusted value, and a file with an unknown pickled\n"
    "entry is refused), but this is not a sandbox: load only model files you trust."
)


def _presets_text() -> str:
    lines = ["presets:"]
    for name, p in PRESETS.items():
        steps = p["timesteps"] if p["timesteps"] is not None else "the YAML's n_timesteps"
        lines.append(
            f"  {name}: algos {' '.join(p['algos'])}; envs {' '.join(p['envs'])}; shields "
            f"{' '.join(p['shields'])}; seeds {' '.join(map(str, p['seeds']))}"
            + "".join(
                f" ({k}: {' '.join(map(str, v))})" for k, v in p.get("shield_seeds", {}).items()
            )
            + f"; timesteps {steps}; eval episodes {p['eval_episodes']}"
        )
    return (
        "\n".join(lines)
        + "\n--algos, --envs, --shields, --seeds, --timesteps and --eval-episodes override it."
    )


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    ap = _Parser(prog="safe-joint-env", description=__doc__, formatter_class=_Formatter)
    sub = ap.add_subparsers(
        dest="command", required=True, metavar="{train,evaluate,compare,reproduce}"
    )

    t = sub.add_parser("train", help="train one agent", description="Train one SB3 agent and write its run folder.",
                       formatter_class=_Formatter)  # fmt: skip
    t.add_argument("--algo", choices=ALGOS, default="ppo", help="SB3 algorithm")
    t.add_argument("--env", default="SafeJoint/PlanarReach-v0", help="a registered Gymnasium id")
    _env_args(t)
    _setting_args(t)
    t.add_argument("--seed", type=int, default=0, help="seed of the run")
    t.add_argument("-n", "--n-timesteps", "--timesteps", dest="timesteps", type=int, default=None,
                   help="env steps (default: the YAML's n_timesteps)")  # fmt: skip
    t.add_argument("--device", default="cpu", help="torch device: auto, cpu, cuda or cuda:N")
    t.add_argument("--eval-freq", type=int, default=-1,
                   help="also evaluate every N env steps during training, --eval-episodes "
                   "episodes each (SB3's EvalCallback: evaluations.npz, best_model.zip; -1: off)")  # fmt: skip
    t.add_argument("--save-freq", type=int, default=-1,
                   help="save a checkpoint every N env steps into <run>/checkpoints (-1: off)")  # fmt: skip
    t.add_argument("-tb", "--tensorboard-log", default=None, metavar="DIR",
                   help="also write TensorBoard logs to DIR/<run name> (the run folder always gets them)")  # fmt: skip
    t.add_argument(
        "--n-envs", type=int, default=None, help="parallel envs (default: the YAML's n_envs)"
    )
    t.add_argument(
        "--eval-episodes", type=int, default=50, help="evaluation episodes after training"
    )
    t.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override hyperparameters (values parsed as YAML)")  # fmt: skip
    t.add_argument("--hyperparams-file", default=None,
                   help="YAML keyed by env id (default: the package's configs/<algo>.yml)")  # fmt: skip
    t.add_argument("--train-on-applied", action="store_true",
                   help="SAC only: store the shield's applied action in the replay buffer")  # fmt: skip
    t.add_argument("--out", default=None, help="run folder (default: runs/<run name>)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")

    e = sub.add_parser("evaluate", help="evaluate a saved model under any shield/disturbance",
                       description="Evaluate a saved model.zip under any shield and disturbance.\n\n" + TRUST,
                       formatter_class=_Formatter)  # fmt: skip
    e.add_argument(
        "--model", required=True, help="model.zip of a run folder (a trusted file: see above)"
    )
    e.add_argument("--algo", choices=ALGOS, default=None,
                   help="the model's algorithm (default: the run's config.yaml; needed for a "
                   "model saved by your own SB3 script)")  # fmt: skip
    e.add_argument("--env", default=None, help="Gymnasium id (default: the run's env)")
    _env_args(e, " (default: the run's)")
    _setting_args(e, defaults=False)
    e.add_argument("--projection", choices=SHIELD_PROJECTIONS, default=None,
                   help="the shields' projection (default: the run's shield_projection)")  # fmt: skip
    e.add_argument("--episodes", type=int, default=50, help="evaluation episodes")
    e.add_argument(
        "--seed", type=int, default=None,
        help="seed of the first episode, then +1 each (default: the run's own evaluation "
        "episodes, 10000 + 1000 * its seed)",
    )  # fmt: skip
    e.add_argument(
        "--stochastic", action="store_true", help="sample actions (default: deterministic)"
    )
    e.add_argument("--out", default=None, help="write the metrics as JSON to this file")
    e.add_argument("--video", default=None, metavar="FILE",
                   help="also record one episode (the first seed) to FILE (.mp4 or .gif) with a panel "
                   "of each joint's position against its limits (needs the video extra)")  # fmt: skip

    c = sub.add_parser("compare", help="a sweep of runs, then the results table and plots",
                       description="Run a matrix of training runs (resumable), then write tables and figures.",
                       epilog=_presets_text(), formatter_class=_Formatter)  # fmt: skip
    c.add_argument(
        "--preset", choices=tuple(PRESETS), default="quick", help="run matrix (see below)"
    )
    c.add_argument("--algos", nargs="+", choices=ALGOS, help="default: the preset's")
    c.add_argument("--envs", nargs="+", help="Gymnasium ids (default: the preset's)")
    _env_args(c)
    c.add_argument("--shields", nargs="+", choices=SHIELDS, help="default: the preset's")
    c.add_argument("--seeds", nargs="+", type=int, help="default: the preset's")
    c.add_argument(
        "--disturbance", choices=DISTURBANCES, default="uniform", help="added disturbance"
    )
    c.add_argument("--alpha", type=float, default=1.0, help="disturbance bound / max_disturbance")
    c.add_argument(
        "--dynamics", choices=DYNAMICS, default="kinematic", help="SafeJoint envs' dynamics"
    )
    c.add_argument(
        "--timesteps", type=int, default=None, help="env steps per run (default: the preset's)"
    )
    c.add_argument("--eval-episodes", type=int, default=None, help="default: the preset's")
    c.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override hyperparameters of every run (values parsed as YAML)")  # fmt: skip
    c.add_argument("--hyperparams-file", default=None,
                   help="YAML keyed by env id (default: the package's configs/<algo>.yml)")  # fmt: skip
    c.add_argument(
        "--train-on-applied", action="store_true", help="SAC runs store the applied action"
    )
    c.add_argument(
        "--workers", type=int, default=None, help="local processes (default: one per core)"
    )
    c.add_argument(
        "--backend", choices=("local", "ray"), default="local", help="where runs execute"
    )
    c.add_argument("--ray-address", default=None, help="address of an existing Ray cluster")
    c.add_argument("--out", default="runs/compare", help="sweep folder (runs/, tables, figures)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")

    r = sub.add_parser("reproduce", help="the paper's figures and tables (safe_joint_env.reproduce)",
                       description="Regenerate the paper's figures and tables (python -m safe_joint_env.reproduce).",
                       formatter_class=_Formatter)  # fmt: skip
    r.add_argument("--out", default="results/paper", help="folder for the figures and tables")
    r.add_argument(
        "--steps", type=int, default=10_000, help="single-joint steps for the violations table"
    )
    return ap


def cmd_train(args: argparse.Namespace, command: str) -> int:
    """``train``: one run."""
    cfg = RunConfig(
        algo=args.algo, env_id=args.env, shield=args.shield, disturbance=args.disturbance,
        alpha=args.alpha, dynamics=args.dynamics, seed=args.seed, timesteps=args.timesteps,
        n_envs=args.n_envs, hyperparams=parse_overrides(args.hyperparams),
        eval_episodes=args.eval_episodes, train_on_applied=args.train_on_applied, device=args.device,
        env_kwargs=_env_kwargs(args.env_kwargs), gym_packages=tuple(args.gym_packages or ()),
        adapters_file=args.adapters_file,
    )  # fmt: skip
    check_env_id(args.env, cfg.gym_packages)
    check_seed_use(cfg, args.hyperparams_file)
    cfg.resolved(args.hyperparams_file)  # fail early on a bad file or hyperparameter
    out = check_output_path(args.out or os.path.join("runs", cfg.name))
    from safe_joint_env.train.run import train_run

    for flag, value in (("--eval-freq", args.eval_freq), ("--save-freq", args.save_freq)):
        if value == 0 or value < -1:
            raise ConfigError(f"Expected {flag} > 0 (or -1: off), got {value}")
    if args.eval_freq > 0 and args.eval_episodes < 1:
        raise ConfigError("--eval-freq needs --eval-episodes >= 1")
    m = train_run(cfg, out, hyperparams_file=args.hyperparams_file, command=command,
                  progress_bar=not args.no_progress, eval_freq=args.eval_freq,
                  save_freq=args.save_freq, tensorboard_log=args.tensorboard_log)  # fmt: skip
    from safe_joint_env.train.run import EVALUATIONS, strict_json

    evals = {k: m[k] for k in EVALUATIONS if k in m}
    print(strict_json({"run": str(out), "train": m["train"], **evals}))
    return 0


def _env_kwargs(items: Sequence[str] | None) -> dict[str, Any]:
    return parse_overrides(items or [], option="--env-kwargs", reserved=ENV_RESERVED)


def run_folder(model_path: pathlib.Path) -> pathlib.Path:
    """The run folder of a model: its own folder, or the run's for a checkpoint.

    A model in a run's ``checkpoints/`` folder (with no ``config.yaml`` of its own)
    belongs to the folder above: its ``config.yaml`` and ``adapter.json`` are there.
    """
    folder = model_path.parent
    if folder.name == "checkpoints" and not (folder / "config.yaml").is_file():
        return folder.parent
    return folder


def read_run_config(model_path: pathlib.Path) -> dict[str, Any]:
    """The ``config.yaml`` of a model's `run_folder` (``{}`` when there is none).

    Raises:
        ConfigError: the file is unreadable, not YAML, or not a mapping.
    """
    from safe_joint_env.train.config import read_yaml

    cfg_path = run_folder(model_path) / "config.yaml"
    if not cfg_path.is_file():
        return {}
    try:
        data = read_yaml(cfg_path)
    except OSError as exc:
        raise ConfigError(f"Cannot read {cfg_path}: {' '.join(str(exc).split())}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"Expected {cfg_path} to hold a mapping, got {type(data).__name__}")
    kinds = {
        "env_kwargs": (dict, "a mapping"),
        "algo_kwargs": (dict, "a mapping"),
        "gym_packages": (list, "a list of module names"),
        "policy": (str, "a policy name"),
        "train_on_applied": (bool, "true or false"),
        "shield_box_critic": (bool, "true or false"),
    }
    for key, (kind, what) in kinds.items():
        if data.get(key) is not None and not isinstance(data[key], kind):
            raise ConfigError(f"Expected {key} in {cfg_path} to be {what}, got {data[key]!r}")
    pk = (data.get("algo_kwargs") or {}).get("policy_kwargs")
    if pk is not None and not isinstance(pk, dict):
        raise ConfigError(
            f"Expected algo_kwargs.policy_kwargs in {cfg_path} to be a mapping, got {pk!r}"
        )
    return data


def cmd_evaluate(args: argparse.Namespace, command: str) -> int:
    """``evaluate``: a saved model under any setting (defaults from its run folder)."""
    from safe_joint_env.train.run import evaluate_model, make_env_fn, strict_json, write_json_atomic

    model_path = pathlib.Path(args.model)
    if not model_path.is_file():
        raise ConfigError(f"No model at {model_path}")
    run_cfg = read_run_config(model_path)
    cfg_file = run_folder(model_path) / "config.yaml"  # for messages
    algo = args.algo or run_cfg.get("algo")
    if algo is None:
        raise ConfigError(
            f"{cfg_file} is missing or names no algo: give --algo "
            f"({'|'.join(ALGOS)}) for the model {model_path}"
        )
    if run_cfg.get("algo") is not None and args.algo is not None and args.algo != run_cfg["algo"]:
        raise ConfigError(f"--algo {args.algo} contradicts {cfg_file} (algo: {run_cfg['algo']})")
    env_id = args.env or run_cfg.get("env_id")
    if not isinstance(env_id, str):
        raise ConfigError(f"{cfg_file} names no env_id: give --env")
    same_env = env_id == run_cfg.get("env_id")
    named = list(run_cfg.get("gym_packages") or [])
    if args.gym_packages is not None:
        packages = tuple(args.gym_packages)
    elif named:  # a file names them: imported only when the user names them too
        raise ConfigError(
            f"{cfg_file} names gym_packages {named}; evaluate imports "
            f"modules only when you name them: add --gym-packages {' '.join(named)} "
            "(it imports them: trust the run folder first)"
        )
    else:
        packages = ()
    # the same env: the run's env kwargs, updated key by key by --env-kwargs (as train does)
    run_kwargs = dict(run_cfg.get("env_kwargs") or {}) if same_env else {}
    env_kwargs = {**run_kwargs, **_env_kwargs(args.env_kwargs or [])}
    check_env_id(env_id, packages)
    setting = {k: getattr(args, k) if getattr(args, k) is not None else run_cfg.get(k, d)
               for k, d in (("shield", "robust"), ("disturbance", "uniform"), ("alpha", 1.0),
                            ("dynamics", "kinematic"))}  # fmt: skip
    applied = bool(run_cfg.get("train_on_applied", False))
    RunConfig(algo=algo, env_id=env_id, train_on_applied=applied, env_kwargs=env_kwargs,
              gym_packages=packages, **setting)  # validates  # fmt: skip
    if args.episodes < 1:
        raise ConfigError(f"Expected --episodes >= 1, got {args.episodes}")
    if args.seed is None:
        from safe_joint_env.train.seeds import eval_seed

        run_seed = run_cfg.get("seed", 0)
        args.seed = eval_seed(run_seed if isinstance(run_seed, int) else 0)
    if not 0 <= args.seed <= MAX_SEED:
        raise ConfigError(f"Expected --seed in [0, 2**32 - 1], got {args.seed}")
    out = check_output_path(args.out, folder=False) if args.out is not None else None
    if args.video is not None:
        from safe_joint_env.train.video import check_video_path

        check_video_path(args.video)
    from safe_joint_env.train.model_io import load_model

    algo_kwargs = run_cfg.get("algo_kwargs") or {}
    adapter = _evaluation_adapter(model_path, env_id, same_env and args.adapters_file is None,
                                  args.adapters_file, env_kwargs, packages)  # fmt: skip
    # --projection, else the run's (the YAML's shield_projection; clip before it existed),
    # and the run's penalty term (it changes the reward only; the return is the task's)
    try:
        settings = shield_settings(
            args.projection or run_cfg.get("shield_projection", DEFAULT_SHIELD_PROJECTION),
            run_cfg.get("shield_intervention_penalty", DEFAULT_INTERVENTION_PENALTY),
        )
    except ConfigError as exc:
        raise ConfigError(f"{cfg_file}: {exc}") from exc
    from safe_joint_env.train.run import EnvSetting

    box_critic = bool(run_cfg.get("shield_box_critic") or False)  # null: false
    try:
        box_critic = check_box_critic(box_critic, algo, settings.projection, applied)
    except ConfigError as exc:
        where = f"--projection {args.projection}" if args.projection else "the run's config.yaml"
        raise ConfigError(f"{where}: {exc}") from exc
    env_setting = EnvSetting(env_id, env_kwargs=env_kwargs, gym_packages=packages,
                             adapter=adapter, settings=settings, observe_box=box_critic,
                             **setting)  # fmt: skip
    try:
        env = make_env_fn(env_setting)()
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"Cannot make {env_id!r} with this setting: {exc}") from exc
    try:
        policy = run_cfg.get("policy") or default_policy(env.observation_space)
        model = load_model(
            model_path, algo, env, env_id=env_id, policy=str(policy),
            train_on_applied=applied, box_critic=box_critic,
            policy_kwargs=algo_kwargs.get("policy_kwargs"),
        )  # fmt: skip
    finally:
        env.close()
    metrics = evaluate_model(model, env_setting, episodes=args.episodes, seed=args.seed,
                             deterministic=not args.stochastic)  # fmt: skip
    result = {
        "model": str(model_path),
        "env_id": env_id,
        **setting,
        "env_kwargs": env_kwargs,
        "shield_projection": settings.projection,
        "shield_intervention_penalty": settings.intervention_penalty,
        "shield_box_critic": box_critic,
        "seed": args.seed,
        "command": command,
        "eval": metrics,
    }
    if args.video is not None:
        from safe_joint_env.train.video import record_video

        video = record_video(args.video, model, env_setting, seed=args.seed,
                             deterministic=not args.stochastic)  # fmt: skip
        result["video"] = {k: video[k] for k in ("path", "frames", "steps", "violation_steps")}
    if out is not None:
        write_json_atomic(out, result)
    print(strict_json(result))
    return 0


def _evaluation_adapter(
    model_path: pathlib.Path,
    env_id: str,
    use_run: bool,
    adapters_file: str | None,
    env_kwargs: dict[str, Any],
    packages: tuple[str, ...],
) -> dict[str, Any] | None:
    """The run's ``adapter.json`` (the budget it trained with) on its own env, else resolved anew."""
    from safe_joint_env.train.config import load_adapter
    from safe_joint_env.train.run import ADAPTER_FILE, resolve_adapter

    path = run_folder(model_path) / ADAPTER_FILE
    if use_run and path.is_file():
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"Cannot read {path}: {exc}") from exc
        if not isinstance(data, dict) or "w_max" not in data:
            raise ConfigError(f"{path} holds no adapter settings (no w_max)")
        return data
    spec = load_adapter(env_id, adapters_file)
    return resolve_adapter(env_id, spec, env_kwargs=env_kwargs, gym_packages=packages)


def cmd_compare(args: argparse.Namespace, command: str) -> int:
    """``compare``: run the matrix, then write tables and figures."""
    preset = PRESETS[args.preset]
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"Expected --workers >= 1, got {args.workers}")
    envs = args.envs or preset["envs"]
    packages = tuple(args.gym_packages or ())
    for env_id in envs:
        check_env_id(env_id, packages)
    from safe_joint_env.train.compare import Sweep, plot, run_sweep, write_headline, write_tables
    from safe_joint_env.train.run import preflight

    sweep = Sweep(
        algos=args.algos or preset["algos"], envs=envs, shields=args.shields or preset["shields"],
        seeds=args.seeds if args.seeds is not None else preset["seeds"],
        shield_seeds={} if args.seeds is not None else preset.get("shield_seeds", {}),
        disturbance=args.disturbance,
        alpha=args.alpha, dynamics=args.dynamics,
        timesteps=args.timesteps if args.timesteps is not None else preset["timesteps"],
        eval_episodes=args.eval_episodes if args.eval_episodes is not None else preset["eval_episodes"],
        hyperparams=parse_overrides(args.hyperparams), train_on_applied=args.train_on_applied,
        env_kwargs=_env_kwargs(args.env_kwargs), gym_packages=packages, adapters_file=args.adapters_file,
    )  # fmt: skip
    configs = sweep.configs()
    for cfg in configs:
        check_seed_use(cfg, args.hyperparams_file)
        cfg.resolved(args.hyperparams_file)  # fail early on a bad file or option
    checked = set()
    for cfg in configs:  # what SB3 rejects at construction, once per algo and env
        if (cfg.algo, cfg.env_id, cfg.train_on_applied) not in checked:
            checked.add((cfg.algo, cfg.env_id, cfg.train_on_applied))
            preflight(cfg, args.hyperparams_file)
    out = check_output_path(args.out)
    from safe_joint_env.train._files import write_text_atomic

    write_text_atomic(out / "command.txt", command + "\n")
    results = run_sweep(sweep, out, workers=args.workers, backend=args.backend, ray_address=args.ray_address,
                        hyperparams_file=args.hyperparams_file, command=command,
                        progress=not args.no_progress)  # fmt: skip
    tables = (*write_tables(out, configs), write_headline(out, configs))  # this sweep's runs
    figures = plot(out, configs)
    failed = [r for r in results if r["status"] == "failed"]
    print(tables[2].read_text())
    print(f"runs: {len(results)} ({sum(r['status'] == 'skipped' for r in results)} already finished, "
          f"{len(failed)} failed); tables: {', '.join(str(p) for p in tables)}; "
          f"figures: {', '.join(str(p) for p in figures)}")  # fmt: skip
    for r in failed:
        print(f"FAILED {r['run']}: {r['error']}", file=sys.stderr)
    return 1 if failed else 0


def cmd_reproduce(args: argparse.Namespace, command: str) -> int:
    """``reproduce``: `safe_joint_env.reproduce.main` with ``--out`` and ``--steps``."""
    from safe_joint_env import reproduce

    if args.steps < 1:
        raise ConfigError(f"Expected --steps >= 1, got {args.steps}")
    out = check_output_path(args.out)
    return reproduce.main(["--out", str(out), "--steps", str(args.steps)])


COMMANDS = {
    "train": cmd_train,
    "evaluate": cmd_evaluate,
    "compare": cmd_compare,
    "reproduce": cmd_reproduce,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``safe-joint-env`` and ``python -m safe_joint_env.train``.

    Configuration errors exit with status 2 and one ``error:`` line.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    command = _command(argv)
    with warnings.catch_warnings():
        # Warnings on one line each, and each text once (collect() runs for the tables and
        # again for the figures: a skipped record is reported once).
        warnings.showwarning = _OneLineWarnings()  # catch_warnings restores it
        try:
            return COMMANDS[args.command](args, command)
        except ConfigError as exc:
            parser.exit(2, f"error: {' '.join(str(exc).split())}\n")
    return 0


class _OneLineWarnings:
    """``warnings.showwarning``: ``warning: <text>`` on stderr, each text once."""

    def __init__(self) -> None:
        self.seen: set[str] = set()

    def __call__(self, message: Warning | str, *_: Any, **__: Any) -> None:
        text = " ".join(str(message).split())
        if text not in self.seen:
            self.seen.add(text)
            print(f"warning: {text}", file=sys.stderr)
