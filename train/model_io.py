"""Saving and loading SB3 ``model.zip`` files without running pickled code.

An SB3 ``model.zip`` is code, not data: its ``data`` entry stores the policy class, the
spaces, learning-rate and clip-range schedules, buffer classes and the last observations
as cloudpickle payloads, and ``BaseAlgorithm.load`` unpickles them, which runs whatever a
crafted file contains. `load_model` never unpickles any of them: it reads the JSON
itself, supplies a trusted replacement (``custom_objects``) for every pickled entry it
knows, and refuses a file with a pickled entry it does not know. The weights
(``*.pth``) are read by ``torch.load(weights_only=True)``, torch's restricted unpickler.

This removes the known ways a model file runs code through SB3's loader; it is not a
sandbox. Load only model files you trust (your own runs).
"""

from __future__ import annotations

import io
import itertools
import json
import os
import pathlib
import pickle
import re
import zipfile
from typing import Any

import gymnasium as gym
from safe_joint_env.train.config import ConfigError, read_bounded

__all__ = ["load_model", "read_model_data", "save_model"]

#: Pickled entries replaced by a fixed value (what SB3 recomputes, or evaluation ignores).
_FIXED: dict[str, Any] = {
    "_last_obs": None,
    "_last_original_obs": None,
    "_last_episode_starts": None,
    "ep_info_buffer": None,
    "ep_success_buffer": None,
    "action_noise": None,
    "rollout_buffer_class": None,  # SB3 picks RolloutBuffer / ReplayBuffer in _setup_model
    "replay_buffer_class": None,
    "rollout_buffer_kwargs": {},
    "replay_buffer_kwargs": {},
    "clip_range_vf": None,
    "train_freq": 1,  # converted to TrainFreq(1, "step") in _setup_model; unused by predict
}


#: Entries replaced whether pickled or not: ``env`` (an id SB3's load gives ``gym.make``,
#: which imports the id's module) and the buffer sizes ``_setup_model`` allocates with.
_INERT: dict[str, Any] = {
    "env": None, "n_envs": 1, "n_steps": 1, "buffer_size": 1, "device": "cpu",
    # a HER run's buffer kwargs (n_sampled_goal, ...) would reach the default buffer
    "replay_buffer_kwargs": {}, "rollout_buffer_kwargs": {},
}  # fmt: skip


#: Largest layer width, depth and weight count (all networks together, hidden layers) of
#: the policy a loaded file or config may ask for: 5e7 float32 weights are 200 MB.
MAX_LAYER = 8192
MAX_LAYERS = 32
MAX_HIDDEN_WEIGHTS = 50_000_000


def check_policy_kwargs(path: pathlib.Path, kwargs: Any) -> None:
    """Refuse network sizes that would allocate without bound before the weights are read.

    ``net_arch`` (a list of widths, or a dict of such lists) needs widths in
    ``[1, MAX_LAYER]`` and at most ``MAX_LAYERS`` layers; ``n_critics`` at most 16.
    """
    if kwargs is None:
        return
    if not isinstance(kwargs, dict):
        raise ConfigError(f"The policy_kwargs of {path} are not a mapping: {kwargs!r}")
    arch = kwargs.get("net_arch")
    lists = list(arch.values()) if isinstance(arch, dict) else [arch]
    for widths in lists:
        if widths is None:
            continue
        ok = (
            isinstance(widths, list)
            and len(widths) <= MAX_LAYERS
            and all(isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_LAYER
                    for w in widths)
        )  # fmt: skip
        if not ok:
            raise ConfigError(
                f"The net_arch of {path} must be lists of at most {MAX_LAYERS} layer widths "
                f"in [1, {MAX_LAYER}], got {arch!r}"
            )
    n_critics = kwargs.get("n_critics", 1)
    if not (isinstance(n_critics, int) and 1 <= n_critics <= 16):
        raise ConfigError(f"The n_critics of {path} must be in [1, 16], got {n_critics!r}")
    # hidden-to-hidden weights of every network: actor, critics and their targets
    weights = sum(sum(a * b for a, b in itertools.pairwise(w)) for w in lists if w)
    if weights * 2 * (n_critics + 1) > MAX_HIDDEN_WEIGHTS:
        raise ConfigError(
            f"The networks of {path} (net_arch {arch!r}, n_critics {n_critics}) would hold "
            f"more than {MAX_HIDDEN_WEIGHTS} weights: refusing to build them"
        )


