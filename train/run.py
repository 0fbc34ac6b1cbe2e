"""One training run and one evaluation: envs with shield/disturbance, SB3, metrics, run folder."""

from __future__ import annotations

import collections
import copy
import dataclasses
import json
import os
import pathlib
import platform
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from safe_joint_env.train.config import (
    SHIELD_REGISTRY,
    ConfigError,
    ResolvedRun,
    RunConfig,
    check_env_id,
    check_seed_use,
    schedules,
)
from safe_joint_env.train.model_io import save_model
from safe_joint_env.train.seeds import callback_eval_seed, eval_seed, train_env_seed
from stable_baselines3.common.callbacks import BaseCallback

from safe_joint_env.wrappers.monitor import VIOLATION_KINDS
from safe_joint_env.wrappers.settings import ShieldConfig

__all__ = [
    "EnvSetting",
    "ProgressBar",
    "SafetyCallback",
    "build_model",
    "evaluate_model",
    "git_state",
    "make_env_fn",
    "package_versions",
    "preflight",
    "resolve_adapter",
    "torque_budget",
    "train_run",
    "write_json_atomic",
]

METRICS_FILE = "metrics.json"
#: Success rate at which `SafetyCallback` records ``steps_to_success``.
SUCCESS_TARGET = 0.8


#: The adapter settings of a torque-driven env, with the budget the run used.
ADAPTER_FILE = "adapter.json"
ERROR_FILE = "error.json"


_IMMUTABLE = (bool, int, float, str, bytes, type(None), np.bool_, np.integer, np.floating)
# The exact types of the usual info values: a set lookup before the isinstance walk.
_IMMUTABLE_EXACT = frozenset({bool, int, float, str, bytes, type(None), np.bool_, np.float64})


class StepInfo(dict):  # type: ignore[type-arg]
    """A step's ``info`` dict whose deep copy is quick: arrays copied, scalars shared.

    SB3's ``DummyVecEnv`` deep-copies every sub-env's ``info`` on every step (no option
    turns it off); with the shield's and the monitor's keys that generic
    ``copy.deepcopy`` costs tens of us per step (``benchmarks/bench_shield.py`` measures
    the training stack with it). The copy is still a deep one: ndarrays are copied,
    immutable scalars kept, anything else goes through ``copy.deepcopy``.
    """

    def __deepcopy__(self, memo: dict[int, Any]) -> StepInfo:
        out = StepInfo(self)  # one presized copy; then replace what is mutable
        for k, v in self.items():
            t = type(v)
            if t in _IMMUTABLE_EXACT:
                continue
            if t is np.ndarray and not v.dtype.hasobject:
                out[k] = v.copy()
            elif not isinstance(v, _IMMUTABLE):
                out[k] = copy.deepcopy(v, memo)
        return out


class QuickInfoCopy(gym.Wrapper):  # type: ignore[type-arg]
    """Outermost wrapper of the training stack: its infos are `StepInfo` dicts."""

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, StepInfo(info)


#: The files and folders a run writes in its folder (checked for planted links).
RUN_FILES: tuple[str, ...] = (
    "config.yaml", "command.txt", "versions.json", "progress.csv", "metrics.json",
    "error.json", "adapter.json", "model.zip", "monitor", "tb", "checkpoints",
    "evaluations.npz", "best_model.zip",
)  # fmt: skip


def write_json_atomic(path: pathlib.Path, data: Mapping[str, Any]) -> None:
    """Write strict JSON through a new file and ``os.replace`` (never half-written, no link followed).

    NaN and infinities (not JSON) are written as ``null``.
    """
    from safe_joint_env.train._files import write_text_atomic

    write_text_atomic(path, strict_json(data, sort_keys=True))


def strict_json(data: Any, *, sort_keys: bool = False) -> str:
    """``data`` as strict JSON (RFC 8259): NaN and infinities become ``null``."""
    return json.dumps(
        _finite(data), indent=2, sort_keys=sort_keys, default=_jsonable, allow_nan=False
    )


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float (NaN, inf) replaced by None, recursively."""
    if isinstance(x, float | np.floating):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, Mapping):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    return x


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def git_state(path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The git commit of the code that runs and whether its tracked files differ from it.

    ``{"git_commit": sha or None, "git_dirty": bool or None}`` for the checkout that tracks
    ``path`` (default: this module); None when there is none (an installed wheel), so no
    commit is claimed. Untracked files do not make the tree dirty.
    """
    import subprocess

    here = pathlib.Path(path if path is not None else __file__).resolve()

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(here.parent), *args],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip

    try:
        # Only a checkout that tracks this very file counts (not a venv inside some repo).
        git("ls-files", "--error-unmatch", str(here))
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return {"git_commit": None, "git_dirty": None}
    return {"git_commit": commit, "git_dirty": dirty}


