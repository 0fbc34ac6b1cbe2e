"""Run configuration: YAML hyperparameters keyed by env id, CLI overrides, validation."""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import pathlib
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import yaml
from safe_joint_env.train.seeds import (
    MAX_ENVS,
    MAX_EVAL_EPISODES,
    MAX_RUN_SEED,
    TEST_SEEDS,
    TUNING_SEEDS,
)

from safe_joint_env.wrappers.settings import PROJECTIONS, ShieldConfig, check_penalty

__all__ = [
    "ALGOS",
    "CONFIG_DIR",
    "DEFAULT_INTERVENTION_PENALTY",
    "DEFAULT_SHIELD_PROJECTION",
    "DISTURBANCES",
    "DYNAMICS",
    "PRESETS",
    "SHIELDS",
    "SHIELD_HELP",
    "SHIELD_PROJECTIONS",
    "SHIELD_REGISTRY",
    "ConfigError",
    "ResolvedRun",
    "RunConfig",
    "check_algo_kwargs",
    "check_box_critic",
    "check_env_id",
    "check_intervention_penalty",
    "check_output_path",
    "check_seed_use",
    "default_policy",
    "import_gym_packages",
    "load_adapter",
    "load_hyperparams",
    "load_yaml_text",
    "parse_overrides",
    "read_yaml",
    "shield_settings",
]

CONFIG_DIR = pathlib.Path(__file__).resolve().parent / "configs"
ALGOS = ("ppo", "sac", "td3")
#: RL Zoo's exploration-noise keys of the off-policy algos (TD3, SAC): ``noise_type``
#: ``normal`` or ``ornstein-uhlenbeck`` with ``noise_std`` (turned into ``action_noise``).
NOISE_KEYS = ("noise_type", "noise_std")
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")


def algo_class(algo: str) -> Any:
    """The SB3 class of ``algo`` (``ppo``, ``sac``, ``td3``)."""
    import stable_baselines3 as sb3

    if algo not in ALGOS:
        raise ConfigError(f"Expected algo to be one of {ALGOS}, got {algo!r}")
    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


@dataclasses.dataclass(frozen=True)
class ShieldSetting:
    """A ``--shield`` choice: its ``--help`` text and how its env gets its shield.

    ``build(settings, w_model, w)`` returns the `ShieldConfig` of the run's
    `JointLimitShield` from the run's ``settings`` (`ResolvedRun.shield_settings`), the
    adapter's model-error budget ``w_model`` and the injected disturbance's bound ``w``
    (rad/s^2, (n,)); None: no shield (the baselines of `safe_joint_env.train.baselines`
    change the env or the reward instead).
    """

    help: str
    build: Callable[[ShieldConfig, Any, Any], ShieldConfig | None]


def _no_shield(settings: ShieldConfig, w_model: Any, w: Any) -> None:
    return None


#: The shield settings a run can use: THE one place to add a name (``SHIELDS``, the CLI
#: choices, the help text and the env factory ``run.make_env_fn`` all come from it;
#: ``safe_joint_env.plotting.SHIELD_COLORS`` gives each its colour).
SHIELD_REGISTRY: dict[str, ShieldSetting] = {
    "none": ShieldSetting("no shield", _no_shield),
    "naive": ShieldSetting(
        "clip to the naive bounds, Eq. (2)", lambda s, w_model, w: s.replace(method="naive")
    ),
    "nominal": ShieldSetting(
        "viability shield with w_max = 0", lambda s, w_model, w: s.replace(w_max=0.0)
    ),
    "robust": ShieldSetting(
        "viability shield with w_max = the disturbance bound",
        lambda s, w_model, w: s.replace(w_max=w_model + w),
    ),
    "endstops": ShieldSetting(
        "no shield; the env's hard joint stops and drive speed saturation (hits count)",
        _no_shield,
    ),
    "penalty": ShieldSetting(
        "no shield; the violation cost subtracted from the reward with a fixed weight",
        _no_shield,
    ),
    "lagrangian": ShieldSetting(
        "no shield; the penalty weight adapted by dual ascent (PPO-Lagrangian)", _no_shield
    ),
}
SHIELD_HELP: dict[str, str] = {k: v.help for k, v in SHIELD_REGISTRY.items()}
#: The settings that train without a shield (the baselines the robust shield is held to).
UNSHIELDED: tuple[str, ...] = tuple(k for k, v in SHIELD_REGISTRY.items() if v.build is _no_shield)
SHIELDS: tuple[str, ...] = tuple(SHIELD_HELP)
DISTURBANCES = ("none", "uniform", "constant", "adversarial")
DYNAMICS = ("kinematic", "torque")
_NOT_HYPERPARAMS = (
    "n_envs", "n_timesteps", "policy", "env_kwargs", "shield_projection",
    "shield_intervention_penalty", "shield_box_critic",
)  # fmt: skip
#: ``shield_projection`` values: ``JointLimitShield(projection=...)`` of the naive, nominal
#: and robust shields.
SHIELD_PROJECTIONS = PROJECTIONS
#: ``shield_projection`` when a file or a recorded run gives none.
DEFAULT_SHIELD_PROJECTION = "clip"
#: ``shield_intervention_penalty`` (``JointLimitShield(intervention_penalty=...)`` of the
#: naive, nominal and robust shields) when a file or a recorded run gives none.
DEFAULT_INTERVENTION_PENALTY = 0.0
#: ``replay_buffer_class`` names a YAML file may give (SB3's classes).
REPLAY_BUFFERS = ("ReplayBuffer", "DictReplayBuffer", "HerReplayBuffer")
#: ``compare --preset``: the run matrices (``timesteps`` None: each env's YAML value).
PRESETS: dict[str, dict[str, Any]] = {
    # The README's main job: PPO on PlanarReach, every shield, one seed, 300k steps (the
    # YAML has 400k: the demo stays within about 5 minutes on 2 cores).
    "quick": {
        "algos": ["ppo"],
        "envs": ["SafeJoint/PlanarReach-v0"],
        "shields": list(SHIELDS),
        "seeds": [0],
        "timesteps": 300_000,
        "eval_episodes": 50,
    },
    # The headline study: PPO and SAC, PlanarReach and PandaReach, on the test seeds with
    # the packaged configs (YAML timesteps); the naive and nominal ablations on 3 of them.
    "full": {
        "algos": ["ppo", "sac"],
        "envs": ["SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0"],
        "shields": list(SHIELDS),
        "seeds": list(TEST_SEEDS),
        "shield_seeds": {"naive": list(TEST_SEEDS[:3]), "nominal": list(TEST_SEEDS[:3])},
        "timesteps": None,
        "eval_episodes": 50,
    },
    # The same matrix on the tuning seeds: where a config change is tried first.
    "tune": {
        "algos": ["ppo", "sac"],
        "envs": ["SafeJoint/PlanarReach-v0", "SafeJoint/PandaReach-v0"],
        "shields": list(SHIELDS),
        "seeds": list(TUNING_SEEDS),
        "timesteps": None,
        "eval_episodes": 50,
    },
}


