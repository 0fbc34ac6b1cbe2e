"""envs/_substeps.py calls libmujoco's C ABI only for the supported major version."""

from __future__ import annotations

import importlib

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from safe_joint_env.envs import _substeps


@pytest.fixture
def reload_substeps():
    yield lambda: importlib.reload(_substeps)
    importlib.reload(_substeps)  # back to the installed version's state


@pytest.mark.parametrize(
    ("version", "ok"),
    [
        ("3.2.0", True),
        ("3.17.0", True),
        ("4.0.0", False),
        ("2.3.7", False),
        ("", False),
        ("dev", False),
        ("30.1", False),
    ],
)
def test_version_supported(version, ok):
    assert _substeps.version_supported(version) is ok


def test_unsupported_major_version_falls_back_to_the_python_loop(monkeypatch, reload_substeps):
    monkeypatch.setattr(mujoco, "__version__", "4.0.0")
    mod = reload_substeps()
    assert mod.AVAILABLE is False
    assert mod.exact_substeps is None and mod.inverse_substeps is None
    assert "mujoco 4.0.0 is not major version 3" in mod.REASON
    env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque").unwrapped
    assert env._physics.compiled is False  # the Python loop computes the torque mode
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(env.n_joints, 0.3))
    assert np.isfinite(info["acc_error_max"]).all()


def test_supported_version_loads_the_compiled_loop(reload_substeps):
    mod = reload_substeps()
    if not mod.version_supported(mujoco.__version__):
        pytest.skip(f"installed mujoco {mujoco.__version__} is not major version 3")
    assert mod.AVAILABLE, mod.REASON
    assert mod.REASON == ""
