"""Checks and writers the CLI's output-writing sub-commands share (folder outputs as a set, run inputs).

A folder output is checked before the work (:func:`workbench.core.targets.check_output_dir`) and
written by :func:`write_folder` into a temporary folder that replaces the target when complete,
so a failed or interrupted run leaves the earlier folder as it was and never a mix of old and new
files.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from ..core.errors import ParameterError

__all__ = ["check_control_every", "verify_inputs", "write_folder"]


def check_control_every(value: int, scenario, plant) -> int:
    """``--control-every`` within [1, the scenario's number of switching periods]."""
    n = max(1, int(scenario.t_end_s * plant.converter.f_sw))
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= n:
        raise ParameterError(f"control_every = {value} is out of range: allowed [1, {n}] (the scenario's "
                             f"{n} switching periods)")
    return value


def verify_inputs(args, plant, names: Iterable[str]):
    """Check a closed-loop command's ``--out`` folder, scenario and ``--control-every`` before the run.

    Returns
    -------
    workbench.study.scenarios.Scenario
        The scenario, checked against the plant's physical limits.
    """
    from ..core.targets import check_output_dir
    from ..study.scenarios import load_scenario

    check_output_dir(args.out, names)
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