class ConfigError(ValueError):
    """A configuration file or option is malformed."""


#: Limits of a YAML file this package reads: its size, and its node count with every
#: alias expanded (an alias bomb builds a small graph that expands exponentially).
YAML_MAX_BYTES = 4 * 2**20
YAML_MAX_NODES = 200_000


def read_bounded(path: pathlib.Path, limit: int, what: str) -> bytes:
    """The bytes of ``path``, or a `ConfigError` ``"<what>: N bytes, more than <limit>"``.

    The size is checked before reading and again on what was read (a file that grew).
    OSError (a missing file too) propagates.
    """
    size = path.stat().st_size
    if size <= limit:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
        size = len(data)
    if size > limit:
        raise ConfigError(f"{what}: {size} bytes, more than {limit}")
    return data


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """``yaml.safe_load`` of a file, refusing one too large or expanding past the limits.

    Raises:
        ConfigError: unreadable, not YAML, larger than ``YAML_MAX_BYTES``, or more than
            ``YAML_MAX_NODES`` nodes once its aliases are expanded.
        FileNotFoundError: no such file (callers decide what a missing file means).
    """
    path = pathlib.Path(path)
    try:
        text = read_bounded(path, YAML_MAX_BYTES, f"Refusing {path}").decode()
        return load_yaml_text(text, str(path))
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"Cannot read {path}: {' '.join(str(exc).split())}") from exc


def load_yaml_text(text: str, source: str = "the YAML text") -> Any:
    """``yaml.safe_load(text)`` with the size and alias-expansion limits of `read_yaml`."""
    if len(text) > YAML_MAX_BYTES:
        raise ConfigError(f"Refusing {source}: more than {YAML_MAX_BYTES} characters")
    try:
        loader = yaml.SafeLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            _check_expansion(node, source)
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        raise ConfigError(f"Cannot read {source}: {' '.join(str(exc).split())}") from exc
    except RecursionError as exc:
        raise ConfigError(f"Cannot read {source}: nested too deeply") from exc


