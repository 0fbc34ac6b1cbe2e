"""The reaching task of `ReachEnv`: where targets come from, the reward, and success.

Independent of how the arm moves (``envs/_dynamics.py``) and of what the action means
(``ModeActionMap``). Measurements behind the defaults: docs/tasks.md.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from typing import Any, Literal

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safe_joint_env import JointLimits

__all__ = [
    "NEAR_LIMIT_BAND",
    "REWARD_TYPES",
    "ReachTask",
    "TargetSampler",
    "distance",
    "finite_range",
    "info_term",
]

RewardType = Literal["dense", "sparse"]
REWARD_TYPES: tuple[str, ...] = ("dense", "sparse")
#: Width of the band at each end of a joint's range that counts as "near a limit".
NEAR_LIMIT_BAND = 0.1


def finite_range(lim: JointLimits) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sampling range per joint: the limits, or [-pi, pi] where a side is unlimited."""
    lo = np.where(np.isfinite(lim.q_min), lim.q_min, np.minimum(-np.pi, lim.q_max - 2 * np.pi))
    hi = np.where(np.isfinite(lim.q_max), lim.q_max, np.maximum(np.pi, lo + 2 * np.pi))
    return lo, hi


def distance(a: ArrayLike, b: ArrayLike) -> Any:
    """Euclidean distance over the last axis, m: one rounding for single and batched goals.

    ``np.linalg.norm`` rounds a lone vector (a BLAS dot product) differently from the rows
    of a batch (a reduction); the step reward must equal `ReachEnv.goal_reward`
    bitwise (SB3's goal-env check), so both use this explicit, ordered sum of squares.
    """
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if diff.ndim == 1:  # one goal: the same operations on Python floats (IEEE doubles)
        acc = 0.0
        for x in diff.tolist():
            acc = acc + x * x
        return math.sqrt(acc)
    sq = diff * diff
    total = sq[..., 0].copy() if sq.shape[-1] else np.zeros(sq.shape[:-1])
    for k in range(1, sq.shape[-1]):
        total = total + sq[..., k]
    return np.sqrt(total)


def has_term(info: Any, key: str) -> bool:
    """Whether ``info`` (one dict, or an array/list of them) has ``key`` in every dict."""
    if info is None:
        return False
    if isinstance(info, Mapping):
        return key in info
    infos = np.asarray(info, dtype=object).ravel()
    return all(isinstance(i, Mapping) and key in i for i in infos)


def describe_info(info: Any) -> str:
    """A short description of ``info`` for error messages."""
    if info is None:
        return "None"
    if isinstance(info, Mapping):
        return f"a dict with keys {sorted(info)}"
    return f"{np.asarray(info, dtype=object).size} infos, some without it"


def info_term(info: Any, key: str, shape: tuple[int, ...]) -> Any:
    """``info[key]`` for one info dict, or the array of them for an array/list of dicts."""
    if info is None:
        return 0.0
    if isinstance(info, Mapping):
        return info.get(key, 0.0)
    vals = np.array([float(i.get(key, 0.0)) for i in np.asarray(info, dtype=object).ravel()])
    return vals.reshape(shape) if vals.size == int(np.prod(shape)) else vals