def package_versions() -> dict[str, Any]:
    """Versions of the packages a run depends on, and the git state of the code (`git_state`)."""
    from importlib import metadata

    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    out.update(git_state())
    for pkg in (
        "safe-joint-env",
        "numpy",
        "numba",
        "gymnasium",
        "mujoco",
        "stable-baselines3",
        "torch",
    ):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


@dataclasses.dataclass(frozen=True)
class EnvSetting:
    """The env of a run or an evaluation: which env, and how it is shielded and disturbed.

    Attributes:
        env_id: A registered id.
        shield: A `SHIELD_REGISTRY` name.
        disturbance, alpha, dynamics: As in `RunConfig`.
        env_kwargs: ``gym.make`` keywords.
        gym_packages: Modules imported first (in a worker process too) for ids
            registered by the user's modules.
        adapter: A `resolve_adapter` result for a torque-driven env, else None.
        settings: The shields' base `ShieldConfig` (the run's projection and penalty,
            lean info); the registry makes each shield's own from it.
        observe_box: Append the box of applied actions to the observation
            (`safe_joint_env.train.box_critic.BoxObservation`; ``shield_box_critic``).
    """

    env_id: str
    shield: str = "robust"
    disturbance: str = "uniform"
    alpha: float = 1.0
    dynamics: str = "kinematic"
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    gym_packages: tuple[str, ...] = ()
    adapter: Mapping[str, Any] | None = None
    settings: ShieldConfig = dataclasses.field(default_factory=lambda: ShieldConfig(info="lean"))
    observe_box: bool = False

    def __post_init__(self) -> None:
        if self.shield not in SHIELD_REGISTRY:
            raise ConfigError(
                f"Expected shield to be one of {tuple(SHIELD_REGISTRY)}, got {self.shield!r}"
            )
        if not isinstance(self.settings, ShieldConfig):
            raise TypeError(
                f"Expected settings to be a ShieldConfig, got {type(self.settings).__name__}"
            )
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        object.__setattr__(self, "gym_packages", tuple(self.gym_packages))
        if self.adapter is not None:
            object.__setattr__(self, "adapter", dict(self.adapter))

    @classmethod
    def of_run(cls, resolved: ResolvedRun, adapter: Mapping[str, Any] | None) -> EnvSetting:
        """A run's env: its config, resolved env kwargs and shield settings, and ``adapter``."""
        c = resolved.config
        return cls(
            c.env_id, c.shield, c.disturbance, c.alpha, c.dynamics, resolved.env_kwargs,
            c.gym_packages, adapter, resolved.shield_settings, resolved.box_critic,
        )  # fmt: skip

    def replace(self, **changes: Any) -> EnvSetting:
        """A copy with ``changes``."""
        return dataclasses.replace(self, **changes)