def _check_expansion(root: yaml.Node, source: str) -> None:
    """Refuse a node graph whose expansion (aliases copied out) is too large, or a cycle.

    Each node weighs 1, a scalar also 1 per 100 characters (200k aliases of one long
    string would expand to gigabytes); a node that contains itself (``&a [*a]``) is an
    infinite document.
    """
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if not done and key in sizes:
            continue
        if isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        else:
            children = []
        if not done:
            if key in open_nodes:
                raise ConfigError(f"Refusing {source}: an alias refers to a node that holds it")
            open_nodes.add(key)
            stack.append((node, True))
            for c in children:
                if id(c) in open_nodes:
                    raise ConfigError(f"Refusing {source}: an alias refers to a node that holds it")
                if id(c) not in sizes:
                    stack.append((c, False))
            continue
        own = 1 + (len(node.value) // 100 if isinstance(node, yaml.ScalarNode) else 0)
        total = own + sum(sizes[id(c)] for c in children)
        if total > YAML_MAX_NODES:
            raise ConfigError(
                f"Refusing {source}: more than {YAML_MAX_NODES} nodes (100 characters of a "
                "scalar count as one) once its aliases are expanded (an alias bomb?)"
            )
        open_nodes.discard(key)
        sizes[key] = total


_SPACES: dict[str, Any] = {}


def observation_space(
    env_id: str, env_kwargs: Mapping[str, Any], gym_packages: Sequence[str] = ()
) -> Any:
    """The observation space of ``gym.make(env_id, **env_kwargs)`` (one env made per process and key).

    Raises:
        ConfigError: the env cannot be made with these kwargs (its error named).
    """
    import json

    import gymnasium as gym

    key = json.dumps([env_id, env_kwargs, list(gym_packages)], sort_keys=True, default=repr)
    if key not in _SPACES:
        check_env_id(env_id, gym_packages)
        try:
            env = gym.make(env_id, **env_kwargs)
        except (TypeError, ValueError, gym.error.Error) as exc:
            raise ConfigError(
                f"Cannot make {env_id!r} with this setting (env_kwargs {dict(env_kwargs)}): {exc}"
            ) from exc
        try:
            _SPACES[key] = env.observation_space
        finally:
            env.close()
    return _SPACES[key]


def fit_env_kwargs(
    env_id: str,
    file_kwargs: Mapping[str, Any],
    user_kwargs: Mapping[str, Any],
    gym_packages: Sequence[str] = (),
) -> dict[str, Any]:
    """The file's env kwargs updated by the user's; file defaults the env then refuses are dropped.

    A user's kwargs win: when the env cannot be made with both (e.g. the file's
    ``distance_scale`` with ``--env-kwargs observation=goal``, which has no distance to
    scale), each file default the user did not set is left out in turn; the first that
    makes the env build is dropped with a warning naming it. Without user kwargs the
    file's are returned as they are.
    """
    import warnings

    merged = {**file_kwargs, **user_kwargs}
    if not user_kwargs:
        return merged
    try:
        observation_space(env_id, merged, gym_packages)
        return merged
    except ConfigError as exc:
        first = exc
    for key in [k for k in file_kwargs if k not in user_kwargs]:
        trial = {k: v for k, v in merged.items() if k != key}
        try:
            observation_space(env_id, trial, gym_packages)
        except ConfigError:
            continue
        warnings.warn(
            f"dropped the hyperparameter file's env_kwargs {key}={file_kwargs[key]!r} for "
            f"{env_id}: it does not apply with your --env-kwargs ({first})",
            stacklevel=2,
        )
        return trial
    raise first


def check_device(device: Any) -> str:
    """``device`` if it is ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` and torch can use it."""
    if not (isinstance(device, str) and re.fullmatch(r"auto|cpu|cuda(:\d+)?", device)):
        raise ConfigError(f"Expected device to be auto, cpu, cuda or cuda:N, got {device!r}")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"device {device!r}: torch sees no CUDA device here (torch.cuda.is_available() "
                "is False); use --device cpu or auto"
            )
    return device


def default_policy(observation_space: Any) -> str:
    """SB3's policy name for an observation space: ``MultiInputPolicy`` for a Dict, else ``MlpPolicy``."""
    import gymnasium as gym

    return "MultiInputPolicy" if isinstance(observation_space, gym.spaces.Dict) else "MlpPolicy"


def check_box_critic(value: Any, algo: str, projection: str, train_on_applied: bool) -> bool:
    """``shield_box_critic`` as a bool, or a ConfigError naming what came.

    SAC only, with ``shield_projection: clip`` and without ``train_on_applied``
    (`safe_joint_env.train.box_critic`: the critic evaluated at the applied action).
    """
    if not isinstance(value, bool):
        raise ConfigError(f"Expected shield_box_critic to be true or false, got {value!r}")
    if value and algo != "sac":
        raise ConfigError(f"shield_box_critic is a SAC option, got algo {algo!r}")
    if value and projection != "clip":
        raise ConfigError(
            "shield_box_critic needs shield_projection 'clip' (the applied actions of "
            f"{projection!r} are not a box)"
        )
    if value and train_on_applied:
        raise ConfigError("shield_box_critic and train_on_applied exclude each other")
    return value


def check_intervention_penalty(value: Any) -> float:
    """``shield_intervention_penalty`` as a float, or a ConfigError naming what came.

    The weight ``k`` of the shields' reward term ``-k * shield_correction**2``
    (``JointLimitShield(intervention_penalty=k)``): a finite number ``>= 0``.
    """
    return check_penalty(value, "shield_intervention_penalty", ConfigError, (int, float))


def import_gym_packages(modules: Sequence[str]) -> None:
    """Import modules that register Gymnasium ids (RL Zoo's ``--gym-packages``).

    Raises:
        ConfigError: a module cannot be imported (its error named).
    """
    import importlib

    for name in modules:
        try:
            importlib.import_module(name)
        except (Exception, SystemExit) as exc:  # any import-time error (or exit) of the module
            raise ConfigError(f"Cannot import --gym-packages module {name!r}: {exc!r}") from exc


