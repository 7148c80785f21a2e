"""Atomic output: every file or folder the workbench writes appears whole or not at all.

Each file writer writes a temporary file in the target's folder, flushes it to disk (``fsync``) and
renames it into place (``os.replace`` is atomic on POSIX), so neither an interrupt nor a power cut
leaves a truncated file under the final name that a later step would trust.  A folder output
(:func:`atomic_dir`) is written as a set into a temporary folder beside the target and moved into
place when complete.  The target is checked first (:mod:`workbench.core.targets`): a device file,
socket, pipe, symbolic link (unless asked) or an input of the running command is never replaced.
Temporary files and folders are registered while they exist, so a hard exit on an interrupt
(:func:`remove_temporaries`) removes them too.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .errors import OutputError, ParameterError
from .targets import check_output_dir, check_output_file

__all__ = ["atomic_path", "atomic_dir", "atomic_write_text", "atomic_write_json", "atomic_savefig", "to_jsonable",
           "remove_temporaries", "fsync_path"]


def _umask() -> int:
    """The process umask (``mkstemp`` and ``mkdtemp`` alone give 0600 and 0700)."""
    umask = os.umask(0)
    os.umask(umask)
    return umask


_FILE_MODE = 0o666 & ~_umask()
_DIR_MODE = 0o777 & ~_umask()
_TEMPORARIES: set[str] = set()


def remove_temporaries() -> None:
    """Remove every temporary file and folder the writers of this process still hold (interrupt exit)."""
    for tmp in list(_TEMPORARIES):
        with contextlib.suppress(OSError):
            if os.path.isdir(tmp) and not os.path.islink(tmp):
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                os.unlink(tmp)
        _TEMPORARIES.discard(tmp)


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's or folder's data to disk (``fsync``; best effort on file systems that refuse it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def _make_parents(folder: Path, target: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; return the ones created (deepest last)."""
    missing = []
    for p in [folder, *folder.parents]:
        if p.exists():
            break
        missing.append(p)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError as err:  # mkdir found a file where a folder must be
        raise OutputError(f"cannot write {target}: {err.filename} is a file, not a folder") from err
    except OSError as err:
        raise OutputError(f"cannot write {target}: {err.strerror or err}") from err
    return list(reversed(missing))


def _remove_empty(created: list[Path]) -> None:
    for p in reversed(created):
        with contextlib.suppress(OSError):
            p.rmdir()


def _temp_name(path: Path) -> str:
    """A short hidden name beside ``path`` (a legal 255-byte name stays legal); keeps the suffix, which
    some writers (``np.savez``, ``np.savetxt``) read."""
    suffix = path.suffix if len(path.suffix) <= 16 else ""
    return f".{path.stem[:32]}.{secrets.token_hex(4)}.tmp{suffix}"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; flush it and rename it to ``path`` if the block succeeds.

    Raises
    ------
    OutputError
        ``path`` may not be written (see :func:`workbench.core.targets.check_output_file`) or the
        folder cannot be created.
    """
    path = check_output_file(path)
    created = _make_parents(path.parent, path)
    tmp_path = path.parent / _temp_name(path)
    ok = False
    try:
        try:
            fd = os.open(tmp_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _FILE_MODE)
        except OSError as err:
            raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
        _TEMPORARIES.add(str(tmp_path))
        os.close(fd)
        os.chmod(tmp_path, _FILE_MODE)
        yield tmp_path
        fsync_path(tmp_path)
        check_output_file(path)  # the target may have changed during the work
        try:
            os.replace(tmp_path, path)
        except OSError as err:
            raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
        fsync_path(path.parent)
        ok = True
    finally:
        _TEMPORARIES.discard(str(tmp_path))
        if tmp_path.exists():
            tmp_path.unlink()
        if not ok:
            _remove_empty(created)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, names: Iterable[str] = ()) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; move it to ``path`` as a whole if the block succeeds.

    Parameters
    ----------
    path : path-like
        The output folder.  An existing one is replaced, so it must be empty or hold only files
        named in ``names`` (an earlier run of the same command).
    names : iterable of str
        The files the block writes.

    Raises
    ------
    OutputError
        ``path`` may not be written (see :func:`workbench.core.targets.check_output_dir`).
    """
    names = tuple(names)
    path = check_output_dir(path, names)
    created = _make_parents(path.parent, path)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name[:32]}.", suffix=".tmp", dir=path.parent))
    except OSError as err:
        _remove_empty(created)
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
    _TEMPORARIES.add(str(tmp))
    ok = False
    try:
        os.chmod(tmp, _DIR_MODE)
        yield tmp
        for f in tmp.iterdir():
            fsync_path(f)
        fsync_path(tmp)
        check_output_dir(path, names)
        old = None
        if path.exists():
            old = path.parent / _temp_name(path)
            _TEMPORARIES.add(str(old))
            os.rename(path, old)
        try:
            os.rename(tmp, path)
        except OSError as err:
            if old is not None:
                os.rename(old, path)
            raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
        fsync_path(path.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
            _TEMPORARIES.discard(str(old))
        ok = True
    finally:
        _TEMPORARIES.discard(str(tmp))
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if not ok:
            _remove_empty(created)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def to_jsonable(obj):
    """Convert numpy scalars/arrays, tuples and dataclass-like ``to_dict`` objects to JSON types."""
    if hasattr(obj, "to_dict"):
        return to_jsonable(obj.to_dict())
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def atomic_write_json(path: str | os.PathLike, data) -> Path:
    """Write ``data`` as indented JSON atomically (NaN/inf become null)."""
    return atomic_write_text(path, json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n")


def atomic_savefig(fig, path: str | os.PathLike, **kw) -> Path:
    """Save a matplotlib figure atomically; the format is the file's suffix (default png).

    Raises
    ------
    ParameterError
        The suffix names a format matplotlib cannot write.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    known = fig.canvas.get_supported_filetypes()
    if fmt not in known:
        raise ParameterError(f"figure file {path}: format '{fmt}' is not supported; allowed: {', '.join(sorted(known))}")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **kw)
    return path
