"""``workbench study``: the whole pipeline of ``workbench report`` for the user's own plant.

The study is :func:`workbench.pipeline.run.run_report` with its own folders: the design files
go to ``DIR/designs/``, the reports to ``DIR/``, the step cache to ``DIR/.cache`` (a rerun reuses
every finished step, an interrupted one resumes), and the scenario runs and envelope searches use
the study's own designs, which carry the study plant's fingerprint.  Before any work (and before
anything is written) the inputs are checked (:func:`check_study`):

* the output folder is not inside the installed package or the checkout's ``designs/`` or
  ``reports/`` (nor holds them): those are what ``workbench report`` regenerates;
* the envelope has a feasible operating point, and the converter's ``d_max`` reaches the envelope's
  highest reference wherever the module has the power for it
  (:func:`workbench.model.envelope.check_envelope`);
* an existing output is an empty folder or the folder of an earlier study of the same plant
  (its ``study.json`` records the plant's fingerprint).

Then the study's inputs are written (:mod:`workbench.pipeline.study_inputs`): ``DIR/plant/`` (the
plant's files), ``DIR/designs/dataset_plan.toml`` and ``DIR/designs/pid_spec.toml`` (mapped onto the
plant's envelope) and ``DIR/study.json``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import OutputError
from ..core.io import atomic_write_json
from .places import check_outside_repository
from .run import REPORT_CONTROLLERS, REPORT_SCENARIOS, ReportConfig, run_report

__all__ = ["StudySpec", "STUDY_FALSIFY", "STUDY_FAST_FALSIFY", "check_outside_repository", "check_study",
           "prepare_study", "run_study"]

#: The searches of a study: the PID and the improved ANN over the envelope (as the report's).
STUDY_FALSIFY = (("pid", 2000), ("ann-improved", 2000))
#: A fast study's searches: a handful of cases each.
STUDY_FAST_FALSIFY = (("pid", 4), ("ann-improved", 4))
#: The file that marks a study folder and records its plant.
STUDY_FILE = "study.json"


@dataclass(frozen=True)
class StudySpec:
    """What ``workbench study`` was asked for.

    Attributes
    ----------
    out : Path
        The study's folder ``DIR``.
    plant : str
        Plant file name or path.
    module, converter, load : str, optional
        Overrides of the plant file's module, converter and load (names or files).
    fast : bool
        Toy sizes (the fast pipeline's: ``smoke`` plan, one 8x8 network, 2 x 2 PID grid, 4 cases
        per search), for tests.
    workers : int, optional
        Worker processes of the dataset and the searches.
    scheduler : str, optional
        Dask scheduler address (``tcp://host:port``) the envelope searches run their cases on.
    force : bool
        Ignore the study's step cache.
    """

    out: Path
    plant: str = "default"
    module: str | None = None
    converter: str | None = None
    load: str | None = None
    fast: bool = False
    workers: int | None = None
    scheduler: str | None = None
    force: bool = False


def _check_earlier(out: Path, fingerprint: str, description: str) -> None:
    """An existing ``out`` must be an empty folder or a study of the same plant."""
    if not out.exists() and not out.is_symlink():
        return
    if out.is_symlink() or not out.is_dir():
        raise OutputError(f"--out {out} exists and is not a folder: allowed a new folder, an empty one or the "
                          "folder of an earlier study of the same plant")
    entries = list(out.iterdir())
    if not entries:
        return
    marker = out / STUDY_FILE
    try:
        rec = json.loads(marker.read_text(encoding="utf-8"))
        recorded = rec["plant_fingerprint"]
    except (OSError, ValueError, KeyError, TypeError):
        raise OutputError(f"--out {out} exists and is not the folder of an earlier study (no readable {STUDY_FILE}): "
                          "allowed a new folder, an empty one or the folder of an earlier study of the same plant") from None
    if recorded != fingerprint:
        raise OutputError(f"--out {out} holds a study of another plant ({str(recorded)[:8]}: "
                          f"{rec.get('plant_description', '?')}), this plant is {fingerprint[:8]} ({description}): "
                          "allowed a new folder, an empty one or the folder of an earlier study of the same plant")


def check_study(spec: StudySpec, plant) -> Path:
    """All the checks of a study before any work (see the module docstring); returns ``DIR`` resolved.

    Raises
    ------
    workbench.core.errors.WorkbenchError
        One line naming what is wrong (the folder, or the parameter with its value and allowed range).
    """
    from ..core.targets import check_output_dir
    from ..model.envelope import check_envelope
    from ..model.fingerprint import plant_description, plant_fingerprint

    out = check_outside_repository(spec.out)
    check_output_dir(spec.out, {e.name: ("folder" if e.is_dir() else "file") for e in os.scandir(out)}
                     if out.is_dir() else ())
    _check_earlier(Path(spec.out), plant_fingerprint(plant), plant_description(plant))
    check_envelope(plant)
    from ..core.executor import check_scheduler

    check_scheduler(spec.scheduler)
    return out


def prepare_study(spec: StudySpec, plant) -> ReportConfig:
    """Write the study's inputs into ``DIR`` (after :func:`check_study`) and return its pipeline configuration."""
    from ..model.files import find_model_file
    from ..model.fingerprint import plant_description, plant_fingerprint
    from ..model.plant import load_plant
    from .study_inputs import plan_for_plant, spec_for_plant, write_plant_files

    out = Path(os.path.realpath(spec.out))
    designs = out / "designs"
    fp = plant_fingerprint(plant)
    # the marker first: a study interrupted from here on is resumed by the next run
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / STUDY_FILE, {"plant_fingerprint": fp, "plant_description": plant_description(plant),
                                         "plant_file": str(out / "plant" / f"{find_model_file('plants', spec.plant).stem}.toml"),
                                         "fast": spec.fast,
                                         "given": {"plant": spec.plant, "module": spec.module,
                                                   "converter": spec.converter, "load": spec.load}})
    plant_file = write_plant_files(out / "plant", spec.plant, spec.module, spec.converter, spec.load)
    copied = load_plant(plant_file)
    if plant_fingerprint(copied) != fp:  # pragma: no cover - the copy is the same files
        raise OutputError(f"the plant copied into {plant_file} differs from the one given ({fp[:8]})")
    designs.mkdir(parents=True, exist_ok=True)
    plan = plan_for_plant("smoke" if spec.fast else "default", plant_file, copied, designs / "dataset_plan.toml")
    pid_spec = spec_for_plant(copied, designs / "pid_spec.toml", fast=spec.fast)
    heading = (f"**Study of plant {plant_description(plant)}** (fingerprint {fp[:8]}, written by `workbench study`"
               f"{', fast: toy sizes' if spec.fast else ''}): the designs are in `designs/`, made for this plant.")
    return ReportConfig(out=out, plant=str(plant_file), controllers=REPORT_CONTROLLERS, scenarios=REPORT_SCENARIOS,
                        force=spec.force, fast=spec.fast, pid_spec=pid_spec,
                        falsify=STUDY_FAST_FALSIFY if spec.fast else STUDY_FALSIFY, designs=designs,
                        plan=str(plan), workers=spec.workers, scheduler=spec.scheduler, heading=heading,
                        ann_study=False)


def run_study(spec: StudySpec, plant) -> Path:
    """Check, prepare and run a study of ``plant`` (what ``spec`` names); returns ``DIR/report.md``."""
    check_study(spec, plant)
    return run_report(prepare_study(spec, plant))
