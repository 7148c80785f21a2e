"""The PID gains file (``workbench/data/designs/pid_gains.json``) with its SHA-256: written once, verified on load.

The file holds the designed PID (key ``"pid"``: gains, PV guard, worst margins) and the classical
baseline (``"baseline-pid"``), written by ``workbench/pipeline/steps/pid.py``.  A gains file edited by hand
(``kp`` times 100) would otherwise be run as if it were the design, so the writer adds ``sha256``:
the SHA-256 of the canonical JSON of everything else (keys sorted, no spaces, floats in their
shortest round-trip form), and every controller built by name from a gains file
(:func:`workbench.study.registry.make_controller`) verifies it first.  The file also records the
fingerprint of the plant the gains were designed for (``plant_fingerprint``, covered by the
checksum; :mod:`workbench.model.fingerprint`), and a run on another plant is refused.  To run gains
of your own, write them with :func:`write_gains_file` and its ``plant``.

Examples
--------
>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "g.json"
>>> _ = write_gains_file(p, {"pid": {"gains": {"kp": 1e-4, "ki": 0.1}}})
>>> verify_gains_file(p)["pid"]["gains"]["kp"]
0.0001
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..core.errors import DatasetMismatch, ModelFileError
from ..core.io import atomic_write_json, to_jsonable
from ..core.targets import note_input

__all__ = ["CHECKSUM_KEY", "gains_digest", "write_gains_file", "verify_gains_file"]

CHECKSUM_KEY = "sha256"


def gains_digest(doc: dict) -> str:
    """SHA-256 of the canonical JSON of ``doc`` without its ``sha256`` entry."""
    body = {k: v for k, v in to_jsonable(doc).items() if k != CHECKSUM_KEY}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def write_gains_file(path: str | os.PathLike, doc: dict, *, plant=None) -> Path:
    """Write a gains document atomically with its ``sha256``.

    Parameters
    ----------
    path : path-like
        Output file (JSON).
    doc : dict
        ``{"pid": {...}, "baseline-pid": {...}, ...}``; a ``sha256`` entry in it is replaced.
    plant : workbench.model.plant.Plant, optional
        The plant the gains were designed for: its ``plant_fingerprint`` and ``plant_description``
        (:mod:`workbench.model.fingerprint`) are recorded after the ``plant`` entry, inside the part
        the checksum covers.  A gains file without them is refused by
        :func:`workbench.study.registry.make_controller` (it records no plant).
    """
    if plant is not None:
        from ..model.fingerprint import stamped

        doc = stamped(doc, plant)
    body = {k: v for k, v in to_jsonable(doc).items() if k != CHECKSUM_KEY}
    body[CHECKSUM_KEY] = gains_digest(body)
    return atomic_write_json(path, body)


def verify_gains_file(path: str | os.PathLike) -> dict:
    """Read a gains file and verify its ``sha256``; return the document.

    Raises
    ------
    ModelFileError
        Missing, unreadable or not a JSON object.
    DatasetMismatch
        No ``sha256``, or one that does not match the contents (the file was edited).
    """
    path = Path(path)
    note_input(path)
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError as err:
        raise ModelFileError(f"{path}: gains file not found; run workbench/pipeline/steps/pid.py") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{path}: not a readable JSON gains file ({type(err).__name__}: {err})") from err
    if not isinstance(doc, dict):
        raise ModelFileError(f"{path}: a gains file holds a JSON object, got {type(doc).__name__}")
    if doc.get("format") == "workbench-ann":  # its checksum is over its payload: not a gains file that was edited
        raise ModelFileError(f"{path} is an ANN weights file (format workbench-ann), not a PID gains file: give the "
                             "gains file (pid_gains.json)")
    stored = doc.get(CHECKSUM_KEY)
    if not isinstance(stored, str):
        raise DatasetMismatch(f"{path}: gains file has no sha256; write it with "
                              "workbench.tuning.gains_file.write_gains_file (workbench/pipeline/steps/pid.py does)")
    if stored != gains_digest(doc):
        raise DatasetMismatch(f"{path}: gains file fails its SHA-256 (edited after it was written); "
                              "regenerate it with workbench/pipeline/steps/pid.py or write_gains_file")
    return doc
