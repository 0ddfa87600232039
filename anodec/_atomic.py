"""Atomic file writes with readable permissions (one helper for every output).

``tempfile.mkstemp`` creates files with mode ``0600``; a file moved into place
from there stays unreadable for colleagues on a shared lab PC. This helper
sets the final mode (default ``0644``) before the move.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["write_bytes_atomic", "FILE_MODE"]

#: mode of every file the package writes (owner read/write, everyone read)
FILE_MODE = 0o644


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, overwrite: bool = False, mode: int = FILE_MODE) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename).

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its folder is created if missing.
    data : bytes
        The complete contents.
    overwrite : bool
        Replace an existing file. Without it an existing file raises
        :class:`FileExistsError` and is left untouched (checked race-free
        with a hard link where the file system supports it).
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
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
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
            except OSError:  # no hard links here (e.g. FAT): checked above, move it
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
    except OSError:  # pragma: no cover - platforms without directory fsync
        pass
    return path
