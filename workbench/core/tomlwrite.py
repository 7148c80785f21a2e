"""A small TOML writer for the files the workbench generates (plans, specifications, plant files).

Enough for what those files hold: tables of strings, booleans, finite numbers, lists of those,
inline tables (one level) and arrays of tables.  The standard library reads TOML (``tomllib``) but
does not write it, and the generated files are simple enough not to need another dependency.
"""

from __future__ import annotations

import json
import math

from .errors import ParameterError

__all__ = ["dumps"]


def _scalar(key: str, v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ParameterError(f"{key} = {v!r} cannot be written to TOML: allowed finite numbers")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_scalar(key, e) for e in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_scalar(f'{key}.{k}', e)}" for k, e in v.items()) + " }"
    raise ParameterError(f"{key} of type {type(v).__name__} cannot be written to TOML: allowed str, bool, "
                         "int, float, list, dict")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(e, dict) for e in v)


def dumps(doc: dict, header: str = "") -> str:
    """TOML text of ``doc``: top-level scalars, then one ``[table]`` per dict, ``[[array]]`` per list of dicts.

    Parameters
    ----------
    doc : dict
        The document (as :func:`tomllib.loads` returns it, for the subset above).
    header : str, optional
        Comment lines put first (each prefixed with ``#`` and a space).

    Returns
    -------
    str
    """
    lines = [f"# {h}".rstrip() for h in header.splitlines()]
    plain = {k: v for k, v in doc.items() if not isinstance(v, dict) and not _is_table_array(v)}
    lines += [f"{_key(k)} = {_scalar(k, v)}" for k, v in plain.items()]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{_key(k)}]"] + [f"{_key(a)} = {_scalar(f'{k}.{a}', b)}" for a, b in v.items()]
        elif _is_table_array(v):
            for e in v:
                lines += ["", f"[[{_key(k)}]]"] + [f"{_key(a)} = {_scalar(f'{k}.{a}', b)}" for a, b in e.items()]
    return "\n".join(lines).lstrip("\n") + "\n"
