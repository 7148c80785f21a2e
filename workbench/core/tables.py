"""Tables of named columns written as CSV, Parquet or NPZ, with the same columns and units in every format.

A waveform is a few million rows of a dozen float columns.  Python-level formatting (``np.savetxt``)
spends seconds on it, so the CSV writer is Arrow's C++ writer (every float written in its shortest
form that reads back to the same double).  Column names carry their SI unit (``t_s``,
``v_out_V``, ``i_L1_A``, ``duty``); the unit of every column is also stored beside the data
(Parquet: the schema's field metadata; NPZ: the ``_columns`` and ``_units`` arrays; CSV: the
header).  Nothing is pickled: an NPZ holds plain numeric and string arrays
(``np.load(path, allow_pickle=False)`` reads it).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .errors import ParameterError
from .io import atomic_path

__all__ = ["FORMATS", "unit_of", "write_table", "read_table", "format_for"]

#: Table formats and their file suffixes.
FORMATS = {"csv": ".csv", "parquet": ".parquet", "npz": ".npz"}
#: Name suffix -> unit, the names of quantities of ``docs/design.md`` (longer suffixes first).
_UNIT_SUFFIXES = {"_W_m2": "W/m2", "_rad_s": "rad/s", "temperature_C": "degC", "_ohm": "ohm", "_hz": "Hz",
                  "_deg": "deg", "_db": "dB", "_s": "s", "_V": "V", "_A": "A", "_W": "W", "_J": "J", "_F": "F",
                  "_H": "H"}


def unit_of(name: str) -> str:
    """The SI unit a column name carries (``"v_out_V"`` -> ``"V"``, ``"duty"`` -> ``"1"``)."""
    for suf, unit in _UNIT_SUFFIXES.items():
        if name.endswith(suf):
            return unit
    return "1"


def format_for(path: str | os.PathLike, fmt: str | None = None) -> str:
    """The table format: ``fmt`` if given, else from the file's suffix (default ``csv``)."""
    if fmt is None:
        suffix = Path(path).suffix.lower()
        fmt = next((k for k, v in FORMATS.items() if v == suffix), "csv")
    if fmt not in FORMATS:
        raise ParameterError(f"format = {fmt!r} is unknown; allowed: {', '.join(FORMATS)}")
    return fmt


def _arrow_table(columns: Mapping[str, np.ndarray]):
    import pyarrow as pa

    fields, arrays = [], []
    for name, col in columns.items():
        arr = pa.array(np.ascontiguousarray(col))
        fields.append(pa.field(name, arr.type, metadata={"unit": unit_of(name)}))
        arrays.append(arr)
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def write_table(path: str | os.PathLike, columns: Mapping[str, np.ndarray], fmt: str | None = None) -> Path:
    """Write ``columns`` (name -> 1-D array, all the same length) atomically as CSV, Parquet or NPZ.

    Parameters
    ----------
    path : path-like
        Output file.
    columns : mapping of str to array
        The columns in order; names carry their unit (see :func:`unit_of`).
    fmt : {"csv", "parquet", "npz"}, optional
        Default: from the suffix of ``path`` (``csv`` when it names none of them).

    Returns
    -------
    pathlib.Path
    """
    fmt = format_for(path, fmt)
    cols = {str(k): np.asarray(v) for k, v in columns.items()}
    lengths = {v.shape for v in cols.values()}
    if len(lengths) > 1 or any(v.ndim != 1 for v in cols.values()):
        raise ParameterError(f"table columns must be 1-D and of one length, got shapes {sorted(lengths)}")
    with atomic_path(path) as tmp:
        if fmt == "npz":
            with open(tmp, "wb") as fh:
                np.savez(fh, _columns=np.array(list(cols)), _units=np.array([unit_of(k) for k in cols]), **cols)
        elif fmt == "parquet":
            import pyarrow.parquet as pq

            pq.write_table(_arrow_table(cols), tmp)
        else:
            import pyarrow.csv as pcsv

            with open(tmp, "wb") as fh:  # the header unquoted, as the names are plain identifiers
                fh.write((",".join(cols) + "\n").encode())
                pcsv.write_csv(_arrow_table(cols), fh, pcsv.WriteOptions(include_header=False, quoting_style="none"))
    return Path(path)


def read_table(path: str | os.PathLike, fmt: str | None = None) -> dict[str, np.ndarray]:
    """Read a table written by :func:`write_table` back as ``{name: array}`` in column order."""
    fmt = format_for(path, fmt)
    if fmt == "npz":
        with np.load(path, allow_pickle=False) as z:
            return {str(k): z[str(k)].copy() for k in z["_columns"]}
    if fmt == "parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(path)
    else:
        import pyarrow.csv as pcsv

        t = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(null_values=[], strings_can_be_null=False))
    return {name: t.column(name).to_numpy() for name in t.column_names}
