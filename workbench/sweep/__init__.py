"""``workbench sweep``: a grid of converter variants, each designed and judged as its own study.

One concept a module:

* :mod:`workbench.sweep.grid`: the grid file, its variants and each variant's converter file;
* :mod:`workbench.sweep.spec`: what a sweep is asked for and every check of it before any work;
* :mod:`workbench.sweep.variant`: one variant's run (its PID design or its whole study) and its
  result (``result.json``);
* :mod:`workbench.sweep.metrics`: what is measured of a variant with its PID in the loop;
* :mod:`workbench.sweep.results`: the frozen records of those measurements and their JSON;
* :mod:`workbench.sweep.outputs`: the comparison (``sweep.json`` and its record, ``sweep.md``,
  ``sweep.png``);
* :mod:`workbench.sweep.run`: :func:`run_sweep`, which checks, prepares and runs the variants.
"""

from .grid import MAX_VARIANTS, GridParameter, SweepGrid, SweptValue, Variant, converter_text, load_grid
from .metrics import PAPER_SCENARIOS, nominal_point, variant_metrics
from .outputs import SweepRecord, SweepRow, write_outputs
from .results import (
    FalsifySummary,
    NominalMetrics,
    PidMetrics,
    ScenarioMetrics,
    ScenarioRun,
    SegmentResult,
    SwitchedNominal,
    VariantMetrics,
)
from .run import run_sweep
from .spec import STEPS, CheckedSweep, SweepSpec, check_sweep
from .variant import RanOn, VariantResult, VariantTask, run_variant

__all__ = ["MAX_VARIANTS", "STEPS", "PAPER_SCENARIOS", "GridParameter", "Variant", "SweptValue", "SweepGrid",
           "SweepSpec", "CheckedSweep", "load_grid", "check_sweep", "converter_text", "run_sweep", "run_variant",
           "VariantTask", "variant_metrics", "nominal_point", "write_outputs", "RanOn", "PidMetrics", "SegmentResult",
           "ScenarioRun", "ScenarioMetrics", "SwitchedNominal", "NominalMetrics", "VariantMetrics", "FalsifySummary",
           "VariantResult", "SweepRow", "SweepRecord"]
