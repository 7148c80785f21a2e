"""Interrupts of the ``workbench`` command: Ctrl-C (SIGINT) and SIGTERM stop every command promptly.

While a command runs, SIGINT raises :class:`KeyboardInterrupt` and SIGTERM raises
:class:`Terminated` (a subclass), so the command unwinds: its atomic writers remove their
temporary files and nothing half-written is left; the CLI prints one line and exits with 130
(SIGINT) or 143 (SIGTERM).  Code that runs Python inside foreign callbacks (the ngspice shared
library calls back through ctypes, and an exception raised there is only printed and ignored)
runs under :func:`hard_exit`: an interrupt removes the temporaries, prints the line and ends the
process at once.  Before the CLI's handlers are installed (while Python imports the command),
:func:`early_handler` does the same.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Iterator

from ..core.interrupts import Terminated, clear, note

__all__ = ["Terminated", "install", "restore", "hard_exit", "early_handler", "exit_status", "message", "is_command",
           "leave", "interrupt_cause"]


def interrupt_cause(err: BaseException) -> KeyboardInterrupt | None:
    """The interrupt (SIGINT or SIGTERM) in ``err``'s chain of causes and contexts, or None.

    A signal that arrives while a compiled extension initialises (scipy's pybind11 modules, imported
    lazily by a command) surfaces as ``ImportError: initialization failed`` raised from it.
    """
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def exit_status(signum: int) -> int:
    """The exit status of a command stopped by ``signum``: 128 + the signal number (130, 143)."""
    return 128 + int(signum)


def message(signum: int) -> str:
    """The one line printed when a command is stopped by ``signum``."""
    return "workbench: terminated\n" if signum == signal.SIGTERM else "workbench: interrupted\n"


def _exit_now(signum: int) -> None:
    try:  # the writers' module may not be imported yet (or be half imported): no import here
        remove = getattr(sys.modules.get("workbench.core.io"), "remove_temporaries", None)
        if remove is not None:
            remove()
        os.write(2, message(signum).encode())
    except BaseException:  # noqa: BLE001 - leaving is all that is left to do
        pass
    finally:
        os._exit(exit_status(signum))


def early_handler(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    """Handler until :func:`install` runs: leave at once, one line, status 128 + signum."""
    _exit_now(signum)


def _raise(signum, frame) -> None:  # noqa: ARG001
    note(signum)  # for code under a library that swallows the exception raised here
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


def _hard(signum, frame) -> None:  # noqa: ARG001
    _exit_now(signum)


def install() -> dict:
    """Install the unwinding handlers of SIGINT and SIGTERM; return the previous ones (for :func:`restore`)."""
    clear()
    prev = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        prev[sig] = signal.getsignal(sig)
        signal.signal(sig, _raise)
    return prev


def restore(prev: dict) -> None:
    """Put back the handlers :func:`install` replaced."""
    for sig, handler in prev.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    clear()


@contextlib.contextmanager
def hard_exit() -> Iterator[None]:
    """Within the block an interrupt ends the process at once (after removing the temporaries)."""
    prev = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in prev:
        signal.signal(sig, _hard)
    try:
        yield
    finally:
        restore(prev)


def install_early() -> None:
    """Install :func:`early_handler` when this process is the ``workbench`` command (not a library user)."""
    argv0 = sys.argv[0] if sys.argv else ""
    ours = (os.path.basename(argv0) == "workbench" or argv0 == "-m"
            or argv0.endswith(os.path.join("workbench", "__main__.py")))
    if ours and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        _COMMAND[0] = True
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, early_handler)


_COMMAND = [False]


def is_command() -> bool:
    """Whether this process is the ``workbench`` command (its early handler was installed)."""
    return _COMMAND[0]


def leave(code: int) -> int:
    """End the ``workbench`` command with ``code`` at once (flushing stdout and stderr), or return it.

    The command's work is done and its outputs are closed; the interpreter's own teardown of the
    numerical libraries takes seconds, during which Python has already put back the default
    SIGINT action (a Ctrl-C then would kill the process without a word).  A library caller (tests
    calling :func:`workbench.cli.main.main`) gets the code back.
    """
    if not _COMMAND[0]:
        return code
    import atexit

    with contextlib.suppress(Exception):
        atexit._run_exitfuncs()  # the libraries' own exit hooks (multiprocessing releases its semaphores)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)
