"""Core benchmark: latency and batch throughput of the bounds, Panda limits (7 joints).

Prints, in one run: (a) median latency of one call for 7 joints (object and
functional forms), (b) ns per joint for a batch of 10^6 x 7 states, (c) the same
for a plain per-joint Python loop over the algorithm (the shape of the paper's
code) as the baseline, and the ratios. Usage: ``python -m benchmarks.bench_core``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from safe_joint_env import AccelerationBounds, JointLimits, _kernel, acc_bounds, max_disturbance

PANDA = JointLimits(
    q_min=[-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    q_max=[2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    dq_max=[2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
    ddq_max=[15, 7.5, 10, 12.5, 15, 20, 20],
)
DT = 0.05


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def git_state() -> str:
    """The checkout's short commit and whether the library or benchmarks are modified.

    Read once per process (the first call; `main` functions call it first): a long
    run reports the commit its code came from, even if the checkout moves meanwhile.
    """
    global _GIT_STATE
    if _GIT_STATE is None:
        _GIT_STATE = _read_git_state()
    return _GIT_STATE


_GIT_STATE: str | None = None


def _read_git_state() -> str:
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "safe_joint_env", "envs", "benchmarks"],
            capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{rev}{' (dirty: ' + str(len(dirty.splitlines())) + ' files)' if dirty else ' (clean)'}"


def emit(lines: list[str], out: str | None) -> None:
    """Print a Markdown report and, with ``out``, write it there."""
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if out:
        with open(out, "w") as f:
            f.write(text)


def viable_states(rng, m, w):
    brake = PANDA.ddq_max - w
    q = rng.uniform(PANDA.q_min, PANDA.q_max, (m, 7))
    hi = np.minimum(PANDA.dq_max, np.sqrt(2 * brake * (PANDA.q_max - q)))
    lo = np.maximum(-PANDA.dq_max, -np.sqrt(2 * brake * (q - PANDA.q_min)))
    return q, lo + (hi - lo) * rng.uniform(0, 1, (m, 7))


def median_ns(fn, reps: int, inner: int = 1) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter_ns() - t0) / inner)
    return float(np.median(times))


def python_loop(q, dq, params, dt, naive):
    """Baseline: a per-joint loop in plain Python calling the same algorithm."""
    m, n = q.shape
    lo = np.empty((m, n))
    hi = np.empty((m, n))
    inv_dt = 1.0 / dt
    for i in range(m):
        for j in range(n):
            r = _kernel.py_joint_bounds(
                float(q[i, j]), float(dq[i, j]), params, j, dt, inv_dt, naive, False
            )
            lo[i, j], hi[i, j] = r[0], r[1]
    return lo, hi


def load_kernel_at(rev: str):
    """The ``_kernel`` module of git revision ``rev`` (a self-contained file before issue 9)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    src = subprocess.run(
        ["git", "show", f"{rev}:safe_joint_env/_kernel.py"],
        cwd=root, capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    path = pathlib.Path(tempfile.mkdtemp()) / f"kernel_{rev[:10]}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batch", type=int, default=1_000_000)
    ap.add_argument("--baseline-batch", type=int, default=10_000)
    ap.add_argument(
        "--kernel-rev",
        default=None,
        help="also time the batch kernel of this git revision in the same run (e.g. 7f60a21)",
    )
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    w = max_disturbance(PANDA, DT)
    bounds = AccelerationBounds(PANDA, DT, w)
    q1, dq1 = viable_states(rng, 1, w)
    q1, dq1 = q1[0], dq1[0]
    acc_bounds(q1, dq1, PANDA, DT, w)  # warm the functional form's cache

    lat_obj = median_ns(lambda: bounds(q1, dq1), 50, 2000)
    lat_fun = median_ns(lambda: acc_bounds(q1, dq1, PANDA, DT, w), 50, 2000)
    lat_py = median_ns(
        lambda: python_loop(q1[None], dq1[None], bounds._kparams, DT, False), 20, 200
    )

    qb, dqb = viable_states(rng, args.batch, w)
    bounds(qb[:100_000], dqb[:100_000])  # compile / warm the threaded kernel
    batch = median_ns(lambda: bounds(qb, dqb), 7) / qb.size
    lo = np.empty_like(qb)
    hi = np.empty_like(qb)
    batch_out = median_ns(lambda: bounds(qb, dqb, out=(lo, hi)), 7) / qb.size
    batch_fun = median_ns(lambda: acc_bounds(qb, dqb, PANDA, DT, w_max=w), 7) / qb.size
    qx = rng.uniform(PANDA.q_min, PANDA.q_max, (args.batch, 7))
    dqx = rng.uniform(-PANDA.dq_max, PANDA.dq_max, (args.batch, 7))
    batch_x = median_ns(lambda: bounds(qx, dqx), 7) / qx.size
    serial = (
        median_ns(lambda: _kernel.bounds_loop(qb, dqb, bounds._kparams, DT, None, lo, hi), 7)
        / qb.size
    )
    old = None
    if args.kernel_rev:
        k_old = load_kernel_at(args.kernel_rev)
        p5 = np.ascontiguousarray(bounds._params)
        k_old.bounds_loop(qb[:1000], dqb[:1000], p5, DT, False, lo[:1000], hi[:1000])
        k_old.bounds_loop_parallel(qb[:1000], dqb[:1000], p5, DT, False, lo[:1000], hi[:1000])
        old = (
            median_ns(lambda: k_old.bounds_loop_parallel(qb, dqb, p5, DT, False, lo, hi), 7)
            / qb.size,
            median_ns(lambda: k_old.bounds_loop(qb, dqb, p5, DT, False, lo, hi), 7) / qb.size,
        )
        new_par = (
            median_ns(
                lambda: _kernel.bounds_loop_parallel(qb, dqb, bounds._kparams, DT, None, lo, hi), 7
            )
            / qb.size
        )
    nb = args.baseline_batch
    base = median_ns(lambda: python_loop(qb[:nb], dqb[:nb], bounds._kparams, DT, False), 3) / (
        nb * 7
    )

    print(f"# Core benchmark (Panda limits, dt={DT} s, w_max=max_disturbance)")
    print(f"machine: {machine()}; numba compiled: {_kernel.COMPILED}")
    print()
    print("| measure | value | baseline (plain Python per-joint loop) | ratio |")
    print("|---|---|---|---|")
    print(f"| (a) one call, 7 joints, `AccelerationBounds(...)(q, dq)` | {lat_obj / 1e3:.2f} us "
          f"| {lat_py / 1e3:.1f} us | {lat_py / lat_obj:.0f}x |")  # fmt: skip
    print(f"| (a) one call, 7 joints, `acc_bounds(q, dq, ...)` | {lat_fun / 1e3:.2f} us "
          f"| {lat_py / 1e3:.1f} us | {lat_py / lat_fun:.0f}x |")  # fmt: skip
    print(f"| (b) batch {args.batch:.0e} x 7, viable states | {batch:.2f} ns/joint "
          f"| {base:.0f} ns/joint | {base / batch:.0f}x |")  # fmt: skip
    print(f"| (b) same, into preallocated `out=(lower, upper)` | {batch_out:.2f} ns/joint "
          f"| {base:.0f} ns/joint | {base / batch_out:.0f}x |")  # fmt: skip
    print(f"| (b) same, functional `acc_bounds(q, dq, limits, dt, w_max=w)` | {batch_fun:.2f} "
          f"ns/joint | the object call: {batch:.2f} ns/joint | {batch_fun / batch:.2f}x |")  # fmt: skip
    print(f"| (b) batch {args.batch:.0e} x 7, uniform in the feasible box | {batch_x:.2f} ns/joint "
          f"| | |")  # fmt: skip
    print(f"| (b) same, single-threaded kernel | {serial:.2f} ns/joint | {base:.0f} ns/joint "
          f"| {base / serial:.0f}x |")  # fmt: skip
    if old is not None:
        print(f"| kernel of {args.kernel_rev}, threaded / serial (same run) | {old[0]:.2f} / "
              f"{old[1]:.2f} ns/joint | this kernel: {new_par:.2f} / {serial:.2f} ns/joint "
              f"| {new_par / old[0]:.2f}x / {serial / old[1]:.2f}x |")  # fmt: skip
    print()
    print("targets: (a) <= 5 us, (b) <= 10 ns/joint")


if __name__ == "__main__":
    main()
