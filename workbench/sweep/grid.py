"""The grid file of ``workbench sweep``: the swept converter parameters and the variants they make.

The grid file (TOML) names the base plant and a few converter parameters (the keys of a converter
file: ``L1``, ``Co``, ``f_sw``, ``r_L1``, ``esr_Co``, ``d_max``, ...), each with its values and a unit::

    [sweep]                          # optional
    plant = "default"                # base plant: a name in models/plants or a path
    converter = "hgbc_paper"         # optional: the converter the grid edits (else the plant's)

    [grid]
    L1 = { values = [1.5, 3.0], unit = "mH" }
    Co_uF = [130.0, 260.0, 520.0]    # shorthand: the unit after the last underscore

``[sweep]`` may also name ``module`` and ``load`` (overrides of the plant's, as ``workbench study``
takes them); a relative path there is taken from the grid file's folder.  The grid is full
factorial (here 2 x 3 = 6 variants, :meth:`SweepGrid.variants`) and bounded (:data:`MAX_VARIANTS`).
:func:`load_grid` checks the file's form; the values' ranges are checked against the base
converter by :func:`workbench.sweep.spec.check_sweep`.  Each variant's converter file is the base
file with the grid's values (:func:`converter_text`).
"""

from __future__ import annotations

import hashlib
import itertools
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ModelFileError, ParameterError
from ..model.plant import ConverterParams

__all__ = ["MAX_VARIANTS", "GridParameter", "Variant", "SweptValue", "SweepGrid", "load_grid", "converter_text"]

#: Most variants a grid may have (three parameters at three values each).
MAX_VARIANTS = 27

_UNITS = ConverterParams._UNITS  # parameter -> SI unit, the keys of a converter file


@dataclass(frozen=True)
class GridParameter:
    """One swept converter parameter.

    Attributes
    ----------
    name : str
        The converter file's key (``L1``, ``Co``, ...).
    unit : str
        The unit the grid file gave (``mH``).
    values : tuple of float
        The values in that unit.
    si : tuple of float
        The same in SI units (as the converter file's loader converts them).
    """

    name: str
    unit: str
    values: tuple[float, ...]
    si: tuple[float, ...]

    def label(self, k: int) -> str:
        """``name = value unit`` of the ``k``-th value."""
        return f"{self.name} = {self.values[k]:g}{'' if self.unit == '1' else ' ' + self.unit}"

    @property
    def axis(self) -> str:
        """``name [unit]``, for tables and plots."""
        return f"{self.name} [{self.unit}]" if self.unit != "1" else self.name


@dataclass(frozen=True)
class Variant:
    """One point of the grid.

    Attributes
    ----------
    name : str
        Folder name (``L1-1.5mH_Co-130uF``).
    index : tuple of int
        Index of each parameter's value.
    values : dict
        ``{parameter: SI value}``.
    """

    name: str
    index: tuple[int, ...]
    values: dict[str, float]


@dataclass(frozen=True)
class SweptValue:
    """One swept parameter's value in one variant, as the sweep's rows record it.

    Attributes
    ----------
    value : float
        In the grid file's unit.
    unit : str
        That unit (``uF``; ``1`` for a dimensionless parameter).
    si : float
        The same in SI units.
    """

    value: float
    unit: str
    si: float

    def to_dict(self) -> dict:
        """``{"value": ..., "unit": ..., "si": ...}``."""
        return {"value": self.value, "unit": self.unit, "si": self.si}


