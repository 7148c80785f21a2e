"""Content-addressed caching of expensive steps: a result is reused only if its inputs are unchanged.

A step's key is the SHA-256 of a canonical JSON of its inputs (arguments, the contents of the
files it reads, the plant's fingerprint) and of its *code*: the source of the modules that do the
step and of every workbench module they import, directly or not (read from the source with
:mod:`ast`, imports inside functions included, as ``tests/test_layers.py`` reads the layering).
Editing the Markdown renderer therefore reruns no design step, editing the PV model reruns every
step that evaluates it, and an interrupted run resumes from the steps that finished.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
from pathlib import Path

from ..core.io import atomic_write_json, to_jsonable

__all__ = ["fingerprint", "files_fingerprint", "module_closure", "code_fingerprint", "step_key", "StepCache"]

_PACKAGE = Path(__file__).resolve().parent.parent
_ROOT = _PACKAGE.parent


def files_fingerprint(paths) -> str:
    """SHA-256 over the names and contents of files (sorted)."""
    h = hashlib.sha256()
    for p in sorted(Path(p) for p in paths):
        h.update(str(p.relative_to(_ROOT) if p.is_relative_to(_ROOT) else p).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def fingerprint() -> str:
    """Fingerprint of the whole library source and the model files."""
    files = list(_PACKAGE.rglob("*.py")) + list((_PACKAGE / "data" / "models").rglob("*.toml"))
    return files_fingerprint(files)


def _module_file(mod: str) -> Path | None:
    p = _ROOT.joinpath(*mod.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return p.with_suffix(".py") if p.with_suffix(".py").is_file() else None


@functools.cache
def _direct_imports(mod: str, mtime_ns: int) -> frozenset:
    """Workbench modules imported anywhere in ``mod``'s source (``mtime_ns`` keys the memo)."""
    path = _module_file(mod)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "workbench"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "workbench":
                continue
            out.add(target)
            out |= {f"{target}.{a.name}" for a in node.names if _module_file(f"{target}.{a.name}") is not None}
    return frozenset(m for m in out if _module_file(m) is not None)


def module_closure(modules) -> list[Path]:
    """Source files of ``modules`` and of every workbench module they import, transitively, with the
    ``__init__.py`` of each package on the way (importing a module runs them).

    Parameters
    ----------
    modules : iterable of str
        Dotted module names (``workbench.pipeline.steps.pid``).

    Returns
    -------
    list of Path
        Sorted.
    """
    seen: set[str] = set()
    stack = list(modules)
    while stack:
        mod = stack.pop()
        if mod in seen or _module_file(mod) is None:
            continue
        seen.add(mod)
        parts = mod.split(".")
        stack += [".".join(parts[:k]) for k in range(1, len(parts))]  # the packages' __init__
        path = _module_file(mod)
        stack += _direct_imports(mod, path.stat().st_mtime_ns)
    return sorted(_module_file(m) for m in seen)


def code_fingerprint(modules) -> str:
    """SHA-256 of the source of ``modules`` and of what they import (:func:`module_closure`)."""
    return files_fingerprint(module_closure(modules))


def step_key(name: str, inputs, modules=None) -> str:
    """Key of one step: its name, its inputs (JSON) and its code.

    Parameters
    ----------
    name : str
    inputs : JSON-able
        Arguments, file fingerprints, the plant's fingerprint.
    modules : iterable of str, optional
        The modules that do the step (their import closure is the code part of the key); None:
        the whole library and the model files (:func:`fingerprint`).
    """
    code = fingerprint() if modules is None else code_fingerprint(tuple(modules))
    blob = json.dumps({"step": name, "inputs": to_jsonable(inputs), "code": code}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


class StepCache:
    """Records of finished steps in a folder (``<folder>/<name>.json`` with the key it was made with)."""

    def __init__(self, folder):
        self.folder = Path(folder)

    def _path(self, name: str) -> Path:
        return self.folder / f"{name.replace('/', '__')}.json"

    def _read(self, name: str):
        p = self._path(name)
        if not p.exists():
            return None
        try:
            rec = json.loads(p.read_text())
        except json.JSONDecodeError:
            return None
        return rec if isinstance(rec, dict) else None

    def get(self, name: str, key: str):
        """The stored result of ``name`` if it was made with ``key``, else None."""
        rec = self._read(name)
        return rec.get("result") if rec is not None and rec.get("key") == key else None

    def last_elapsed(self, name: str) -> float | None:
        """How long ``name`` took when it was last made [s], whatever its key (None if never)."""
        rec = self._read(name)
        try:
            value = float(rec["result"]["elapsed_s"])
        except (TypeError, KeyError, ValueError):
            return None
        return value if value >= 0 else None

    def put(self, name: str, key: str, result) -> None:
        """Store ``result`` of ``name`` made with ``key`` (atomically)."""
        atomic_write_json(self._path(name), {"key": key, "result": result})
