"""Soak test of the float32 screen: every box it certifies lies inside the float64 box.

For the test suite's limit sets plus ``--sets`` random extreme ones (1-8 joints, ranges
1e-3..1e4 rad, dt 1e-4..0.5 s), at no, half and full admissible disturbance, float32
states of every kind: wide random (outside the limits too), viable, exactly on the
kernel's edges, at the vertex branch of Alg. 1 (``dq >= 0`` within a few steps of the
limit, and the mirror), each rounded to float32 and moved 0-5 times by one ulp. The
screen (``safe_joint_env.torch._screen``, compiled graphs' path, run eagerly) is
compared with the float64 evaluation (eager's path):

- a state the screen certifies must be viable and certified there, with a box inside
  the float64 box (which is exactly safe: ``tests/torch/test_float32.py``);
- every other state must get the float64 evaluation's box, bit for bit.

Prints the counts every 10 sets and exits 1 on any failure. Not a test (it takes
minutes); ``tests/torch/test_float32.py`` runs the exact-arithmetic checks.
Usage: ``python -m benchmarks.soak_screen [--seed 2] [--sets 40] [--states 4000]``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Iterator

import numpy as np
import torch

from safe_joint_env import JointLimits
from safe_joint_env.errors import Float32LimitWarning
from safe_joint_env.torch import AccelerationBounds, _screen
from tests.torch._states import cases, extreme_limits, states, straddle_f32, w_levels


def limit_sets(rng: np.random.Generator, sets: int) -> Iterator[tuple[JointLimits, float]]:
    for _, lim, dt in cases():
        yield lim, dt
    for _ in range(sets):
        yield extreme_limits(rng, n=int(rng.integers(1, 9)))


def sample(rng: np.random.Generator, lim: JointLimits, dt: float, w: np.ndarray, m: int):
    """float32 states (3 m, n): `states`, and vertex-branch states on both sides."""
    q, dq = states(rng, lim, w, m)
    dqv = rng.uniform(0.0, 1.0, (m, lim.n)) * lim.dq_max
    qv = lim.q_max - rng.uniform(0.0, 3.0, (m, lim.n)) * dqv * dt
    q = np.clip(np.concatenate([q, qv, -qv]), -3e38, 3e38)
    dq = np.concatenate([dq, dqv, -dqv])
    q32, dq32 = straddle_f32(q, rng), straddle_f32(dq, rng)
    for _ in range(int(rng.integers(0, 5))):
        q32 = straddle_f32(q32.astype(np.float64), rng)
        dq32 = straddle_f32(dq32.astype(np.float64), rng)
    return torch.from_numpy(q32), torch.from_numpy(dq32)


def check(lim: JointLimits, dt: float, w: np.ndarray, q: torch.Tensor, dq: torch.Tensor):
    """``(joint states, screened, failures, first failure or None)``."""
    screen = AccelerationBounds(lim, dt, w)
    if screen._screen is None:  # limits too extreme for the screen: float64 serves all
        return q.numel(), 0, 0, None
    screen._screen_every_state()
    ref = AccelerationBounds(lim, dt, w)
    ref._screen = None
    d64, d32 = ref.detail(q, dq), screen.detail(q, dq)
    low, high, ok = (x.t() for x in _screen.screened_box(q.t(), dq.t(), screen._screen))
    lo = torch.where(ok, low, d32.lower)
    hi = torch.where(ok, high, d32.upper)
    outside = (lo < d64.lower) | (hi > d64.upper) | (lo > hi)
    bad = ok & (outside | ~d64.certified | ~d64.viable)
    other = ~ok & ((lo != d64.lower) | (hi != d64.upper))
    bad = bad | other
    first = None
    if bad.any():
        i, j = (int(x) for x in torch.nonzero(bad)[0])
        first = (
            f"joint {j} of {lim!r}, dt={dt!r}, w={float(w[j])!r}: q={float(q[i, j])!r}, "
            f"dq={float(dq[i, j])!r}, screened={bool(ok[i, j])}: box "
            f"[{float(lo[i, j])!r}, {float(hi[i, j])!r}] against float64's "
            f"[{float(d64.lower[i, j])!r}, {float(d64.upper[i, j])!r}]"
        )
    return q.numel(), int(ok.sum()), int(bad.sum()), first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--sets", type=int, default=40, help="random extreme limit sets")
    ap.add_argument("--states", type=int, default=4000, help="states per kind and level")
    args = ap.parse_args()
    warnings.simplefilter("ignore", Float32LimitWarning)
    rng = np.random.default_rng(args.seed)
    total = screened = failures = 0
    for k, (lim, dt) in enumerate(limit_sets(rng, args.sets)):
        for w in w_levels(lim, dt):
            n, s, f, first = check(lim, dt, w, *sample(rng, lim, dt, w, args.states))
            total, screened, failures = total + n, screened + s, failures + f
            if first is not None:
                print(f"FAIL {first}", flush=True)
        if k % 10 == 0:
            print(f"set {k}: {total} joint states, {screened} screened, {failures} failures")
    print(
        f"seed {args.seed}: {total} float32 joint states, {screened} screened "
        f"({screened / max(total, 1):.1%}), {failures} failures"
    )
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
