"""Writing run files without following planted links.

A run folder may come from elsewhere (a copied sweep, a resumed ``compare``): a file in
it planted as a symbolic link must not redirect a write to a file outside. Every run
file is written by creating a new file in the run folder (``mkstemp``: ``O_EXCL``, never
follows a link) and renaming it over the old name (``os.replace`` replaces a link
itself, not its target); a link where a run file or folder belongs is refused.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile
from collections.abc import Iterator
from typing import BinaryIO

from safe_joint_env.train.config import ConfigError

__all__ = [
    "atomic_file",
    "new_file_mode",
    "refuse_links",
    "write_bytes_atomic",
    "write_text_atomic",
]


def refuse_links(folder: pathlib.Path, names: tuple[str, ...]) -> None:
    """Raise `ConfigError` when ``folder`` or one of ``folder/name`` is a symlink."""
    if folder.is_symlink():
        raise ConfigError(f"Refusing to write a run into {folder}: it is a symbolic link")
    for name in names:
        path = folder / name
        if path.is_symlink():
            raise ConfigError(
                f"Refusing to write {path}: it is a symbolic link (to {os.readlink(path)}); "
                "remove it or use another --out"
            )


@contextlib.contextmanager
def atomic_file(path: pathlib.Path) -> Iterator[BinaryIO]:
    """A new binary file beside ``path``, flushed and renamed over it when the block ends.

    A link at ``path`` (or the folder) is refused; an error in the block leaves the old
    file (or none) and no temporary file.
    """
    path = pathlib.Path(path)
    refuse_links(path.parent, (path.name,))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, new_file_mode())  # as open() would make it (mkstemp: 0600)
        with os.fdopen(fd, "wb") as f:  # a new file (O_EXCL): no planted link is followed
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def write_bytes_atomic(path: pathlib.Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through `atomic_file`."""
    with atomic_file(path) as f:
        f.write(data)


def new_file_mode() -> int:
    """The mode ``open()`` gives a new file (0666 less the umask), for ``mkstemp``'s 0600 files."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_text_atomic(path: pathlib.Path, text: str) -> None:
    """`write_bytes_atomic` for UTF-8 text."""
    write_bytes_atomic(path, text.encode())
