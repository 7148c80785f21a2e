"""Controllers by name: the one table every CLI command and report looks controllers up in.

Each controller is one :class:`ControllerEntry` of :data:`REGISTRY`: its name, its factory
``"module:function"`` (which takes the plant and returns a fresh controller implementing
:class:`workbench.sim.interface.Controller`), a description and the design files it is built
from.  ``CONTROLLERS``, ``SHIPPED_DESIGNS`` and ``GAINS_CONTROLLERS`` are read-only views of it.  Modules are imported
lazily, so a controller's dependencies (torch for the ANN) load only when it is used.

A controller built from design files (gains, weights) is built only if each file passes its
checksum and was made for the run's plant (its ``plant_fingerprint``,
:mod:`workbench.model.fingerprint`), or for the nominal plant of a variant drawn from a tolerance
set (:mod:`workbench.model.tolerances`); a design folder chosen explicitly (``design=DIR``, the CLI's
``--design DIR``) turns a plant mismatch into a warning on stderr.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import MappingProxyType

from ..core.errors import ParameterError
from ..core.validation import PATH, ArgType, check_args

__all__ = ["ControllerEntry", "REGISTRY", "CONTROLLERS", "SHIPPED_DESIGNS", "GAINS_CONTROLLERS", "make_controller",
           "known_controllers", "design_files", "design_options", "check_design_file"]


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller.

    Parameters
    ----------
    name : str
        The name commands and reports look it up by.
    factory : str
        ``"module:function"``; the function takes the plant (and options) and returns a fresh
        controller.
    description : str
        One line for ``workbench controllers`` and the docs.
    design_files : tuple of str
        The design files it is built from, in ``workbench/data/designs`` (or a ``--design`` folder);
        empty for a controller with fixed parameters.
    file_option : str or None
        The factory's keyword naming its design file; None exactly when it has none.
    gains_file : bool
        Its design file is a gains file with a SHA-256 (:mod:`workbench.tuning.gains_file`), else
        a weights file (:func:`workbench.ann.network.load_weights`).
    """

    name: str
    factory: str
    description: str
    design_files: tuple[str, ...] = ()
    file_option: str | None = None
    gains_file: bool = False

    def __post_init__(self):
        mod, sep, func = self.factory.partition(":")
        if not (mod and sep and func):
            raise ValueError(f"controller {self.name}: factory {self.factory!r} is not 'module:function'")
        if bool(self.design_files) != (self.file_option is not None) or (self.gains_file and not self.design_files):
            raise ValueError(f"controller {self.name}: design_files, file_option and gains_file disagree")


_ENTRIES = (
    ControllerEntry("pi", "workbench.controllers.pi:simple_pi",
                    "simple PI on v_out (kp 1e-4 /V, ki 0.05 /(V s)), clamping anti-windup"),
    ControllerEntry("ann", "workbench.ann.controller:trained_ann",
                    "the paper's ANN (v_ref, v_out, v_pv, e; two sigmoid layers), no integrator",
                    ("ann_weights.json",), "weights"),
    ControllerEntry("ann-improved", "workbench.ann.controller:improved_ann",
                    "the paper's network trained with steady-state anchors, with a start-up interlock, start-up "
                    "charge at the maximum-power voltage, maximum-power cap and residual integrator (see reports/ann)",
                    ("ann_improved.json",), "weights"),
    ControllerEntry("ann-memory", "workbench.ann.controller:memory_ann",
                    "a network with one control interval of memory (tried, not adopted; reports/ann/memory.md)",
                    ("ann_memory.json",), "weights"),
    ControllerEntry("pid", "workbench.controllers.pid:designed_pid",
                    "PID optimised over the envelope (workbench/data/designs/pid_gains.json), PV-voltage guard",
                    ("pid_gains.json",), "path", gains_file=True),
    ControllerEntry("baseline-pid", "workbench.controllers.pid:baseline_pid",
                    "AMIGO PI tuned at 1000 W/m2, 250 V only (workbench/data/designs/pid_gains.json)",
                    ("pid_gains.json",), "path", gains_file=True),
)

