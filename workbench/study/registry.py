"""Controllers by name: the one table every CLI command and report looks controllers up in.

Each entry maps a name to ``"module:factory"``; the factory takes the plant and returns a fresh
controller implementing :class:`workbench.sim.interface.Controller`.  Modules are imported
lazily, so a controller's dependencies (torch for the ANN) load only when it is used.

A controller built from design files (gains, weights) is built only if each file passes its
checksum and was made for the run's plant (its ``plant_fingerprint``,
:mod:`workbench.model.fingerprint`); a design folder chosen explicitly (``design=DIR``, the CLI's
``--design DIR``) turns a plant mismatch into a warning on stderr.
"""

from __future__ import annotations

import importlib

from ..core.errors import ParameterError

__all__ = ["CONTROLLERS", "SHIPPED_DESIGNS", "make_controller", "known_controllers", "design_files", "design_options",
           "check_design_file"]

# name -> ("module:factory", one-line description)
CONTROLLERS: dict[str, tuple[str, str]] = {
    "pi": ("workbench.controllers.pi:simple_pi", "simple PI on v_out (kp 1e-4 /V, ki 0.05 /(V s)), clamping anti-windup"),
    "ann": ("workbench.ann.controller:trained_ann", "the paper's ANN (v_ref, v_out, v_pv, e; two sigmoid layers), no integrator"),
    "ann-improved": ("workbench.ann.controller:improved_ann", "the paper's network trained with steady-state anchors, with a start-up interlock, start-up charge at the maximum-power voltage, maximum-power cap and residual integrator (see reports/ann)"),
    "ann-memory": ("workbench.ann.controller:memory_ann", "a network with one control interval of memory (tried, not adopted; "
                   "reports/ann/memory.md)"),
    "pid": ("workbench.controllers.pid:designed_pid", "PID optimised over the envelope (workbench/data/designs/pid_gains.json), PV-voltage guard"),
    "baseline-pid": ("workbench.controllers.pid:baseline_pid", "AMIGO PI tuned at 1000 W/m2, 250 V only (workbench/data/designs/pid_gains.json)"),
}


#: Controllers built from a gains file with a SHA-256 (:mod:`workbench.tuning.gains_file`).
GAINS_CONTROLLERS = ("pid", "baseline-pid")


def known_controllers() -> list[str]:
    """Names of the registered controllers."""
    return sorted(CONTROLLERS)


#: The design files each controller is built from, in ``workbench/data/designs`` (or a --design folder).
SHIPPED_DESIGNS: dict[str, tuple[str, ...]] = {
    "pid": ("pid_gains.json",), "baseline-pid": ("pid_gains.json",), "ann": ("ann_weights.json",),
    "ann-improved": ("ann_improved.json",), "ann-memory": ("ann_memory.json",)}
#: The factory's keyword naming its design file.
_FILE_OPTION = {"pid": "path", "baseline-pid": "path", "ann": "weights", "ann-improved": "weights",
                "ann-memory": "weights"}


def make_controller(name: str, plant, **options):
    """A new controller ``name`` for ``plant``.

    Parameters
    ----------
    name : str
        A registered name, or ``c:DIR``.
    plant : Plant
    **options
        Passed to the factory, except ``design``: a folder holding the controller's design file
        (``pid_gains.json``, ``ann_weights.json``, ...; :func:`design_options`), chosen explicitly,
        so a design made for another plant is used with a warning on stderr instead of refused.

    Raises
    ------
    ParameterError
        If ``name`` is not registered (the message lists the known names), or ``design`` is not a
        folder holding the design file.
    DatasetMismatch
        A design file fails its checksum.
    DesignMismatch
        A design file was made for another plant than ``plant``, or records none (without ``design``).

    Notes
    -----
    ``c:DIR`` is the C export in folder ``DIR`` (``workbench export-c``), compiled and run in the
    loop by :class:`workbench.export.sil.CController`.
    """
    options = dict(options)
    folder = options.pop("design", None)
    if isinstance(name, str) and name.startswith("c:"):
        if folder is not None:
            raise ParameterError(f"--design does not apply to the C export {name} (it holds its own design)")
        from ..export.sil import load_c_controller

        return load_c_controller(name, plant)
    if name not in CONTROLLERS:
        raise ParameterError(f"unknown controller '{name}'; known: {', '.join(known_controllers()) or 'none'}")
    if folder is not None:
        options.update(design_options(name, folder))
    for path in design_files(name, options):
        check_design_file(name, path, plant, explicit=folder is not None)
    target = CONTROLLERS[name][0]
    mod, _, func = target.partition(":")
    return getattr(importlib.import_module(mod), func)(plant, **options)


def design_options(name: str, folder) -> dict:
    """The factory options that build controller ``name`` from the design files in ``folder``.

    Parameters
    ----------
    name : str
        A registered controller built from design files.
    folder : path-like
        A folder holding the controller's design file (the shipped file's name).

    Raises
    ------
    ParameterError
        ``folder`` is not an existing folder, does not hold the file, or ``name`` has no design file.
    """
    from pathlib import Path

    files = SHIPPED_DESIGNS.get(name)
    if not files:
        raise ParameterError(f"controller '{name}' is built from no design file: --design does not apply "
                             f"(controllers with design files: {', '.join(SHIPPED_DESIGNS)})")
    folder = Path(folder)
    if not folder.is_dir():
        raise ParameterError(f"--design {folder}: not an existing folder (give the folder holding {files[0]})")
    missing = [f for f in files if not (folder / f).is_file()]
    if missing:
        raise ParameterError(f"--design {folder}: holds no {', '.join(missing)} (the design file of controller '{name}')")
    return {_FILE_OPTION[name]: folder / files[0]}


def check_design_file(name: str, path, plant, *, explicit: bool = False) -> bool:
    """Verify design file ``path`` of controller ``name`` (its checksum) and that it was made for ``plant``.

    Returns
    -------
    bool
        True if its plant fingerprint is ``plant``'s; False if not and ``explicit`` (warned on stderr).

    Raises
    ------
    DatasetMismatch
        The file fails its checksum (edited) or is malformed.
    DesignMismatch
        Another plant's fingerprint, or none, and not ``explicit``
        (:func:`workbench.model.fingerprint.check_design_plant`).
    """
    from ..model.fingerprint import check_design_plant, plant_fingerprint

    if name in GAINS_CONTROLLERS:  # a hand-edited gains file is never run as the design
        from ..tuning.gains_file import verify_gains_file

        recorded = verify_gains_file(path)
    else:
        from ..ann.network import load_weights

        recorded = load_weights(path).meta
    key = (str(path), plant_fingerprint(plant))
    if explicit and key in _WARNED:  # once per file and plant (falsify builds a controller per case)
        return False
    ok = check_design_plant(path, recorded, plant, explicit=explicit)
    if not ok:
        _WARNED.add(key)
    return ok


_WARNED: set = set()


def design_files(name: str, options: dict | None = None) -> list:
    """The design files controller ``name`` is built from (gains, weights), as paths.

    ``options`` given to the factory (``path=`` or ``weights=``) replace the shipped files, and so
    does a ``design`` folder (:func:`design_options`).
    """
    from pathlib import Path

    from ..core.paths import designs_dir

    options = options or {}
    if options.get("design") is not None and name in SHIPPED_DESIGNS:
        return [Path(options["design"]) / f for f in SHIPPED_DESIGNS[name]]
    for key in ("path", "weights"):
        if options.get(key) is not None:
            return [Path(options[key])]
    return [designs_dir() / f for f in SHIPPED_DESIGNS.get(name, [])]
