"""The documentation: the design notes are self-contained and the API reference builds cleanly.

The API reference is built by Sphinx (autodoc + numpydoc) from ``docs/`` with warnings as errors::

    python -m sphinx -W --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ROOT / "docs" / "design.md"

#: Headings other files refer to ("docs/design.md, section ...").
DESIGN_HEADINGS = ("The converter", "The load", "Device data", "ngspice recipe", "Co-simulation", "Names of quantities")

#: What the repository must carry itself, checked in these places (``reports/`` is generated).
SCANNED = ("workbench", "designs", "tests", "benchmarks", "docs", "README.md", "pyproject.toml")
SKIPPED_DIRS = {"__pycache__", "_build", ".pytest_cache", ".hypothesis"}
FORBIDDEN = (
    ("a path outside the repository", re.compile(re.escape(".." + "/" + "shared"))),
    ("the design notes by their old name", re.compile(re.escape("DESIGN.md"))),
    ("an issue number", re.compile(r"\bissue [0-9]+", re.IGNORECASE)),
)


def _scanned_files():
    me = Path(__file__).resolve()
    for name in SCANNED:
        top = ROOT / name
        paths = [top] if top.is_file() else sorted(top.rglob("*"))
        for path in paths:
            if not path.is_file() or path.resolve() == me:
                continue
            if SKIPPED_DIRS.intersection(path.relative_to(ROOT).parts):
                continue
            data = path.read_bytes()
            if b"\0" in data[:8192]:  # binary (numpy archives, compiled files)
                continue
            yield path, data.decode("utf-8", errors="replace")


def test_design_notes_have_the_referenced_sections():
    assert DESIGN.is_file(), "docs/design.md is missing"
    headings = {m.group(1).strip() for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", DESIGN.read_text(), re.M)}
    missing = [h for h in DESIGN_HEADINGS if h not in headings]
    assert not missing, f"docs/design.md lacks the headings {missing}"


def test_repository_is_self_contained():
    hits = []
    for path, text in _scanned_files():
        for what, pattern in FORBIDDEN:
            for m in pattern.finditer(text):
                line = text.count("\n", 0, m.start()) + 1
                hits.append(f"{path.relative_to(ROOT)}:{line}: {what} ({m.group(0)!r})")
    assert not hits, "the repository must carry these facts itself:\n" + "\n".join(hits)


def test_api_reference_covers_every_module_and_public_name():
    import workbench

    api = (ROOT / "docs" / "api.rst").read_text()
    documented = set(re.findall(r"^\.\. automodule:: (\S+)", api, re.M))
    modules = {
        ".".join(path.relative_to(ROOT).with_suffix("").parts)
        for path in (ROOT / "workbench").glob("*/*.py")
        if path.name != "__init__.py" and path.parent.name != "data"
    }
    assert not modules - documented, f"docs/api.rst lacks automodule entries for {sorted(modules - documented)}"
    missing = [name for name, module in workbench._API.items() if f"~{module}.{name}" not in api]
    assert not missing, f"docs/api.rst does not list the public names {missing}"


@pytest.mark.slow
def test_api_reference_builds_without_warnings(tmp_path):
    out = tmp_path / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), "docs", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, f"sphinx failed (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    api = (out / "api.html").read_text()
    assert "load_plant" in api
    assert "verify" in api
