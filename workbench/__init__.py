"""HGBC workbench: model-based control design for PV-fed power converters.

The public API is the names listed in ``__all__``; each is imported from its stage subpackage on
first use (so ``import workbench`` is cheap and torch loads only with the ANN).  The stages, in
the order data flows::

    model -> sim -> spice -> controllers -> tuning | dataset -> ann -> study -> report -> cli

Examples
--------
>>> import workbench as wb
>>> plant = wb.load_plant()
>>> op = wb.operating_point(plant, irradiance=1000.0, v_ref=250.0)
>>> round(op.duty, 2)
0.53
>>> lin = wb.linearise(plant, 1000.0, 250.0)
>>> bool((lin.poles.real < 0).all())
True
"""

from __future__ import annotations

import sys as _sys

if _sys.argv[:1] and (_sys.argv[0] == "-m" or _sys.argv[0].endswith("/workbench")):
    # the ``workbench`` command is starting: Ctrl-C from here on is one line (workbench.cli.signals)
    from .cli.signals import install_early as _install_early

    _install_early()

import importlib  # noqa: E402
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("hgbc-workbench")
except _metadata.PackageNotFoundError:  # pragma: no cover - running from a tree that is not installed
    __version__ = "0+unknown"

#: public name -> module it is defined in
_API = {
    # model
    "load_plant": "workbench.model.plant",
    "Plant": "workbench.model.plant",
    "characteristic": "workbench.model.pv",
    "operating_point": "workbench.model.operating",
    "OperatingPoint": "workbench.model.operating",
    "linearise": "workbench.model.linear",
    "Linearisation": "workbench.model.linear",
    # simulation
    "simulate": "workbench.sim.switched",
    "SwitchedResult": "workbench.sim.switched",
    "simulate_averaged": "workbench.sim.averaged_loop",
    "Controller": "workbench.sim.interface",
    "Measurement": "workbench.sim.interface",
    "segment_metrics": "workbench.sim.metrics",
    "SegmentMetrics": "workbench.sim.metrics",
    # design
    "design_pid": "workbench.tuning.pid_design",
    "solve_ocp": "workbench.dataset.ocp",
    # verification
    "load_scenario": "workbench.study.scenarios",
    "Scenario": "workbench.study.scenarios",
    "verify": "workbench.study.verify",
    "Verification": "workbench.study.verify",
    "make_controller": "workbench.study.registry",
    "known_controllers": "workbench.study.registry",
    # errors
    "WorkbenchError": "workbench.core.errors",
    "ParameterError": "workbench.core.errors",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'workbench' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
