"""Atomic output: every file the workbench writes appears whole or not at all.

Each writer writes a temporary file in the target's folder and renames it into place
(``os.replace`` is atomic on POSIX), so an interrupt never leaves a truncated file that a later
step would trust.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .errors import OutputError, ParameterError

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_json", "atomic_savefig", "to_jsonable"]


def _file_mode() -> int:
    """Mode of a new ordinary file under the process umask (``mkstemp`` alone gives 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _file_mode()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it to ``path`` if the block succeeds."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    except FileExistsError as err:  # mkdir found a file where a folder must be
        raise OutputError(f"cannot write {path}: {err.filename} is a file, not a folder") from err
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        os.chmod(tmp_path, _FILE_MODE)
        yield tmp_path
        try:
            os.replace(tmp_path, path)
        except OSError as err:
            raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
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
