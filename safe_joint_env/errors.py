"""Exception hierarchy of safe_joint_env.

Every error raised for bad input is a `ValueError` subclass (or a plain
`TypeError` for wrong types), so ``except ValueError`` keeps working for
callers who do not care about the finer classes.
"""

from __future__ import annotations

import importlib.util

from gymnasium.error import DependencyNotInstalled

__all__ = [
    "DisturbanceError",
    "ExtraNotInstalled",
    "Float32LimitWarning",
    "JointLimitsError",
    "PaperRecoveryWarning",
    "SafeJointError",
    "StateError",
    "TorqueLimitError",
]


class SafeJointError(ValueError):
    """Base class of the project's input errors."""


class JointLimitsError(SafeJointError):
    """Malformed joint limits (shape, non-finite value, empty range, ...)."""


class StateError(SafeJointError):
    """Malformed joint state (shape or non-finite value) or time step."""


class DisturbanceError(SafeJointError):
    """Disturbance bound that is negative, malformed or past the admissible maximum."""


class TorqueLimitError(SafeJointError):
    """No positive acceleration limit keeps the required torque within ``tau_max``.

    Raised by `safe_joint_env.envs.certify_ddq_max` (e.g. gravity alone needs more).
    """


class Float32LimitWarning(UserWarning):
    """A float32 shield got a ``ddq_max`` that float32 does not represent.

    At the kernel's very edge its braking end is then the float32 just below
    ``ddq_max``, a hair weaker than the exact one (``command_slack``). Give float32
    values (e.g. ``np.float32(0.9)``) to remove the case.
    """


class PaperRecoveryWarning(UserWarning):
    """``recovery="paper"`` (Alg. 4 verbatim) can break the velocity limit outside the kernel."""


#: The modules each optional extra of the package installs (what ``missing_extra`` checks).
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "envs": ("mujoco", "imageio"),
    "train": ("yaml", "stable_baselines3", "torch", "matplotlib", "tensorboard", "tqdm", "rich"),
    "video": ("imageio", "imageio_ffmpeg"),
    "ray": ("ray",),
}


def install_hint(extra: str) -> str:
    """The pip command that installs ``extra``."""
    return f'pip install "safe-joint-env[{extra}]"'


class ExtraNotInstalled(DependencyNotInstalled, ImportError):
    """A part of the package whose optional extra is not installed.

    A Gymnasium ``DependencyNotInstalled`` (as Gymnasium raises for its own extras) and
    an ``ImportError``; the message names the extra and the pip command.
    """

    def __init__(self, what: str, extra: str, module: str | None = None) -> None:
        self.extra = extra
        self.module = module
        why = f" (no module named {module!r})" if module else ""
        super().__init__(f"{what} needs the {extra!r} extra{why}: {install_hint(extra)}")


def missing_module(extra: str) -> str | None:
    """The first module of ``extra`` that cannot be imported, or None (no import is run)."""
    for module in EXTRA_MODULES[extra]:
        try:
            if importlib.util.find_spec(module) is None:
                return module
        except (ImportError, ValueError):
            return module
    return None


def require_extra(what: str, extra: str) -> None:
    """Raise `ExtraNotInstalled` when a module of ``extra`` is missing."""
    module = missing_module(extra)
    if module is not None:
        raise ExtraNotInstalled(what, extra, module)
