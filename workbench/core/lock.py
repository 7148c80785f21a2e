"""An exclusive lock on an output folder, so two runs never write the same folder at once.

The lock is an ``fcntl.flock`` on ``<folder>/.lock``: the operating system releases it when the
process ends, however it ends, so a lock file left behind never blocks a run.  The holder removes
the file when it is done (also when it is interrupted: the block unwinds), while it still holds
the lock; a run that opened the old file meanwhile finds it removed once it gets the lock and
locks a new one.  Only a process killed outright (SIGKILL) leaves the file, holding the dead
process's id and locked by nobody: :func:`clear_stale_lock` removes it.  The file records the
holder's process id for the message the second run prints.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path

from .errors import OutputError

__all__ = ["LOCK_FILE", "folder_lock", "clear_stale_lock"]

LOCK_FILE = ".lock"

_FLAGS = os.O_RDWR | os.O_NOFOLLOW | os.O_NONBLOCK  # never a link's target, never blocked by a pipe
_CONTENT = re.compile(rb"(\d+\n)?")  # what the lock file holds: the holder's process id, or nothing


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``fd`` is still the file at ``path`` (not removed or replaced since it was opened)."""
    try:
        a, b = os.fstat(fd), os.stat(path, follow_symlinks=False)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (which must exist) while the block runs.

    The lock file is removed when the block ends, however it ends.

    Raises
    ------
    OutputError
        Another process holds the lock (the message names its process id), or ``.lock`` is not
        a regular file.
    """
    path = Path(folder) / LOCK_FILE
    while True:
        try:
            fd = os.open(path, _FLAGS | os.O_CREAT, 0o644)
        except OSError as err:
            raise OutputError(f"cannot lock {folder}: {path.name}: {err.strerror or err}") from err
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OutputError(f"cannot lock {folder}: {path} is not a regular file")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                raise OutputError(f"cannot write {folder}: another run (process {holder}) is writing it; "
                                  "wait for it to finish or choose another folder") from None
        except BaseException:
            os.close(fd)
            raise
        if _same_file(fd, path):
            break
        os.close(fd)  # the previous holder removed it after we opened it: lock the file now there
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        with contextlib.suppress(OSError):  # removed while held: nobody can lock the old file in between
            if _same_file(fd, path):
                os.unlink(path)
        os.close(fd)


def clear_stale_lock(folder: str | os.PathLike) -> bool:
    """Remove ``<folder>/.lock`` if no process holds it (left by a run killed outright).

    Only a regular file holding a process id (or nothing), as :func:`folder_lock` writes it, is
    removed; a lock held by a live run is left.

    Returns
    -------
    bool
        Whether a stale lock file was removed.
    """
    path = Path(folder) / LOCK_FILE
    try:
        fd = os.open(path, _FLAGS)
    except OSError:  # none, a link, not readable: nothing of ours to clear
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # a live run holds it
            return False
        if not _CONTENT.fullmatch(os.pread(fd, 64, 0)) or not _same_file(fd, path):
            return False
        os.unlink(path)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
