"""The one atomic file writer, the one writer of multi-file units, and the one generated-block writer.

Every write of the package takes an advisory lock on the target folder
(:func:`folder_lock`) while it has temporary files there, so a temporary file
found under the lock belongs to a writer that died. A *unit* (a recording's
CSV + JSON, a checkpoint's ``.pt`` + ``.json``) is written by
:func:`write_unit`: each file first goes to ``.<name>.pending`` beside its
final name; the pending file of the last one (the *marker*) makes the unit
ready; then the files are moved to their final names, the marker last. A crash
before the marker's pending file exists leaves nothing under the final names
(:func:`settle_unit` removes the rest); a crash after it leaves a redo log that
:func:`settle_unit` completes. Loaders treat a unit whose marker is missing as
an incomplete save.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
import threading
from pathlib import Path
from typing import IO, Callable, Iterator, Sequence

try:  # POSIX advisory locks; elsewhere the locks are no-ops (exclusivity still comes from hard links)
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["FILE_MODE", "MAX_SIDECAR_BYTES", "atomic_write", "drop_temps", "folder_lock", "hold_file", "in_use", "pending_path",
           "read_json", "replace_block", "settle_unit", "write_block", "write_unit"]


#: mode of every file the package writes (owner read/write, everyone read: colleagues on a shared lab PC)
FILE_MODE = 0o644


#: what a file's contents are given as: the bytes, or a function writing them to a binary file
Data = bytes | Callable[[IO[bytes]], object]

_held = threading.local()


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[bool]:
    """Hold the package's exclusive advisory lock on ``folder`` (``flock`` on the folder itself).

    Re-entrant within a thread. The kernel drops the lock when its process
    dies, so a crashed writer never blocks the next one.

    Yields
    ------
    bool
        True while the lock is held; False where the platform or the file
        system has no such lock (nothing is serialised then: hard links still
        keep ``overwrite=False`` exclusive, but crash leftovers are not tidied
        automatically).
    """
    key = os.path.realpath(folder)
    held: set[str] = _held.__dict__.setdefault("folders", set())
    if key in held:
        yield True
        return
    fd = None
    if fcntl is not None:
        fd = os.open(key, os.O_RDONLY)  # a missing folder is the caller's error
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # pragma: no cover - a file system without flock (some network mounts)
            os.close(fd)
            fd = None
    if fd is None:  # pragma: no cover - see above
        yield False
        return
    held.add(key)
    try:
        yield True
    finally:
        held.discard(key)
        os.close(fd)


def hold_file(fd: int) -> None:
    """Take an exclusive advisory lock on the open file ``fd`` until it is closed (see :func:`in_use`)."""
    if fcntl is not None:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


def in_use(path: str | os.PathLike) -> bool:
    """Whether a live process holds ``path`` with :func:`hold_file` (False where there are no such locks)."""
    if fcntl is None:  # pragma: no cover - Windows
        return False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:  # pragma: no cover - a file system without flock
        return False
    finally:
        os.close(fd)
    return False


def pending_path(path: str | os.PathLike) -> Path:
    """Where :func:`write_unit` keeps ``path``'s new contents until the unit is in place (``.<name>.pending``)."""
    path = Path(path)
    return path.with_name(f".{path.name}.pending")


def _exists(path: Path) -> FileExistsError:
    return FileExistsError(f"{path}: exists; pass overwrite=True (CLI: --overwrite) to replace it")


def _fsync_dir(folder: Path) -> None:
    try:  # persist the renames themselves
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - e.g. platforms without directory fsync
        pass


