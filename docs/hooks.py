"""MkDocs hooks: the package tree for the API pages, and the CLI reference from its parsers."""

from __future__ import annotations

import argparse
import pathlib
import shutil
from typing import Any

from mkdocs.plugins import event_priority

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: The installed layout (``envs/`` and ``train/`` are ``safe_joint_env.envs``/``.train``) as
#: links, so that mkdocstrings' static analysis finds every module (mkdocs.yml ``paths``).
SRC = ROOT / "docs" / ".build-src"


@event_priority(100)  # before mkdocstrings reads its search paths (a missing one is dropped)
def on_config(config: Any, **_: Any) -> Any:
    """Lay out ``docs/.build-src/safe_joint_env`` as the package installs."""
    pkg = SRC / "safe_joint_env"
    if SRC.exists():
        shutil.rmtree(SRC)
    pkg.mkdir(parents=True)
    for entry in (ROOT / "safe_joint_env").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for name in ("envs", "train"):
        (pkg / name).symlink_to(ROOT / name)
    return config


MARKER = "<!-- cli-reference -->"


def _reference() -> str:
    from safe_joint_env.train.cli import build_parser

    parser = build_parser()
    parser.formatter_class = lambda prog: argparse.ArgumentDefaultsHelpFormatter(prog, width=88)
    parts = ["## safe-joint-env", "", "```text", parser.format_help().rstrip(), "```", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        parts += [f"## safe-joint-env {name}", "", "```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(parts)


def on_page_markdown(markdown: str, **_: Any) -> str:
    """Replace the marker with the parsers' help texts."""
    return markdown.replace(MARKER, _reference()) if MARKER in markdown else markdown
