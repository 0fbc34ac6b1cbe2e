"""Cold start: what a new user's first calls cost in a fresh process.

Each figure runs in a fresh subprocess; "cold" points ``NUMBA_CACHE_DIR`` to a new empty
folder (numba compiles the kernel), "warm" runs a second process on the folder the cold
one filled (numba loads the compiled kernel). Reported: the median of ``--repeats`` runs.

* ``import``: ``import safe_joint_env``.
* ``first acc_bounds``: the first ``acc_bounds`` call (the README's first lines).
* ``PandaReach to first step``: from the start of the script (imports included) to the
  end of the first shielded ``SafeJoint/PandaReach-v0`` step: ``gym.make``, the robust
  ``JointLimitShield``, ``reset`` and one ``step``; ``first step`` is that step alone.

The kernel's loops run their first calls in plain Python and compile once they have
served ``SAFE_JOINT_ENV_JIT_AFTER`` joint states (``_kernel.Tiered``); the rows marked
"JIT at once" set it to 0, which is what the compilation itself costs when it comes.
``--src DIR`` imports ``safe_joint_env`` from a source tree instead (e.g. a worktree of an
older commit, with ``safe_joint_env/envs`` and ``safe_joint_env/train`` linked to its
``envs/`` and ``train/``), to compare in the same run.

``python -m benchmarks.bench_coldstart [--repeats 3] [--out results/benchmarks/bench_coldstart.md]``
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile

_BOUNDS = """
import json, time
t0 = time.perf_counter()
import safe_joint_env
from safe_joint_env import JointLimits, acc_bounds
t1 = time.perf_counter()
lim = JointLimits(q_min=[-2.0, -1.0], q_max=[2.0, 1.5], dq_max=[5.0, 3.0], ddq_max=[10.0, 20.0])
acc_bounds([[1.9, 0.0]], [[1.0, 0.0]], lim, 0.1)
t2 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "first acc_bounds": t2 - t1}))
"""

_SHIELD = """
import json, time
t0 = time.perf_counter()
import gymnasium as gym
import safe_joint_env
from safe_joint_env import JointLimitShield, max_disturbance
env = gym.make("SafeJoint/PandaReach-v0")
env = JointLimitShield(env, w_max=max_disturbance(env.unwrapped.joint_limits, env.unwrapped.dt))
env.reset(seed=0)
t1 = time.perf_counter()
env.step(env.action_space.sample())
t2 = time.perf_counter()
print(json.dumps({"PandaReach to first step": t2 - t0, "first step": t2 - t1}))
"""


def run(script: str, cache: str, jit_after: str | None, src: str | None) -> dict[str, float]:
    """One fresh process of ``script`` with numba's cache in ``cache``."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("SAFE_JOINT_ENV_JIT_AFTER", None)
    if jit_after is not None:
        env["SAFE_JOINT_ENV_JIT_AFTER"] = jit_after
    if src is not None:  # ahead of an editable install's finder too
        script = (
            f"import sys; sys.path.insert(0, {src!r}); sys.meta_path[:] = [f for f in "
            "sys.meta_path if '__editable__' not in str(getattr(f, '__module__', ''))]\n"
            + script.replace("import json, time", "import json, time, safe_joint_env as _s; "
                             f"assert _s.__file__.startswith({src!r}), _s.__file__", 1)
        )  # fmt: skip
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(repeats: int, src: str | None = None) -> dict[str, dict[str, float]]:
    """``{figure: {"cold": s, "warm": s}}``, medians over ``repeats`` cold/warm pairs."""
    runs: dict[str, dict[str, list[float]]] = {}
    for _ in range(repeats):
        for jit_after, label in ((None, ""), ("0", " (JIT at once)")):
            for script in (_BOUNDS, _SHIELD):
                with tempfile.TemporaryDirectory() as cache:
                    for kind in ("cold", "warm"):
                        for k, v in run(script, cache, jit_after, src).items():
                            row = runs.setdefault(k + label, {"cold": [], "warm": []})
                            row[kind].append(v)
    return {k: {kind: statistics.median(v) for kind, v in d.items()} for k, d in runs.items()}


def report(res: dict[str, dict[str, float]], repeats: int) -> str:
    """The markdown table."""
    lines = [
        "# Cold start",
        "",
        f"Fresh processes, median of {repeats}; cold: empty numba cache, warm: the cache "
        "the cold run filled.",
        "",
        "| figure | cold [s] | warm [s] |",
        "|---|---|---|",
    ]
    lines += [f"| {k} | {v['cold']:.3f} | {v['warm']:.3f} |" for k, v in res.items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="also write the table to this markdown file")
    ap.add_argument("--src", default=None, help="import safe_joint_env from this source tree")
    args = ap.parse_args(argv)
    text = report(measure(args.repeats, args.src), args.repeats)
    print(text)
    if args.out:
        pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
