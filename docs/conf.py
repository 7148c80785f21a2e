"""Sphinx configuration of the workbench's API reference.

Build (from the repository root; must finish without a single warning)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

The package is imported from the environment it is installed in (``pip install -e ".[docs]"``), so
there is no ``sys.path`` manipulation here.
"""

from __future__ import annotations

import workbench

project = "HGBC workbench"
author = "HGBC workbench contributors"
copyright = "HGBC workbench contributors"
release = workbench.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
]

root_doc = "index"
source_suffix = {".rst": "restructuredtext"}  # docs/design.md is linked as a download, not parsed
exclude_patterns = ["_build"]
templates_path: list[str] = []

# -- autodoc -------------------------------------------------------------------------------------
# Members follow each module's ``__all__``; signatures stay in the signature line and the
# numpydoc "Parameters" sections carry the types and units (type hints are not repeated there).
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"
autodoc_class_signature = "mixed"
autodoc_preserve_defaults = True
autosummary_generate = False  # the public-API tables link into api.rst; no stub pages

# -- numpydoc ------------------------------------------------------------------------------------
# Class members are documented by autodoc's ``:members:`` already; numpydoc's own member tables
# would list every dataclass field a second time.
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()

# Unresolved cross references are not errors: docstrings name numpy, casadi, torch and
# python-control objects that have no inventory here.
nitpicky = False

# -- HTML ----------------------------------------------------------------------------------------
html_theme = "alabaster"
html_title = f"HGBC workbench {release}"
html_static_path: list[str] = []