def make_env_fn(
    setting: EnvSetting, *, monitor_dir: str | None = None, rank: int = 0
) -> Callable[[], gym.Env]:
    """A picklable env factory: disturbance inside the shield, monitors outside.

    ``Monitor(JointLimitMonitor(JointLimitShield(AccelerationDisturbance(env))))`` (the shield
    with ``info="lean"``: training reads only its scalar keys and the applied action), in
    `QuickInfoCopy` (SB3's per-step deep copy of the infos made cheap), where
    ``env`` is ``gym.make(env_id, **env_kwargs)`` (``dynamics=`` for the SafeJoint ids), and
    for a torque-driven env with an ``adapter`` (a `resolve_adapter` result)
    ``AccelerationControl(gym.make(...), dq_max=..., ddq_max=..., ...)``.

    The disturbance bound is ``w = alpha * max(max_disturbance(limits, dt) - w_model, 0)``,
    with ``w_model`` the adapter's model-error budget (`torque_budget` for a SafeJoint env
    with ``dynamics="torque"``, else 0 without an adapter), so the
    robust shield's ``w_max = w_model + w`` never exceeds what it can guarantee;
    ``nominal`` is the viability shield with ``w_max = 0``, ``naive`` Eq. (2)
    (`SHIELD_REGISTRY`); every shield sees the same disturbance. ``monitor_dir``/``rank``:
    SB3's monitor file ``<monitor_dir>/<rank>.monitor.csv``.
    """
    if not isinstance(setting, EnvSetting):
        raise TypeError(f"Expected setting to be an EnvSetting, got {type(setting).__name__}")
    env_id, shield, disturbance = setting.env_id, setting.shield, setting.disturbance
    alpha, dynamics = setting.alpha, setting.dynamics
    kwargs = dict(setting.env_kwargs)
    adapter = setting.adapter
    packages = setting.gym_packages
    observe_box = setting.observe_box

    def thunk() -> gym.Env:
        from safe_joint_env.envs import ENV_IDS
        from safe_joint_env.train.baselines import BASELINES, baseline_env_kwargs, wrap_baseline
        from safe_joint_env.train.config import import_gym_packages
        from stable_baselines3.common.monitor import Monitor

        from safe_joint_env import (
            AccelerationDisturbance,
            JointLimitMonitor,
            JointLimitShield,
            max_disturbance,
        )
        from safe_joint_env.wrappers import EPISODE_KEYS

        import_gym_packages(packages)
        make_kwargs = dict(kwargs)
        if shield in BASELINES:
            make_kwargs.update(baseline_env_kwargs(shield))
        if env_id in ENV_IDS:
            env = gym.make(env_id, dynamics=dynamics, **make_kwargs)
        elif shield == "endstops":
            raise ConfigError(
                f"--shield endstops needs a SafeJoint env (endstops=True), not {env_id!r}"
            )
        else:
            if dynamics != "kinematic":
                raise ConfigError(
                    f"--dynamics {dynamics} applies to the SafeJoint envs only, not {env_id!r}"
                )
            env = gym.make(env_id, **kwargs)
        w_model = 0.0
        if adapter is not None:
            from safe_joint_env.envs import AccelerationControl

            env = AccelerationControl(
                env, dq_max=adapter["dq_max"], ddq_max=adapter["ddq_max"],
                joints=adapter.get("joints"), model_error=adapter.get("model_error"),
                control=adapter.get("control", "substep"),
            )  # fmt: skip
            w_model = np.asarray(adapter["w_max"], dtype=np.float64)
        try:
            limits, dt = env.get_wrapper_attr("joint_limits"), env.get_wrapper_attr("dt")
        except AttributeError as exc:
            raise ConfigError(
                f"{env_id!r} has no joint contract (joint_limits, dt, joint_state()): a "
                "torque-driven MuJoCo env needs an AccelerationControl entry in the adapters "
                "file (--adapters-file; the package's configs/adapters.yml shows the keys)"
            ) from exc
        if env_id in ENV_IDS and dynamics == "torque":
            w_model = torque_budget(env, limits, dt)
        w = alpha * np.maximum(max_disturbance(limits, dt) - w_model, 0.0)
        env = AccelerationDisturbance(env, w, disturbance)
        shield_config = SHIELD_REGISTRY[shield].build(setting.settings, w_model, w)
        if shield_config is not None:
            env = JointLimitShield(env, shield_config)
        env = JointLimitMonitor(env)
        if shield in BASELINES:  # reward-side baselines read the monitor's cost
            env = wrap_baseline(env, shield)
        if observe_box:
            from safe_joint_env.train.box_critic import BoxObservation

            env = BoxObservation(env)
        path = None if monitor_dir is None else os.path.join(monitor_dir, str(rank))
        # SB3's Monitor needs each keyword at every episode end: is_success only where the
        # env reports it (this project's envs); elsewhere the success rate is n/a.
        keywords = (
            (*EPISODE_KEYS, "is_success", "is_success_any") if env_id in ENV_IDS else EPISODE_KEYS
        )
        return QuickInfoCopy(Monitor(env, path, info_keywords=keywords))

    return thunk


def torque_budget(env: gym.Env, limits: Any, dt: float) -> np.ndarray:
    """The model-error budget of a SafeJoint env in torque mode, rad/s^2, (n,).

    Torque mode integrates each control step in ``dt / timestep`` substeps of MuJoCo's
    semi-implicit Euler, which adds ``dt * timestep * a / 2`` of position to the exact
    zero-order hold of an acceleration ``a`` held over the step: a disturbance of
    ``(timestep / dt) * a`` (`safe_joint_env.envs.torque_mode_w_max`). ``a`` is the
    command plus the injected disturbance, at most ``ddq_max + max_disturbance``, so the
    budget is ``(timestep / dt) * (ddq_max + max_disturbance)``: the run's injected
    disturbance gets the rest of ``max_disturbance``. The controller's own model is
    exact (no ``model_error``): with ``model_error`` the inverse dynamics err by an
    amount no a priori bound covers, so a run refuses it (calibrate an adapter instead).

    Raises:
        ConfigError: ``model_error`` set, or a budget that leaves the robust shield nothing.
    """
    from safe_joint_env.envs import torque_mode_w_max

    from safe_joint_env import max_disturbance

    u = env.unwrapped
    if getattr(u, "model_error", None) is not None:
        raise ConfigError(
            "--dynamics torque with model_error: the inverse-dynamics error has no a priori "
            "bound, so the robust shield's budget would not cover it; leave model_error out "
            "(or wrap the env with an AccelerationControl adapter whose w_max is calibrated)"
        )
    cap = max_disturbance(limits, dt)
    w = torque_mode_w_max(0.0, float(u.model.opt.timestep), float(dt), limits.ddq_max + cap)
    if (w >= cap).any():
        j = int(np.flatnonzero(w >= cap)[0])
        raise ConfigError(
            f"--dynamics torque: the integration budget {float(w[j])!r} rad/s^2 of "
            f"{limits.label(j)} is not below max_disturbance {float(cap[j])!r}: use a "
            "smaller physics timestep or a longer control dt"
        )
    return w


