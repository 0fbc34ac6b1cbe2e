"""Stable-Baselines3 training and evaluation with and without the shield.

``safe-joint-env train|evaluate|compare|reproduce`` (or ``python -m safe_joint_env.train``);
see the README's "Training" section. `main` checks the optional extras a command
needs before it imports them.
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Sequence

from safe_joint_env.errors import install_hint, missing_module

__all__ = ["main", "missing_extras"]


def missing_extras(argv: Sequence[str]) -> tuple[str, str, str] | None:
    """``(command, extra, module)`` for the first extra ``argv`` needs that is missing.

    Every command needs the ``train`` extra (bare ``--help`` too: the parser lists the
    choices from its configuration); ``evaluate --video`` adds ``video`` and ``compare
    --backend ray`` adds ``ray``. The command is the first argument that is not an option.
    """
    command = next((a for a in argv if not a.startswith("-")), None)
    extras = ["train"]
    if command == "evaluate" and any(a == "--video" or a.startswith("--video=") for a in argv):
        extras.append("video")
    backend = [b for a, b in itertools.pairwise(argv) if a == "--backend"]
    if command == "compare" and ("ray" in backend or "--backend=ray" in argv):
        extras.append("ray")
    for extra in extras:
        module = missing_module(extra)
        if module is not None:
            return command or "", extra, module
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``safe-joint-env``: one ``error:`` line and exit 2 for a missing extra."""
    args = list(sys.argv[1:] if argv is None else argv)
    missing = missing_extras(args)
    if missing is not None:
        command, extra, module = missing
        what = f"safe-joint-env {command}".rstrip()
        print(
            f"error: {what} needs the {extra!r} extra (no module named {module!r}): "
            f"{install_hint(extra)}",
            file=sys.stderr,
        )
        return 2
    from safe_joint_env.train.cli import main as cli_main

    return cli_main(args)