@dataclass(frozen=True)
class SweepGrid:
    """A parsed grid file.

    Attributes
    ----------
    path : Path
        The grid file.
    plant : str
        The base plant (a name or a resolved path).
    module, converter, load : str or None
        Overrides of the plant's module, converter and load (names or resolved paths).
    parameters : tuple of GridParameter
    description : str
    sha256 : str
        SHA-256 of the grid file's bytes.
    """

    path: Path
    plant: str
    module: str | None
    converter: str | None
    load: str | None
    parameters: tuple[GridParameter, ...]
    description: str
    sha256: str

    def variants(self) -> list[Variant]:
        """The full-factorial variants, in the order of the file's parameters and values."""
        out = []
        for idx in itertools.product(*(range(len(p.values)) for p in self.parameters)):
            name = "_".join(_safe(f"{p.name}-{p.values[k]:.10g}{'' if p.unit == '1' else p.unit}")
                            for p, k in zip(self.parameters, idx))
            out.append(Variant(name, tuple(idx), {p.name: p.si[k] for p, k in zip(self.parameters, idx)}))
        return out

    def swept_values(self, variant: Variant) -> dict[str, SweptValue]:
        """``{parameter: its value}`` of ``variant``, in the file's order."""
        return {p.name: SweptValue(p.values[k], p.unit, p.si[k]) for p, k in zip(self.parameters, variant.index)}

    def to_dict(self) -> dict:
        """The grid as ``sweep.json`` records it (``grid``): the file, its hash and the parameters in both units."""
        return {"file": str(self.path), "sha256": self.sha256, "description": self.description,
                "plant": self.plant, "module": self.module, "converter": self.converter, "load": self.load,
                "parameters": [{"name": p.name, "unit": p.unit, "values": list(p.values), "si": list(p.si),
                                "si_unit": _UNITS[p.name]} for p in self.parameters]}


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "_", text.replace("µ", "u"))


