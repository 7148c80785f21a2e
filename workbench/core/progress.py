"""Messages and progress of the workbench: the logging set-up and the one progress bar.

Library modules report through ``logging.getLogger(__name__)`` (all below the ``workbench``
logger): ``info`` for progress lines and the results of long steps, ``warning`` for a run that goes
on against something the user should know (a design made for another plant), ``debug`` for detail.
The library installs no handler: the ``workbench`` command (:mod:`workbench.cli.main`) and the
pipeline's step scripts call :func:`configure_logging`; a program that configures nothing still
sees the warnings (Python's last-resort handler prints them on stderr) and no progress.

The format on stderr is the command's: an info record is its message alone, any other
``workbench: <level>: <message>`` (``workbench: warning: ...``, ``workbench: debug: ...``).

Long loops show progress with :func:`progress_bar`, a :mod:`tqdm` bar on stderr that is off when
the ``workbench`` logger does not pass info records (``workbench --quiet``, or logging never
configured) and that, when stderr is not a terminal (a log file, a test, CI), becomes an info
line every :data:`LOG_EVERY_S` seconds and one at the end instead of carriage-return redraws.

Examples
--------
>>> import logging
>>> bar = progress_bar(3, "demo")  # logging not configured: the bar is off
>>> bar.disable
True
>>> bar.close()
>>> fmt = CommandFormatter()
>>> fmt.format(logging.makeLogRecord({"levelno": logging.WARNING, "levelname": "WARNING", "msg": "odd"}))
'workbench: warning: odd'
>>> fmt.format(logging.makeLogRecord({"levelno": logging.INFO, "levelname": "INFO", "msg": "step done"}))
'step done'
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from collections.abc import Iterator

__all__ = ["LOGGER", "LOG_EVERY_S", "CommandFormatter", "configure_logging", "logging_configured", "progress_bar",
           "progress_enabled"]

#: name of the logger every workbench module's logger sits below
LOGGER = "workbench"
#: seconds between the progress lines written when stderr is not a terminal
LOG_EVERY_S = 5.0

log = logging.getLogger(__name__)


class CommandFormatter(logging.Formatter):
    """The command's format: an info record is its message, any other ``workbench: <level>: <message>``."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if record.levelno == logging.INFO:
            return text
        return f"workbench: {record.levelname.lower()}: {text}"


class _StderrHandler(logging.StreamHandler):
    """A stream handler writing to the ``sys.stderr`` of the moment a record arrives.

    Binding the stream when the handler is made would keep writing to a stream that was replaced
    since (pytest's capture of each test, a redirection by the caller).  While a progress bar is
    drawn on a terminal the line goes through :func:`tqdm.tqdm.write`, which clears the bar,
    writes the line and draws the bar again below it.
    """

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # the stream is always the current sys.stderr
        pass

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = self.format(record)
            tqdm = getattr(sys.modules.get("tqdm"), "tqdm", None)
            if tqdm is not None and any(getattr(b, "on_terminal", False) for b in getattr(tqdm, "_instances", ())):
                tqdm.write(msg, file=sys.stderr)
            else:
                sys.stderr.write(msg + self.terminator)
                sys.stderr.flush()
        except RecursionError:
            raise
        except Exception:  # noqa: BLE001 - logging's own rule: a failing handler reports and goes on
            self.handleError(record)


def configure_logging(level: int = logging.INFO) -> logging.Handler:
    """Print the workbench's records of ``level`` and above on stderr in the command's format.

    Installs one handler on the ``workbench`` logger (replacing one an earlier call installed)
    and sets that logger's level.  The step scripts of the pipeline call it when they run on
    their own; the ``workbench`` command calls it (through :func:`logging_configured`) with
    ``logging.WARNING`` under ``--quiet`` and ``logging.DEBUG`` under ``--verbose``.

    Parameters
    ----------
    level : int
        Lowest level printed (``logging.DEBUG``, ``logging.INFO``, ``logging.WARNING``, ...).

    Returns
    -------
    logging.Handler
        The installed handler.
    """
    logger = logging.getLogger(LOGGER)
    for h in list(logger.handlers):
        if isinstance(h, _StderrHandler):
            logger.removeHandler(h)
    handler = _StderrHandler()
    handler.setFormatter(CommandFormatter())
    logger.addHandler(handler)
    logger.setLevel(level)
    return handler


