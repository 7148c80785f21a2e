"""Where the shipped data and the source checkout are: the one place paths are computed.

The model files (PV modules, converters, loads, plants, scenarios), the paper's tables and the
committed controller designs (PID gains, ANN weights, the optimal-control dataset, the dataset
plans, the PID and closed-loop specifications) ship inside the package, under
``workbench/data/`` (as pvlib ships its data), so a normal ``pip install`` finds them.  A user's
own files are given by path and never looked up here.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import WorkbenchError

__all__ = ["DATA_DIR", "data_path", "models_dir", "designs_dir", "paper_tables_path", "checkout_root",
           "require_checkout", "cache_dir", "reports_dir"]

#: The package's data folder.
DATA_DIR = Path(__file__).resolve().parent.parent / "data"


def data_path(*parts: str) -> Path:
    """Path of a file shipped with the package, ``workbench/data/<parts...>``.

    Parameters
    ----------
    *parts : str
        Path components below the data folder, for example ``("designs", "pid_gains.json")``.

    Returns
    -------
    pathlib.Path
        The path (it is not checked to exist).
    """
    return DATA_DIR.joinpath(*parts)


def models_dir() -> Path:
    """Folder of the shipped model files (``WORKBENCH_MODELS`` in the environment overrides it)."""
    env = os.environ.get("WORKBENCH_MODELS")
    return Path(env) if env else data_path("models")


def designs_dir() -> Path:
    """Folder of the shipped controller designs, dataset plans and specifications."""
    return data_path("designs")


def paper_tables_path() -> Path:
    """The paper's Tables I-V as JSON (``workbench/data/paper/tables.json``)."""
    return data_path("paper", "tables.json")


def checkout_root() -> Path | None:
    """The source checkout the package runs from, or None for an installed package.

    A checkout is recognised by ``pyproject.toml`` and the committed ``reports/`` beside the package.
    """
    root = Path(__file__).resolve().parent.parent.parent
    if (root / "pyproject.toml").is_file() and (root / "reports").is_dir():
        return root
    return None


def reports_dir() -> Path:
    """Default folder of the generated reports: the checkout's ``reports/``, else ``./reports``."""
    root = checkout_root()
    return root / "reports" if root is not None else Path.cwd() / "reports"


def require_checkout(what: str) -> Path:
    """The checkout's root; raises :class:`~workbench.core.errors.WorkbenchError` naming ``what``
    when the package is not run from a source checkout.

    Parameters
    ----------
    what : str
        The task that needs the checkout (for the message).
    """
    root = checkout_root()
    if root is None:
        raise WorkbenchError(f"{what} needs the workbench's source checkout (its reports/); "
                             "clone the repository and install it with pip install -e .")
    return root


def cache_dir() -> Path:
    """Folder for caches and checkpoints: ``.cache/`` of the checkout, else ``$XDG_CACHE_HOME/workbench``
    (``~/.cache/workbench``) for an installed package."""
    root = checkout_root()
    if root is not None:
        return root / ".cache"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "workbench"
