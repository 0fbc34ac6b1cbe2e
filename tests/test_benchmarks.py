"""The benchmark report runs end to end (small sizes; the figures are not asserted)."""

import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_benchmark_report_quick(tmp_path):
    out = tmp_path / "report.md"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    subprocess.run(
        [sys.executable, "-m", "benchmarks.report", "--quick", "--out", str(out)],
        check=True, capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    text = out.read_text()
    for heading in (
        "Core benchmark",
        "Env step benchmark",
        "Shield overhead",
        "Training throughput",
        "level by level",
        "first shielded step of a fresh process",
        "Cold start",
        "PandaReach to first step (JIT at once)",
    ):
        assert heading in text
    assert "ratio robust / none" in text and "machine:" in text
    assert "| JointLimitShield |" in text and "| JointLimitMonitor |" in text


@pytest.mark.slow
def test_torque_limits_benchmark_runs(tmp_path):
    out = tmp_path / "torque.md"
    subprocess.run(
        [sys.executable, "-m", "benchmarks.torque_limits", "--robot", "PlanarReach",
         "--steps", "300", "--baseline-steps", "300", "--shields", "certified", "uncertified",
         "state", "--out", str(out)],
        check=True, capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    text = out.read_text()
    assert "| PlanarReach | certified (tau_max=) | 300 |" in text
    assert "| PlanarReach | env ddq_max | 300 |" in text
    assert "Certified scale" in text and "sampled minimum" in text
    # The state box: no saturation, no violation, commands beyond the constant limits.
    row = next(r for r in text.splitlines() if r.startswith("| PlanarReach | state box ("))
    assert row.split(" | ")[4:6] == ["0", "0"], row
    assert "(0% of steps" not in row