def check_env_id(env_id: str, gym_packages: Sequence[str] = ()) -> str:
    """Return ``env_id`` if registered (after importing ``gym_packages``), else raise with the nearest ids."""
    import gymnasium as gym

    from safe_joint_env import envs  # noqa: F401 - registers SafeJoint/*

    import_gym_packages(gym_packages)
    if env_id in gym.registry:
        return env_id
    near = difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.4)
    hint = f"; did you mean {' or '.join(repr(x) for x in near)}?" if near else ""
    extra = "" if gym_packages else " (a module that registers it goes in --gym-packages)"
    raise ConfigError(f"Unknown env id {env_id!r}{hint}{extra}")


#: Keys of an ``adapters.yml`` entry (AccelerationControl for a torque-driven env).
ADAPTER_KEYS = ("dq_max", "ddq_max", "w_max", "joints", "model_error", "control", "calibration")
_CALIBRATION_KEYS = ("steps", "seed", "margin")


def load_adapter(env_id: str, path: str | pathlib.Path | None = None) -> dict[str, Any] | None:
    """The [`AccelerationControl`][safe_joint_env.envs.acceleration_control.AccelerationControl] settings of ``env_id``, or None.

    ``path`` (default ``train/configs/adapters.yml``) is YAML keyed by env id; an entry has
    ``dq_max`` and ``ddq_max`` (rad/s, rad/s^2; scalar or one per joint), ``w_max`` (the
    model-error budget, rad/s^2: ``calibrate`` for
    [`calibrate_w_max`][safe_joint_env.envs.acceleration_control.calibrate_w_max], or numbers), optional ``joints``,
    ``model_error``, ``control`` and ``calibration`` (``steps``, ``seed``, ``margin``).

    Raises:
        ConfigError: unreadable file, unknown keys, missing limits, a bad ``w_max``.
    """
    default = path is None
    path = pathlib.Path(path) if path is not None else CONFIG_DIR / "adapters.yml"
    try:
        data = read_yaml(path) or {}
    except (OSError, ConfigError) as exc:
        if default and isinstance(exc, FileNotFoundError):
            return None
        raise ConfigError(
            f"Cannot read adapters from {path}: {' '.join(str(exc).split())}"
        ) from exc
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"Expected {path} to hold a mapping keyed by env id, got {type(data).__name__}"
        )
    entry = data.get(env_id)
    if entry is None:
        return None
    where = f"{path}[{env_id!r}]"
    if not isinstance(entry, Mapping):
        raise ConfigError(f"Expected {where} to be a mapping, got {entry!r}")
    entry = _floats(dict(entry))
    bad = sorted(set(entry) - set(ADAPTER_KEYS))
    if bad:
        raise ConfigError(f"{where} has unknown keys {bad}; expected some of {list(ADAPTER_KEYS)}")
    for key in ("dq_max", "ddq_max"):
        if key not in entry:
            raise ConfigError(f"{where} needs {key} (rad/s, rad/s^2; a number or one per joint)")
    w = entry.setdefault("w_max", "calibrate")
    if not (w == "calibrate" or _number(w) or (isinstance(w, list) and all(_number(x) for x in w))):
        raise ConfigError(
            f"Expected {where}.w_max to be 'calibrate', a number or a list, got {w!r}"
        )
    cal = dict(entry.get("calibration") or {})
    bad = sorted(set(cal) - set(_CALIBRATION_KEYS))
    if bad:
        raise ConfigError(
            f"{where}.calibration has unknown keys {bad}; expected {list(_CALIBRATION_KEYS)}"
        )
    entry["calibration"] = {"steps": 4000, "seed": 0, "margin": 1.5, **cal}
    entry.setdefault("joints", None)
    entry.setdefault("model_error", None)
    entry.setdefault("control", "substep")
    return {k: entry[k] for k in ADAPTER_KEYS}


def check_output_path(
    path: str | pathlib.Path, *, what: str = "--out", folder: bool = True
) -> pathlib.Path:
    """Make sure ``path`` (a folder, or a file when ``folder`` is False) can be written, now.

    Creates the folder (or the file's parent) and writes and removes a probe file in it,
    so a bad ``--out`` fails before any training or evaluation.

    Raises:
        ConfigError: the folder cannot be created or written, or a file path is a folder.
    """
    import os
    import tempfile

    path = pathlib.Path(path)
    if not folder and path.is_dir():
        raise ConfigError(f"{what} {path} is a folder; give a file name")
    if folder and path.exists() and not path.is_dir():
        raise ConfigError(f"{what} {path} exists and is not a folder")
    where = path if folder else path.parent
    try:
        where.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=where)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"Cannot write {what} {path}: {exc.strerror or exc}") from exc
    return path


