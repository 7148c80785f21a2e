"""Compiled derivative blocks of the optimal-control problem (CasADi's C code and the system compiler).

IPOPT spends most of an OCP solve in the exact Hessian and constraint Jacobian of
:mod:`workbench.dataset.ocp`, which CasADi's SX virtual machine evaluates interval by interval
(on a 67-interval step of the default plant: 0.6 s of a 0.7 s solve).  The same functions, written
out as C by ``casadi.CodeGenerator`` and compiled with ``cc -O1`` into a shared library, run the
same floating-point operations in the same order (no ``-ffast-math``, no FMA contraction at the
baseline x86-64 target), so the solutions do not change: measured identical to the last bit on
two OCPs, the solve 3.4 times faster.  Compiling takes about 15 s, so dataset generation compiles
only for a plan of at least :data:`MIN_SCENARIOS` problems, once, before its workers start; they
find the library through the environment variable :data:`BUILD_DIR_ENV` and check it by the
SHA-256 of the C source their own blocks generate (another plant or configuration has another
source and uses the virtual machine).  Without a C compiler every block runs on the virtual machine.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import shutil
import subprocess
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

__all__ = ["DERIVATIVE_BLOCKS", "MIN_SCENARIOS", "BUILD_DIR_ENV", "compiler", "source", "compile_blocks",
           "with_compiled"]

#: Blocks replaced by compiled code: the derivative functions IPOPT calls (their own
#: derivatives are never needed; the cost and constraint blocks stay SX so CasADi can still
#: differentiate the NLP it builds around them).
DERIVATIVE_BLOCKS = ("h", "jg", "jf", "th", "tjg", "tjf")
#: Fewest OCPs of a dataset run for which compiling (about 15 s) pays off.
MIN_SCENARIOS = 24
#: Folder holding compiled libraries ``ocp_<sha256 of the source>.so`` (set for worker processes).
BUILD_DIR_ENV = "WORKBENCH_OCP_BUILD_DIR"
_FLAGS = ("-O1", "-fPIC", "-shared")


def compiler() -> str | None:
    """The C compiler to use: ``$CC``, else ``cc`` or ``gcc`` on the path (None: none found)."""
    cc = os.environ.get("CC")
    return shutil.which(cc) if cc else (shutil.which("cc") or shutil.which("gcc"))


def source(blocks: dict) -> tuple[str, str]:
    """``(C source, its SHA-256)`` of the :data:`DERIVATIVE_BLOCKS` of ``blocks`` (from :func:`workbench.dataset.ocp.nlp_blocks`)."""
    cg = ca.CodeGenerator("ocp_blocks.c", {"with_header": False, "verbose": False})
    for name in DERIVATIVE_BLOCKS:
        cg.add(blocks[name])
    text = cg.dump()
    return text, hashlib.sha256(text.encode()).hexdigest()


def compile_blocks(blocks: dict, folder: Path, *, progress: bool = True) -> Path | None:
    """Compile the derivative blocks into ``folder/ocp_<sha>.so`` (kept if already there).

    Returns the library, or None without a compiler or when compiling fails (said on stderr;
    the virtual machine is then used).
    """
    cc = compiler()
    if cc is None:
        return None
    text, sha = source(blocks)
    folder = Path(folder)
    lib = folder / f"ocp_{sha}.so"
    if lib.exists():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    src = folder / f"ocp_{sha}.c"
    src.write_text(text)
    tmp = folder / f"ocp_{sha}.so.part"
    if progress:
        log.info("dataset: compiling the OCP's derivative blocks (%s %s) ...", Path(cc).name, _FLAGS[0])
    try:
        subprocess.run([cc, *_FLAGS, str(src), "-o", str(tmp), "-lm"], check=True, capture_output=True,
                       timeout=600)
        os.replace(tmp, lib)
    except (OSError, subprocess.SubprocessError) as err:
        log.warning("dataset: compiling the OCP blocks failed (%s); using CasADi's virtual machine",
                    type(err).__name__)
        return None
    finally:
        src.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    return lib


@functools.lru_cache(maxsize=8)
def _externals(lib: str, names: tuple) -> dict:
    """The compiled functions of ``lib``: block key -> ``casadi.external`` (loaded once per process)."""
    return {key: ca.external(fname, lib) for key, fname in names}


def with_compiled(blocks: dict) -> dict:
    """``blocks`` with the derivative blocks taken from a compiled library of the same source in
    the folder named by :data:`BUILD_DIR_ENV`, when there is one; else ``blocks`` unchanged."""
    folder = os.environ.get(BUILD_DIR_ENV)
    if not folder:
        return blocks
    lib = Path(folder) / f"ocp_{_sha_of(blocks)}.so"
    if not lib.exists():
        return blocks
    names = tuple((key, blocks[key].name()) for key in DERIVATIVE_BLOCKS)
    return dict(blocks, **_externals(str(lib), names))


_SHA: dict = {}


def _sha_of(blocks: dict) -> str:
    """SHA-256 of the blocks' C source, once per blocks object (``nlp_blocks`` caches them)."""
    key = id(blocks)
    if key not in _SHA:
        _SHA[key] = (blocks, source(blocks)[1])  # the object kept alive with its id
    return _SHA[key][1]
