"""Torch benchmark: the batched box in torch next to the numba batch, and float32 tightening.

In one run, on the device given (default: CUDA when available, else CPU):

(a) median time of one call for 4096 x 7 and 65536 x 7 Panda states: torch float32
    (certified: compiled graphs screen in float32 and evaluate the rest in float64,
    next to the float64 evaluation of every state; and uncertified for reference) and
    float64, eager and
    ``torch.compile(fullgraph=True)``, next to the numba batch
    (``safe_joint_env.AccelerationBounds`` with ``out=``, float64, on the CPU), with
    the ratios torch / numba; on uniform states in the kernel, then on the states of a
    shielded float32 closed loop under the worst-case disturbance (joints on the
    kernel's edge: the states the float32 screen leaves to float64);
(b) how much the float32 certification shrinks the box: the relative width lost
    (``1 - width32 / width_exact``) over certified boxes (median, 99th percentile,
    max), the share of non-certified boxes and how many of those leave the exact box,
    for uniform states in the kernel and for states exactly on its edges.

Not a test: figures are printed (and written as Markdown with ``--out``).
Usage: ``python -m benchmarks.bench_torch [--out results/benchmarks/bench_torch.md]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

from benchmarks.bench_core import PANDA, emit, git_state, machine
from safe_joint_env import AccelerationBounds as NpBounds
from safe_joint_env import JointLimits, max_disturbance
from safe_joint_env.torch import AccelerationBounds, _screen

DT = 0.05
SIZES = (4096, 65536)


def numba_threads() -> str:
    try:
        import numba

        return str(numba.config.NUMBA_NUM_THREADS)
    except ImportError:  # pragma: no cover
        return "n/a"


def viable_states(rng: np.random.Generator, lim: JointLimits, w: np.ndarray, m: int):
    """Uniform positions, velocities uniform in the robust kernel at that position."""
    brake = lim.ddq_max - w
    q = rng.uniform(lim.q_min, lim.q_max, (m, lim.n))
    hi = np.minimum(lim.dq_max, np.sqrt(2 * brake * (lim.q_max - q)))
    lo = np.maximum(-lim.dq_max, -np.sqrt(2 * brake * (q - lim.q_min)))
    return q, lo + (hi - lo) * rng.uniform(0, 1, (m, lim.n))


def edge_states(rng: np.random.Generator, lim: JointLimits, w: np.ndarray, m: int):
    """On the kernel's edges: dq = +-sqrt(2 brake d) (capped at dq_max), q at a limit."""
    brake = lim.ddq_max - w
    q = rng.uniform(lim.q_min, lim.q_max, (m, lim.n))
    up = rng.uniform(size=(m, lim.n)) < 0.5
    d = np.where(up, lim.q_max - q, q - lim.q_min)
    v = np.minimum(np.sqrt(2 * brake * d), lim.dq_max)
    dq = np.where(up, v, -v)
    at = rng.uniform(size=(m, lim.n)) < 0.2
    q = np.where(at, np.where(up, lim.q_max, lim.q_min), q)
    dq = np.where(at, 0.0, dq)
    return q, dq


def extreme_limits(rng: np.random.Generator, n: int = 7) -> tuple[JointLimits, float]:
    """Ranges 1e-3..1e4 rad, dt 1e-4..0.5 s, ddq_max drawn at random (not float32 values)."""
    dt = float(10 ** rng.uniform(-4, np.log10(0.5)))
    r = 10 ** rng.uniform(-3, 4, n)
    center = r * rng.uniform(-1, 1, n)
    ddq = np.minimum(10 ** rng.uniform(-1, 3, n), 0.25 * r / dt**2)
    dq_max = np.maximum(dt * ddq * 10 ** rng.uniform(0.1, 2.0, n), 1.25 * dt * ddq)
    return JointLimits(center - r / 2, center + r / 2, dq_max, ddq), dt


