import numpy as np
import pytest

pytest.importorskip("matplotlib")

from safe_joint_env import JointLimits, is_viable
from safe_joint_env.plotting import REGION_NAMES, kernel_boundary, region_map
from safe_joint_env.reproduce import main as reproduce

FIG2 = JointLimits(-0.5, 0.5, 2.0, 10.0)


def test_region_map_codes_match_the_bounds():
    q, dq, region = region_map(FIG2, 0.1, 10 / 3, resolution=120)
    assert region.shape == q.shape == dq.shape
    names = {REGION_NAMES[i] for i in np.unique(region)}
    assert names == set(REGION_NAMES) - {"position"} or names == set(REGION_NAMES)
    at = lambda qq, vv: region[np.abs(dq[:, 0] - vv).argmin(), np.abs(q[0] - qq).argmin()]  # noqa: E731
    assert REGION_NAMES[at(0.0, 0.0)] == "acceleration"
    assert REGION_NAMES[at(0.3, 1.0)] == "viability"
    assert REGION_NAMES[at(-0.2, 1.5)] == "velocity"
    assert REGION_NAMES[at(0.55, 0.0)] == "unreachable"
    assert REGION_NAMES[at(0.45, 1.8)] == "not viable"
    inside = region >= 2
    assert is_viable(q[inside][:, None], dq[inside][:, None], FIG2, 10 / 3).all()


def test_kernel_boundary_is_the_edge_of_is_viable():
    q, lo, hi = kernel_boundary(FIG2, 10 / 3, points=50)
    eps = 1e-9
    assert is_viable(q[:, None], (hi - eps)[:, None], FIG2, 10 / 3).all()
    assert not is_viable(q[1:-1, None], (hi + 1e-6)[1:-1, None], FIG2, 10 / 3).any()
    assert is_viable(q[:, None], (lo + eps)[:, None], FIG2, 10 / 3).all()


def test_plot_helpers_reject_unlimited_joints():
    with pytest.raises(ValueError, match="Plots need finite position limits"):
        kernel_boundary(JointLimits(-np.inf, 1.0, 1.0, 1.0))


def test_reproduce_writes_every_figure_and_table(tmp_path):
    assert reproduce(["--out", str(tmp_path), "--steps", "300"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    for i in range(1, 10):
        assert any(n.startswith(f"fig{i}_") and n.endswith(".png") for n in names), i
    table = (tmp_path / "violations.md").read_text()
    robust_rows = [line for line in table.splitlines() if "| robust |" in line]
    assert len(robust_rows) == 3 and all("| 0 | 0 |" in r for r in robust_rows)
    assert "multistep" in (tmp_path / "max_disturbance.md").read_text()