#: name -> :class:`ControllerEntry`: the one table; the views below are derived from it.
REGISTRY = MappingProxyType({e.name: e for e in _ENTRIES})
#: name -> ("module:factory", description), read-only.
CONTROLLERS = MappingProxyType({e.name: (e.factory, e.description) for e in _ENTRIES})
#: name -> the design files it is built from, for the controllers built from design files; read-only.
SHIPPED_DESIGNS = MappingProxyType({e.name: e.design_files for e in _ENTRIES if e.design_files})
#: Controllers built from a gains file with a SHA-256 (:mod:`workbench.tuning.gains_file`).
GAINS_CONTROLLERS = tuple(e.name for e in _ENTRIES if e.gains_file)

_NAME = ArgType("be a str (a registered controller name or c:DIR)", lambda v: isinstance(v, str))


def known_controllers() -> list[str]:
    """Names of the registered controllers.

    Examples
    --------
    >>> known_controllers()
    ['ann', 'ann-improved', 'ann-memory', 'baseline-pid', 'pi', 'pid']
    """
    return sorted(REGISTRY)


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
    from ..model.plant import Plant

    check_args("make_controller", name=(name, _NAME), plant=(plant, Plant),
               design=(options.get("design"), (PATH, None)))
    options = dict(options)
    folder = options.pop("design", None)
    if name.startswith("c:"):
        if folder is not None:
            raise ParameterError(f"--design does not apply to the C export {name} (it holds its own design)")
        from ..export.sil import load_c_controller

        return load_c_controller(name, plant)
    if name not in REGISTRY:
        raise ParameterError(f"unknown controller '{name}'; known: {', '.join(known_controllers()) or 'none'}")
    if folder is not None:
        options.update(design_options(name, folder))
    for path in design_files(name, options):
        check_design_file(name, path, plant, explicit=folder is not None)
    mod, _, func = REGISTRY[name].factory.partition(":")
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

    entry = REGISTRY.get(name)
    files = entry.design_files if entry else ()
    if not files:
        raise ParameterError(f"controller '{name}' is built from no design file: --design does not apply "
                             f"(controllers with design files: {', '.join(SHIPPED_DESIGNS)})")
    folder = Path(folder)
    if not folder.is_dir():
        raise ParameterError(f"--design {folder}: not an existing folder (give the folder holding {files[0]})")
    missing = [f for f in files if not (folder / f).is_file()]
    if missing:
        raise ParameterError(f"--design {folder}: holds no {', '.join(missing)} (the design file of controller '{name}')")
    return {entry.file_option: folder / files[0]}


def check_design_file(name: str, path, plant, *, explicit: bool = False) -> bool:
    """Verify design file ``path`` of controller ``name`` (its checksum) and that it was made for ``plant``.

    Returns
    -------
    bool
        True if its plant fingerprint is ``plant``'s, or ``plant`` is a variant of that plant as drawn
        (:class:`~workbench.model.plant.VariantOf`); False if not and ``explicit`` (warned on stderr).

    Raises
    ------
    DatasetMismatch
        The file fails its checksum (edited) or is malformed.
    DesignMismatch
        Another plant's fingerprint, or none, and not ``explicit``
        (:func:`workbench.model.fingerprint.check_design_plant`).
    """
    from ..model.fingerprint import check_design_plant, plant_fingerprint

    entry = REGISTRY.get(name)
    if entry is not None and entry.gains_file:  # a hand-edited gains file is never run as the design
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
    entry = REGISTRY.get(name)
    files = entry.design_files if entry is not None else ()
    if options.get("design") is not None and files:
        return [Path(options["design"]) / f for f in files]
    for key in ("path", "weights"):
        if options.get(key) is not None:
            return [Path(options[key])]
    return [designs_dir() / f for f in files]
