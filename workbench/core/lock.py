"""An exclusive lock on an output folder, so two runs never write the same folder at once.

The lock is an ``fcntl.flock`` on ``<folder>/.lock``: the operating system releases it when the
process ends, however it ends (a killed run leaves no stale lock to clear by hand).  The file
records the holder's process id for the message the second run prints.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from .errors import OutputError

__all__ = ["LOCK_FILE", "folder_lock"]

LOCK_FILE = ".lock"


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (which must exist) while the block runs.

    Raises
    ------
    OutputError
        Another process holds the lock (the message names its process id).
    """
    path = Path(folder) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise OutputError(f"cannot lock {folder}: {err.strerror or err}") from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise OutputError(f"cannot write {folder}: another run (process {holder}) is writing it; "
                              "wait for it to finish or choose another folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield path
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
    finally:
        os.close(fd)