def resolve_adapter(
    env_id: str,
    spec: Mapping[str, Any] | None,
    *,
    env_kwargs: Mapping[str, Any] | None = None,
    gym_packages: Sequence[str] = (),
) -> dict[str, Any] | None:
    """An ``adapters.yml`` entry with a concrete budget: ``w_max`` calibrated if asked.

    With ``w_max: calibrate``, [`safe_joint_env.envs.calibrate`][safe_joint_env.envs.acceleration_control.calibrate] runs on
    ``AccelerationControl(gym.make(env_id, **env_kwargs), ...)`` with the entry's
    ``calibration`` settings; the result's ``w_max`` (a list, rad/s^2) and a summary of
    the calibration (``admissible``, ``max_admissible``, saturated steps, whether
    ``ddq_max`` is achievable) are returned with the entry. Empirical: it covers the
    states and agents of the calibration.
    """
    if spec is None:
        return None
    from safe_joint_env.envs import AccelerationControl, calibrate
    from safe_joint_env.train.config import import_gym_packages

    out = dict(spec)
    import_gym_packages(gym_packages)
    if out["w_max"] != "calibrate":
        out["calibration_result"] = None
        return out
    cal_opts = dict(out.get("calibration") or {})
    try:
        base = gym.make(env_id, **dict(env_kwargs or {}))
    except (TypeError, ValueError, gym.error.Error) as exc:
        raise ConfigError(f"Cannot make {env_id!r} with this setting: {exc}") from exc
    try:
        env = AccelerationControl(
            base, dq_max=out["dq_max"], ddq_max=out["ddq_max"], joints=out.get("joints"),
            model_error=out.get("model_error"), control=out.get("control", "substep"),
        )  # fmt: skip
    except (TypeError, ValueError) as exc:
        base.close()
        raise ConfigError(f"Cannot wrap {env_id!r} in AccelerationControl: {exc}") from exc
    try:
        cal = calibrate(env, steps=int(cal_opts.get("steps", 4000)), seed=int(cal_opts.get("seed", 0)),
                        margin=float(cal_opts.get("margin", 1.5)))  # fmt: skip
    finally:
        env.close()
    out["w_max"] = [float(x) for x in cal.w_max]
    out["calibration_result"] = {
        "admissible": bool(cal.admissible),
        "max_admissible": [float(x) for x in cal.max_admissible],
        "acc_error_max": [float(x) for x in cal.acc_error_max],
        "saturated_steps": [int(x) for x in cal.saturated_steps],
        "steps": int(cal.steps),
        "ddq_max_achievable": [bool(x) for x in cal.ddq_max_achievable],
    }
    return out


class SafetyCallback(BaseCallback):
    """SB3 callback: safety metrics to the logger (TensorBoard, CSV) under ``safety/``.

    Over the last ``episode_window`` finished episodes: ``violations_<kind>`` (violating
    steps per episode, for each kind the monitor counts: position, velocity,
    acceleration, torque), ``violation_episode_rate`` (share with any violation),
    ``success_rate`` (at the final step) and ``success_any_rate`` (at any step), and
    ``recovery_rate`` (recovery steps / steps) where the monitor reports recovery steps. Over the last ``step_window`` env steps (all
    sub-envs): ``cost_rate`` (violating steps / steps), ``intervention_rate`` and
    ``mean_correction`` (averaged over all steps, 0 where the shield did not act).
    Cumulative ``cumulative_violation_steps`` and ``cumulative_cost``. Values are
    recorded whenever an episode ends and at each rollout end, so whatever SB3 dumps
    (on-policy: per rollout; off-policy: every ``log_interval`` episodes) is current.

    Sample efficiency: ``steps_to_success`` is the first env step count at which the
    final-step success rate of the last ``episode_window`` training episodes (at least
    ``min_episodes`` of them; the exploring policy, not the deterministic one) reached
    ``success_target`` (None until then).
    """

    def __init__(
        self,
        episode_window: int = 100,
        step_window: int = 2000,
        success_target: float = SUCCESS_TARGET,
        min_episodes: int = 20,
    ) -> None:
        super().__init__()
        self.episodes: collections.deque[dict[str, float]] = collections.deque(
            maxlen=episode_window
        )
        self._cost: collections.deque[float] = collections.deque(maxlen=step_window)
        self._intervened: collections.deque[float] = collections.deque(maxlen=step_window)
        self._correction: collections.deque[float] = collections.deque(maxlen=step_window)
        self.cumulative_violation_steps = 0
        self.cumulative_cost = 0.0
        self.success_target = float(success_target)
        self.min_episodes = int(min_episodes)
        self.steps_to_success: int | None = None
        self.saw_success = False  # an episode end reported is_success

    def _on_step(self) -> bool:
        ended = False
        for info in self.locals["infos"]:
            c = float(info.get("cost", 0.0))
            self._cost.append(c)
            self.cumulative_cost += c
            self.cumulative_violation_steps += int(c > 0)
            self._intervened.append(float(bool(info.get("shield_intervened", False))))
            self._correction.append(float(info.get("shield_correction", 0.0)))
            if "episode_violation_steps" in info:
                ended = True
                ep = {
                    k: float(info[f"episode_violations_{k}"])
                    for k in VIOLATION_KINDS
                    if f"episode_violations_{k}" in info
                }
                ep["any"] = float(info["episode_violation_steps"] > 0)
                if "is_success" in info:
                    ep["success"] = float(bool(info["is_success"]))
                    self.saw_success = True
                if "is_success_any" in info:
                    ep["success_any"] = float(bool(info["is_success_any"]))
                if "episode_recovery_steps" in info and info.get("episode_steps"):
                    ep["recovery"] = info["episode_recovery_steps"] / info["episode_steps"]
                self.episodes.append(ep)
        if ended:
            self._record()
        return True

    def _on_rollout_end(self) -> None:
        self._record()

    def _record(self) -> None:
        rec = self.logger.record
        if self.episodes:
            for k in VIOLATION_KINDS:
                vals = [e[k] for e in self.episodes if k in e]
                if vals:
                    rec(f"safety/violations_{k}", float(np.mean(vals)))
            rec_vals = [e["recovery"] for e in self.episodes if "recovery" in e]
            if rec_vals:
                rec("safety/recovery_rate", float(np.mean(rec_vals)))
            rec("safety/violation_episode_rate", float(np.mean([e["any"] for e in self.episodes])))
            success = [e["success"] for e in self.episodes if "success" in e]
            if success:
                rate = float(np.mean(success))
                rec("safety/success_rate", rate)
                if (
                    self.steps_to_success is None
                    and len(success) >= self.min_episodes
                    and rate >= self.success_target
                ):
                    self.steps_to_success = int(self.num_timesteps)
            success_any = [e["success_any"] for e in self.episodes if "success_any" in e]
            if success_any:
                rec("safety/success_any_rate", float(np.mean(success_any)))
        if self._cost:
            rec("safety/cost_rate", float(np.mean(self._cost)))
            rec("safety/intervention_rate", float(np.mean(self._intervened)))
            rec("safety/mean_correction", float(np.mean(self._correction)))
        rec("safety/cumulative_violation_steps", self.cumulative_violation_steps)
        rec("safety/cumulative_cost", self.cumulative_cost)


