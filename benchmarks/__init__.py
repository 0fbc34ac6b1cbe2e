"""Benchmark scripts; run as ``python -m benchmarks.<name>`` from the repository root."""

import os as _os

# Benchmarks measure the compiled kernel: compile at the first call, not after the
# plain-Python warm-up of _kernel.Tiered (bench_coldstart sets it per subprocess itself).
_os.environ.setdefault("SAFE_JOINT_ENV_JIT_AFTER", "0")