class ReachTask:
    """Reward and success of a reach; also counts the episode's successes.

    Reward: ``reward_dist + reward_ctrl + reward_success``. ``"dense"``: ``reward_dist =
    -distance`` (m) and ``reward_success = success_bonus`` on arrivals (see below);
    ``"sparse"`` (panda-gym's): ``reward_dist = -1`` unless arrived, ``reward_success =
    0``. ``reward_ctrl = -effort_weight * ||acc / ddq_max||^2``. ``terminate_on_success``
    ends the episode after ``success_steps`` arrivals in a row.

    A step is successful (``is_success``) when the distance is below
    ``success_threshold``. With ``stop_speed`` the task asks for more than passing: only
    an *arrival*, a successful step with the arm stopped (every joint's ``|dq| / dq_max``,
    the largest being the step's ``speed``, at most ``stop_speed``), earns the success
    reward and counts toward ``success_steps``. None: every successful step is an arrival.
    """

    def __init__(
        self,
        reward_type: str,
        success_threshold: float,
        effort_weight: float,
        success_bonus: float,
        terminate_on_success: bool,
        success_steps: int,
        stop_speed: float | None = None,
    ) -> None:
        if reward_type not in REWARD_TYPES:
            raise ValueError(
                f"Expected reward_type to be one of {REWARD_TYPES}, got {reward_type!r}"
            )
        if not (np.isfinite(success_threshold) and success_threshold > 0):
            raise ValueError(f"Expected success_threshold > 0 (m), got {success_threshold}")
        if (
            isinstance(success_steps, bool)
            or not isinstance(success_steps, (int, np.integer))
            or success_steps < 1
        ):
            raise ValueError(f"Expected success_steps to be an integer >= 1, got {success_steps!r}")
        if stop_speed is not None and not (
            isinstance(stop_speed, numbers.Real)
            and not isinstance(stop_speed, (bool, np.bool_))
            and np.isfinite(stop_speed)
            and stop_speed > 0
        ):
            raise ValueError(
                f"Expected stop_speed > 0 (a share of dq_max) or None, got {stop_speed!r}"
            )
        self.reward_type = reward_type
        self.stop_speed = None if stop_speed is None else float(stop_speed)
        self.success_threshold = float(success_threshold)
        self.effort_weight = float(effort_weight)
        self.success_bonus = float(success_bonus)
        self.terminate_on_success = bool(terminate_on_success)
        self.success_steps = int(success_steps)
        self.ever_success = False
        self.streak = 0

    def arrived(self, d: Any, speed: Any) -> Any:
        """Whether distances ``d`` (m) at speeds ``speed`` (largest ``|dq| / dq_max``) arrive."""
        success = d < self.success_threshold
        if self.stop_speed is None:
            return success
        return success & (speed <= self.stop_speed)

    def goal_terms(self, d: Any, speed: Any = 0.0) -> tuple[Any, Any]:
        """``(reward_dist, reward_success)`` for distances ``d`` (m) and speeds ``speed``.

        One formula for the step and for `ReachEnv.goal_reward`; ``speed`` (the largest
        ``|dq| / dq_max``) matters only with ``stop_speed``.
        """
        success = self.arrived(d, speed)
        if self.reward_type == "dense":
            return -d, np.where(success, self.success_bonus, 0.0)
        return np.where(success, 0.0, -1.0), np.zeros_like(d)

    def start(self) -> None:
        """A new episode: no success yet."""
        self.ever_success = False
        self.streak = 0

    def record(self, dist: float, speed: float) -> tuple[bool, bool]:
        """``(success, done)`` for this step's ``dist`` (m) and ``speed``; counts arrivals."""
        success = dist < self.success_threshold
        self.ever_success = self.ever_success or success
        self.streak = self.streak + 1 if self.arrived(dist, speed) else 0
        return success, self.terminate_on_success and self.streak >= self.success_steps


class TargetSampler:
    """Draws target joint configurations (the target is their end-effector position).

    Each joint is drawn in the central ``target_fraction`` (at most 0.8) of its range;
    with probability ``near_limit_fraction`` one joint, chosen at random, is drawn in the
    outer `NEAR_LIMIT_BAND` of its range next to one of its limits instead. ``None``
    draws every joint over its full range. Draws that ``acceptable`` refuses are redrawn.
    """

    def __init__(self, near_limit_fraction: float | None, target_fraction: float) -> None:
        if near_limit_fraction is not None and not 0.0 <= near_limit_fraction <= 1.0:
            raise ValueError(
                f"Expected near_limit_fraction in [0, 1] or None, got {near_limit_fraction}"
            )
        if not 0.0 < target_fraction <= 1.0 - 2 * NEAR_LIMIT_BAND:
            raise ValueError(
                f"Expected target_fraction in (0, {1.0 - 2 * NEAR_LIMIT_BAND:g}], got {target_fraction}"
            )
        self.near_limit_fraction = near_limit_fraction
        self.target_fraction = float(target_fraction)

    def sample(
        self,
        rng: np.random.Generator,
        limits: JointLimits,
        acceptable: Callable[[NDArray[np.float64]], bool],
    ) -> NDArray[np.float64]:
        """A target configuration, rad, (n,), redrawn until ``acceptable`` (1000 draws)."""
        lo, hi = finite_range(limits)
        band = NEAR_LIMIT_BAND * (hi - lo)
        mid, half = 0.5 * (lo + hi), 0.5 * self.target_fraction * (hi - lo)
        p = self.near_limit_fraction
        for _ in range(1000):
            if p is None:
                q = rng.uniform(lo, hi)
            else:
                q = rng.uniform(mid - half, mid + half)
                if rng.random() < p:
                    j = int(rng.integers(limits.n))
                    if rng.random() < 0.5:
                        q[j] = rng.uniform(lo[j], lo[j] + band[j])
                    else:
                        q[j] = rng.uniform(hi[j] - band[j], hi[j])
            if acceptable(q):
                return q
        raise RuntimeError(
            "No acceptable target in 1000 draws: min_target_height or the self-collision "
            "filter rejects (nearly) every configuration"
        )

    @staticmethod
    def near_limit(q: NDArray[np.float64], limits: JointLimits) -> bool:
        """Whether a joint of ``q`` lies within `NEAR_LIMIT_BAND` of its range from a limit."""
        lo, hi = finite_range(limits)
        frac = (q - lo) / (hi - lo)
        return bool(((frac < NEAR_LIMIT_BAND) | (frac > 1.0 - NEAR_LIMIT_BAND)).any())