@contextlib.contextmanager
def logging_configured(level: int = logging.INFO) -> Iterator[None]:
    """:func:`configure_logging` for the block; the ``workbench`` logger's level and handlers are put back after.

    The command's ``main()`` runs under it, so a program calling ``main()`` several times (the
    tests) keeps its own logging configuration.
    """
    logger = logging.getLogger(LOGGER)
    level_before, handlers_before = logger.level, list(logger.handlers)
    configure_logging(level)
    try:
        yield
    finally:
        for h in list(logger.handlers):
            logger.removeHandler(h)
        for h in handlers_before:
            logger.addHandler(h)
        logger.setLevel(level_before)


def progress_enabled() -> bool:
    """Whether progress is shown: the ``workbench`` logger passes info records."""
    return logging.getLogger(LOGGER).isEnabledFor(logging.INFO)


class _Discard:
    """A file that drops what is written (where a log-line bar's own drawing goes)."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


_CLASSES: list = []


def _classes():
    """The two bar classes (made at the first bar: ``import workbench.core.progress`` leaves tqdm unloaded)."""
    if _CLASSES:
        return _CLASSES
    from tqdm import tqdm

    class TerminalBar(tqdm):
        """A bar redrawn in place on a terminal."""

        on_terminal = True

    class LogBar(tqdm):
        """A bar that is an info line every ``every_s`` seconds and one when it closes."""

        def __init__(self, *args, logger: logging.Logger, every_s: float, **kwargs):
            self._logger, self._every_s = logger, every_s
            self._logged_at = time.monotonic()
            self._closing = False
            super().__init__(*args, **kwargs)

        def display(self, msg=None, pos=None):  # noqa: ARG002 - tqdm's signature
            now = time.monotonic()
            if self._closing or now - self._logged_at >= self._every_s:
                self._logged_at = now
                self._logger.info("%s", self.format_meter(**self.format_dict))
            return True

        def close(self):
            self._closing = True
            super().close()

    _CLASSES.extend((TerminalBar, LogBar))
    return _CLASSES


#: the line of a log-line bar: no bar characters, no carriage return
_LOG_FORMAT = "{desc}: {n_fmt}/{total_fmt} ({percentage:.0f} %), {elapsed} elapsed, {remaining} left{postfix}"


def progress_bar(total: int, desc: str, *, enabled: bool = True, unit: str = "it", initial: int = 0,
                 every_s: float | None = None, logger: logging.Logger | None = None):
    """A :class:`tqdm.tqdm` progress bar on stderr for a loop of ``total`` steps.

    The bar is off (``bar.disable`` is true; its methods do nothing) when ``enabled`` is false or
    the ``workbench`` logger does not pass info records (:func:`progress_enabled`).  On a terminal
    it is redrawn in place; otherwise it writes an info record (``logger``) every ``every_s``
    seconds and one when it closes, with no carriage return.  Use it as a context manager, or
    call ``close()`` (a ``finally`` block), so the last line is written.

    Parameters
    ----------
    total : int
        Number of steps of the loop (>= 0).
    desc : str
        What the loop does, shown first on the line (``"dataset"``, ``"falsify pid"``).
    enabled : bool
        The caller's own switch (a ``progress=False`` argument).
    unit : str
        Name of one step (``"epoch"``, ``"case"``).
    initial : int
        Steps already done (a resumed run).
    every_s : float, optional
        Seconds between the lines written when stderr is not a terminal; default
        :data:`LOG_EVERY_S`.
    logger : logging.Logger, optional
        Logger of those lines; default this module's.

    Returns
    -------
    tqdm.tqdm
        Advance it with ``update(n)``; ``set_postfix_str(text, refresh=False)`` adds the loop's
        own figures to the line.
    """
    terminal_bar, log_bar = _classes()
    total = max(0, int(total))
    if not (enabled and progress_enabled()):
        return terminal_bar(total=total, desc=desc, unit=unit, initial=initial, disable=True)
    stream = sys.stderr
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):  # a closed or bare stream
        tty = False
    if tty:
        return terminal_bar(total=total, desc=desc, unit=unit, initial=initial, file=stream, leave=True,
                            dynamic_ncols=True, mininterval=0.5)
    return log_bar(total=total, desc=desc, unit=unit, initial=initial, file=_Discard(), leave=True,
                   bar_format=_LOG_FORMAT, mininterval=0.0, logger=logger or log,
                   every_s=LOG_EVERY_S if every_s is None else float(every_s))
