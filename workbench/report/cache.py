"""Content-addressed caching of expensive steps: a result is reused only if its inputs are unchanged.

A step's key is the SHA-256 of a canonical JSON of its inputs plus the fingerprint of the code and
model files it depends on, so editing a model file, a design file or the library invalidates
what it produced, and an interrupted run resumes from the steps that finished.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..core.io import atomic_write_json, to_jsonable

__all__ = ["fingerprint", "files_fingerprint", "step_key", "StepCache"]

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
    """Fingerprint of the library source and the model files (what every step depends on)."""
    files = list(_PACKAGE.rglob("*.py")) + list((_PACKAGE / "data" / "models").rglob("*.toml"))
    return files_fingerprint(files)


def step_key(name: str, inputs) -> str:
    """Key of one step: its name, its inputs (JSON) and the code/model fingerprint."""
    blob = json.dumps({"step": name, "inputs": to_jsonable(inputs), "code": fingerprint()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


class StepCache:
    """Records of finished steps in a folder (``<folder>/<name>.json`` with the key it was made with)."""

    def __init__(self, folder):
        self.folder = Path(folder)

    def _path(self, name: str) -> Path:
        return self.folder / f"{name.replace('/', '__')}.json"

    def get(self, name: str, key: str):
        """The stored result of ``name`` if it was made with ``key``, else None."""
        p = self._path(name)
        if not p.exists():
            return None
        try:
            rec = json.loads(p.read_text())
        except json.JSONDecodeError:
            return None
        return rec.get("result") if rec.get("key") == key else None

    def put(self, name: str, key: str, result) -> None:
        """Store ``result`` of ``name`` made with ``key`` (atomically)."""
        atomic_write_json(self._path(name), {"key": key, "result": result})
