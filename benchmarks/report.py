"""Run every benchmark and write one markdown report: ``python -m benchmarks.report``.

Core latency and batch throughput, env steps, shield overhead, vector shield and
training throughput ratio (``bench_shield``), the cold start of fresh processes
(``bench_coldstart``); the torch benchmark has its own report
(``python -m benchmarks.bench_torch --out results/benchmarks/bench_torch.md``); each with its baseline measured in the same run, and the
machine it ran on. Default output: ``results/benchmarks/report.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import os
import pathlib
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

from benchmarks import bench_coldstart, bench_core, bench_envs, bench_shield


def capture(fn, argv: list[str]) -> str:
    buf = io.StringIO()
    saved = sys.argv
    sys.argv = ["bench", *argv]
    try:
        with contextlib.redirect_stdout(buf):
            fn()
    finally:
        sys.argv = saved
    return buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="results/benchmarks/report.md")
    ap.add_argument(
        "--quick", action="store_true", help="smaller batches and runs (for a smoke test)"
    )
    args = ap.parse_args()
    core_args = ["--batch", "100000", "--baseline-batch", "1000"] if args.quick else []
    shield_args = ["--train-steps", "2048", "--repeats", "1", "--reps", "11"] if args.quick else []
    parts = [
        f"# Benchmark report\n\nGenerated {datetime.datetime.now().isoformat(timespec='seconds')} by "
        f"`python -m benchmarks.report{' --quick' if args.quick else ''}`; machine: {bench_core.machine()}.\n"
        "Every figure is a median; each comparison's baseline was measured in the same run.\n",
        capture(bench_core.main, core_args),
        capture(bench_envs.main, []),
        capture(bench_shield.main, shield_args),
        capture(bench_coldstart.main, ["--repeats", "1" if args.quick else "3"]),
    ]
    text = "\n".join(p.replace("# ", "## ", 1) if i else p for i, p in enumerate(parts))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