def load_hyperparams(
    algo: str, env_id: str, path: str | pathlib.Path | None = None
) -> dict[str, Any]:
    """Hyperparameters for ``algo`` on ``env_id``: the file's ``default`` updated by its entry.

    Args:
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        env_id: A Gymnasium id.
        path: YAML file; ``train/configs/<algo>.yml`` by default.

    Raises:
        ConfigError: unreadable YAML, not a mapping, or no ``default``/env entry.
    """
    if algo not in ALGOS:
        raise ConfigError(f"Expected algo to be one of {ALGOS}, got {algo!r}")
    path = pathlib.Path(path) if path is not None else CONFIG_DIR / f"{algo}.yml"
    try:
        data = read_yaml(path)
    except (OSError, ConfigError) as exc:
        raise ConfigError(f"Cannot read hyperparameters from {path}: {exc}") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"Expected {path} to hold a mapping keyed by env id, got {type(data).__name__}"
        )
    if "default" not in data and env_id not in data:
        raise ConfigError(f"{path} has neither a 'default' entry nor one for {env_id!r}")
    out: dict[str, Any] = {}
    for key in ("default", env_id):
        entry = data.get(key) or {}
        if not isinstance(entry, Mapping):
            raise ConfigError(f"Expected {path}[{key!r}] to be a mapping, got {entry!r}")
        names = [k for k in entry if not isinstance(k, str)]
        if names:
            raise ConfigError(
                f"Expected hyperparameter names in {path}[{key!r}] to be strings, got {names!r}"
            )
        out.update(_floats(dict(entry)))
    _check_reserved(out, str(path))
    return out


_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)$")
#: ``gym.make`` keywords the run sets itself (``render_mode``: ``evaluate --video``; a
#: window would abort a headless run in GLFW's C code).
ENV_RESERVED = ("dynamics", "render_mode")
#: Options that the run sets itself; overriding them through hyperparameters is an error.
RESERVED = ("seed", "device", "verbose", "env", "tensorboard_log")