class ProgressBar(BaseCallback):
    """A tqdm bar of env steps that ends at exactly 100 %.

    SB3's own bar counts every collected step, so a PPO rollout that ends past
    ``total_timesteps`` shows e.g. 1024/1000; this one stops at ``total``.
    """

    def __init__(self, total: int, desc: str = "train") -> None:
        super().__init__()
        self.total = int(total)
        self.desc = desc
        self.bar: Any = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, desc=self.desc, unit="step", dynamic_ncols=True)

    def _advance(self) -> None:
        if self.bar is not None:
            self.bar.update(max(min(self.num_timesteps, self.total) - self.bar.n, 0))

    def _on_step(self) -> bool:
        self._advance()
        return True

    def _on_training_end(self) -> None:
        self._advance()
        if self.bar is not None:
            self.bar.close()


def _applied_action_sac() -> Any:
    """SAC that stores the shield's applied action in the replay buffer (no action aliasing).

    By default SB3 stores the policy's proposed action: when the shield changes it, the
    critic learns Q(s, proposed) from transitions caused by the applied action. This
    variant replaces each stored action by ``info["shield_action_applied"]`` (clipped to
    the action space, rescaled to the policy's [-1, 1] range).
    """
    from stable_baselines3 import SAC

    class AppliedActionSAC(SAC):
        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):  # type: ignore[no-untyped-def]
            applied = [info.get("shield_action_applied") for info in infos]
            if all(a is not None for a in applied):
                space = self.action_space
                acts = np.clip(np.stack(applied).astype(np.float32), space.low, space.high)
                buffer_action = self.policy.scale_action(acts)
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    return AppliedActionSAC


def _algo_class(algo: str, train_on_applied: bool = False, box_critic: bool = False) -> Any:
    from safe_joint_env.train.config import algo_class

    if train_on_applied:
        return _applied_action_sac()
    if box_critic:
        from safe_joint_env.train.box_critic import BoxCriticSAC

        return BoxCriticSAC
    return algo_class(algo)


def _action_noise(kwargs: dict[str, Any], action_space: Any) -> None:
    """Turn RL Zoo's ``noise_type``/``noise_std`` in ``kwargs`` into SB3's ``action_noise``."""
    kind = kwargs.pop("noise_type", None)
    std = float(kwargs.pop("noise_std", 0.1))
    if kind is None:
        return
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    n = int(np.prod(action_space.shape))
    cls = NormalActionNoise if kind == "normal" else OrnsteinUhlenbeckActionNoise
    kwargs["action_noise"] = cls(mean=np.zeros(n), sigma=std * np.ones(n))


