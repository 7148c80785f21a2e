"""Exception hierarchy of the workbench.

Every error a user can cause (bad input, a bad model file, an infeasible request, a solver that
does not converge) is a subclass of :class:`WorkbenchError`, itself built on a built-in exception
so that callers can catch either.  The CLI turns these into one-line messages and exit status 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "WorkbenchError",
    "ParameterError",
    "ParameterTypeError",
    "ModelFileError",
    "InfeasibleOperatingPoint",
    "SolverFailed",
    "SimulationDiverged",
    "ExternalToolMissing",
    "DatasetMismatch",
    "DesignMismatch",
    "OutputError",
]


class WorkbenchError(Exception):
    """Base class of every error the workbench raises on purpose."""


class ParameterError(WorkbenchError, ValueError):
    """A parameter value is out of its allowed range, of the wrong type, or not finite."""


class ParameterTypeError(ParameterError, TypeError):
    """An argument of a public function has the wrong type (so ``except TypeError`` catches it too)."""


class ModelFileError(WorkbenchError, ValueError):
    """A model, scenario or specification file is missing, malformed, or has unknown keys."""


class InfeasibleOperatingPoint(WorkbenchError, ValueError):
    """The requested operating point cannot be reached by the plant."""


class SolverFailed(WorkbenchError, RuntimeError):
    """A numerical solver (Newton, NLP, integrator) did not converge."""


class SimulationDiverged(WorkbenchError, RuntimeError):
    """A time simulation produced non-finite or runaway values."""


class ExternalToolMissing(WorkbenchError, RuntimeError):
    """An external program the workbench needs (for example ngspice) is not installed."""


class DatasetMismatch(WorkbenchError, ValueError):
    """A dataset or weights file does not match its manifest (checksum, version, shapes)."""


class DesignMismatch(DatasetMismatch):
    """A design file or dataset was made for another plant than the run's, or records no plant."""


class OutputError(WorkbenchError, OSError):
    """An output file or folder cannot be created or written (missing parent, no permission)."""