def save_model(model: Any, path: str | os.PathLike[str]) -> pathlib.Path:
    """Save ``model`` to ``path`` atomically: a temporary file, then ``os.replace``.

    A crash or a full disk leaves the previous file (or none), never a truncated zip.
    """
    from safe_joint_env.train._files import atomic_file

    path = pathlib.Path(path)
    with atomic_file(path) as f:
        model.save(f)
    return path


def read_model_bytes(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a model file, read once (the checks and the load see the same file)."""
    path = pathlib.Path(path)
    try:
        return read_bounded(path, MAX_MEMBER_BYTES, f"The model {path} has")
    except OSError as exc:
        raise ConfigError(f"Cannot read the model {path}: {exc}") from exc


def read_model_data(path: str | os.PathLike[str], blob: bytes | None = None) -> dict[str, Any]:
    """The JSON ``data`` entry of an SB3 ``model.zip``, read as plain JSON (nothing unpickled).

    ``blob``: the file's bytes when already read (`read_model_bytes`); ``path`` then
    only names it in messages.

    Raises:
        ConfigError: not a zip file, or no SB3 ``data``/``policy.pth`` entry.
    """
    path = pathlib.Path(path)
    if blob is None:
        blob = read_model_bytes(path)
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as archive:
            names = set(archive.namelist())
            if "data" not in names or "policy.pth" not in names:
                raise ConfigError(
                    f"{path} is not an SB3 model (no 'data' and 'policy.pth' entries)"
                )
            _check_members(path, archive)
            data = json.loads(archive.read("data").decode())
    except zipfile.BadZipFile as exc:
        raise ConfigError(f"{path} is not a zip file (an SB3 model.zip): {exc}") from exc
    except RecursionError as exc:
        raise ConfigError(f"Cannot read the model {path}: its 'data' is nested too deeply") from exc
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"Cannot read the model {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: its 'data' entry is not a JSON object")
    return data


#: Largest uncompressed size of a model.zip member SB3 reads (``data`` is JSON text; the
#: weights of the networks this package trains are a few MB), and of the whole archive.
MAX_DATA_BYTES = 16 * 2**20
MAX_MEMBER_BYTES = 512 * 2**20
MAX_MEMBERS = 64


def _check_members(path: pathlib.Path, archive: zipfile.ZipFile) -> None:
    """Refuse a zip whose members would not fit the limits once decompressed (a zip bomb)."""
    infos = archive.infolist()
    if len(infos) > MAX_MEMBERS:
        raise ConfigError(f"The model {path} has {len(infos)} members, more than {MAX_MEMBERS}")
    total = 0
    for info in infos:
        limit = MAX_DATA_BYTES if info.filename == "data" else MAX_MEMBER_BYTES
        if info.file_size > limit:
            raise ConfigError(
                f"The model {path} has a member {info.filename!r} of {info.file_size} bytes "
                f"uncompressed, more than {limit}: refusing to read it"
            )
        total += info.file_size
    if total > MAX_MEMBER_BYTES:
        raise ConfigError(
            f"The model {path} holds {total} bytes uncompressed, more than {MAX_MEMBER_BYTES}"
        )


def _pickled(entry: Any) -> bool:
    return isinstance(entry, dict) and ":serialized:" in entry


def _check_space(path: pathlib.Path, key: str, entry: Any, space: gym.Space, env_id: str) -> None:
    """Compare the stored space's JSON description (type, shape, dtype) with the env's."""
    what = key.replace("_", " ")
    stored_type = str(entry.get(":type:", "")) if isinstance(entry, dict) else ""
    if stored_type and type(space).__name__ not in stored_type:
        raise ConfigError(
            f"The model {path} was trained on a {stored_type} {what}; {env_id!r} has "
            f"{type(space).__name__}: evaluate it on the env it was trained on"
        )
    shape = entry.get("_shape") if isinstance(entry, dict) else None
    if shape is not None and tuple(shape) != tuple(space.shape or ()):
        raise ConfigError(
            f"The model {path} was trained on a {what} of shape {tuple(shape)}; {env_id!r} has "
            f"{tuple(space.shape or ())}: evaluate it on the env it was trained on"
        )


def load_model(
    path: str | os.PathLike[str],
    algo: str,
    env: gym.Env,
    *,
    env_id: str = "the env",
    policy: str = "MlpPolicy",
    train_on_applied: bool = False,
    box_critic: bool = False,
    policy_kwargs: dict[str, Any] | None = None,
) -> Any:
    """Load a trusted SB3 model for prediction on ``env`` without unpickling its ``data``.

    Args:
        path: The ``model.zip``.
        algo: ``"ppo"``, ``"sac"`` or ``"td3"`` (the run's ``config.yaml``, or ``--algo``).
        env: An env with the spaces the model must act in (its spaces replace the stored ones
            after a shape/type check).
        env_id: For messages.
        policy: The policy name the run used (``config.yaml``'s ``policy``).
        train_on_applied: The run used the applied-action SAC variant.
        box_critic: The run used ``shield_box_critic`` (`BoxCriticSAC`; ``env`` must
            observe the box).
        policy_kwargs: The run's ``policy_kwargs``, needed only when the file pickled them.

    Returns:
        The model (device CPU).

    Raises:
        ConfigError: not an SB3 zip, a pickled entry with no trusted replacement, spaces
            that differ from ``env``'s, weights that do not fit the policy.
    """
    from safe_joint_env.train.run import _algo_class

    path = pathlib.Path(path)
    blob = read_model_bytes(path)  # one read: what is checked is what is loaded
    data = read_model_data(path, blob)
    cls = _algo_class(algo, train_on_applied, box_critic)
    if policy not in cls.policy_aliases:
        raise ConfigError(
            f"Unknown policy {policy!r} for {cls.__name__}; expected one of {sorted(cls.policy_aliases)}"
        )
    stored = data.get("policy_class")
    module = stored.get("__module__") if isinstance(stored, dict) else None
    expected = cls.policy_aliases[policy].__module__
    if module is not None and module != expected:
        raise ConfigError(
            f"The model {path} holds a policy from {module!r}, not {expected!r} ({cls.__name__}, "
            "the algo of its config.yaml): it was saved by another algorithm"
        )
    for key, space in (
        ("observation_space", env.observation_space),
        ("action_space", env.action_space),
    ):
        if key not in data:
            raise ConfigError(f"The model {path} records no {key}")
        _check_space(path, key, data[key], space, env_id)
    lr = data.get("learning_rate")
    trusted: dict[str, Any] = {
        **_FIXED,
        "policy_class": cls.policy_aliases[policy],
        "observation_space": env.observation_space,
        "action_space": env.action_space,
        "learning_rate": lr if isinstance(lr, (int, float)) else 0.0,
        "lr_schedule": None,  # rebuilt from learning_rate in _setup_model
        "clip_range": 0.2,  # a float: PPO wraps it in a schedule; unused by predict
    }
    if policy_kwargs is not None:
        trusted["policy_kwargs"] = dict(policy_kwargs)
    stored_kwargs = data.get("policy_kwargs")
    # the network SB3 will build: the run's policy_kwargs, else the file's plain ones
    check_policy_kwargs(
        path, trusted.get("policy_kwargs", stored_kwargs if not _pickled(stored_kwargs) else None)
    )
    # The policy class and the spaces are always the trusted ones, pickled or not.
    custom: dict[str, Any] = {
        k: trusted[k] for k in ("policy_class", "observation_space", "action_space")
    }
    for key, entry in data.items():
        if not _pickled(entry):
            continue
        if key not in trusted:
            raise ConfigError(
                f"The model {path} has a pickled entry {key!r} that this loader has no trusted "
                "value for; refusing to unpickle it (model files are code: load only trusted files)"
            )
        custom[key] = trusted[key]
    # Plain JSON entries that would make SB3 act: an env id (handed to gym.make, which
    # imports its module) and the sizes it allocates buffers with (prediction needs none).
    for key, value in _INERT.items():
        if key in data:
            custom[key] = value
    if "policy_kwargs" in trusted and "policy_kwargs" in data:
        custom["policy_kwargs"] = trusted["policy_kwargs"]  # the run's, pickled or not
    _check_variable_names(path, blob, cls)
    if custom.get("lr_schedule", 0) is None:
        from stable_baselines3.common.utils import FloatSchedule

        custom["lr_schedule"] = FloatSchedule(float(trusted["learning_rate"]) or 0.0)
    try:
        model = cls.load(io.BytesIO(blob), env=None, device="cpu", custom_objects=custom)
    except pickle.UnpicklingError as exc:  # torch.load(weights_only=True) refused an object
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()  # torch's bold markup
        first = text.splitlines()[0] if text else repr(exc)
        raise ConfigError(
            f"The model {path} has a weights file (*.pth) with objects other than tensors; "
            f"refusing to unpickle it (model files are code: load only trusted files): {first}"
        ) from exc
    except (
        RuntimeError, ValueError, KeyError, TypeError, AssertionError, AttributeError,
        IndexError, EOFError, zipfile.BadZipFile,
    ) as exc:  # fmt: skip
        raise ConfigError(f"Cannot load the model {path} as {cls.__name__}: {exc}") from exc
    _check_torch_variables(path, model)
    return model


def _check_variable_names(path: pathlib.Path, blob: bytes, cls: Any) -> None:
    """Refuse extra tensors (``pytorch_variables.pth``) that the algorithm does not have.

    SB3 sets each listed name on the model (``recursive_setattr``) after the weights'
    shape check: a name such as ``policy.action_net.weight`` would replace a layer.
    """
    import torch

    with zipfile.ZipFile(io.BytesIO(blob)) as archive:
        if "pytorch_variables.pth" not in archive.namelist():
            return
        raw = archive.read("pytorch_variables.pth")
    try:
        variables = torch.load(io.BytesIO(raw), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch's restricted unpickler refused something
        first = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().splitlines()[:1]
        raise ConfigError(
            f"The model {path} has a weights file (*.pth) with objects other than tensors "
            "(pytorch_variables.pth); refusing to unpickle it (model files are code: load "
            f"only trusted files): {' '.join(first)}"
        ) from exc
    from stable_baselines3 import SAC

    allowed = {"log_ent_coef"} if issubclass(cls, SAC) else set()
    names = set(variables) if isinstance(variables, dict) else {"<not a mapping>"}
    unknown = sorted(names - allowed)
    if unknown:
        raise ConfigError(
            f"The model {path} sets tensors {unknown} that {cls.__name__} does not have "
            f"(allowed: {sorted(allowed)})"
        )


def _check_torch_variables(path: pathlib.Path, model: Any) -> None:
    """SB3 copies the file's extra tensors (SAC's ``log_ent_coef``) in without a shape check.

    Each must have the shape of the attribute it replaces in a model built from the
    trusted settings (SAC: one element), else the first prediction fails far from the
    file that caused it.
    """
    import torch

    for name in model._get_torch_save_params()[1]:
        value = model
        for part in name.split("."):
            value = getattr(value, part, None)
        if isinstance(value, torch.Tensor) and (value.ndim > 1 or value.numel() != 1):
            raise ConfigError(
                f"The model {path} sets {name} to a tensor of shape {tuple(value.shape)}; "
                f"{type(model).__name__} expects one element"
            )
        if isinstance(value, torch.Tensor) and not torch.isfinite(value).all():
            raise ConfigError(f"The model {path} sets {name} to a non-finite value")
