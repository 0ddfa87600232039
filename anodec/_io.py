"""The one atomic file writer and the one generated-block writer of the package."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import IO, Callable

__all__ = ["FILE_MODE", "atomic_write", "replace_block", "write_block"]


#: mode of every file the package writes (owner read/write, everyone read: colleagues on a shared lab PC)
FILE_MODE = 0o644


def atomic_write(
    path: str | os.PathLike,
    data: bytes | Callable[[IO[bytes]], object],
    *,
    overwrite: bool = True,
    mode: int = FILE_MODE,
) -> Path:
    """Write ``data`` (bytes, or a function that writes to a binary file) to ``path`` atomically.

    The bytes go to a temporary file in the same folder, are flushed and
    fsync'ed, get mode ``mode`` (``tempfile`` would leave ``0600``), then are
    moved to ``path``; the folder is fsync'ed too, so a crash leaves either
    the old file or the new one, never a partial file. On any error the
    temporary file is removed.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its folder is created if missing.
    data : bytes or callable
        The complete contents, or a function writing them to a binary file.
    overwrite : bool
        Replace an existing file. With ``False`` an existing file raises
        :class:`FileExistsError` and is left untouched (race-free with a hard
        link where the file system supports it).
    mode : int
        Permission bits of the written file.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not overwrite and path.exists():
        raise FileExistsError(f"{path}: exists; pass overwrite=True (CLI: --overwrite) to replace it")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, (bytes, bytearray, memoryview)):
                fh.write(data)
            else:
                data(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # fails if path appeared meanwhile
            except FileExistsError:
                raise FileExistsError(f"{path}: exists; pass overwrite=True (CLI: --overwrite) to replace it") from None
            except OSError:  # no hard links on this file system (e.g. FAT): checked above
                os.replace(tmp, path)
            else:
                os.unlink(tmp)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:  # persist the rename itself
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - e.g. platforms without directory fsync
        pass
    return path


def replace_block(text: str, name: str, body: str, *, where: str = "README") -> str:
    """Replace the body of block ``name`` (between ``<!-- BEGIN name -->\\n`` and ``<!-- END name -->``) in ``text``.

    Raises
    ------
    ValueError
        If the markers are missing (the message names ``where`` and the block).
    """
    pattern = re.compile(rf"(<!-- BEGIN {re.escape(name)} -->\n)(.*?)(<!-- END {re.escape(name)} -->)", re.S)
    if not pattern.search(text):
        raise ValueError(f"{where} has no block {name!r} (<!-- BEGIN {name} --> ... <!-- END {name} -->)")
    return pattern.sub(lambda m: m.group(1) + body + m.group(3), text)


def write_block(path: str | os.PathLike, name: str, text: str) -> None:
    """Replace block ``name`` of the file ``path`` with ``text`` (one line break either side)."""
    path = Path(path)
    body = text if text.endswith("\n") else text + "\n"
    path.write_text(replace_block(path.read_text(), name, body, where=str(path)))