def build_model(config: RunConfig, resolved: ResolvedRun, venv: Any) -> Any:
    """The SB3 model of a run; what SB3 rejects at construction is a `ConfigError`."""
    from safe_joint_env.train.config import default_policy

    algo_cls = _algo_class(config.algo, config.train_on_applied, resolved.box_critic)
    policy, want = resolved.policy, default_policy(venv.observation_space)
    if policy in ("MlpPolicy", "MultiInputPolicy") and policy != want:
        raise ConfigError(
            f"policy {policy} does not fit the {type(venv.observation_space).__name__} "
            f"observation space of {config.env_id!r}: use {want} (or leave policy out: it is "
            "picked from the space)"
        )
    try:
        # A deep copy: SB3 adds keys to policy_kwargs in place, which would change the
        # recorded configuration (and make a finished run look different on resume).
        kwargs = schedules(copy.deepcopy(dict(resolved.algo_kwargs)))  # lin_<x> strings
        _action_noise(kwargs, venv.action_space)
        if isinstance(kwargs.get("replay_buffer_class"), str):  # a name from the YAML file
            from stable_baselines3.common import buffers
            from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

            name = kwargs["replay_buffer_class"]
            kwargs["replay_buffer_class"] = (
                HerReplayBuffer if name == "HerReplayBuffer" else getattr(buffers, name)
            )
        return algo_cls(
            resolved.policy, venv, seed=config.seed, device=config.device, verbose=0, **kwargs
        )
    except (TypeError, ValueError, AssertionError, KeyError, RuntimeError) as exc:
        # RuntimeError: torch refuses the network (policy_kwargs net_arch [-1])
        raise ConfigError(
            f"{algo_cls.__name__} rejects the hyperparameters {dict(resolved.algo_kwargs)}: {exc}"
        ) from exc


def make_vec_env_checked(fns: Sequence[Callable[[], gym.Env]], env_id: str) -> Any:
    """``DummyVecEnv(fns)``; an env that cannot be made with this setting is a `ConfigError`."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    try:
        return DummyVecEnv(list(fns))
    except ConfigError:
        raise
    except (TypeError, ValueError, gym.error.Error) as exc:
        hint = ""
        if "AccelerationControl" in str(exc):
            hint = " (torque-driven envs need an entry in the adapters file: see --adapters-file)"
        raise ConfigError(f"Cannot make {env_id!r} with this setting: {exc}{hint}") from exc


def preflight(config: RunConfig, hyperparams_file: str | None = None) -> None:
    """Build (and discard) the run's envs and model: a bad option fails here, before any run.

    An adapter's budget is not calibrated here (zeros stand in): only whether the env,
    its wrappers and the model can be built is checked.
    """
    resolved = config.resolved(hyperparams_file)
    adapter = resolved.adapter
    if adapter is not None:
        adapter = {**adapter, "w_max": 0.0}
    setting = EnvSetting.of_run(resolved, adapter)
    venv = make_vec_env_checked(
        [make_env_fn(setting) for _ in range(resolved.n_envs)], config.env_id
    )
    try:
        build_model(config, resolved, venv)
    finally:
        venv.close()


#: Episode keys of the monitor turned into per-step rates when present.
OPTIONAL_RATES = {
    "episode_recovery_steps": "recovery_rate",
    "episode_disturbance_over_budget": "disturbance_over_budget_rate",
}


def evaluate_model(
    model: Any,
    setting: EnvSetting,
    *,
    episodes: int,
    seed: int,
    deterministic: bool = True,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``model`` under a shield/disturbance setting.

    Returns:
        Means and stds over episodes: return, success rate at the final step
        (``success_rate``) and at any step (``success_any_rate``), violations per episode by
        kind (``torque`` too where the monitor counts it), share of episodes with any
        violation, cost rate (violating steps / steps), shield intervention rate, mean
        correction, ``recovery_rate`` (steps on which the shield used its recovery box /
        steps) and ``disturbance_over_budget_rate`` where the monitor reports them; plus
        env steps/s. The return is the task's (``info["reward_task"]``, without the
        shield's or a baseline's penalty). Episode ``k`` resets with ``seed + k``.
    """
    env = make_env_fn(setting)()
    rets, succ, succ_any, viol = [], [], [], {k: [] for k in VIOLATION_KINDS}
    per_step = dict.fromkeys(OPTIONAL_RATES, 0.0)
    any_v, steps, cost, interventions, correction = [], 0, 0.0, 0, 0.0
    t0 = time.perf_counter()
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, ret = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, r, term, trunc, info = env.step(action)
            ret += float(info.get("reward_task", r))
            steps += 1
            cost += info["cost"]
            interventions += int(bool(info.get("shield_intervened", False)))
            correction += float(info.get("shield_correction", 0.0))
            done = term or trunc
        rets.append(ret)
        if "is_success" in info:
            succ.append(float(bool(info["is_success"])))
        if "is_success_any" in info:
            succ_any.append(float(bool(info["is_success_any"])))
        for k in viol:
            if f"episode_violations_{k}" in info:
                viol[k].append(info[f"episode_violations_{k}"])
        for key in per_step:
            per_step[key] += float(info.get(key, 0.0))
        any_v.append(float(info["episode_violation_steps"] > 0))
    wall = time.perf_counter() - t0
    env.close()
    out: dict[str, Any] = {
        "episodes": episodes,
        "return_mean": float(np.mean(rets)) if rets else float("nan"),
        "return_std": float(np.std(rets)) if rets else float("nan"),
        "success_rate": float(np.mean(succ)) if succ else float("nan"),
        "success_any_rate": float(np.mean(succ_any)) if succ_any else float("nan"),
        "violation_episode_rate": float(np.mean(any_v)) if any_v else float("nan"),
        "cost_rate": cost / steps if steps else float("nan"),
        "intervention_rate": interventions / steps if steps else float("nan"),
        "mean_correction": correction / steps if steps else float("nan"),
        "steps": steps,
        "steps_per_second": steps / wall if wall > 0 else float("nan"),
    }
    for k, v in viol.items():
        if v or k in ("position", "velocity", "acceleration"):
            out[f"violations_{k}_per_episode"] = float(np.mean(v)) if v else float("nan")
    for key, name in OPTIONAL_RATES.items():
        if key in info:  # the monitor reports it (last episode's info)
            out[name] = per_step[key] / steps if steps else float("nan")
    return out