def _write_temp(path: Path, data: Data, mode: int) -> str:
    """Write ``data`` to a new fsync'ed temporary file ``.<name>.XXXXXXXX.tmp`` beside ``path``; its name."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, (bytes, bytearray, memoryview)):
                fh.write(data)
            else:
                data(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)  # tempfile leaves 0600
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return tmp


def drop_temps(path: Path) -> None:
    """Remove the temporary files of ``path`` (call with the folder locked: they belong to dead writers)."""
    pattern = re.compile(re.escape(f".{path.name}.") + r"[a-z0-9_]{8}\.tmp")
    with contextlib.suppress(OSError):
        for entry in os.scandir(path.parent):
            if pattern.fullmatch(entry.name):
                Path(entry.path).unlink(missing_ok=True)


def _link(src: str | os.PathLike, dst: Path) -> None:
    """Give ``src`` the new name ``dst``, failing with :class:`FileExistsError` if ``dst`` exists (race-free)."""
    try:
        os.link(src, dst)
    except FileExistsError:
        raise
    except OSError:  # pragma: no cover - no hard links on this file system (e.g. FAT): checked, then moved
        if os.path.lexists(dst):
            raise FileExistsError(dst) from None
        os.replace(src, dst)


def _replace(src: Path, dst: Path) -> None:
    """Make ``dst`` the file ``src`` (atomically replacing what is there), keeping the name ``src``."""
    if os.path.lexists(dst) and os.path.samefile(src, dst):
        return
    tmp = dst.with_name(f".{dst.name}.{os.urandom(4).hex()}.tmp")
    try:
        os.link(src, tmp)
    except OSError:  # pragma: no cover - no hard links: the pending file is used up
        os.replace(src, dst)
        return
    try:
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(
    path: str | os.PathLike,
    data: Data,
    *,
    overwrite: bool = True,
    mode: int = FILE_MODE,
) -> Path:
    """Write ``data`` (bytes, or a function that writes to a binary file) to ``path`` atomically.

    The bytes go to a temporary file in the same folder, are flushed and
    fsync'ed, get mode ``mode`` (``tempfile`` would leave ``0600``), then are
    moved to ``path``; the folder is fsync'ed too, so a crash leaves either
    the old file or the new one, never a partial file. On any error the
    temporary file is removed; temporary files of ``path`` left by a writer
    that died are removed too (under :func:`folder_lock`).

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
    with folder_lock(path.parent) as locked:
        if not overwrite and os.path.lexists(path):
            raise _exists(path)
        if locked:
            drop_temps(path)
        tmp = _write_temp(path, data, mode)
        try:
            if overwrite:
                os.replace(tmp, path)
            else:
                try:
                    _link(tmp, path)  # fails if path appeared meanwhile (a writer that does not lock)
                except FileExistsError:
                    raise _exists(path) from None
        finally:
            Path(tmp).unlink(missing_ok=True)
        _fsync_dir(path.parent)
    return path


def settle_unit(paths: Sequence[str | os.PathLike], *, remove: Sequence[str | os.PathLike] = ()) -> str | None:
    """Finish or undo what a :func:`write_unit` of ``paths`` that died left; call it holding :func:`folder_lock`.

    If the marker's (the last path's) pending file exists the unit was
    complete: its files are moved into place, ``remove`` is deleted, and
    ``"completed"`` is returned. Otherwise pending files of the other paths are
    deleted (``"discarded"``; nothing under the final names was touched) and
    None is returned when there was nothing to do. Temporary files of the
    paths are deleted in every case.
    """
    paths = [Path(p) for p in paths]
    state = None
    if os.path.lexists(pending_path(paths[-1])):
        for p in paths:
            if os.path.lexists(pending_path(p)):
                _replace(pending_path(p), p)
        _finish(paths, remove)
        state = "completed"
    else:
        for p in paths[:-1]:
            if os.path.lexists(pending_path(p)):
                pending_path(p).unlink()
                state = "discarded"
    for p in paths:
        drop_temps(p)
    _fsync_dir(paths[0].parent)
    return state


def _finish(paths: list[Path], remove: Sequence[str | os.PathLike]) -> None:
    """The end of a commit, every file in place: delete ``remove``, then the pending files, the marker's last."""
    for r in remove:
        Path(r).unlink(missing_ok=True)
    for p in paths:
        pending_path(p).unlink(missing_ok=True)


