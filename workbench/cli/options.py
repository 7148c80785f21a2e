"""One parser helper per option kind, so an option has the same type, range and meaning on every command.

=====================  =====================================================================
option                 meaning on every command that takes it
=====================  =====================================================================
``--seed N``           a whole number in [0, 2**32 - 1] (:data:`SEED_MAX`, numpy's and scipy's
                       seed range; torch's ``manual_seed`` takes all of it)
``--workers N``        local worker processes, a whole number in [1, 64] (:data:`MAX_WORKERS`)
``--scheduler ADDR``   a Dask scheduler ``tcp://host:port``; an empty address is refused
``--devices LEVEL``    the device level, one of :data:`DEVICE_LEVELS`; default the plant file's
``--design DIR``       the folder holding the controller's design file (``pid_gains.json``, ...)
``--out PATH``         an output file or folder; empty is refused
``--load R``           a load resistance [ohm] (the load and envelope *file* is ``--load-file``)
input files            a named pipe, a device, a socket or a folder is refused at once
=====================  =====================================================================

The values are checked while the command line is parsed, before any work.  A wrong one is one
line ``workbench: error: ...`` and exit 2: :class:`OptionError` is not a ``ValueError``, so
argparse passes it on with its message instead of replacing it by its own "invalid value".
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from ..core.errors import WorkbenchError

__all__ = ["OptionError", "SEED_MAX", "MAX_WORKERS", "DEVICE_LEVELS", "whole_number", "input_file", "model_file",
           "input_folder", "output_path", "add_seed", "add_workers", "add_scheduler", "add_devices", "add_design",
           "add_out", "add_input"]

#: Largest ``--seed``: numpy's and scipy's seeds are 32-bit (``Seed must be between 0 and 2**32 - 1``).
SEED_MAX = 2**32 - 1
#: Most local worker processes ``--workers`` takes.
MAX_WORKERS = 64
#: The device levels of every command (:data:`workbench.model.devices.DEVICE_LEVELS`; the netlist of
#: each level is the circuit ``cosim`` runs).
DEVICE_LEVELS = ("ideal", "capacitive", "full")


class OptionError(WorkbenchError):
    """A command-line value that is refused while parsing (one line, exit 2)."""


def _refuse(err: WorkbenchError) -> OptionError:
    msg = str(err).splitlines()[0] if str(err) else type(err).__name__
    return OptionError(msg)


def whole_number(option: str, low: int, high: int | None = None) -> Callable[[str], int]:
    """A parser of ``option``'s value: a whole number in ``[low, high]`` (no upper bound for None)."""
    rng = f"[{low}, {high}]" if high is not None else f">= {low}"

    def parse(text: str) -> int:
        try:
            value = int(str(text).strip())
        except ValueError:
            raise OptionError(f"{option} {text!r} must be a whole number: allowed {rng}") from None
        if value < low or (high is not None and value > high):
            raise OptionError(f"{option} {value} is out of range: allowed {rng}")
        return value

    parse.__name__ = "whole number"
    return parse


def _checked(check, text: str, option: str) -> str:
    """``text`` once ``check(text, option)`` passes; its one-line refusal as the parser's."""
    try:
        check(text, option)
    except WorkbenchError as err:
        raise _refuse(err) from None
    return text


def input_file(option: str) -> Callable[[str], str]:
    """A parser of a file input: an existing path must be a regular file (a pipe would block the read)."""
    from ..core.targets import check_input_file

    def parse(text: str) -> str:
        return _checked(check_input_file, text, option)

    return parse


def model_file(option: str, kind: str) -> Callable[[str], str]:
    """A parser of a bundled name or a file path (``--plant``, ``--scenario``, ...), checked as
    :func:`workbench.model.files.find_model_file` reads it: anything with a folder part or a suffix
    is a path, which must be a regular file if it exists."""
    from ..core.targets import check_input_file

    def parse(text: str) -> str:
        if not str(text).strip():
            raise OptionError(f"{option} {text!r} is empty: give a name (see models/{kind}) or a path to a TOML file")
        if Path(text).suffix or os.sep in text or (os.altsep and os.altsep in text):
            return _checked(check_input_file, text, option)
        return text

    return parse


