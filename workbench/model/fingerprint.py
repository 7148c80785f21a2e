"""The plant fingerprint: which plant a design file (gains, weights, dataset) was made for.

A design is only valid for the plant it was designed on: PID gains tuned for one converter's
``L`` and ``C`` may be unstable on another, a network trained on one module's optimal duties
means nothing for another.  Every design file therefore records

``plant_fingerprint``
    The SHA-256 (hex) of a canonical JSON of the plant's parameters: the PV module
    (:class:`~workbench.model.pv.PVModule`), the converter
    (:class:`~workbench.model.plant.ConverterParams`) and the load with its envelope
    (:class:`~workbench.model.plant.LoadParams`), SI values as stored in those frozen dataclasses.
``plant_description``
    A short human description: the plant file's name and the module, converter and load names.

The canonical JSON leaves out every ``name`` (a copy of a model file under another name is the
same plant), the device level of the switched simulation with the converter file's ``[devices]``
table, and the converter's switch output capacitance ``c_oss`` (:data:`EXCLUDED_CONVERTER`), a value
of the device levels and the SPICE netlist only: the controllers are designed on the averaged
model, which has no such capacitance, and a run at another device level, or a co-simulation with
``--c-oss``, is the same plant.  Every number is written as a float
rounded to :data:`SIGNIFICANT_DIGITS` significant digits: values read from TOML files are exact
on any CPU, but a datasheet module's five single-diode parameters are solved numerically and may
differ in their last bits between CPUs and libraries; rounding makes the same plant files give
the same fingerprint everywhere, while any edit of a model value beyond the tenth digit changes it.

:func:`check_design_plant` compares the fingerprint a file records with the run's plant and
raises :class:`~workbench.core.errors.DesignMismatch` with one line naming both (or warns on
stderr when the user chose the design explicitly, ``--design DIR``).  A plant variant drawn from
a tolerance set (:mod:`workbench.model.tolerances`) records the fingerprint of the nominal plant
it varies and its own as drawn (:class:`~workbench.model.plant.VariantOf`): the designs of the
nominal plant run on it without ``--design``, which is what variants are for, as long as its
parameters are still the drawn ones.

Examples
--------
>>> from workbench.model.plant import load_plant
>>> plant = load_plant("default")
>>> plant_fingerprint(plant) == plant_fingerprint(load_plant("default"))
True
>>> len(plant_fingerprint(plant))
64
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging

from ..core.errors import DesignMismatch

log = logging.getLogger(__name__)

__all__ = ["FINGERPRINT_KEY", "DESCRIPTION_KEY", "SIGNIFICANT_DIGITS", "EXCLUDED_CONVERTER", "plant_record", "record_fingerprint",
           "plant_fingerprint", "plant_description", "plant_stamp", "stamped", "check_design_plant"]

#: Key of the fingerprint in a design file (inside the part its SHA-256 covers).
FINGERPRINT_KEY = "plant_fingerprint"
#: Key of the human description beside it.
DESCRIPTION_KEY = "plant_description"
#: Significant digits every number of the canonical JSON is rounded to.
SIGNIFICANT_DIGITS = 10
#: Converter parameters left out of the fingerprint (device levels and SPICE netlist only).
EXCLUDED_CONVERTER = ("c_oss",)


def plant_record(plant) -> dict:
    """The plant's parameters as plain JSON-ready dicts (SI units).

    Parameters
    ----------
    plant : workbench.model.plant.Plant

    Returns
    -------
    dict
        ``{"pv": ..., "converter": ..., "load": ...}``: the fields of the module, converter and
        load dataclasses (the load's include the envelope), names included.
    """
    return {"pv": dataclasses.asdict(plant.pv), "converter": plant.converter.to_dict(),
            "load": dataclasses.asdict(plant.load)}


def _canonical(value):
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items() if k != "name"}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"plant parameter of type {type(value).__name__} has no canonical form") from None
    return float(f"{x:.{SIGNIFICANT_DIGITS}g}")


def record_fingerprint(record: dict) -> str:
    """SHA-256 (hex) of the canonical JSON of a plant record.

    Parameters
    ----------
    record : dict
        ``{"pv": ..., "converter": ..., "load": ...}`` as :func:`plant_record` returns it (or as a
        dataset manifest stores it, JSON round-tripped; other top-level keys are ignored).

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    body = {k: _canonical(record[k]) for k in ("pv", "converter", "load")}
    body["converter"] = {k: v for k, v in body["converter"].items() if k not in EXCLUDED_CONVERTER}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def plant_fingerprint(plant) -> str:
    """SHA-256 (hex) of the plant's module, converter and load parameters (see the module docstring)."""
    return record_fingerprint(plant_record(plant))


def plant_description(plant) -> str:
    """``"<plant file>: module <name>, converter <name>, load <name>"``."""
    return (f"{plant.name}: module {plant.pv.name}, converter {plant.converter.name}, "
            f"load {plant.load.name}")


def plant_stamp(plant) -> dict:
    """``{FINGERPRINT_KEY: ..., DESCRIPTION_KEY: ...}`` of ``plant``."""
    return {FINGERPRINT_KEY: plant_fingerprint(plant), DESCRIPTION_KEY: plant_description(plant)}


def stamped(doc: dict, plant) -> dict:
    """A copy of ``doc`` with the plant's fingerprint and description.

    The two entries follow the key ``"plant"`` when ``doc`` has one (the plant's name, or a
    dataset's plant record), else they are appended; entries already there are replaced.
    """
    stamp = plant_stamp(plant)
    out = {}
    for k, v in doc.items():
        if k in stamp:
            continue
        out[k] = v
        if k == "plant":
            out.update(stamp)
    out.update({k: v for k, v in stamp.items() if k not in out})
    return out


def _short(fp) -> str:
    return str(fp)[:8]


def check_design_plant(source, recorded: dict, plant, *, explicit: bool = False, what: str = "design",
                       remedy: str = "pass --design DIR to use it anyway", variants: bool | None = None) -> bool:
    """Check that a design was made for ``plant`` (or for the nominal plant ``plant`` is a variant of).

    Parameters
    ----------
    source : str or path-like
        The design file or dataset folder (named in the message).
    recorded : dict
        The part of the file holding :data:`FINGERPRINT_KEY` and :data:`DESCRIPTION_KEY` (a gains
        document, a weights file's ``meta``, a dataset manifest).
    plant : workbench.model.plant.Plant
        The run's plant.
    explicit : bool
        The user chose this design explicitly (``--design DIR``): a mismatch is a warning on
        stderr, not an error.
    what : str
        ``"design"`` or ``"dataset"``: the word the message starts with.
    remedy : str
        The end of the message: what the user can do.
    variants : bool, optional
        Accept the file on a variant of the plant it records (:attr:`Plant.variant_of
        <workbench.model.plant.Plant.variant_of>`, drawn by :mod:`workbench.model.tolerances`)
        whose parameters are still the ones drawn.  Default: for designs (``what == "design"``);
        a dataset or a plan holds its own plant's data, which a variant does not share.

    Returns
    -------
    bool
        True if the fingerprints agree (or ``plant`` is a variant of the recorded plant), False if
        they do not and ``explicit`` let it pass.

    Raises
    ------
    DesignMismatch
        The file records another plant's fingerprint, or none, and ``explicit`` is false.
    """
    fp = plant_fingerprint(plant)
    have = recorded.get(FINGERPRINT_KEY) if isinstance(recorded, dict) else None
    if have == fp:
        return True
    variant = getattr(plant, "variant_of", None)
    edited = ""
    if variant is not None and have == variant.nominal_fingerprint and (what == "design" if variants is None else variants):
        if fp == variant.fingerprint:
            log.debug("%s %s: made for plant %s, of which this run's plant %s is a variant", what, source,
                      _short(have), plant_description(plant))
            return True
        edited = (f" (a variant of it whose parameters changed after it was drawn as "
                  f"{_short(variant.fingerprint)}: another plant)")
    here = f"this run's plant is {_short(fp)} ({plant_description(plant)}){edited}"
    if not isinstance(have, str):
        msg = (f"{what} {source} records no plant (written before designs knew their plant), {here}; "
               f"regenerate it for this plant or {remedy}")
    else:
        desc = recorded.get(DESCRIPTION_KEY) or "no description"
        msg = f"{what} {source} was made for plant {_short(have)} ({desc}), {here}; {remedy}"
    if not explicit:
        raise DesignMismatch(msg)
    log.warning("%s; used anyway (--design)", msg.split("; ")[0])
    return False
