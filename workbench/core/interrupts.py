"""The interrupt a process received, kept for code that runs inside a library that swallows the
exception a signal handler raises in its callbacks (IPOPT through CasADi reports Ctrl-C as a failed
solve and returns): such code asks :func:`raise_pending` after the library returns.

The ``workbench`` command's handlers (:mod:`workbench.cli.signals`) :func:`note` each SIGINT and
SIGTERM before they raise.
"""

from __future__ import annotations

import signal

__all__ = ["Terminated", "note", "pending", "clear", "raise_pending"]

_pending: list[int] = []


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM."""


def note(signum: int) -> None:
    """Record that the process received ``signum`` (SIGINT or SIGTERM)."""
    _pending[:] = [int(signum)]


def clear() -> None:
    """Forget a noted interrupt (the command that received it has handled it)."""
    _pending.clear()


def pending() -> int | None:
    """The signal noted and not yet raised again, or None."""
    return _pending[0] if _pending else None


def raise_pending(default: bool = False) -> None:
    """Raise the interrupt that was noted (:class:`Terminated` for SIGTERM, else KeyboardInterrupt).

    Parameters
    ----------
    default : bool
        Raise KeyboardInterrupt even when nothing was noted (the caller knows from the library that
        it was interrupted, e.g. IPOPT's ``User_Requested_Stop``).
    """
    signum = _pending.pop() if _pending else None
    if signum == signal.SIGTERM:
        raise Terminated()
    if signum is not None or default:
        raise KeyboardInterrupt()
