"""`ShieldConfig`: the settings of a shield, validated once, shared by every adapter.

The per-env shield (`JointLimitShield`), the Gymnasium vector shield
(`VectorJointLimitShield`) and the training runs (``safe_joint_env.train``) take the same
settings; each takes a `ShieldConfig` (or builds one from its keywords), so the checks
live here only.
What the env provides (limits, ``dt``, the joint state, the action maps) is not a
setting: the adapters find it in the env.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from safe_joint_env.bounds import BOUNDS, METHODS, DisturbanceBound, Method, w_max_array
from safe_joint_env.errors import SafeJointError

__all__ = [
    "INFO_MODES",
    "INVALID_ACTION_MODES",
    "PROJECTIONS",
    "InfoMode",
    "InvalidActionMode",
    "Projection",
    "ShieldConfig",
    "check_penalty",
    "config_from",
]

Projection = Literal["clip", "scale"]
PROJECTIONS: tuple[str, ...] = ("clip", "scale")
InvalidActionMode = Literal["raise", "brake"]
INVALID_ACTION_MODES: tuple[str, ...] = ("raise", "brake")
InfoMode = Literal["full", "lean"]
INFO_MODES: tuple[str, ...] = ("full", "lean")


@dataclasses.dataclass(frozen=True)
class ShieldConfig:
    """How a shield computes its box, projects the action and reports (frozen, validated).

    Args:
        w_max: Disturbance bound, rad/s^2: a number or one per joint (stored as a float
            or a tuple of floats); 0 = nominal shield. Its range and shape are checked
            where a shield binds the config to an env's limits (`AccelerationBounds`:
            ``0 <= w_max <= max_disturbance``).
        method: ``"viability"`` (the paper) or ``"naive"`` (Eq. 2).
        projection: ``"clip"`` clips the commanded acceleration into [lower, upper];
            ``"scale"`` maps the whole action box affinely onto [lower, upper].
        bound: ``"paper"`` or ``"multistep"``: which ``max_disturbance`` caps ``w_max``.
        on_invalid_action: ``"raise"`` (``ValueError``) or ``"brake"`` (the box's
            strongest deceleration) for a non-finite action.
        intervention_penalty: ``k >= 0``: the reward is reduced by
            ``k * shield_correction**2``.
        info: ``"full"`` (every ``shield_*`` key) or ``"lean"`` (the scalar keys and the
            applied action: what training reads).

    Raises:
        SafeJointError: (a ``ValueError``) an unknown name or a bad penalty, naming the
            field and the value.
        TypeError: ``w_max`` is not a number or an array of numbers.

    Example:
        >>> cfg = ShieldConfig(w_max=0.5, projection="scale", info="lean")
        >>> cfg.replace(w_max=0.0).w_max, cfg.projection
        (0.0, 'scale')
    """

    w_max: float | tuple[float, ...] = 0.0
    method: Method = "viability"
    projection: Projection = "clip"
    bound: DisturbanceBound = "paper"
    on_invalid_action: InvalidActionMode = "raise"
    intervention_penalty: float = 0.0
    info: InfoMode = "full"

    def __post_init__(self) -> None:
        for name, allowed in (
            ("method", METHODS),
            ("projection", PROJECTIONS),
            ("bound", BOUNDS),
            ("on_invalid_action", INVALID_ACTION_MODES),
            ("info", INFO_MODES),
        ):
            value = getattr(self, name)
            if not isinstance(value, str) or value not in allowed:
                raise SafeJointError(f"Expected {name} to be one of {allowed}, got {value!r}")
        object.__setattr__(self, "w_max", _w_max_value(self.w_max))
        k = check_penalty(self.intervention_penalty)
        object.__setattr__(self, "intervention_penalty", k)

    def replace(self, **changes: Any) -> ShieldConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def brake(self) -> bool:
        """Whether a non-finite action is braked (``on_invalid_action == "brake"``)."""
        return self.on_invalid_action == "brake"

    @property
    def scale(self) -> bool:
        """Whether the projection is ``"scale"``."""
        return self.projection == "scale"


def check_penalty(
    value: Any,
    name: str = "intervention_penalty",
    error: type[Exception] = SafeJointError,
    types: tuple[type, ...] = (int, float, np.integer, np.floating),
) -> float:
    """An intervention penalty as a float: a finite number ``>= 0`` of ``types``.

    Raises:
        error: naming ``name`` and the value (an int beyond float's range is infinite).
    """
    if isinstance(value, bool) or not isinstance(value, types):
        raise error(f"Expected {name} to be a number >= 0, got {value!r}")
    try:
        k = float(value)
    except OverflowError:
        k = math.inf
    if not (math.isfinite(k) and k >= 0):
        raise error(f"Expected {name} to be finite and >= 0, got {k!r}")
    return k


def _w_max_value(w: ArrayLike) -> Any:
    """``w`` as a float (a number) or nested tuples of floats (an array), values unchecked.

    The range (finite, ``>= 0``, at most ``max_disturbance``) and the shape ``(n,)`` need
    the limits: `AccelerationBounds` checks them where a shield binds the config to an env.
    """
    arr = w_max_array(w)
    if arr.ndim == 0:
        return float(arr)
    return _tuples(arr.tolist())


def _tuples(x: Any) -> Any:
    return tuple(_tuples(v) for v in x) if isinstance(x, list) else x


_DEFAULTS: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(ShieldConfig)}


def _is_default(name: str, value: Any) -> bool:
    d = _DEFAULTS[name]
    if isinstance(d, str):
        return isinstance(value, str) and value == d
    return type(value) in (int, float) and value == d


def config_from(config: ShieldConfig | None, who: str, **settings: Any) -> ShieldConfig:
    """The adapters' settings: ``config``, or a `ShieldConfig` of the keyword ``settings``.

    Raises:
        TypeError: ``config`` is not a `ShieldConfig`, or it comes with a keyword setting
            that differs from its default (one place for the settings, not two).
    """
    if config is None:
        return ShieldConfig(**settings)
    if not isinstance(config, ShieldConfig):
        raise TypeError(f"{who}: expected config to be a ShieldConfig, got {type(config).__name__}")
    given = [k for k, v in settings.items() if not _is_default(k, v)]
    if given:
        raise TypeError(
            f"{who}: got a config and the settings {given}: give them in one place "
            "(config.replace(...) makes a changed copy)"
        )
    return config
