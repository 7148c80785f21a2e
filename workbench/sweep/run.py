"""``workbench sweep``: a small grid of converter values, each run as an independent study, and their comparison.

The first step towards choosing components with the controller in the loop: every variant of
the converter gets its own PID design over the plant's envelope, and the variants are compared on
what the designed loop achieves (margins over the envelope, settling on the paper's scenarios,
efficiency at the nominal point), not on the open-loop plant alone.

:func:`run_sweep` checks everything first (:func:`workbench.sweep.spec.check_sweep`: the grid file
of :mod:`workbench.sweep.grid`, every variant's converter values and envelope, the output folder),
then writes each variant's converter file to ``DIR/converters/NAME.toml``
(:func:`workbench.sweep.grid.converter_text`) and prepares its study folder ``DIR/variants/NAME/``
(:mod:`workbench.pipeline.study`: ``study.json``, ``plant/`` with the converter file,
``designs/pid_spec.toml`` mapped onto the plant's envelope).  The variants
(:func:`workbench.sweep.variant.run_variant`) go through the executor
(:func:`workbench.core.executor.make_executor`: in this process, ``workers`` local processes, or
the workers of a Dask cluster at ``scheduler``, which must see ``DIR`` at the same path); a
finished variant records its result in ``DIR/variants/NAME/sweep/result.json`` with the key of
everything it depends on (plant, steps, requirements, code), and a rerun skips it.  The
comparison (:func:`workbench.sweep.outputs.write_outputs`) is rewritten as each variant finishes.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from ..core.io import atomic_write_json, atomic_write_text
from ..pipeline.cache import step_key
from .grid import converter_text
from .metrics import NOMINAL_RUN_S, NOMINAL_WINDOW_S, PAPER_SCENARIOS
from .outputs import SweepRecord, one_line, write_outputs
from .spec import SWEEP_FILE, CheckedSweep, SweepSpec, check_sweep, log
from .variant import VariantResult, VariantTask, earlier_result, run_variant

__all__ = ["run_sweep"]


def _variant_key(plant, spec: SweepSpec, req) -> str:
    from ..model.fingerprint import plant_fingerprint

    return step_key("sweep-variant", {"plant": plant_fingerprint(plant), "steps": spec.steps, "fast": spec.fast,
                                      "requirements": req.to_dict(), "scenarios": list(PAPER_SCENARIOS),
                                      "nominal": [NOMINAL_RUN_S, NOMINAL_WINDOW_S]})


def _plant_table(plant: str) -> dict:
    from ..model.files import find_model_file, read_toml

    return read_toml(find_model_file("plants", plant))["plant"]


def run_sweep(spec: SweepSpec) -> Path:
    """Check, prepare and run a sweep (see the module docstring); returns ``DIR/sweep.md``.

    Parameters
    ----------
    spec : SweepSpec

    Returns
    -------
    Path
        ``DIR/sweep.md``; ``DIR/sweep.json`` and ``DIR/sweep.png`` beside it.
    """
    from ..core.executor import make_executor
    from ..model.files import find_model_file
    from ..model.fingerprint import plant_description

    t0 = time.perf_counter()
    chk = check_sweep(spec)  # every check before anything is written
    out, grid = chk.out, chk.grid
    base_conv_file = find_model_file("converters", grid.converter or _plant_table(grid.plant)["converter"])
    record = SweepRecord(grid=grid, base_plant=plant_description(chk.base), base_converter_file=str(base_conv_file),
                         base_converter=chk.base.converter, steps=spec.steps, fast=spec.fast,
                         requirements_file=spec.requirements, variants=tuple(v.name for v in chk.variants))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / SWEEP_FILE, record.to_dict())
    rows: dict[str, VariantResult] = {}
    workers = max(1, min(int(spec.workers or 1), len(chk.variants)))
    inner = 1 if (workers > 1 or spec.scheduler) else None  # the variants run side by side: each one serially

    def finished(k, result: VariantResult):
        rows[result.variant] = result
        log(f"[{len(rows)}/{len(chk.variants)}] {result.variant}: {one_line(result)} ({result.elapsed_s:.0f} s)")
        write_outputs(out, record, chk, rows, plot=False, status="running")

    status = "interrupted"
    try:
        tasks = _prepare(spec, chk, base_conv_file, rows, inner)
        where = f"on the Dask cluster at {spec.scheduler}" if spec.scheduler else f"{workers} at a time"
        log(f"{len(chk.variants)} variant(s): {len(rows)} finished earlier, {len(tasks)} to run "
            f"({spec.steps} steps{', fast' if spec.fast else ''}, {where})")
        if tasks:
            ex = make_executor(workers, spec.scheduler)
            try:
                ex.map(run_variant, tasks, on_result=finished)
            finally:
                ex.close()
        status = "done"
    except BaseException as err:
        status = "interrupted" if isinstance(err, KeyboardInterrupt) else "stopped by an error"
        raise
    finally:
        record = dataclasses.replace(record, elapsed_s=time.perf_counter() - t0)
        path = write_outputs(out, record, chk, rows, plot=status == "done", status=status)
    log(f"wrote {path} in {record.elapsed_s:.1f} s")
    return path


def _prepare(spec: SweepSpec, chk: CheckedSweep, base_conv_file: Path, rows: dict[str, VariantResult],
             inner: int | None) -> list[VariantTask]:
    """Each variant's converter file and study folder; the finished variants' results go to ``rows``."""
    from ..pipeline.study import StudySpec, prepare_study

    out, grid = chk.out, chk.grid
    tasks = []
    for var in chk.variants:
        plant = chk.plants[var.name]
        folder = out / "variants" / var.name
        key = _variant_key(plant, spec, chk.requirements)
        done = None if spec.force else earlier_result(folder, key)
        if done is not None:
            log(f"{var.name}: finished earlier ({done.status}), reused")
            rows[var.name] = done
            continue
        conv_file = out / "converters" / f"{var.name}.toml"
        text = converter_text(base_conv_file, var, grid)
        if not conv_file.exists() or conv_file.read_text(encoding="utf-8") != text:
            atomic_write_text(conv_file, text)
        cfg = prepare_study(StudySpec(out=folder, plant=grid.plant, module=grid.module, converter=str(conv_file),
                                      load=grid.load, fast=spec.fast, workers=inner,
                                      force=spec.force), plant)
        tasks.append(VariantTask(var.name, str(folder), str(cfg.plant), str(cfg.pid_spec), spec.steps, spec.fast,
                                 spec.requirements, key, spec.force, cfg if spec.steps == "full" else None))
    return tasks
