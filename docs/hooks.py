"""MkDocs hook: the command-line reference from the CLI's argparse parsers."""

from __future__ import annotations

import argparse
from typing import Any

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
