"""Controllers by name: the one table every CLI command and report looks controllers up in.

Each entry maps a name to ``"module:factory"``; the factory takes the plant and returns a fresh
controller implementing :class:`workbench.sim.interface.Controller`.  Modules are imported
lazily, so a controller's dependencies (torch for the ANN) load only when it is used.
"""

from __future__ import annotations

import importlib

from ..core.errors import ParameterError

__all__ = ["CONTROLLERS", "make_controller", "known_controllers", "design_files"]

# name -> ("module:factory", one-line description)
CONTROLLERS: dict[str, tuple[str, str]] = {
    "pi": ("workbench.controllers.pi:simple_pi", "simple PI on v_out (kp 1e-4 /V, ki 0.05 /(V s)), clamping anti-windup"),
    "ann": ("workbench.ann.controller:trained_ann", "the paper's ANN (v_ref, v_out, v_pv, e; two sigmoid layers), no integrator"),
    "ann-improved": ("workbench.ann.controller:improved_ann", "the paper's network trained with steady-state anchors, with a start-up interlock, start-up charge at the maximum-power voltage, maximum-power cap and residual integrator (see reports/ann)"),
    "ann-memory": ("workbench.ann.controller:memory_ann", "a network with one control interval of memory (tried, not adopted; "
                   "reports/ann/improved.md)"),
    "pid": ("workbench.controllers.pid:designed_pid", "PID optimised over the envelope (workbench/data/designs/pid_gains.json), PV-voltage guard"),
    "baseline-pid": ("workbench.controllers.pid:baseline_pid", "AMIGO PI tuned at 1000 W/m2, 250 V only (workbench/data/designs/pid_gains.json)"),
}


#: Controllers built from a gains file with a SHA-256 (:mod:`workbench.tuning.gains_file`).
GAINS_CONTROLLERS = ("pid", "baseline-pid")


def known_controllers() -> list[str]:
    """Names of the registered controllers."""
    return sorted(CONTROLLERS)


def make_controller(name: str, plant, **options):
    """A new controller ``name`` for ``plant``.

    Raises
    ------
    ParameterError
        If ``name`` is not registered (the message lists the known names).

    Notes
    -----
    ``c:DIR`` is the C export in folder ``DIR`` (``workbench export-c``), compiled and run in the
    loop by :class:`workbench.export.sil.CController`.
    """
    if isinstance(name, str) and name.startswith("c:"):
        from ..export.sil import load_c_controller

        return load_c_controller(name, plant)
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller '{name}'; known: {', '.join(known_controllers()) or 'none'}")
    if name in GAINS_CONTROLLERS:  # a hand-edited gains file is never run as the design
        from ..tuning.gains_file import verify_gains_file

        for path in design_files(name, options):
            verify_gains_file(path)
    target = CONTROLLERS[name][0]
    mod, _, func = target.partition(":")
    return getattr(importlib.import_module(mod), func)(plant, **options)


def design_files(name: str, options: dict | None = None) -> list:
    """The design files controller ``name`` is built from (gains, weights), as paths.

    ``options`` given to the factory (``path=`` or ``weights=``) replace the shipped files.
    """
    from ..core.paths import designs_dir

    options = options or {}
    for key in ("path", "weights"):
        if options.get(key) is not None:
            from pathlib import Path

            return [Path(options[key])]
    shipped = {"pid": ["pid_gains.json"], "baseline-pid": ["pid_gains.json"], "ann": ["ann_weights.json"],
               "ann-improved": ["ann_improved.json"], "ann-memory": ["ann_memory.json"]}
    return [designs_dir() / f for f in shipped.get(name, [])]
