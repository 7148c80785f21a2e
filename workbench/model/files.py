"""Reading the plant's data files (TOML) with units, sources and strict keys.

A model file holds quantities as inline tables::

    [inductors]
    L1 = { value = 3.0, unit = "mH", source = "paper Table I" }

Every quantity must carry a unit; the loader converts it to the SI unit the schema expects and
rejects unknown keys, missing keys and incompatible units, naming the key and the file.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.errors import ModelFileError
from ..core.paths import models_dir
from ..core.targets import note_input

__all__ = ["Quantity", "find_model_file", "read_toml", "read_quantities", "to_si"]

_PREFIX = {"p": 1e-12, "n": 1e-9, "u": 1e-6, "µ": 1e-6, "m": 1e-3, "": 1.0, "k": 1e3, "M": 1e6}
_BASE = {"H", "F", "Hz", "ohm", "V", "A", "W", "s", "K", "J", "C"}
# Units that are not a prefixed base unit, as (SI unit, factor).
_SPECIAL = {
    "1": ("1", 1.0),
    "%": ("1", 0.01),
    "degC": ("degC", 1.0),
    "A/K": ("A/K", 1.0),
    "V/K": ("V/K", 1.0),
    "mA/K": ("A/K", 1e-3),
    "mV/K": ("V/K", 1e-3),
    "%/K": ("1/K", 0.01),
    "1/K": ("1/K", 1.0),
    "W/m2": ("W/m2", 1.0),
    "eV": ("eV", 1.0),
    "eV/K": ("eV/K", 1.0),
    "cells": ("1", 1.0),
}


@dataclass(frozen=True)
class Quantity:
    """A value converted to SI with the unit the file gave and where it came from."""

    value: float
    unit: str
    source: str




def find_model_file(kind: str, name: str) -> Path:
    """Path of the bundled model ``name`` of ``kind`` (a sub-folder of ``models/``).

    ``name`` may also be a path to a TOML file of the user's own: anything with a folder part
    (``./myconv.txt``) or a suffix is taken as a path and must be an existing regular file.
    """
    what = kind[:-1] if kind.endswith('s') else kind
    if not isinstance(name, (str, os.PathLike)) or not str(name).strip():
        raise ModelFileError(f"{what} name {name!r} is empty: give a name (see models/{kind}) or a path to a TOML file")
    text = os.fspath(name)
    p = Path(text)
    if p.suffix or os.sep in text or (os.altsep and os.altsep in text):
        if p.is_file():
            return p
        if p.exists():
            raise ModelFileError(f"{what} file {name} is not a regular file (a folder or a device)")
        raise ModelFileError(f"{what} file not found: {name}")
    folder = models_dir() / kind
    cand = folder / f"{name}.toml"
    if cand.is_file():
        return cand
    known = sorted(f.stem for f in folder.glob("*.toml")) if folder.is_dir() else []
    raise ModelFileError(f"unknown {what} '{name}'; known: {', '.join(known) or 'none'}")


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O, encoding and syntax errors into :class:`ModelFileError`.

    The file is recorded as an input of the running command (:func:`workbench.core.targets.note_input`).
    """
    note_input(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as err:
        raise ModelFileError(f"model file not found: {path}") from err
    except IsADirectoryError as err:
        raise ModelFileError(f"model file {path} is a folder, not a file") from err
    except UnicodeDecodeError as err:
        raise ModelFileError(f"malformed TOML in {path}: not UTF-8 text (byte {err.start})") from err
    except tomllib.TOMLDecodeError as err:
        raise ModelFileError(f"malformed TOML in {path}: {err}") from err
    except OSError as err:
        raise ModelFileError(f"cannot read model file {path}: {err.strerror or err}") from err


def to_si(unit: str) -> tuple[str, float]:
    """Return the SI unit and the factor that converts a value in ``unit`` to it."""
    if unit in _SPECIAL:
        return _SPECIAL[unit]
    for base in sorted(_BASE, key=len, reverse=True):
        if unit.endswith(base):
            prefix = unit[: -len(base)]
            if prefix in _PREFIX:
                return base, _PREFIX[prefix]
    raise KeyError(unit)


def read_quantities(
    table: Mapping[str, Any],
    schema: Mapping[str, str],
    where: str,
    optional: Mapping[str, float] | None = None,
) -> dict[str, Quantity]:
    """Read a table of quantities against a schema of expected SI units.

    Parameters
    ----------
    table : mapping
        The parsed TOML table, ``{key: {value, unit, source}}``.
    schema : mapping
        ``{key: SI unit}`` of the required keys.
    where : str
        Description of the file/table, used in messages.
    optional : mapping, optional
        ``{key: default SI value}`` of keys that may be missing (their unit is in ``schema``).

    Returns
    -------
    dict of str to Quantity
        Values converted to SI.
    """
    optional = dict(optional or {})
    unknown = sorted(set(table) - set(schema))
    if unknown:
        raise ModelFileError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(schema)}")
    missing = sorted(k for k in schema if k not in table and k not in optional)
    if missing:
        raise ModelFileError(f"{where}: missing key(s) {', '.join(missing)}")
    out: dict[str, Quantity] = {}
    for key, si_unit in schema.items():
        if key not in table:
            out[key] = Quantity(float(optional[key]), si_unit, "default")
            continue
        entry = table[key]
        if not isinstance(entry, Mapping) or "value" not in entry or "unit" not in entry:
            raise ModelFileError(f"{where}: '{key}' must be a table {{ value = ..., unit = \"...\", source = \"...\" }}")
        extra = sorted(set(entry) - {"value", "unit", "source"})
        if extra:
            raise ModelFileError(f"{where}: '{key}' has unknown field(s) {', '.join(extra)}")
        value = entry["value"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ModelFileError(f"{where}: '{key}' value must be a finite number, got {value!r}")
        try:
            unit_si, factor = to_si(str(entry["unit"]))
        except KeyError as err:
            raise ModelFileError(f"{where}: '{key}' has unknown unit '{entry['unit']}'") from err
        if unit_si != si_unit:
            raise ModelFileError(
                f"{where}: '{key}' is in '{entry['unit']}', which is not convertible to '{si_unit}'"
            )
        out[key] = Quantity(float(value) * factor, str(entry["unit"]), str(entry.get("source", "")))
    return out