#: The evaluations of a trained agent, each on the same episodes (``metrics.json`` keys):
#: ``eval`` the run's own setting; ``eval_hold`` without ending the episode at the first
#: success (arrival), so ``success_rate`` (at the final step) says whether the arm stays at the
#: target; ``eval_adversarial`` under the adversarial disturbance of the same size.
EVALUATIONS = ("eval", "eval_hold", "eval_adversarial")


def evaluations(setting: EnvSetting) -> dict[str, EnvSetting]:
    """The env of each of `EVALUATIONS` for a run's ``setting``.

    ``eval_hold`` turns ``terminate_on_success`` off where the env kwargs turn it on
    (otherwise the episodes already run to the time limit and it equals ``eval``);
    ``eval_adversarial`` has the adversarial disturbance of the same ``alpha``.
    """
    env_kwargs = dict(setting.env_kwargs)
    if env_kwargs.get("terminate_on_success"):
        env_kwargs["terminate_on_success"] = False
    return {
        "eval": setting,
        "eval_hold": setting.replace(env_kwargs=env_kwargs),
        "eval_adversarial": setting.replace(disturbance="adversarial"),
    }


class Checkpoints(BaseCallback):
    """Checkpoints ``model_<steps>_steps.zip`` every ``every`` calls (SB3's names).

    Each is written atomically and never through a planted link (`save_model`).
    """

    def __init__(self, folder: pathlib.Path, every: int) -> None:
        super().__init__()
        self.folder, self.every = folder, every

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            save_model(self.model, self.folder / f"model_{self.num_timesteps}_steps.zip")
        return True


def _logger(run_dir: pathlib.Path, tensorboard_log: Any, name: str) -> Any:
    """SB3 logger: progress.csv and TensorBoard in the run folder, TensorBoard in ``tensorboard_log``/name too."""
    from stable_baselines3.common.logger import Logger, make_output_format

    formats = [
        make_output_format("csv", str(run_dir)),
        make_output_format("tensorboard", str(run_dir)),
    ]
    if tensorboard_log is not None:
        formats.append(make_output_format("tensorboard", str(pathlib.Path(tensorboard_log) / name)))
    return Logger(str(run_dir), formats)