def _resolve(value, key: str, where: str, folder: Path) -> str | None:
    """A ``[sweep]`` name or path: a path with a folder part or a suffix is taken from the grid file's folder."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise ModelFileError(f"{where} [sweep] {key} = {value!r}: give a name (see models/) or a path to a TOML file")
    p = Path(value)
    if (p.suffix or os.sep in value) and not p.is_absolute():
        return str((folder / p).resolve())
    return value


def _parameter(key: str, raw, where: str) -> GridParameter:
    from ..model.files import to_si

    allowed = ", ".join(_UNITS)
    if key in _UNITS:
        name = key
        if isinstance(raw, dict):
            extra = sorted(set(raw) - {"values", "unit", "source"})
            if extra or "values" not in raw or "unit" not in raw:
                raise ModelFileError(f"{where} [grid] {key}: expected {{ values = [...], unit = \"...\" }}"
                                     + (f", unknown field(s) {', '.join(extra)}" if extra else ""))
            values, unit = raw["values"], raw["unit"]
        elif _UNITS[key] == "1":
            values, unit = raw, "1"
        else:
            raise ModelFileError(f"{where} [grid] {key}: give the unit: {key} = {{ values = [...], unit = "
                                 f"\"{_UNITS[key]}\" }} or {key}_{_UNITS[key]} = [...]")
    else:
        name = unit = None
        for i in [m.start() for m in re.finditer("_", key)][::-1]:
            if key[:i] in _UNITS:
                name, unit = key[:i], key[i + 1:]
                break
        if name is None:
            raise ModelFileError(f"{where} [grid]: unknown parameter '{key}'; allowed: {allowed} "
                                 "(with the unit in a table or after an underscore: L1_mH)")
        values = raw
    if not isinstance(unit, str):
        raise ModelFileError(f"{where} [grid] {key}: the unit must be a string, got {unit!r}")
    try:
        si_unit, factor = to_si(unit)
    except KeyError:
        raise ModelFileError(f"{where} [grid] {key}: unknown unit '{unit}'; {name} is in {_UNITS[name]}") from None
    if si_unit != _UNITS[name]:
        raise ModelFileError(f"{where} [grid] {key}: unit '{unit}' is not convertible to '{_UNITS[name]}' ({name})")
    if not isinstance(values, list) or not values:
        raise ModelFileError(f"{where} [grid] {key}: expected a non-empty list of values, got {values!r}")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ModelFileError(f"{where} [grid] {key}: value {v!r} is not a finite number")
    si = tuple(float(v) * factor for v in values)  # as the converter file's loader converts them
    if len(set(si)) != len(si) or len({f"{float(v):.10g}" for v in values}) != len(values):
        raise ModelFileError(f"{where} [grid] {key}: the values {values} repeat one; allowed distinct values "
                             "(differing within 10 significant digits)")
    return GridParameter(name, unit, tuple(float(v) for v in values), si)


def load_grid(path) -> SweepGrid:
    """Read and check a grid file's format (the values' ranges are checked by :func:`workbench.sweep.spec.check_sweep`).

    Parameters
    ----------
    path : path-like
        The grid file (TOML).

    Returns
    -------
    SweepGrid

    Raises
    ------
    ModelFileError
        A missing or malformed file, an unknown table, key or parameter, a unit that does not
        convert, a value that is not a finite number, a repeated value, or more than
        :data:`MAX_VARIANTS` variants (one line naming the file and the key).
    """
    from ..model.files import read_toml

    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"grid file not found: {path}" if not p.exists() else f"grid file {path} is not a regular file")
    data = read_toml(p)
    where = str(path)
    unknown = sorted(set(data) - {"meta", "sweep", "grid"})
    if unknown:
        raise ModelFileError(f"{where}: unknown table(s) {', '.join(unknown)}; allowed: meta, sweep, grid")
    sweep = data.get("sweep", {})
    if not isinstance(sweep, dict):
        raise ModelFileError(f"{where}: [sweep] must be a table")
    bad = sorted(set(sweep) - {"plant", "module", "converter", "load"})
    if bad:
        raise ModelFileError(f"{where} [sweep]: unknown key(s) {', '.join(bad)}; allowed: plant, module, converter, load")
    grid = data.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise ModelFileError(f"{where}: missing table [grid] (the swept parameters, e.g. L1 = {{ values = [1.5, 3.0], "
                             "unit = \"mH\" })")
    params = [_parameter(k, v, where) for k, v in grid.items()]
    names = [q.name for q in params]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ModelFileError(f"{where} [grid]: parameter(s) {', '.join(twice)} given twice")
    n = math.prod(len(q.values) for q in params)
    if n > MAX_VARIANTS:
        raise ParameterError(f"{where} [grid]: {' x '.join(str(len(q.values)) for q in params)} = {n} variants is "
                             f"too many: allowed at most {MAX_VARIANTS} (each variant is a study of its own)")
    folder = p.resolve().parent
    meta = data.get("meta", {}) if isinstance(data.get("meta"), dict) else {}
    return SweepGrid(path=p, plant=_resolve(sweep.get("plant", "default"), "plant", where, folder),
                     module=_resolve(sweep.get("module"), "module", where, folder),
                     converter=_resolve(sweep.get("converter"), "converter", where, folder),
                     load=_resolve(sweep.get("load"), "load", where, folder),
                     parameters=tuple(params), description=str(meta.get("description", "")),
                     sha256=hashlib.sha256(p.read_bytes()).hexdigest())


def converter_text(base_file: Path, variant: Variant, grid: SweepGrid) -> str:
    """The variant's converter file: the base file with the grid's values (in the grid's units).

    Parameters
    ----------
    base_file : Path
        The base converter file.
    variant : Variant
    grid : SweepGrid

    Returns
    -------
    str
        TOML text (:func:`workbench.core.tomlwrite.dumps`).
    """
    from ..core.tomlwrite import dumps
    from ..model.files import read_toml

    doc = read_toml(base_file)
    by_name = {p.name: p for p in grid.parameters}
    for table in ("components", "parasitics", "limits"):
        for key in list(doc.get(table, {})):
            if key in variant.values:
                p = by_name[key]
                old = doc[table][key]
                doc[table][key] = {"value": p.values[variant.index[grid.parameters.index(p)]], "unit": p.unit,
                                   "source": f"workbench sweep {grid.path.name} (base {base_file.stem}: "
                                             f"{old.get('value')} {old.get('unit')})"}
    missing = [k for k in variant.values if not any(k in doc.get(t, {}) for t in ("components", "parasitics", "limits"))]
    for key in missing:  # an optional key the base file leaves out
        p = by_name[key]
        table = "components" if key in ("L1", "L2", "L3", "Cin", "C1", "Co", "f_sw") else (
            "limits" if key in ("d_min", "d_max", "v_out_max") else "parasitics")
        doc.setdefault(table, {})[key] = {"value": p.values[variant.index[grid.parameters.index(p)]], "unit": p.unit,
                                          "source": f"workbench sweep {grid.path.name}"}
    meta = dict(doc.get("meta", {}))
    meta["name"] = variant.name
    meta["description"] = (f"{base_file.stem} with " + ", ".join(p.label(k) for p, k in zip(grid.parameters, variant.index))
                           + " (workbench sweep)")
    doc = {"meta": meta, **{k: v for k, v in doc.items() if k != "meta"}}
    return dumps(doc, header=f"Variant {variant.name} of the sweep {grid.path.name}: converter {base_file.stem} "
                             "with the grid's values.")