def closed_loop_states(
    m: int, device: torch.device, envs: int = 4096, steps: int = 120
) -> tuple[torch.Tensor, torch.Tensor]:
    """``m`` float32 Panda states from a shielded float32 closed loop, worst disturbance.

    `TorchDoubleIntegratorEnv` (float32, ``disturbance="worst"`` at ``max_disturbance``)
    behind the robust `TorchJointLimitShield`, a bang-bang agent; the states of the
    last ``m / envs`` steps. Braking against the worst disturbance keeps joints on the
    kernel's edge, where the screen leaves states to the float64 evaluation: the slow
    case of the sound path.
    """
    from safe_joint_env.torch import TorchJointLimitShield
    from safe_joint_env.torch.envs import TorchDoubleIntegratorEnv

    w = max_disturbance(PANDA, DT)
    env = TorchDoubleIntegratorEnv(
        envs, PANDA, DT, w_max=w, disturbance="worst", device=device, seed=0
    )
    venv = TorchJointLimitShield(env, w_max=w)
    venv.reset(seed=0)
    g = torch.Generator(device=device).manual_seed(0)
    keep = -(-m // envs)
    qs, dqs = [], []
    for t in range(max(steps, keep)):
        a = torch.where(torch.rand(envs, PANDA.n, generator=g, device=device) < 0.5, -1.0, 1.0)
        venv.step(a)
        if t >= max(steps, keep) - keep:
            q, dq = env.joint_state()
            qs.append(q.clone())
            dqs.append(dq.clone())
    return torch.cat(qs)[:m], torch.cat(dqs)[:m]


def left_share(m: int, q: torch.Tensor, dq: torch.Tensor, w: np.ndarray, device) -> str:
    """The share of joint states (and of the screen's rows) the float32 screen leaves."""
    b = AccelerationBounds(PANDA, DT, w, device=device)
    width = b._wide
    sp, _ = b._layouts[width]
    _, _, ok = _screen.screened_box(q.reshape(-1, width), dq.reshape(-1, width), sp)
    rows = (~ok).any(dim=1).double().mean()
    return (
        f"{m} x 7 closed-loop states: the screen leaves {float((~ok).double().mean()):.2%} "
        f"of the joint states, in {float(rows):.1%} of its rows of {width}."
    )


def interleaved_ms(
    fns: dict[str, Callable[[], object]], sync: Callable[[], None], reps: int, warm: int
) -> dict[str, float]:
    """Median ms of each callable, measured in interleaved rounds (drifts hit all alike)."""
    for fn in fns.values():
        for _ in range(warm):
            fn()
    sync()
    times: dict[str, list[float]] = {k: [] for k in fns}
    rounds = 5
    for _ in range(rounds):
        for k, fn in fns.items():
            for _ in range(max(1, reps // rounds)):
                t0 = time.perf_counter()
                fn()
                sync()
                times[k].append(time.perf_counter() - t0)
    return {k: 1e3 * float(np.median(v)) for k, v in times.items()}


def speed(device: torch.device, reps: int, compile_: bool) -> list[str]:
    rng = np.random.default_rng(0)
    w = max_disturbance(PANDA, DT)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    lines = [
        "| states | backend | dtype | mode | median ms | ns / joint state | ratio to numba "
        "| ratio to uncertified float32 compiled |",
        "|---|---|---|---|---|---|---|---|",
    ]
    loop_lines = list(lines[:2])
    shares: list[str] = []
    configs = [
        (torch.float32, True, "float32 certified"),
        (torch.float32, "float64", "float32 certified, float64 evaluation"),
        (torch.float32, "block32", "float32 certified, leftovers by blocks of 32 (before)"),
        (torch.float32, False, "float32 uncertified"),
        (torch.float64, False, "float64"),
    ]
    # Five compiled configurations per size and their closed-loop calls went past
    # dynamo's default of 8 recompiles (FailOnRecompileLimitHit at commit e5f6811).
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 32)
    for m in SIZES:
        torch._dynamo.reset()
        q, dq = viable_states(rng, PANDA, w, m)
        ref = NpBounds(PANDA, DT, w)
        lo, hi = np.empty_like(q), np.empty_like(q)
        fns: dict[str, Callable[[], object]] = {
            "numba": lambda ref=ref, q=q, dq=dq, lo=lo, hi=hi: ref(q, dq, out=(lo, hi))
        }
        rows: dict[str, tuple[str, str]] = {"numba": ("numba (CPU) | float64", "out=")}
        impl: dict[str, tuple[Callable, torch.dtype]] = {}
        failed = []
        for dtype, cert, label in configs:
            b = AccelerationBounds(PANDA, DT, w, device=device, dtype=dtype, certify=bool(cert))
            if cert == "float64":  # the design option without the float32 screen
                b._screen = None
            if cert == "block32":  # the screen's gather before d657192: not by rows
                b._block = 32
            tq = torch.as_tensor(q, dtype=dtype, device=device)
            tdq = torch.as_tensor(dq, dtype=dtype, device=device)
            # (eager calls never take the screen: the block size is a compiled option)
            modes: list[tuple[str, Callable]] = [] if cert == "block32" else [("eager", b)]
            if compile_:
                modes.append(("compiled", torch.compile(b.__call__, fullgraph=True, dynamic=False)))
            for mode, fn in modes:
                key = f"{label} {mode}"
                call = lambda fn=fn, tq=tq, tdq=tdq: fn(tq, tdq)  # noqa: E731
                try:
                    call()  # compiles
                except Exception as exc:  # report, do not hide
                    failed.append(
                        f"| {m} x 7 | torch ({device.type}) | {label} | {mode} | "
                        f"failed: {type(exc).__name__} | | | |"
                    )
                    continue
                fns[key] = call
                impl[key] = (fn, dtype)
                rows[key] = (f"torch ({device.type}) | {label}", mode)
        # The same callables on closed-loop states (same shapes: nothing recompiles).
        cq, cdq = closed_loop_states(m, device)
        shares.append(f"- {left_share(m, cq, cdq, w, device)}")
        nq, ndq = cq.double().cpu().numpy(), cdq.double().cpu().numpy()
        loop = {"numba": lambda ref=ref, a=nq, b=ndq, lo=lo, hi=hi: ref(a, b, out=(lo, hi))}
        for key, (fn, dtype) in impl.items():
            a, b = cq.to(dtype), cdq.to(dtype)
            loop[key] = lambda fn=fn, a=a, b=b: fn(a, b)
        t = interleaved_ms({**fns, **{"loop " + k: v for k, v in loop.items()}}, sync, reps, 20)
        per = 1e6 / (m * 7)
        for prefix, out in (("", lines), ("loop ", loop_lines)):
            base = t.get(prefix + "float32 uncertified compiled")
            for key in fns:
                ms = t[prefix + key]
                what, mode = rows[key]
                vs = f"{ms / base:.2f}" if base else ""
                out.append(
                    f"| {m} x 7 | {what} | {mode} | {ms:.3f} | {ms * per:.1f} | "
                    f"{ms / t[prefix + 'numba']:.2f} | {vs} |"
                )
        lines += failed
    intro = [
        "",
        "States of a shielded float32 closed loop under the worst-case disturbance "
        "(`closed_loop_states`; the same compiled calls):",
        "",
        *shares,
        "",
    ]
    return lines + intro + loop_lines


def tightening_rows(
    name: str, lim: JointLimits, dt: float, q: np.ndarray, dq: np.ndarray
) -> list[str]:
    return [_tightening_row(name, lim, dt, q, dq, screen) for screen in (False, True)]


def _tightening_row(
    name: str, lim: JointLimits, dt: float, q: np.ndarray, dq: np.ndarray, screen: bool
) -> str:
    w = np.maximum(max_disturbance(lim, dt), 0.0)
    b32 = AccelerationBounds(lim, dt, w)
    screened = ""
    if screen:  # the compiled graphs' float32 screen, evaluated eagerly, all leftovers gathered
        b32._screen_every_state()
    b64 = AccelerationBounds(lim, dt, w, dtype=torch.float64, certify=True)
    plain = AccelerationBounds(lim, dt, w, dtype=torch.float64)
    q32 = torch.as_tensor(q, dtype=torch.float32)
    dq32 = torch.as_tensor(dq, dtype=torch.float32)
    d32 = b32.detail(q32, dq32)
    if screen:
        ok = _screen.screened_box(q32.t().contiguous(), dq32.t().contiguous(), b32._screen)[2]
        screened = ok.t().numpy()
    d64 = b64.detail(q32.double(), dq32.double())
    ex_lo, ex_hi = (x.numpy() for x in plain(q32.double(), dq32.double()))
    lo, hi = d32.lower.double().numpy(), d32.upper.double().numpy()
    viable = d64.viable.numpy()
    cert = d32.certified.numpy()
    width = ex_hi - ex_lo
    keep = viable & cert & (width > 0)
    loss = 1.0 - (hi - lo)[keep] / width[keep]
    loss_ddq = ((width - (hi - lo)) / (2 * lim.ddq_max))[keep]
    non = viable & ~cert
    inner_ok = d64.certified.numpy()
    outside = non & inner_ok & ((lo < d64.lower.numpy()) | (lo > d64.upper.numpy()))
    bad = viable & cert & inner_ok & ((lo < d64.lower.numpy()) | (hi > d64.upper.numpy()))
    share = f"{(screened & viable).sum() / max(viable.sum(), 1):.2%}" if screen else "-"
    return (
        f"| {name} | {'screen' if screen else 'float64'} | {int(viable.sum())} | {share} | "
        f"{np.median(loss):.2e} | {np.quantile(loss, 0.99):.2e} | "
        f"{loss.max():.2e} | {np.median(loss_ddq):.2e} | {non.mean() / max(viable.mean(), 1e-300):.2%} | "
        f"{int(outside.sum())} | {int(bad.sum())} |"
    )


def tightening(m: int) -> list[str]:
    rng = np.random.default_rng(1)
    lines = [
        "| limits, states | evaluation | viable joint states | screened | loss median | loss p99 | "
        "loss max | loss median (x 2 ddq_max) | non-certified | non-certified outside exact box | "
        "certified boxes outside exact box |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    w = max_disturbance(PANDA, DT)
    lines.extend(
        tightening_rows(
            "Panda dt=0.05, uniform in kernel", PANDA, DT, *viable_states(rng, PANDA, w, m)
        )
    )
    lines.extend(
        tightening_rows("Panda dt=0.05, on the edges", PANDA, DT, *edge_states(rng, PANDA, w, m))
    )
    for dt in (0.001, 0.1):
        w = max_disturbance(PANDA, dt)
        lines.extend(
            tightening_rows(
                f"Panda dt={dt}, uniform in kernel", PANDA, dt, *viable_states(rng, PANDA, w, m)
            )
        )
    for i in range(3):
        lim, dt = extreme_limits(rng)
        w = np.maximum(max_disturbance(lim, dt), 0.0)
        lines.extend(
            tightening_rows(
                f"extreme set {i} (dt={dt:.2g}), uniform", lim, dt, *viable_states(rng, lim, w, m)
            )
        )
        lines.extend(
            tightening_rows(
                f"extreme set {i} (dt={dt:.2g}), edges", lim, dt, *edge_states(rng, lim, w, m)
            )
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    ap.add_argument("--states", type=int, default=100_000, help="states per tightening row")
    ap.add_argument("--out", default=None, help="write the Markdown report here")
    ap.add_argument("--commit", default=None, help="commit to report (for a git-archive export)")
    ap.add_argument(
        "--threads", type=int, default=1,
        help="torch CPU threads (1: on a shared machine, waking OpenMP workers costs ms)",
    )  # fmt: skip
    args = ap.parse_args()
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)
    head = [
        "# Torch benchmark (safe_joint_env.torch)",
        "",
        f"- machine: {machine()}",
        f"- device: {device}"
        + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""),
        f"- torch {torch.__version__}, torch CPU threads {torch.get_num_threads()}, numba threads "
        f"{numba_threads()} (its batch kernel is threaded from 65536 joint states); "
        f"commit {args.commit or git_state()}",
        f"- Panda limits, dt = {DT} s, w_max = max_disturbance; medians of {args.reps} calls "
        "after warm-up, in 5 interleaved rounds (CUDA: synchronised)",
        "",
        "## (a) Time per call",
        "",
    ]
    out = head + speed(device, args.reps, not args.no_compile)
    out += [
        "",
        "## (b) float32 certification: relative width lost by the box",
        "",
        "loss = 1 - width(float32 box) / width(exact box), over viable joint states with a "
        "certified box of positive width. Exact box: float64 numpy-path formula; checks "
        "against the float64 box moved inward by the same margin (``certify=True``). "
        "Non-certified: share of viable joint states whose box is the braking end. Evaluation: "
        "float64 (eager's path), or the float32 screen (compiled graphs' path; screened: the "
        "share of viable joint states it certifies itself, the rest evaluated in float64).",
        "",
    ]
    out += tightening(args.states)
    emit(out, args.out)


if __name__ == "__main__":
    main()
