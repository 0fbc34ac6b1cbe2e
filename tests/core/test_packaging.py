"""Import hygiene and the pure-Python fallback, checked in fresh interpreters."""

import subprocess
import sys
import textwrap


def _run(code: str, **env: str) -> str:
    import os

    full_env = {**os.environ, **env}
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=full_env,
        check=True,
    )
    return out.stdout


def test_import_pulls_in_no_mujoco_no_torch():
    out = _run(
        """
        import sys
        import safe_joint_env
        heavy = [m for m in ("mujoco", "torch", "stable_baselines3", "matplotlib") if m in sys.modules]
        print(heavy)
        """
    )
    assert out.strip() == "[]"


def test_import_without_numba_uses_pure_python_kernel():
    out = _run(
        """
        import sys
        sys.modules["numba"] = None  # make `import numba` fail
        import numpy as np
        from safe_joint_env import _kernel, acc_bounds, JointLimits
        lim = JointLimits(-2.0, 2.0, 5.0, 10.0)
        lo, hi = acc_bounds([[1.9], [0.0]], [[1.0], [4.9]], lim, 0.1, 10 / 3)
        print(_kernel.COMPILED, np.round(hi[:, 0], 6).tolist())
        """
    )
    compiled = _run(
        """
        import numpy as np
        from safe_joint_env import _kernel, acc_bounds, JointLimits
        lim = JointLimits(-2.0, 2.0, 5.0, 10.0)
        lo, hi = acc_bounds([[1.9], [0.0]], [[1.0], [4.9]], lim, 0.1, 10 / 3)
        print(_kernel.COMPILED, np.round(hi[:, 0], 6).tolist())
        """
    )
    assert out.split(" ", 1)[0] == "False" and compiled.split(" ", 1)[0] == "True"
    assert out.split(" ", 1)[1] == compiled.split(" ", 1)[1]
