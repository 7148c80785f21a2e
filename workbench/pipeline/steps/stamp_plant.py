"""Stamp design files that record no plant with the default plant's fingerprint.

The gains file, the weights files and the dataset manifest record the fingerprint of the plant
they were made for (:mod:`workbench.model.fingerprint`).  For a file that records none, this
step adds ``plant_fingerprint`` and ``plant_description`` where their writers put them (after the
``plant`` entry) and rewrites each file with its own writer, so the checksums are recomputed
exactly as a regeneration would compute them:

* ``pid_gains.json``: :func:`workbench.tuning.gains_file.write_gains_file` (``sha256`` of the document);
* ``ann_weights.json``, ``ann_improved.json``, ``ann_memory.json``: :func:`workbench.ann.network.save_weights`
  (``sha256`` of the payload; the fingerprint goes into ``payload.meta``);
* ``dataset/manifest.json``: :func:`workbench.core.io.atomic_write_json`, as
  :func:`workbench.dataset.generate.generate_dataset` writes it (the fingerprint must agree with
  the manifest's plant record, which is checked).

A file is verified before it is stamped (checksum, dataset against its manifest) and is refused if
it names another plant, or already records another fingerprint.  Stamping twice changes nothing.

Run: ``python -m workbench.pipeline.steps.stamp_plant [--plant default] [--designs DIR]``.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from workbench.ann.network import AnnWeights, load_weights, save_weights
from workbench.core.errors import DesignMismatch
from workbench.core.io import atomic_write_json
from workbench.core.paths import designs_dir
from workbench.dataset.generate import MANIFEST_FILE, load_dataset
from workbench.model.fingerprint import FINGERPRINT_KEY, plant_fingerprint, record_fingerprint, stamped
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.tuning.gains_file import verify_gains_file, write_gains_file

log = logging.getLogger(__name__)

GAINS = "pid_gains.json"
WEIGHTS = ("ann_weights.json", "ann_improved.json", "ann_memory.json")
DATASET = "dataset"


def _check(path: Path, doc: dict, plant, name_key: str = "plant") -> None:
    name = doc.get(name_key)
    if isinstance(name, str) and name != plant.name:
        raise DesignMismatch(f"{path} names plant '{name}', not '{plant.name}': not stamping it")
    have = doc.get(FINGERPRINT_KEY)
    if have is not None and have != plant_fingerprint(plant):
        raise DesignMismatch(f"{path} already records plant {str(have)[:8]}, not {plant_fingerprint(plant)[:8]}")


def stamp_gains(path: Path, plant) -> Path:
    """Re-write a gains file with ``plant``'s fingerprint (:func:`write_gains_file`, as ``workbench/pipeline/steps/pid.py``)."""
    doc = verify_gains_file(path)
    _check(path, doc, plant)
    return write_gains_file(path, doc, plant=plant)


def stamp_weights(path: Path, plant) -> Path:
    """Re-write a weights file with ``plant``'s fingerprint in ``meta`` (:func:`save_weights`)."""
    w = load_weights(path)
    _check(path, w.meta, plant)
    return save_weights(AnnWeights(w.architecture, w.input_mean, w.input_scale, w.layers, stamped(w.meta, plant)), path)


def stamp_manifest(folder: Path, plant) -> Path:
    """Re-write a dataset manifest with ``plant``'s fingerprint (its plant record must be ``plant``'s)."""
    load_dataset(folder)  # the data agree with the manifest
    path = folder / MANIFEST_FILE
    man = json.loads(path.read_text())
    _check(path, man, plant, name_key="")
    if record_fingerprint(man["plant"]) != plant_fingerprint(plant):
        raise DesignMismatch(f"{path}: its plant record is not the plant '{plant.name}' "
                             f"({record_fingerprint(man['plant'])[:8]} vs {plant_fingerprint(plant)[:8]})")
    out = atomic_write_json(path, stamped(man, plant))
    load_dataset(folder)  # the stamped manifest passes its checks
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="default")
    ap.add_argument("--designs", type=Path, default=designs_dir(), help="folder of the design files")
    args = ap.parse_args(argv)
    def work():
        plant = load_plant(args.plant)
        d = args.designs
        done = [stamp_gains(d / GAINS, plant)]
        done += [stamp_weights(d / f, plant) for f in WEIGHTS]
        done.append(stamp_manifest(d / DATASET, plant))
        for p in done:
            log.info(f"stamped {p} with plant {plant_fingerprint(plant)[:8]} ({plant.name})")

    return run_command("stamp-plant", work, log)


if __name__ == "__main__":
    raise SystemExit(main())