def _floats(obj: Any) -> Any:
    """YAML 1.1 reads ``3e-4`` as a string (it wants ``3.0e-4``): make such strings floats."""
    if isinstance(obj, str) and _FLOAT.match(obj):
        return float(obj)
    if isinstance(obj, dict):
        return {k: _floats(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_floats(v) for v in obj]
    return obj


def _check_reserved(hp: Mapping[str, Any], where: str, reserved: Sequence[str] = RESERVED) -> None:
    bad = sorted(set(hp) & set(reserved))
    if bad:
        raise ConfigError(
            f"{where} sets {bad}: use the command's own options (--seed, ...) instead"
        )


def parse_overrides(
    items: Sequence[str], option: str = "--hyperparams", reserved: Sequence[str] = RESERVED
) -> dict[str, Any]:
    """``["batch_size=64", "policy_kwargs={net_arch: [32]}"]`` -> dict; values via ``yaml.safe_load``.

    ``option`` names the command-line option in messages; keys in ``reserved`` are refused.
    """
    out: dict[str, Any] = {}
    what = "a hyperparameter override" if option == "--hyperparams" else f"an {option} entry"
    for item in items:
        if "=" not in item:
            raise ConfigError(f"Expected {what} key=value, got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key.isidentifier():
            raise ConfigError(f"Expected an identifier before '=' in {item!r}")
        if key in out:
            raise ConfigError(f"{option} gives {key!r} twice")
        try:
            out[key] = _floats(load_yaml_text(value, f"{option} {key}"))
        except ConfigError as exc:
            raise ConfigError(f"Cannot parse the value of {key!r}: {exc}") from exc
    _check_reserved(out, option, reserved)
    return out


#: Hyperparameters checked before any env is made: name -> (test, what it must be).
_VALUE_CHECKS: dict[str, tuple[Any, str]] = {
    **{
        k: (lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0, "an integer > 0")
        for k in ("batch_size", "n_steps", "n_epochs", "buffer_size", "target_update_interval")
    },
    "learning_starts": (
        lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
        "an integer >= 0",
    ),
    "gamma": (lambda v: _number(v) and 0.0 <= v <= 1.0, "a number in [0, 1]"),
    "gae_lambda": (lambda v: _number(v) and 0.0 <= v <= 1.0, "a number in [0, 1]"),
    "tau": (lambda v: _number(v) and 0.0 < v <= 1.0, "a number in (0, 1]"),
    "learning_rate": (
        lambda v: (_number(v) and v > 0.0) or _linear(v),
        "a number > 0 or 'lin_<number > 0>' (decaying linearly to 0)",
    ),
    "policy_kwargs": (lambda v: v is None or isinstance(v, Mapping), "a mapping"),
    "max_grad_norm": (lambda v: _number(v) and v > 0.0, "a number > 0"),
    "vf_coef": (lambda v: _number(v) and v >= 0.0, "a number >= 0"),
    "clip_range": (
        lambda v: (_number(v) and v > 0.0) or _linear(v),
        "a number > 0 or 'lin_<number > 0>' (decaying linearly to 0)",
    ),
    "replay_buffer_class": (lambda v: v in REPLAY_BUFFERS, f"one of {list(REPLAY_BUFFERS)}"),
    "replay_buffer_kwargs": (lambda v: v is None or isinstance(v, Mapping), "a mapping"),
}


def _non_finite(value: Any, where: str) -> str | None:
    """The path of the first NaN or infinite number inside ``value`` (None if there is none)."""
    if isinstance(value, float) and not math.isfinite(value):
        return where
    if isinstance(value, Mapping):
        for k, v in value.items():
            found = _non_finite(v, f"{where}.{k}")
            if found:
                return found
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found = _non_finite(v, f"{where}[{i}]")
            if found:
                return found
    return None


def _count(value: Any, name: str) -> int:
    """``value`` as a positive integer count (an integral float such as ``1.0e5`` too)."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        ok, value = True, int(value)
    if not ok or value <= 0:
        raise ConfigError(f"Expected integer n_timesteps and n_envs > 0, got {name} = {value!r}")
    return int(value)


#: Hyperparameters that take RL Zoo's ``lin_<x>`` schedule: ``x`` at the start of
#: training, decaying linearly to 0 at the end (SB3's ``progress_remaining * x``).
SCHEDULED = ("learning_rate", "clip_range")
_LINEAR = re.compile(r"lin_(.+)")


def _linear(v: Any) -> bool:
    return linear_start(v) is not None


def linear_start(v: Any) -> float | None:
    """The start value ``x`` of a ``"lin_<x>"`` schedule (finite, > 0), else None."""
    m = _LINEAR.fullmatch(v) if isinstance(v, str) else None
    if m is None:
        return None
    try:
        x = float(m.group(1))
    except ValueError:
        return None
    return x if math.isfinite(x) and x > 0.0 else None


def schedules(algo_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``algo_kwargs`` with each ``lin_<x>`` value of `SCHEDULED` made a schedule.

    The schedule is SB3's ``LinearSchedule(x, 0, 1)``: ``x`` at the start, 0 at the end
    (a picklable object, as SB3 saves it with the model). Other values are kept as they are.

    >>> schedules({"learning_rate": "lin_1e-3", "gamma": 0.98})["learning_rate"](0.25)
    0.00025
    """
    from stable_baselines3.common.utils import LinearSchedule

    out = dict(algo_kwargs)
    for key in SCHEDULED:
        x = linear_start(out.get(key))
        if x is not None:
            out[key] = LinearSchedule(x, 0.0, 1.0)
    return out


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _positive_int(v: Any) -> bool:
    return _int(v) and v > 0


#: Seeds SB3 and NumPy accept (``numpy.random.seed``: [0, 2**32 - 1]).
MAX_SEED = 2**32 - 1


def check_seed_use(config: RunConfig, hyperparams_file: str | os.PathLike[str] | None) -> None:
    """Refuse a test seed with changed settings: test seeds run the packaged configs only.

    A run with a seed in `TEST_SEEDS` may not override hyperparameters (``-params``,
    ``--hyperparams``), timesteps, ``n_envs`` or env kwargs: those choices are made on
    `TUNING_SEEDS` (or any other seed) and then tested (docs/training.md, "Seeds").

    Raises:
        ConfigError: a test seed with an override, naming the overrides.
    """
    if config.seed not in TEST_SEEDS:
        return
    changed = [
        name
        for name, on in (
            ("hyperparameters", bool(config.hyperparams)),
            ("a hyperparameters file", hyperparams_file is not None),
            ("timesteps", config.timesteps is not None),
            ("n_envs", config.n_envs is not None),
            ("env kwargs", bool(config.env_kwargs)),
        )
        if on
    ]
    if changed:
        raise ConfigError(
            f"seed {config.seed} is a test seed (TEST_SEEDS {list(TEST_SEEDS)}): it runs the "
            f"packaged configs unchanged, but this run changes {', '.join(changed)}; tune on "
            f"other seeds, e.g. TUNING_SEEDS {list(TUNING_SEEDS)} (docs/training.md, Seeds)"
        )


def check_algo_kwargs(algo: str, algo_kwargs: Mapping[str, Any]) -> None:
    """Raise `ConfigError` for a hyperparameter ``algo`` does not take or a bad value.

    Names are checked against the SB3 class's constructor (with the nearest names as a
    hint); common values (``batch_size``, ``n_steps``, ``gamma``, ...) against their
    ranges. Anything else SB3 rejects is caught when the model is built.
    """
    import inspect

    cls = algo_class(algo)
    params = set(inspect.signature(cls.__init__).parameters) - {
        "self", "policy", "env", "_init_setup_model", *RESERVED,
    }  # fmt: skip
    if "action_noise" in params:
        params |= set(NOISE_KEYS)
        kind = algo_kwargs.get("noise_type")
        if kind is not None and kind not in NOISE_TYPES:
            raise ConfigError(f"Expected noise_type to be one of {NOISE_TYPES}, got {kind!r}")
        std = algo_kwargs.get("noise_std", 0.1)
        if not (_number(std) and math.isfinite(std) and std >= 0):
            raise ConfigError(f"Expected noise_std to be a number >= 0, got {std!r}")
    for key, value in algo_kwargs.items():
        if key not in params:
            near = difflib.get_close_matches(key, sorted(params), n=2, cutoff=0.6)
            hint = f"; did you mean {' or '.join(repr(x) for x in near)}?" if near else ""
            raise ConfigError(
                f"Unknown hyperparameter {key!r} for {cls.__name__}{hint} "
                f"(it takes: {', '.join(sorted(params))})"
            )
        bad = _non_finite(value, key)
        if bad is not None:
            raise ConfigError(
                f"Expected finite numbers in the hyperparameters, got {bad} = nan/inf"
            )
        check = _VALUE_CHECKS.get(key)
        if check is not None and not check[0](value):
            raise ConfigError(f"Expected {key} to be {check[1]}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that defines one training run (resolved, serialisable)."""

    algo: str
    env_id: str
    shield: str = "robust"
    disturbance: str = "uniform"
    alpha: float = 1.0
    dynamics: str = "kinematic"
    seed: int = 0
    timesteps: int | None = None
    n_envs: int | None = None
    hyperparams: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    eval_episodes: int = 50
    device: str = "cpu"
    train_on_applied: bool = False
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    gym_packages: Sequence[str] = ()
    adapters_file: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "gym_packages", tuple(self.gym_packages))
        if not isinstance(self.env_kwargs, Mapping):
            raise ConfigError(f"Expected env_kwargs to be a mapping, got {self.env_kwargs!r}")
        _check_reserved(self.env_kwargs, "--env-kwargs", reserved=ENV_RESERVED)
        if self.train_on_applied and self.algo != "sac":
            raise ConfigError(
                "train_on_applied needs an off-policy algo (sac): PPO's log-probs are of its own actions"
            )
        if self.algo not in ALGOS:
            raise ConfigError(f"Expected algo to be one of {ALGOS}, got {self.algo!r}")
        if self.shield not in SHIELDS:
            raise ConfigError(f"Expected shield to be one of {SHIELDS}, got {self.shield!r}")
        if self.disturbance not in DISTURBANCES:
            raise ConfigError(
                f"Expected disturbance to be one of {DISTURBANCES}, got {self.disturbance!r}"
            )
        if self.dynamics not in DYNAMICS:
            raise ConfigError(f"Expected dynamics to be one of {DYNAMICS}, got {self.dynamics!r}")
        if not _number(self.alpha) or not (0.0 <= self.alpha <= 1.0):
            raise ConfigError(
                f"Expected alpha (fraction of max_disturbance) in [0, 1], got {self.alpha}"
            )
        if self.timesteps is not None and not _positive_int(self.timesteps):
            raise ConfigError(f"Expected timesteps > 0, got {self.timesteps}")
        if self.n_envs is not None and not (_positive_int(self.n_envs) and self.n_envs <= MAX_ENVS):
            raise ConfigError(f"Expected n_envs in [1, {MAX_ENVS}], got {self.n_envs}")
        if not (_int(self.eval_episodes) and 0 <= self.eval_episodes <= MAX_EVAL_EPISODES):
            raise ConfigError(
                f"Expected eval_episodes in [0, {MAX_EVAL_EPISODES}], got {self.eval_episodes}"
            )
        if not (_int(self.seed) and 0 <= self.seed <= MAX_RUN_SEED):
            raise ConfigError(
                f"Expected seed to be an integer in [0, {MAX_RUN_SEED}] (each run seed owns "
                f"{MAX_ENVS} training streams; docs/training.md, Seeds), got {self.seed!r}"
            )
        if not isinstance(self.env_id, str):
            raise ConfigError(f"Expected env_id to be a string, got {self.env_id!r}")
        check_device(self.device)
        bad = [p for p in self.gym_packages if not isinstance(p, str)]
        if bad:
            raise ConfigError(f"Expected gym_packages to be module names, got {bad!r}")

    @property
    def name(self) -> str:
        """Folder name of the run."""
        env = self.env_id.split("/")[-1]
        tag = "_applied" if self.train_on_applied else ""
        return f"{self.algo}{tag}_{env}_{self.shield}_{self.disturbance}_a{self.alpha:g}_{self.dynamics}_s{self.seed}"

    def resolved(self, hyperparams_file: str | pathlib.Path | None = None) -> ResolvedRun:
        """The full run description: file hyperparameters, overrides and run options."""
        hp = load_hyperparams(self.algo, self.env_id, hyperparams_file)
        hp.update(self.hyperparams)
        _check_reserved(hp, "the hyperparameters")
        n_timesteps = _count(
            self.timesteps if self.timesteps is not None else hp.get("n_timesteps", 100_000),
            "n_timesteps",
        )
        n_envs = _count(self.n_envs if self.n_envs is not None else hp.get("n_envs", 1), "n_envs")
        if n_envs > MAX_ENVS:
            raise ConfigError(f"Expected n_envs in [1, {MAX_ENVS}], got {n_envs}")
        policy = hp.get("policy")
        if policy is not None and not isinstance(policy, str):
            raise ConfigError(f"Expected policy to be a name such as 'MlpPolicy', got {policy!r}")
        file_env_kwargs = hp.get("env_kwargs") or {}
        if not isinstance(file_env_kwargs, Mapping):
            raise ConfigError(
                f"Expected the hyperparameters' env_kwargs to be a mapping, got {file_env_kwargs!r}"
            )
        _check_reserved(file_env_kwargs, "the hyperparameters' env_kwargs", reserved=ENV_RESERVED)
        # --env-kwargs override the file; file defaults that the user's choice rules out go
        env_kwargs = fit_env_kwargs(
            self.env_id, file_env_kwargs, self.env_kwargs, self.gym_packages
        )
        if policy is None:  # picked from the observation space
            policy = default_policy(observation_space(self.env_id, env_kwargs, self.gym_packages))
        settings = shield_settings(
            hp.get("shield_projection", DEFAULT_SHIELD_PROJECTION),
            hp.get("shield_intervention_penalty", DEFAULT_INTERVENTION_PENALTY),
        )
        box_critic = check_box_critic(
            hp.get("shield_box_critic", False), self.algo, settings.projection,
            self.train_on_applied,
        )  # fmt: skip
        algo_kwargs = {k: v for k, v in hp.items() if k not in _NOT_HYPERPARAMS}
        check_algo_kwargs(self.algo, algo_kwargs)
        if algo_kwargs.get("replay_buffer_class") == "HerReplayBuffer" and self.shield in (
            "penalty",
            "lagrangian",
        ):
            raise ConfigError(
                f"--shield {self.shield} subtracts the violation cost from the step reward, but "
                "HerReplayBuffer recomputes relabelled rewards with the env's compute_reward, "
                "which has no cost term: use another replay buffer with this shield"
            )
        return ResolvedRun(
            config=self,
            env_kwargs=env_kwargs,
            shield_settings=settings,
            adapter=load_adapter(self.env_id, self.adapters_file),
            n_timesteps=n_timesteps,
            n_envs=n_envs,
            policy=policy,
            algo_kwargs=algo_kwargs,
            box_critic=box_critic,
        )


@dataclasses.dataclass(frozen=True)
class ResolvedRun:
    """One run with everything decided: its `RunConfig`, the YAML and the overrides.

    Attributes:
        config: The run's `RunConfig`.
        env_kwargs: ``gym.make`` keywords (the file's, updated by ``--env-kwargs``).
        shield_settings: The naive, nominal and robust shields' settings
            (`ShieldConfig`: the YAML's ``shield_projection`` and
            ``shield_intervention_penalty``, lean info); `SHIELD_BUILDERS` turns them
            into each shield's own.
        adapter: The adapters-file entry of a torque-driven env, else None.
        n_timesteps, n_envs, policy: As SB3 takes them.
        algo_kwargs: The SB3 constructor's keywords.
        box_critic: The YAML's ``shield_box_critic`` (SAC's critic at the applied action,
            the box in the observation: `safe_joint_env.train.box_critic`).

    `to_dict` is the recorded form (``config.yaml``, ``metrics.json``).
    """

    config: RunConfig
    env_kwargs: Mapping[str, Any]
    shield_settings: ShieldConfig
    adapter: Mapping[str, Any] | None
    n_timesteps: int
    n_envs: int
    policy: str
    algo_kwargs: Mapping[str, Any]
    box_critic: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The record: the config's fields, then what was resolved (YAML-safe types)."""
        c = self.config
        return {
            **dataclasses.asdict(c),
            "hyperparams": dict(c.hyperparams),
            "env_kwargs": dict(self.env_kwargs),
            "shield_projection": self.shield_settings.projection,
            "shield_intervention_penalty": self.shield_settings.intervention_penalty,
            "gym_packages": list(c.gym_packages),
            "adapter": self.adapter,
            "n_timesteps": self.n_timesteps,
            "n_envs": self.n_envs,
            "policy": self.policy,
            "algo_kwargs": self.algo_kwargs,
            "shield_box_critic": self.box_critic,
        }


def shield_settings(projection: Any, intervention_penalty: Any) -> ShieldConfig:
    """The training shields' `ShieldConfig` from the YAML's two shield keys.

    ``shield_projection`` and ``shield_intervention_penalty``; lean info (training reads
    the scalar keys only).

    Raises:
        ConfigError: naming the YAML key and the value.
    """
    if not isinstance(projection, str) or projection not in SHIELD_PROJECTIONS:
        raise ConfigError(
            f"Expected shield_projection to be one of {list(SHIELD_PROJECTIONS)}, "
            f"got {projection!r}"
        )
    return ShieldConfig(
        projection=projection,
        intervention_penalty=check_intervention_penalty(intervention_penalty),
        info="lean",
    )