def input_folder(option: str) -> Callable[[str], str]:
    """A parser of a folder input: not empty; an existing path must be a folder."""
    from ..core.targets import check_input_folder

    def parse(text: str) -> str:
        return _checked(check_input_folder, text, option)

    return parse


def output_path(option: str, kind: str) -> Callable[[str], Path]:
    """A parser of an output ``kind`` ("file" or "folder"): not empty (the rest is checked by the command)."""

    def parse(text: str) -> Path:
        if not str(text).strip():
            raise OptionError(f"{option} {text!r} is empty: give a {kind}")
        return Path(text)

    return parse


def _address(text: str) -> str:
    if not str(text).strip():
        raise OptionError(f"--scheduler {text!r} is empty: give a Dask scheduler address tcp://host:port "
                          "(leave the option out to run on this machine)")
    return text


def _design_folder(text: str) -> str:
    # the folder's kind and contents are checked against the controller (study.registry.design_options)
    if not str(text).strip():
        raise OptionError(f"--design {text!r} is empty: give the folder holding the design file")
    return text


def add_seed(sp, what: str) -> None:
    """``--seed N`` (default 0), a whole number in [0, :data:`SEED_MAX`]."""
    sp.add_argument("--seed", type=whole_number("--seed", 0, SEED_MAX), default=0, metavar="N",
                    help=f"seed of {what}, a whole number in [0, 2**32 - 1] (default 0)")


def add_workers(sp, what: str, default: str) -> None:
    """``--workers N`` (default None: ``default`` says what that is), a whole number in [1, :data:`MAX_WORKERS`]."""
    sp.add_argument("--workers", type=whole_number("--workers", 1, MAX_WORKERS), default=None, metavar="N",
                    help=f"{what}, 1-{MAX_WORKERS} (default {default})")


def add_scheduler(sp, what: str) -> None:
    """``--scheduler ADDRESS``: a Dask scheduler; an empty address is refused."""
    sp.add_argument("--scheduler", type=_address, default=None, metavar="ADDRESS",
                    help=f"Dask scheduler tcp://host:port: {what} (instead of local workers)")


def add_devices(sp, what: str = "device level of the switched model") -> None:
    """``--devices LEVEL``, one of :data:`DEVICE_LEVELS` (default None: the plant file's level)."""
    sp.add_argument("--devices", choices=DEVICE_LEVELS, default=None,
                    help=f"{what}: {', '.join(DEVICE_LEVELS)} (default: the plant file's, else ideal)")


def add_design(sp) -> None:
    """``--design DIR``: the folder holding the controller's design file (checked by the command)."""
    sp.add_argument("--design", type=_design_folder, default=None, metavar="DIR",
                    help="folder holding the controller's design file (pid_gains.json, ann_weights.json, ...) "
                         "to use instead of the shipped one; a design made for another plant then only warns")


def add_out(sp, kind: str, help_: str, *, required: bool = True) -> None:
    """``--out PATH``: an output ``kind`` ("file" or "folder"); empty is refused."""
    sp.add_argument("--out", type=output_path("--out", kind), required=required, default=None,
                    metavar="DIR" if kind == "folder" else "FILE", help=help_)


def add_input(sp, option: str, kind: str, help_: str, *, models: str | None = None, **kw) -> None:
    """An input option: ``kind`` "file" (a file path), "model" (a name in ``models/<models>`` or a
    file path) or "folder"."""
    if kind == "file":
        parse = input_file(option)
    elif kind == "model":
        parse = model_file(option, models or "")
    elif kind == "folder":
        parse = input_folder(option)
    else:  # pragma: no cover - a programming error
        raise ValueError(f"add_input: kind {kind!r} is not file, model or folder")
    kw.setdefault("metavar", {"file": "FILE", "folder": "DIR"}.get(kind))
    sp.add_argument(option, type=parse, help=help_, **kw)
