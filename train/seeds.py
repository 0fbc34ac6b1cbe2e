"""The seeding protocol of every run: tuning and test seeds, disjoint streams.

A run's ``seed`` owns its random streams, and no two runs share one (docs/training.md,
"Seeds"):

- training env ``i`` of a run with seed ``s`` resets from the stream ``1000 * s + i``
  (``i < MAX_ENVS``), so seeds ``s`` and ``s + 1`` share no env (SB3's ``make_vec_env``
  gives env ``i`` the seed ``s + i``: seed ``s``'s env 1 is seed ``s + 1``'s env 0);
- evaluation episode ``k`` resets with ``EVAL_BASE + 1000 * s + k``
  (``k < MAX_EVAL_EPISODES``): never a training stream, and the same episodes for every
  shield setting of that seed (paired comparisons);
- the evaluation during training (``--eval-freq``) has the stream ``CALLBACK_BASE + s``.

``TUNING_SEEDS`` are for choosing hyperparameters; ``TEST_SEEDS`` report the headline and
run only the packaged configurations (`safe_joint_env.train.config.check_seed_use`).

Example:
    >>> train_env_seed(2, 3), eval_seed(2), callback_eval_seed(2)
    (2003, 1000002000, 2000000002)
"""

from __future__ import annotations

__all__ = [
    "CALLBACK_BASE",
    "EVAL_BASE",
    "MAX_ENVS",
    "MAX_EVAL_EPISODES",
    "MAX_RUN_SEED",
    "TEST_SEEDS",
    "TUNING_SEEDS",
    "callback_eval_seed",
    "eval_seed",
    "train_env_seed",
]

#: Seeds for tuning hyperparameters, rewards and env options.
TUNING_SEEDS: tuple[int, ...] = (0, 1, 2)
#: Seeds of the reported results; never used while tuning.
TEST_SEEDS: tuple[int, ...] = (100, 101, 102, 103, 104)
#: Streams per run seed (training envs, evaluation episodes).
STREAMS = 1000
MAX_ENVS = STREAMS
MAX_EVAL_EPISODES = STREAMS
#: Largest run seed: every stream stays below 2**31.
MAX_RUN_SEED = 10**6 - 1
EVAL_BASE = 10**9
CALLBACK_BASE = 2 * 10**9


def train_env_seed(seed: int, i: int = 0) -> int:
    """The reset seed of training env ``i`` of a run with ``seed``."""
    return STREAMS * int(seed) + int(i)


def eval_seed(seed: int) -> int:
    """The seed of the first evaluation episode of a run with ``seed`` (then +1 each)."""
    return EVAL_BASE + STREAMS * int(seed)


def callback_eval_seed(seed: int) -> int:
    """The seed of the training-time evaluation env (``--eval-freq``) of a run."""
    return CALLBACK_BASE + int(seed)
