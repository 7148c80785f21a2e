"""The package's layers run one way, and its import graph has no cycles.

The stages, lowest first::

    core < model < sim < spice < controllers < {tuning, dataset} < ann < export < study < report < pipeline < sweep < cli

A module may import from its own subpackage and from lower layers only (``tuning`` and ``dataset``
are peers and may not import each other).  The graph is read from the source with :mod:`ast`
(imports inside functions count too), so a lazy import cannot hide an upward edge.  The
controller registry names its factories as strings on purpose (to load torch only with the ANN);
those are checked separately to name modules that exist.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "workbench"
LAYERS = ["core", "model", "sim", "spice", "controllers", ("tuning", "dataset"), "ann", "export", "study", "report", "pipeline", "sweep", "cli"]
RANK = {}
for _rank, _layer in enumerate(LAYERS):
    for _name in (_layer if isinstance(_layer, tuple) else (_layer,)):
        RANK[_name] = _rank


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Fully qualified workbench modules imported by the file at ``path``."""
    return _imports_as(path, _module_name(path))


def _imports_as(path: Path, me: str) -> set[str]:
    """The imports of the file at ``path`` read as if it were the module ``me``."""
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("workbench")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("workbench"):
                continue
            if node.module is None or _is_package(target):
                # "from . import x" / "from ..pkg import mod": the names may be modules
                for a in node.names:
                    cand = f"{target}.{a.name}"
                    out.add(cand if _exists(cand) else target)
            else:
                out.add(target)
    return out


def _exists(mod: str) -> bool:
    p = PACKAGE.parent.joinpath(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _is_package(mod: str) -> bool:
    return (PACKAGE.parent.joinpath(*mod.split(".")) / "__init__.py").is_file()


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in PACKAGE.rglob("*.py")}


def _stage(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK or parts[1:2] == ["data"] else None


def test_every_subpackage_is_a_known_layer():
    subs = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()} - {"data"}
    assert subs == set(RANK), f"layers not in the layering rule: {subs ^ set(RANK)}"
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert top == ["__init__.py", "__main__.py"], f"modules outside the stage subpackages: {top}"


def _violations(graph) -> list[str]:
    bad = []
    for mod, deps in graph.items():
        me = _stage(mod)
        if me is None:  # workbench/__init__.py: the public API over every stage (lazy)
            continue
        for dep in deps:
            other = _stage(dep)
            if other is None or other == me or other == "data":
                continue
            if RANK[other] >= RANK[me]:
                bad.append(f"{mod} -> {dep}")
    return sorted(bad)


def test_imports_run_down_the_layers():
    bad = _violations(_graph())
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_every_internal_import_names_a_module_or_its_names():
    """``from .x import y`` where x is a package: y must be a module of it or a name it defines."""
    bad = []
    for path in PACKAGE.rglob("*.py"):
        me = _module_name(path)
        pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
                if not _exists(target):
                    bad.append(f"{me}: {target}")
                elif _is_package(target):
                    init = (PACKAGE.parent.joinpath(*target.split(".")) / "__init__.py").read_text()
                    bad += [f"{me}: {target}.{a.name}" for a in node.names
                            if not _exists(f"{target}.{a.name}") and a.name not in init]
    assert not bad, "imports of missing modules: " + ", ".join(bad)


def test_no_import_cycles():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if m not in graph:
                continue
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_layering_check_sees_planted_violations(tmp_path):
    """The checker itself, on a planted file: an upward import (inside a function, relative) and a
    peer import between tuning and dataset are reported; a downward one is not."""
    f = tmp_path / "planted.py"
    f.write_text("def f():\n    from ..study.verify import verify\n    from ..dataset.ocp import solve_ocp\n"
                 "    from ..model.plant import load_plant\n")
    deps = {d for d in _imports_as(f, "workbench.tuning.planted")}
    assert deps == {"workbench.study.verify", "workbench.dataset.ocp", "workbench.model.plant"}
    bad = _violations({"workbench.tuning.planted": deps})
    assert bad == ["workbench.tuning.planted -> workbench.dataset.ocp", "workbench.tuning.planted -> workbench.study.verify"]


def test_registry_targets_exist():
    from workbench.study.registry import CONTROLLERS

    for name, (target, _) in CONTROLLERS.items():
        mod, _, func = target.partition(":")
        assert callable(getattr(importlib.import_module(mod), func)), name


def test_public_api_resolves():
    import workbench

    assert workbench.__version__
    for name in workbench.__all__:
        assert getattr(workbench, name) is not None, name
    assert len(workbench.__all__) >= 15


def test_no_module_is_over_800_lines():
    """docs/design.md: one concept per module, modules under about 800 lines."""
    long = {str(p.relative_to(PACKAGE.parent)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > 800}
    assert not long, long
