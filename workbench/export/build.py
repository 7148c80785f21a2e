"""Compiling an export: the host shared library for the SIL, the sanitizer build, the Cortex-M4F object.

* :func:`build_shared`: ``gcc`` with :data:`~workbench.export.emit.CFLAGS` plus ``-fPIC -shared``
  and ``-lm`` (the host's math library, the one Python's :mod:`math` calls, so ``tanh`` and ``pow``
  give the same doubles);
* :func:`build_driver`: the export linked with a small stdin/stdout driver (test code, not part of
  the export), optionally with ``-fsanitize=address,undefined -fno-sanitize-recover=all``;
* :func:`cross_compile`: ``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard
  -mfpu=fpv4-sp-d16 -O2`` to an object file, sized by ``arm-none-eabi-size``;
* :func:`undefined_symbols`: what an object file calls outside itself (``nm -u``).

A missing compiler raises :class:`~workbench.core.errors.ExternalToolMissing` with the one line
that installs it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from ..core.errors import ExternalToolMissing, ModelFileError, SolverFailed
from .emit import CFLAGS

__all__ = ["INSTALL", "M4_FLAGS", "tool", "read_manifest", "build_shared", "build_driver", "compile_object",
           "cross_compile", "undefined_symbols", "DRIVER_C"]

#: How to install each tool on Debian.
INSTALL = {"gcc": "apt-get install -y gcc", "nm": "apt-get install -y binutils",
           "arm-none-eabi-gcc": "apt-get install -y gcc-arm-none-eabi",
           "arm-none-eabi-size": "apt-get install -y gcc-arm-none-eabi",
           "arm-none-eabi-nm": "apt-get install -y gcc-arm-none-eabi",
           "valgrind": "apt-get install -y valgrind"}

#: Cortex-M4F: Thumb-2, the single-precision FPU, hard-float calling convention.
M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-std=c99", "-O2", "-Wall",
            "-Wextra", "-Werror", "-ffp-contract=off", "-fno-fast-math", "-ffunction-sections", "-fdata-sections")

_SANITIZE = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")


def tool(name: str) -> str:
    """Path of the executable ``name``, or :class:`ExternalToolMissing` naming how to install it."""
    path = shutil.which(name)
    if path is None:
        raise ExternalToolMissing(f"{name} not found; install it: {INSTALL.get(name, 'apt-get install -y ' + name)}")
    return path


def read_manifest(export_dir) -> dict:
    """The ``manifest.json`` of an export folder."""
    d = Path(export_dir)
    try:
        man = json.loads((d / "manifest.json").read_text())
    except FileNotFoundError as err:
        raise ModelFileError(f"{d}: no manifest.json (not a `workbench export-c` folder)") from err
    except (OSError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{d}/manifest.json is not readable JSON: {err}") from err
    if man.get("format") != "workbench-export-c":
        raise ModelFileError(f"{d}/manifest.json is not a workbench-export-c manifest")
    return man


def _run(cmd: list, what: str) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        msg = (r.stderr or r.stdout).strip().splitlines()
        raise SolverFailed(f"{what} failed: {msg[0] if msg else 'exit ' + str(r.returncode)}")
    return r.stdout


def _source(export_dir) -> tuple[Path, dict]:
    man = read_manifest(export_dir)
    return Path(export_dir) / f"{man['prefix']}.c", man


def build_shared(export_dir, out_so, *, sanitize: bool = False) -> Path:
    """The export as a host shared library (for :class:`~workbench.export.sil.CController`)."""
    src, _man = _source(export_dir)
    out_so = Path(out_so)
    extra = list(_SANITIZE) if sanitize else []
    _run([tool("gcc"), *CFLAGS, *extra, "-fPIC", "-shared", "-o", str(out_so), str(src), "-lm"], "gcc (SIL library)")
    return out_so


def compile_object(export_dir, out_o, *, cc: str = "gcc", flags=CFLAGS) -> Path:
    """The export compiled (not linked) to ``out_o`` by ``cc`` with ``flags``."""
    src, _man = _source(export_dir)
    _run([tool(cc), *flags, "-c", "-o", str(out_o), str(src)], f"{cc} (object)")
    return Path(out_o)


def undefined_symbols(obj, nm: str = "nm") -> set[str]:
    """The symbols the object file ``obj`` calls or reads from outside itself."""
    out = _run([tool(nm), "-u", str(obj)], nm)
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def cross_compile(export_dir, out_o) -> dict:
    """Compile the export for a Cortex-M4F; returns the object and its sizes [bytes]
    (``text``: code and constants in flash, ``data``: initialised RAM, ``bss``: zeroed RAM)."""
    obj = compile_object(export_dir, out_o, cc="arm-none-eabi-gcc", flags=M4_FLAGS)
    out = _run([tool("arm-none-eabi-size"), "-B", str(obj)], "arm-none-eabi-size")
    text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
    return {"object": str(obj), "text_bytes": text, "data_bytes": data, "bss_bytes": bss,
            "undefined": sorted(undefined_symbols(obj, "arm-none-eabi-nm")), "flags": list(M4_FLAGS)}


#: A driver for tests and benchmarks: reads "n", then per line "kind t v_ref v_out v_pv G T duty0"
#: (kind 0 = reset with duty0, 1 = step) as hexadecimal floats, prints each step's duty as a
#: hexadecimal float (exact).  Test code: the export itself has no stdio.
DRIVER_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include "@P@.h"

static @P@_state_t st;

int main(int argc, char **argv)
{
    long n, i;
    int kind;
    double t, r, vo, vp, g, tc, d0;
    @P@_measurement_t m;
    int quiet = argc > 1;
    (void)argv;
    if (scanf("%ld", &n) != 1) {
        return 3;
    }
    for (i = 0; i < n; i++) {
        if (scanf("%d %la %la %la %la %la %la %la", &kind, &t, &r, &vo, &vp, &g, &tc, &d0) != 8) {
            return 4;
        }
        m.t_s = (@P@_real_t)t;
        m.v_ref_V = (@P@_real_t)r;
        m.v_out_V = (@P@_real_t)vo;
        m.v_pv_V = (@P@_real_t)vp;
        m.irradiance_W_m2 = (@P@_real_t)g;
        m.temperature_C = (@P@_real_t)tc;
        if (kind == 0) {
            @P@_reset(&st, &m, (@P@_real_t)d0);
        } else {
            double d = (double)@P@_step(&st, &m);
            if (!quiet) {
                printf("%a\n", d);
            }
        }
    }
    return @P@_fault(&st) ? 5 : 0;
}
"""


def build_driver(export_dir, out_exe, *, sanitize: bool = False, opt: str = "-O2") -> Path:
    """The export linked with :data:`DRIVER_C` into the executable ``out_exe``."""
    src, man = _source(export_dir)
    out_exe = Path(out_exe)
    drv = out_exe.with_suffix(".driver.c")
    drv.write_text(DRIVER_C.replace("@P@", man["prefix"]))
    flags = [f for f in CFLAGS if f != "-O2" and f != "-pedantic"] + [opt]
    extra = list(_SANITIZE) if sanitize else []
    _run([tool("gcc"), *flags, *extra, "-I", str(Path(export_dir)), "-o", str(out_exe), str(drv), str(src), "-lm"],
         "gcc (driver)")
    return out_exe
