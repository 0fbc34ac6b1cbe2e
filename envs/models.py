"""Loading robot models: MJCF/URDF files, URDF ``package://`` paths, the Franka Panda."""

from __future__ import annotations

import functools
import os
import pathlib
import re
import site
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ASSETS",
    "PANDA_DDQ_MAX",
    "PANDA_JOINTS",
    "example_robot_data_dir",
    "load_spec",
    "panda_urdf",
    "urdf_joint_limits",
]

ASSETS = pathlib.Path(__file__).resolve().parent / "assets"

PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
#: Franka Emika Panda datasheet acceleration limits, rad/s^2 (the URDF has none).
PANDA_DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


def load_spec(
    path: str | os.PathLike[str], package_dirs: Mapping[str, str] | None = None
) -> mujoco.MjSpec:
    """An ``MjSpec`` from an MJCF or URDF file, resolving URDF ``package://`` URIs.

    Args:
        path: ``.xml`` (MJCF) or ``.urdf`` file.
        package_dirs: ``{package_name: directory}`` for ``package://package_name/...``;
            unresolved packages are looked up in example-robot-data's share folder.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a ``package://`` URI cannot be resolved.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No robot model at {path}")
    if path.suffix.lower() != ".urdf":
        return mujoco.MjSpec.from_file(str(path))
    text = path.read_text()
    dirs = dict(package_dirs or {})

    def resolve(match: re.Match[str]) -> str:
        pkg, rest = match.group(1), match.group(2)
        if pkg in dirs:
            return str(pathlib.Path(dirs[pkg]) / rest)
        share = example_robot_data_dir().parent
        if (share / pkg).is_dir():
            return str(share / pkg / rest)
        raise ValueError(
            f"Cannot resolve package://{pkg}/ in {path}: pass package_dirs={{{pkg!r}: ...}}"
        )

    text = re.sub(r"package://([^/\"']+)/([^\"'<>]*)", resolve, text)
    spec = mujoco.MjSpec.from_string(text)
    spec.modelfiledir = str(path.parent)
    return spec


@functools.cache
def example_robot_data_dir() -> pathlib.Path:
    """Folder of the PyPI package example-robot-data's robots (``.../share/example-robot-data``).

    Raises:
        FileNotFoundError: the package is not installed (``pip install example-robot-data``).
    """
    roots = [*site.getsitepackages(), site.getusersitepackages(), *sys.path]
    for root in roots:
        cand = pathlib.Path(root) / "cmeel.prefix" / "share" / "example-robot-data"
        if cand.is_dir():
            return cand
    raise FileNotFoundError(
        "example-robot-data is not installed: pip install example-robot-data (or the envs extra)"
    )


def panda_urdf() -> pathlib.Path:
    """Path of example-robot-data's ``panda_collision.urdf`` (primitive collision shapes)."""
    return (
        example_robot_data_dir() / "robots" / "panda_description" / "urdf" / "panda_collision.urdf"
    )


def urdf_joint_limits(
    path: str | os.PathLike[str], joints: Sequence[str]
) -> dict[str, NDArray[np.float64]]:
    """Read ``<limit lower upper velocity effort>`` of ``joints`` from a URDF.

    MuJoCo's URDF import drops the velocity limits, so they are read here.

    Returns:
        ``{"lower", "upper", "velocity", "effort"}`` arrays of shape (n,); missing
        attributes are NaN.

    Raises:
        ValueError: a joint is missing or has no ``<limit>``.
    """
    root = ET.parse(path).getroot()
    found = {j.get("name"): j for j in root.iter("joint")}
    out = {k: np.full(len(joints), np.nan) for k in ("lower", "upper", "velocity", "effort")}
    for i, name in enumerate(joints):
        if name not in found or found[name].find("limit") is None:
            raise ValueError(f"No <limit> for joint {name!r} in {path}")
        lim = found[name].find("limit")
        assert lim is not None
        for k in out:
            if lim.get(k) is not None:
                out[k][i] = float(lim.get(k))  # type: ignore[arg-type]
    return out
