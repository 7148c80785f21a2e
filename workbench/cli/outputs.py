"""Checks and writers the CLI's output-writing sub-commands share (folder outputs as a set, run inputs).

Every folder output is checked before the work by the one folder rule,
:func:`workbench.core.targets.check_output_dir` (new, empty, or an earlier output of the same
command recognised by its marker file, :data:`FOLDER_MARKERS`).  ``verify``, ``cosim`` and
``export-c`` write it by :func:`write_folder` (or :func:`workbench.core.io.atomic_dir`) into a
temporary folder that replaces the target when complete, so a failed or interrupted run leaves the
earlier folder as it was and never a mix of old and new files; ``falsify``, ``dataset``, ``study``
and ``sweep`` add to an earlier output of theirs (they resume).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from ..core.errors import ParameterError

__all__ = ["FOLDER_MARKERS", "check_control_every", "check_out_folder", "verify_inputs", "write_folder"]

#: The file by which an earlier output folder of each command is recognised (``study`` and ``sweep``
#: check theirs, ``study.json`` and ``sweep.json``, in :mod:`workbench.pipeline.study` and
#: :mod:`workbench.sweep.spec`).
FOLDER_MARKERS = {"verify": "run.json", "cosim": "cosim.json", "falsify": "identity.json",
                  "export-c": "manifest.json", "dataset": ("manifest.json", ".cache", ".lock")}


def check_out_folder(out, command: str, names) -> Path:
    """``out`` checked as a folder output of ``command`` that writes ``names`` (see the module docstring)."""
    from ..core.targets import check_output_dir

    return check_output_dir(out, names, marker=FOLDER_MARKERS[command], command=command)


def check_control_every(value: int, scenario, plant) -> int:
    """``--control-every`` within [1, the scenario's number of switching periods]."""
    n = max(1, int(scenario.t_end_s * plant.converter.f_sw))
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= n:
        raise ParameterError(f"control_every = {value} is out of range: allowed [1, {n}] (the scenario's "
                             f"{n} switching periods)")
    return value


def verify_inputs(args, plant, names: Iterable[str], command: str = "verify"):
    """Check a closed-loop command's ``--out`` folder, scenario and ``--control-every`` before the run.

    Returns
    -------
    workbench.study.scenarios.Scenario
        The scenario, checked against the plant's physical limits.
    """
    from ..study.scenarios import load_scenario

    check_out_folder(args.out, command, names)
    scn = load_scenario(args.scenario)
    scn.check_plant(plant)
    if getattr(args, "control_every", None) is not None:
        check_control_every(args.control_every, scn, plant)
    return scn


def write_folder(out, names: Iterable[str], writer: Callable[[Path], object]) -> list[Path]:
    """Run ``writer(folder)`` on a temporary folder and move it to ``out`` as a whole; return the final paths."""
    from ..core.io import atomic_dir

    names = tuple(names)
    with atomic_dir(out, names) as tmp:
        writer(tmp)
        extra = sorted(p.name for p in tmp.iterdir() if p.name not in names)
        if extra:
            raise ParameterError(f"the output folder would hold unexpected files: {', '.join(extra)}")
    return [Path(out) / n for n in names]
