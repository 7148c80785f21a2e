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

import hashlib
import json
import re
import shutil
import subprocess
from pathlib import Path

from ..core.errors import DatasetMismatch, ExternalToolMissing, ModelFileError, SolverFailed
from .ctext import PRECISIONS, literal
from .emit import CFLAGS, CHECKSUM_KEY, MEASUREMENT, manifest_digest

__all__ = ["INSTALL", "M4_FLAGS", "tool", "read_manifest", "export_fingerprint", "build_shared", "build_driver", "compile_object",
           "cross_compile", "undefined_symbols", "DRIVER_C"]

#: How to install each tool on Debian.
INSTALL = {"gcc": "apt-get install -y gcc", "nm": "apt-get install -y binutils",
           "arm-none-eabi-gcc": "apt-get install -y gcc-arm-none-eabi",
           "arm-none-eabi-size": "apt-get install -y gcc-arm-none-eabi",
           "arm-none-eabi-nm": "apt-get install -y gcc-arm-none-eabi",
           "arm-none-eabi-objdump": "apt-get install -y gcc-arm-none-eabi",
           "qemu-system-arm": "apt-get install -y qemu-system-arm",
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
    """The ``manifest.json`` of an export folder, verified against the folder's C.

    Every command that loads an export (``verify --controller c:DIR``, ``falsify``, ``cosim``, the
    SIL) reads it here, so an export edited after ``workbench export-c`` wrote it is never run as
    the exported design: the manifest must carry its SHA-256 and match it, the C files theirs, and
    what the manifest says about the C must be what the header declares (the precision of
    ``<prefix>_real_t``, the fields of the measurement struct in their order, the initial duty,
    the switching frequency, the API's names).

    Raises
    ------
    ModelFileError
        No manifest, not JSON, not an export's manifest, a key missing or of the wrong type, or a
        manifest that disagrees with the header.
    DatasetMismatch
        The manifest or a C file fails its SHA-256 (edited after the export).
    """
    d = Path(export_dir)
    where = d / "manifest.json"
    try:
        man = json.loads(where.read_text())
    except FileNotFoundError as err:
        raise ModelFileError(f"{d}: no manifest.json (not a `workbench export-c` folder)") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{where} is not readable JSON: {err}") from err
    if not isinstance(man, dict) or man.get("format") != "workbench-export-c":
        raise ModelFileError(f"{where} is not a workbench-export-c manifest")
    again = "export the controller again with `workbench export-c`"
    stored = man.get(CHECKSUM_KEY)
    if not isinstance(stored, str):
        raise DatasetMismatch(f"{where}: no sha256 (an export written before exports were hashed, or edited): {again}")
    try:
        digest = manifest_digest(man)
    except ValueError as err:  # a NaN or infinity written into it
        raise ModelFileError(f"{where}: {err}") from err
    if stored != digest:
        raise DatasetMismatch(f"{where} fails its SHA-256 (edited after the export): {again}")
    _check_schema(where, man)
    for name in man["files"]:
        f = d / name
        try:
            have = hashlib.sha256(f.read_bytes()).hexdigest()
        except OSError as err:
            raise ModelFileError(f"{f}: not readable ({type(err).__name__}): {again}") from err
        if have != man["file_sha256"].get(name):
            raise DatasetMismatch(f"{f} fails its SHA-256 recorded in {where} (edited after the export): {again}")
    _check_header(d, man)
    return man


def export_fingerprint(export_dir) -> dict:
    """SHA-256 of every file of an export folder (``manifest.json`` and the C files it lists),
    by file name: what a result computed with the export depends on (a search's identity).

    Raises
    ------
    ModelFileError, DatasetMismatch
        As :func:`read_manifest`.
    """
    d = Path(export_dir)
    man = read_manifest(d)
    return {name: hashlib.sha256((d / name).read_bytes()).hexdigest() for name in ("manifest.json", *man["files"])}


#: Keys of a manifest and the types they must have.
_KEYS = {"controller": str, "prefix": str, "precision": str, "f_sw_hz": (int, float), "d_min": (int, float),
         "d_max": (int, float), "initial_duty": (int, float), "files": list, "file_sha256": dict, "api": dict}
_API = ("reset", "step", "fault", "state_size")


def _check_schema(where: Path, man: dict) -> None:
    for key, kind in _KEYS.items():
        if key not in man:
            raise ModelFileError(f"{where}: missing key '{key}' (not a complete `workbench export-c` manifest)")
        v = man[key]
        if isinstance(v, bool) or not isinstance(v, kind):
            allowed = kind.__name__ if isinstance(kind, type) else "a number"
            raise ModelFileError(f"{where}: {key} = {v!r} must be {allowed}")
    p = man["prefix"]
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", p):
        raise ModelFileError(f"{where}: prefix = {p!r} is not a C identifier")
    if man["precision"] not in PRECISIONS:
        raise ModelFileError(f"{where}: precision = {man['precision']!r}; allowed: {', '.join(PRECISIONS)}")
    if man["files"] != [f"{p}.h", f"{p}.c"]:
        raise ModelFileError(f"{where}: files = {man['files']!r}; an export of prefix {p!r} holds {[f'{p}.h', f'{p}.c']}")
    api = man["api"]
    for key in _API:
        if api.get(key) != f"{p}_{key}":
            raise ModelFileError(f"{where}: api.{key} = {api.get(key)!r}; the export of prefix {p!r} names it "
                                 f"'{p}_{key}'")
    if api.get("measurement") != list(MEASUREMENT):
        raise ModelFileError(f"{where}: api.measurement = {api.get('measurement')!r}; the exported measurement "
                             f"struct holds {list(MEASUREMENT)} in this order")


def _check_header(d: Path, man: dict) -> None:
    """What the manifest says about the C against what ``<prefix>.h`` declares."""
    p, prec = man["prefix"], man["precision"]
    head = d / f"{p}.h"
    text = head.read_text(errors="replace")
    where = d / "manifest.json"
    m = re.search(rf"typedef\s+(\w+)\s+{p}_real_t\s*;", text)
    if m is None or m.group(1) != prec:
        raise ModelFileError(f"{where}: precision = {prec!r}, but {head} declares {p}_real_t as "
                             f"{m.group(1) if m else 'nothing'}")
    m = re.search(r"typedef\s+struct\s*\{([^}]*)\}\s*" + p + r"_measurement_t\s*;", text)
    fields = re.findall(rf"{p}_real_t\s+(\w+)\s*;", m.group(1)) if m else []
    if fields != man["api"]["measurement"]:
        raise ModelFileError(f"{where}: api.measurement = {man['api']['measurement']!r}, but {head} declares "
                             f"the measurement struct as {fields!r}")
    for key, value in (("INITIAL_DUTY", man["initial_duty"]), ("F_SW_HZ", man["f_sw_hz"])):
        m = re.search(rf"#define\s+{p.upper()}_{key}\s+(\S+)", text)
        want = literal(value, prec)
        if m is None or m.group(1) != want:
            raise ModelFileError(f"{where}: {key.lower()} = {value!r} ({want} in C), but {head} defines "
                                 f"{p.upper()}_{key} as {m.group(1) if m else 'nothing'}")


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
