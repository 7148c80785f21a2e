"""Where a run with its own designs may not write: the installed package and the checkout's
``reports/`` (what ``workbench report`` regenerates, with the shipped designs in the package)."""

from __future__ import annotations

import os
from pathlib import Path

from ..core.errors import OutputError
from ..core.paths import checkout_root

__all__ = ["check_outside_repository"]


def _protected() -> list[tuple[Path, str]]:
    places = [(Path(__file__).resolve().parent.parent, "the installed workbench package")]
    root = checkout_root()
    if root is not None:
        places.append((root / "reports", "the repository's reports/"))
    return places


def check_outside_repository(path, what: str = "out") -> Path:
    """Refuse an output folder inside (or holding) the package or the checkout's ``reports/``.

    Parameters
    ----------
    path : path-like
        The folder.
    what : str
        The option's name, for the message.

    Returns
    -------
    Path
        The folder, resolved.

    Raises
    ------
    OutputError
    """
    real = Path(os.path.realpath(path))
    for place, name in _protected():
        if real == place or real.is_relative_to(place):
            raise OutputError(f"--{what} {path} is inside {name} ({place}): a study writes only under its own "
                              "folder; allowed a folder outside it")
        if place.is_relative_to(real):
            raise OutputError(f"--{what} {path} holds {name} ({place}): a study writes only under its own "
                              "folder; allowed a folder outside it")
    return real