# ------------------------------------------------------------- self-collision filter
def collision_filter(
    model: mujoco.MjModel, qadr: NDArray[np.intp], q_ref: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Geom pairs that count as a self-collision: ``(ngeom, ngeom)`` bool.

    Ignored: geoms that cannot collide (``contype``/``conaffinity``), pairs on bodies at
    most two joints apart along the kinematic tree (neighbouring links whose collision
    shapes overlap by design), and pairs already in contact at ``q_ref``.
    """
    nb = model.nbody
    parent = model.body_parentid
    jnt = model.body_jntnum

    def ancestors(b: int) -> list[int]:
        out = [b]
        while b != 0:
            b = int(parent[b])
            out.append(b)
        return out

    chains = [ancestors(b) for b in range(nb)]
    joints_apart = np.zeros((nb, nb), dtype=np.int64)
    for a in range(nb):
        for b in range(a + 1, nb):
            common = next(x for x in chains[a] if x in chains[b])
            k = sum(int(jnt[x]) for x in chains[a][: chains[a].index(common)])
            k += sum(int(jnt[x]) for x in chains[b][: chains[b].index(common)])
            joints_apart[a, b] = joints_apart[b, a] = k
    gb = model.geom_bodyid
    can = (model.geom_contype[:, None] & model.geom_conaffinity[None, :]) | (
        model.geom_conaffinity[:, None] & model.geom_contype[None, :]
    )
    pairs = (can != 0) & (joints_apart[gb[:, None], gb[None, :]] > 2)
    for g1, g2 in contacts(model, qadr, q_ref):
        pairs[g1, g2] = pairs[g2, g1] = False
    return pairs


def _contact_geoms(
    model: mujoco.MjModel,
    qadr: NDArray[np.intp],
    q: NDArray[np.float64],
    data: mujoco.MjData | None = None,
) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """``(geom1, geom2)`` of the contacts at joint positions ``q`` (contacts enabled for the query).

    The other joints stay at the model's ``qpos0``. ``data`` is a scratch ``MjData`` of
    ``model`` to reuse (allocating one costs more than the query); None: a new one.
    """
    if data is None:
        data = mujoco.MjData(model)
    else:
        data.qpos[:] = model.qpos0
    data.qpos[qadr] = q
    flag = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    saved = model.opt.disableflags
    model.opt.disableflags = saved & ~flag
    try:
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
    finally:
        model.opt.disableflags = saved
    c = data.contact
    return np.array(c.geom1), np.array(c.geom2)


def contacts(
    model: mujoco.MjModel, qadr: NDArray[np.intp], q: NDArray[np.float64]
) -> list[tuple[int, int]]:
    """Geom pairs in contact at joint positions ``q`` (contacts enabled for the query only)."""
    g1, g2 = _contact_geoms(model, qadr, q)
    return list(zip(g1.tolist(), g2.tolist(), strict=True))


def in_self_collision(
    model: mujoco.MjModel,
    pairs: NDArray[np.bool_],
    qadr: NDArray[np.intp],
    q: NDArray[np.float64],
    data: mujoco.MjData,
) -> bool:
    """Whether a filtered geom pair touches at ``q`` (``data``: a scratch ``MjData`` of ``model``)."""
    g1, g2 = _contact_geoms(model, qadr, q, data)
    return bool(pairs[g1, g2].any())
