"""What an output may be written to: checks made before any work and again when the output is renamed in place.

An output must be a regular file (or a folder, for folder outputs), or not exist yet.  Device
files, sockets, named pipes and other non-regular targets are refused; so is a symbolic link,
unless following links was asked for (:func:`follow_symlinks`, the CLI's ``--follow-symlinks``).
While :func:`guard_inputs` is active (the CLI turns it on for every command), every input the
command reads (model, scenario, plan and specification files, datasets, weights and gains files,
and the shipped package data) is recorded, and an output that would replace one of them, or
write inside an input folder, is refused.

A folder output (:func:`check_output_dir`, the one check of every command that writes a folder)
is new, empty, or an earlier output of the same command, recognised by its marker file and holding
nothing but what that command writes: a user's files are never replaced or deleted, the working
folder is never written when it holds anything, and a refused folder is left as it was (the
check runs before anything is created).

An input (:func:`check_input_file`, :func:`check_input_folder`) that exists must be of the kind
the command reads: a named pipe, a device, a socket or a folder where a file is expected would
block the read or fail deep inside it, so it is refused at once.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import stat
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from .errors import OutputError, ParameterError

__all__ = ["guard_inputs", "note_input", "inputs", "follow_symlinks", "following_symlinks", "check_output_file",
           "check_output_dir", "check_input_file", "check_input_folder", "describe_kind", "resolve_output"]

_STATE = {"active": False, "follow": False}
_INPUTS: dict[str, bool] = {}  # real path -> is a folder (outputs inside it are refused)


@contextlib.contextmanager
def guard_inputs(protected: Iterable[str | os.PathLike] = ()) -> Iterator[None]:
    """Record inputs while the block runs and refuse outputs that would overwrite them.

    Parameters
    ----------
    protected : iterable of path-like
        Folders whose contents no output may replace (for example the shipped package data).
    """
    old = (_STATE["active"], dict(_INPUTS))
    _STATE["active"] = True
    try:
        for p in protected:
            note_input(p, folder=True)
        yield
    finally:
        _STATE["active"] = old[0]
        _INPUTS.clear()
        _INPUTS.update(old[1])


def note_input(path: str | os.PathLike, *, folder: bool | None = None) -> None:
    """Record ``path`` as an input of the running command (no effect outside :func:`guard_inputs`).

    Parameters
    ----------
    path : path-like
        A file or folder the command reads.
    folder : bool, optional
        Whether outputs inside ``path`` are refused too (default: whether it is a folder).
    """
    if not _STATE["active"] or str(path) == "":
        return
    real = os.path.realpath(path)
    _INPUTS[real] = os.path.isdir(real) if folder is None else folder


def inputs() -> dict[str, bool]:
    """The recorded inputs, ``{real path: is a folder}``."""
    return dict(_INPUTS)


def follow_symlinks(enabled: bool) -> None:
    """Allow (``True``) or refuse (``False``, the default) outputs whose final component is a symbolic link."""
    _STATE["follow"] = bool(enabled)


def following_symlinks() -> bool:
    """Whether outputs may follow a symbolic link."""
    return _STATE["follow"]


def describe_kind(mode: int) -> str:
    """A file type in words: ``"a folder"``, ``"a character device"`` ..."""
    for test, words in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                        (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"),
                        (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link"), (stat.S_ISREG, "a file")):
        if test(mode):
            return words
    return "not a regular file"


def _check_text(path) -> Path:
    text = os.fspath(path)
    if text.strip() == "":
        raise OutputError("output path is empty: name a file or folder")
    if "\0" in text:
        raise OutputError(f"output path {text!r} contains a NUL character")
    return Path(text)


def resolve_output(path: str | os.PathLike) -> Path:
    """The path an output is written to: ``path`` itself, or a symbolic link's target when following links.

    Raises
    ------
    OutputError
        ``path`` is empty, or is a symbolic link and following links was not asked for.
    """
    p = _check_text(path)
    if p.name in ("", ".", ".."):
        raise OutputError(f"output path {os.fspath(path)!r} names no file or folder of its own: give a new name")
    if len(p.name.encode()) > 255:
        raise OutputError(f"cannot write {p}: the file name is {len(p.name.encode())} bytes long (at most 255)")
    try:
        st = os.lstat(p)
    except (FileNotFoundError, NotADirectoryError):  # new, or below a file (named by the parent check)
        return p
    except OSError as err:
        raise OutputError(f"cannot write {p}: {err.strerror or err}") from err
    if stat.S_ISLNK(st.st_mode):
        if not _STATE["follow"]:
            raise OutputError(f"cannot write {p}: it is a symbolic link (to {os.readlink(p)}); "
                              "pass --follow-symlinks to write its target")
        return Path(os.path.realpath(p))
    return p


def _check_not_input(p: Path) -> None:
    real = os.path.realpath(p)
    for inp, folder in _INPUTS.items():
        if real == inp:
            raise OutputError(f"cannot write {p}: it is an input of this command ({inp})")
        if folder and real.startswith(inp.rstrip(os.sep) + os.sep):
            raise OutputError(f"cannot write {p}: it is inside the input folder {inp}")
    # an output folder that would replace a folder holding an input
    for inp in _INPUTS:
        if inp.startswith(real.rstrip(os.sep) + os.sep):
            raise OutputError(f"cannot write {p}: it holds the input {inp}")


def _check_parent(p: Path) -> None:
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"cannot write {p}: {parent} is a file, not a folder")
            return
        if parent.is_symlink():  # a dangling link where a folder must be
            raise OutputError(f"cannot write {p}: {parent} is a broken symbolic link")


def check_output_file(path: str | os.PathLike) -> Path:
    """Check that a file output may be written at ``path`` (before the work); return the path to write.

    Raises
    ------
    OutputError
        The path is empty, a folder, a device, socket or pipe, a symbolic link (unless following
        links), an input of the command, or lies below a file.
    """
    p = resolve_output(path)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as err:
        raise OutputError(f"cannot write {p}: {err.strerror or err}") from err
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise OutputError(f"cannot write {p}: it is {describe_kind(st.st_mode)}, not a regular file")
    _check_parent(p)
    _check_not_input(p)
    return p


def _entry_kinds(names) -> dict:
    """``names`` as ``{name: "file" | "folder" | tuple of child patterns}`` (a tuple: a folder holding only those)."""
    if isinstance(names, Mapping):
        return {k: (tuple(v) if not isinstance(v, str) else v) for k, v in names.items()}
    return dict.fromkeys(names, "file")


def _own_temporary(name: str, kinds: dict) -> bool:
    """Whether ``name`` is a temporary of :mod:`workbench.core.io` for one of ``kinds`` (left by a killed run)."""
    for own in kinds:
        stem, suffix = os.path.splitext(own)
        if fnmatch.fnmatchcase(name, f".{stem[:32]}.????????.tmp{suffix if len(suffix) <= 16 else ''}"):
            return True
    return False


def _check_entries(p: Path, kinds: dict, *, top: bool = True) -> None:
    with os.scandir(p) as it:
        entries = sorted(it, key=lambda e: e.name)
    folders = []
    for entry in entries:
        want = kinds.get(entry.name)
        if want is None:  # a name may be an fnmatch pattern (ann_*.ckpt.npz)
            want = next((w for pat, w in kinds.items() if fnmatch.fnmatchcase(entry.name, pat)), None)
        if want is None:
            if _own_temporary(entry.name, kinds) and entry.is_file(follow_symlinks=False):
                continue
            where = p if top else p.parent
            raise OutputError(f"cannot write the folder {where}: {'it holds' if top else p.name + '/ holds'} "
                              f"{entry.name}, which this command does not write (name an empty or new folder)")
        want_dir = want != "file"
        if entry.is_symlink() or not (entry.is_dir() if want_dir else entry.is_file()):
            raise OutputError(f"cannot write the folder {p if top else p.parent}: {p / entry.name} is not a regular "
                              f"{'folder' if want_dir else 'file'}")
        if isinstance(want, tuple):
            folders.append((entry.name, want))
    for name, want in folders:  # a foreign file at the top is named first
        _check_entries(p / name, dict.fromkeys(want, "file"), top=False)


def _holds_working_folder(p: Path) -> bool:
    try:
        cwd = os.path.realpath(os.getcwd())
    except OSError:  # the working folder was removed
        return False
    real = os.path.realpath(p)
    return cwd == real or cwd.startswith(real.rstrip(os.sep) + os.sep)


def check_output_dir(path: str | os.PathLike, names: Iterable[str] | Mapping = (), *,
                     marker: str | Iterable[str] | None = None, command: str | None = None) -> Path:
    """Check that a folder output may be written at ``path`` (before the work); return the path to write.

    The one check of every folder output.  An existing folder is replaced as a whole (or, for a
    resumable output, added to), so it must be empty or an earlier output of the same command:
    it holds ``marker`` (when given) and nothing but the entries the output writes (``names``).
    Temporaries the atomic writers of :mod:`workbench.core.io` leave after a killed run are
    allowed beside them.  The working folder (or one holding it) is refused unless it is empty.

    Parameters
    ----------
    path : path-like
        The folder.
    names : iterable of str, or mapping
        The entries the output writes: file names, or ``{name: "file" | "folder" | patterns}``
        where ``patterns`` (a tuple of :mod:`fnmatch` patterns) names the only files that
        sub-folder may hold; a name may be an :mod:`fnmatch` pattern itself.
    marker : str or iterable of str, optional
        The entry (any one of several) an earlier output of the command always holds; a folder
        that holds anything but not it is not the command's.
    command : str, optional
        The command's name, for the message.

    Raises
    ------
    OutputError
        The path is empty, a file or another non-folder, a symbolic link (unless following links),
        an input or holds one, below a file, the working folder with contents, or a folder with
        other contents.
    """
    p = resolve_output(path)
    if len(p.name.encode()) > 200:
        raise OutputError(f"cannot write {p}: the folder name is {len(p.name.encode())} bytes long (at most 200)")
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as err:
        raise OutputError(f"cannot write {p}: {err.strerror or err}") from err
    if st is not None:
        if not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"cannot write the folder {p}: it is {describe_kind(st.st_mode)}, not a folder")
        with os.scandir(p) as it:
            contents = sorted(e.name for e in it)
        if contents and _holds_working_folder(p):
            raise OutputError(f"cannot write the folder {p}: it is (or holds) the working folder and holds "
                              f"{contents[0]} (name a new folder)")
        _check_entries(p, _entry_kinds(names))
        markers = (marker,) if isinstance(marker, str) else tuple(marker or ())
        if contents and markers and not any(m in contents for m in markers):
            whose = f"`workbench {command}`" if command else "this command"
            raise OutputError(f"cannot write the folder {p}: it holds {contents[0]} but no {' or '.join(markers)}, so "
                              f"it is not an earlier output of {whose} (name an empty or new folder)")
    _check_parent(p)
    _check_not_input(p)
    return p


def check_input_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a file a command may read: if it exists, it must be a regular file.

    A missing file is left to the reader (which names what it expected); a named pipe, a device,
    a socket or a folder is refused before anything opens it (a pipe would block the read).

    Parameters
    ----------
    path : path-like
        The file.
    what : str
        What names it in the message (an option, ``"--spec"``, or words, ``"scenario file"``).

    Raises
    ------
    ParameterError
        ``path`` is empty, or exists and is not a regular file.
    """
    text = os.fspath(path)
    if not text.strip():
        raise ParameterError(f"{what} {text!r} is empty: give the path of a file")
    try:
        st = os.stat(text)
    except OSError:
        return Path(text)
    if not stat.S_ISREG(st.st_mode):
        raise ParameterError(f"{what} {text} is {describe_kind(st.st_mode)}, not a regular file: give the path of a file")
    return Path(text)


def check_input_folder(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a folder a command may read: if it exists, it must be a folder.

    Parameters
    ----------
    path : path-like
        The folder.
    what : str
        What names it in the message.

    Raises
    ------
    ParameterError
        ``path`` is empty, or exists and is not a folder (a file inside a folder names that folder).
    """
    text = os.fspath(path)
    if not text.strip():
        raise ParameterError(f"{what} {text!r} is empty: give a folder")
    try:
        st = os.stat(text)
    except OSError:
        return Path(text)
    if not stat.S_ISDIR(st.st_mode):
        hint = f" ({Path(text).parent})" if stat.S_ISREG(st.st_mode) else ""
        raise ParameterError(f"{what} {text} is {describe_kind(st.st_mode)}, not a folder: give the folder{hint}")
    return Path(text)
