"""The documentation site builds, shows no raw Sphinx role, and documents every public part."""

import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
ROLE = re.compile(r":(class|meth|func|data|mod|attr|exc|obj|ref):`?")


@pytest.mark.slow
def test_site_builds_with_cross_references_and_no_raw_roles(tmp_path):
    pytest.importorskip("mkdocs")
    import shutil

    shutil.rmtree(ROOT / "docs" / ".build-src", ignore_errors=True)  # a first build, as in CI
    out = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    pages = list(tmp_path.rglob("*.html"))
    raw = {str(p.relative_to(tmp_path)): ROLE.findall(p.read_text()) for p in pages}
    assert {k: v for k, v in raw.items() if v} == {}
    api = (tmp_path / "api-envs" / "index.html").read_text()
    for name in ("AccelerationControl", "calibrate_w_max", "ReachEnv"):
        assert 'id="safe_joint_env.envs.' in api and name in api, name
    assert "TorchJointLimitShield" in (tmp_path / "api-torch" / "index.html").read_text()
    cli = (tmp_path / "cli" / "index.html").read_text()
    for sub in ("train", "evaluate", "compare", "reproduce"):
        assert f"safe-joint-env {sub}" in cli
    assert "--tensorboard-log" in cli  # generated from the parser, not written by hand
    # a cross-reference rendered as a link, not as text
    assert (
        'href="../api/#safe_joint_env.limits.JointLimits"'
        in (tmp_path / "api-wrappers" / "index.html").read_text()
    )


def test_docstrings_have_no_sphinx_roles():
    """mkdocstrings renders Markdown: a reST role shows as raw text (use [`x`][path] or `x`)."""
    hits = []
    for base in ("safe_joint_env", "envs", "train"):
        for path in (ROOT / base).rglob("*.py"):
            for i, line in enumerate(path.read_text().splitlines(), 1):
                if re.search(r":(class|meth|func|data|mod|attr|exc|obj):`", line):
                    hits.append(f"{path.relative_to(ROOT)}:{i}")
    assert hits == []