def train_run(
    config: RunConfig,
    out_dir: str | os.PathLike[str],
    *,
    hyperparams_file: str | None = None,
    command: str | None = None,
    progress_bar: bool = False,
    eval_freq: int = -1,
    save_freq: int = -1,
    tensorboard_log: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Train one agent; write the run folder; return its metrics.

    RL Zoo's options: ``eval_freq`` > 0 evaluates every ``eval_freq`` env steps
    (``config.eval_episodes`` episodes, SB3's ``EvalCallback``: ``evaluations.npz`` and
    ``best_model.zip`` in the run folder); ``save_freq`` > 0 saves a checkpoint every
    ``save_freq`` env steps into ``checkpoints/``; ``tensorboard_log`` also writes the
    TensorBoard logs to ``<tensorboard_log>/<run name>``.

    The folder gets ``config.yaml`` (resolved), ``command.txt``, ``versions.json``,
    ``model.zip``, ``progress.csv`` and TensorBoard logs (``tb/``), SB3 monitor CSVs
    (``monitor/``) and, last and atomically, ``metrics.json`` (training and evaluation
    metrics). A failure writes ``error.json`` and re-raises.
    """
    import torch

    check_env_id(config.env_id, config.gym_packages)
    check_seed_use(config, hyperparams_file)
    from safe_joint_env.train._files import refuse_links, write_text_atomic

    run_dir = pathlib.Path(out_dir)
    refuse_links(run_dir, ())
    run_dir.mkdir(parents=True, exist_ok=True)
    # every file this run writes: none may be a planted link (SB3 opens some of them itself)
    refuse_links(run_dir, RUN_FILES)
    resolved = config.resolved(hyperparams_file)
    record = resolved.to_dict()
    write_text_atomic(run_dir / "config.yaml", yaml.safe_dump(record, sort_keys=False))
    write_text_atomic(run_dir / "command.txt", (command or " ".join(sys.argv)) + "\n")
    write_json_atomic(run_dir / "versions.json", package_versions())
    # A re-run starts clean: no stale result, error or TensorBoard log survives it.
    for stale in [
        run_dir / ERROR_FILE,
        run_dir / METRICS_FILE,
        *run_dir.glob("events.out.tfevents*"),
    ]:
        stale.unlink(missing_ok=True)
    try:
        torch.set_num_threads(1)
        monitor_dir = run_dir / "monitor"
        monitor_dir.mkdir(exist_ok=True)
        refuse_links(monitor_dir, tuple(f"{i}.monitor.csv" for i in range(resolved.n_envs)))
        adapter = resolve_adapter(config.env_id, resolved.adapter, env_kwargs=resolved.env_kwargs,
                                  gym_packages=config.gym_packages)  # fmt: skip
        if adapter is not None:
            write_json_atomic(run_dir / ADAPTER_FILE, adapter)
        setting = EnvSetting.of_run(resolved, adapter)
        fns = [
            make_env_fn(setting, monitor_dir=str(monitor_dir), rank=i)
            for i in range(resolved.n_envs)
        ]
        venv = make_vec_env_checked(fns, config.env_id)
        model = build_model(config, resolved, venv)  # seeds the envs with config.seed + i
        venv.seed(train_env_seed(config.seed))  # so reseed: env i 1000 * seed + i (seeds.py)
        model.set_logger(_logger(run_dir, tensorboard_log, config.name))
        from safe_joint_env.train.baselines import BASELINES, baseline_callback

        callback = SafetyCallback()
        callbacks: list[BaseCallback] = [callback]
        if config.shield in BASELINES and (extra := baseline_callback(config.shield)) is not None:
            callbacks.append(extra)
        if progress_bar:
            callbacks.append(ProgressBar(resolved.n_timesteps, desc=config.name))
        n_envs = resolved.n_envs
        if eval_freq > 0:
            from stable_baselines3.common.callbacks import EvalCallback

            eval_env = make_vec_env_checked([make_env_fn(setting)], config.env_id)
            eval_env.seed(callback_eval_seed(config.seed))  # apart from every other stream
            callbacks.append(EvalCallback(
                eval_env, n_eval_episodes=config.eval_episodes, eval_freq=max(eval_freq // n_envs, 1),
                log_path=str(run_dir), best_model_save_path=str(run_dir), deterministic=True,
                verbose=0,
            ))  # fmt: skip
        if save_freq > 0:
            (run_dir / "checkpoints").mkdir(exist_ok=True)
            callbacks.append(Checkpoints(run_dir / "checkpoints", max(save_freq // n_envs, 1)))
        t0 = time.perf_counter()
        model.learn(total_timesteps=resolved.n_timesteps, callback=callbacks)
        wall = time.perf_counter() - t0
        save_model(model, run_dir / "model.zip")
        model.logger.close()  # flush and close progress.csv and the TensorBoard writer
        venv.close()
        train_metrics: dict[str, Any] = {
            "timesteps": int(model.num_timesteps),
            "wall_seconds": wall,
            "steps_per_second": model.num_timesteps / wall,
            "cumulative_violation_steps": callback.cumulative_violation_steps,
            "cumulative_cost": callback.cumulative_cost,
        }
        if callback.saw_success:  # None: the training success rate never reached the target
            train_metrics["steps_to_success"] = callback.steps_to_success
        metrics: dict[str, Any] = {
            "status": "ok",
            "run": config.name,
            "config": record,
            "train": train_metrics,
        }
        if config.eval_episodes:
            for key, env in evaluations(setting).items():
                metrics[key] = (
                    dict(metrics["eval"])  # the same env and episodes: a copy, not a re-run
                    if key != "eval" and env == setting
                    else evaluate_model(
                        model, env, episodes=config.eval_episodes, seed=eval_seed(config.seed)
                    )
                )
        if adapter is not None:
            metrics["adapter"] = adapter
        write_json_atomic(run_dir / METRICS_FILE, metrics)
        return metrics
    except Exception as exc:
        write_json_atomic(
            run_dir / ERROR_FILE,
            {
                "status": "failed",
                "run": config.name,
                "error": repr(exc),
                "traceback": traceback.format_exc(),
            },
        )
        raise
