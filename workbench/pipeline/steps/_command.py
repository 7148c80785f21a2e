"""What every step's ``main(argv)`` does around its work: messages through :mod:`logging`, and a
:class:`~workbench.core.errors.WorkbenchError` as one line and exit code 2 (as the ``workbench``
command reports bad input)."""

from __future__ import annotations

import logging
from collections.abc import Callable

from ...core.errors import WorkbenchError
from ...core.progress import logging_configured

__all__ = ["run_command"]


def run_command(name: str, work: Callable[[], object], logger: logging.Logger) -> int:
    """Run ``work()`` as step ``name``'s command; returns its exit code.

    Parameters
    ----------
    name : str
        The step, for the error line (``workbench: error: NAME: ...``).
    work : callable
        The step's work, with its arguments bound.
    logger : logging.Logger
        The step module's logger.

    Returns
    -------
    int
        0, or 2 when ``work`` raised a :class:`~workbench.core.errors.WorkbenchError`.
    """
    with logging_configured():  # the caller's logging set-up comes back afterwards
        try:
            work()
        except WorkbenchError as err:
            logger.error("%s: %s", name, err)
            return 2
    return 0