def write_unit(
    files: Sequence[tuple[str | os.PathLike, Data]],
    *,
    overwrite: bool = False,
    remove: Sequence[str | os.PathLike] = (),
    mode: int = FILE_MODE,
    exists: Callable[[Path], Exception] = _exists,
) -> list[Path]:
    """Write several files of one folder as one unit, the last one (the *marker*) last.

    Under :func:`folder_lock`: first what a writer that died left is settled
    (:func:`settle_unit`); each file is written, fsync'ed and linked to its
    pending name (:func:`pending_path`), the marker's last: from then on the
    unit is complete and a crash is finished by :func:`settle_unit`. Then the
    files get their final names (hard links: with ``overwrite=False`` a file
    that exists fails, race-free, and the unit is rolled back), the marker
    last, ``remove`` is deleted, and the pending files go. A crash before the
    marker's pending file exists leaves nothing under the final names.

    Parameters
    ----------
    files : sequence of (path, data)
        Target files (one folder, created if missing) and their contents (as for :func:`atomic_write`).
    overwrite : bool
        Replace existing files (each atomically; a reader in between sees a
        new file with the old marker, which a loader refuses).
    remove : sequence of path-like
        Files deleted as part of the commit (e.g. the partial files a recording replaces).
    mode : int
        Permission bits of the written files.
    exists : callable
        Builds the error raised for a file that exists (default :class:`FileExistsError`).

    Returns
    -------
    list of pathlib.Path
        The paths.
    """
    paths = [Path(p) for p, _ in files]
    folder = paths[0].parent
    if any(p.parent != folder for p in paths):
        raise ValueError(f"the files of a unit must share one folder, got {[str(p) for p in paths]}")
    folder.mkdir(parents=True, exist_ok=True)
    with folder_lock(folder) as locked:
        if locked:
            settle_unit(paths)
        if not overwrite:
            for p in paths:
                if os.path.lexists(p):
                    raise exists(p)
        made: list[Path] = []
        try:
            for p, (_, data) in zip(paths, files):
                tmp = _write_temp(p, data, mode)
                try:
                    _link(tmp, pending_path(p))  # exists only if a writer that does not lock is at it too
                except FileExistsError:
                    raise exists(p) from None
                finally:
                    Path(tmp).unlink(missing_ok=True)
                made.append(pending_path(p))
            _fsync_dir(folder)  # the marker's pending file is down: the unit is complete
        except BaseException:
            for q in made:
                q.unlink(missing_ok=True)
            raise
        # from here on an error or a crash leaves the pending files: settle_unit finishes the commit
        placed: list[Path] = []
        for p in paths:
            if overwrite:
                _replace(pending_path(p), p)
                continue
            try:
                _link(pending_path(p), p)
            except FileExistsError:  # appeared meanwhile (a writer that does not lock): roll back
                for q in placed + made:
                    q.unlink(missing_ok=True)
                raise exists(p) from None
            placed.append(p)
        _finish(paths, remove)
        _fsync_dir(folder)
    return paths


#: largest JSON sidecar the loaders read (a recording's or a checkpoint's metadata is a few kB)
MAX_SIDECAR_BYTES = 16 * 2**20


def read_json(path: str | os.PathLike, error: type[Exception], limit: int = MAX_SIDECAR_BYTES) -> dict:
    """The JSON object in ``path``; anything else raises ``error`` naming the file.

    Files over ``limit`` bytes are refused unread; too deep nesting, bad
    UTF-8, bad JSON and read errors all become ``error`` (never
    ``RecursionError`` or ``OSError``).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > limit:
            raise error(f"{path}: {size} bytes; a sidecar is at most {limit} bytes (damaged, or not a sidecar)")
        value = json.loads(path.read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise error(f"{path}: not valid JSON (nested too deeply)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc})") from None
    if not isinstance(value, dict):
        raise error(f"{path}: expected a JSON object, got {type(value).__name__}")
    return value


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
