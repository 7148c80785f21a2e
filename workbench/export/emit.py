"""``export_c``: a designed controller as C99 for a microcontroller (``workbench export-c``).

The controller is built by its factory from the committed design (the same object ``workbench
verify`` runs), its step is written in C by the mirror of its class (:mod:`workbench.export.pid_c`,
:mod:`workbench.export.ann_c`), and the folder gets

* ``<prefix>.h``: the measurement and state structs, the units and limits, the API
  ``<prefix>_reset(&state, &measurement, duty0)`` and ``duty = <prefix>_step(&state, &measurement)``
  (the Python controller interface), ``<prefix>_fault(&state)``;
* ``<prefix>.c``: C99, no dynamic memory, no stdio, the only external calls the math library's
  (``tanh``/``sqrt``/``pow``, or ``tanhf``/``sqrtf``/``powf`` in float);
* ``manifest.json``: controller, precision, prefix, the design files' SHA-256 and the plant fingerprint
  each records (``design_plants``), the plant's fingerprint, the sampling period, the compiler flags the SIL check uses,
  the SHA-256 of ``<prefix>.h`` and ``<prefix>.c`` (``file_sha256``) and its own (``sha256``, over the canonical JSON
  of the rest, as the gains files carry theirs: :mod:`workbench.tuning.gains_file`).  An export whose C or manifest
  was edited afterwards is refused by every command that loads it
  (:func:`workbench.export.build.read_manifest`).

Why a small emitter and not CasADi's code generator: the step is a state machine (interlock,
charge mode, hand-over, caps, clamping) over scalar statements, which CasADi would have to see as
one expression graph of ``if_else`` nodes, and CasADi's graph simplification reorders and folds
arithmetic, so its C would not be the Python controller's sequence of IEEE operations (the bit-for-bit
check would fail).  Mirroring the statements keeps the C readable beside the Python.

The folder is written completely or not at all (:func:`workbench.core.io.atomic_dir`).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..core.errors import ParameterError
from ..core.io import atomic_dir
from ..core.paths import designs_dir
from .ctext import PRECISIONS, literal

__all__ = ["EXPORTABLE", "CFLAGS", "export_c", "export_controller", "build_exportable", "plant_fingerprint", "design_plant", "c_prefix",
           "generate", "MEASUREMENT", "CHECKSUM_KEY", "manifest_digest"]

#: name -> (factory "module:function", shipped design files)
EXPORTABLE: dict[str, tuple[str, tuple[str, ...]]] = {
    "pid": ("workbench.controllers.pid:designed_pid", ("pid_gains.json",)),
    "baseline-pid": ("workbench.controllers.pid:baseline_pid", ("pid_gains.json",)),
    "ann": ("workbench.ann.controller:trained_ann", ("ann_weights.json",)),
    "ann-improved": ("workbench.ann.controller:improved_ann", ("ann_improved.json",)),
}

#: Flags of the host build that the bit-for-bit check uses: ISO C99, every warning an error, no
#: contraction of a * b + c into a fused multiply-add (-ffp-contract=off: the Python controller rounds
#: the product), no value-changing optimisation (no -ffast-math).
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off", "-fno-fast-math")

#: The fields of the measurement struct, in the order of the C struct.
MEASUREMENT = ("t_s", "v_ref_V", "v_out_V", "v_pv_V", "irradiance_W_m2", "temperature_C")

#: The manifest's entry holding the SHA-256 of the rest of the manifest (which holds the C files').
CHECKSUM_KEY = "sha256"


def manifest_digest(manifest: dict) -> str:
    """SHA-256 of the canonical JSON of ``manifest`` without its ``sha256`` entry (keys sorted, no
    spaces, floats in their shortest round-trip form)."""
    body = {k: v for k, v in manifest.items() if k != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def _write_manifest(folder: Path, manifest: dict) -> None:
    """Record the SHA-256 of the C files and of the manifest itself, and write it."""
    manifest["file_sha256"] = {f: hashlib.sha256((folder / f).read_bytes()).hexdigest() for f in manifest["files"]}
    manifest.pop(CHECKSUM_KEY, None)
    manifest[CHECKSUM_KEY] = manifest_digest(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")


def c_prefix(name: str) -> str:
    """C identifier prefix of controller ``name`` (``ann-improved`` -> ``ann_improved``)."""
    return name.replace("-", "_")


def plant_fingerprint(plant) -> str:
    """SHA-256 of the plant's parameters (module, converter, load): :func:`workbench.model.fingerprint.plant_fingerprint`."""
    from ..model.fingerprint import plant_fingerprint as fingerprint

    return fingerprint(plant)


def design_plant(path) -> dict:
    """``{"plant_fingerprint", "plant_description"}`` a design file records (None where it records none).

    Parameters
    ----------
    path : path-like
        A gains file or a weights file (its checksum is verified by the controller's factory).
    """
    from ..model.fingerprint import DESCRIPTION_KEY, FINGERPRINT_KEY

    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {FINGERPRINT_KEY: None, DESCRIPTION_KEY: None}
    rec = doc.get("payload", {}).get("meta", {}) if isinstance(doc.get("payload"), dict) else doc
    rec = rec if isinstance(rec, dict) else {}
    return {k: rec.get(k) for k in (FINGERPRINT_KEY, DESCRIPTION_KEY)}


def build_exportable(name: str, plant, design: str | os.PathLike | None = None):
    """The Python controller ``name`` for ``plant`` from its design file (default the shipped one).

    Raises
    ------
    ParameterError
        ``name`` is not exportable.
    DatasetMismatch, ModelFileError
        The design file fails its checksum or is malformed.
    DesignMismatch
        The shipped design was made for another plant (a ``design`` given explicitly only warns).
    """
    if name not in EXPORTABLE:
        raise ParameterError(f"controller '{name}' cannot be exported; exportable: {', '.join(EXPORTABLE)}")
    import importlib

    target, files = EXPORTABLE[name]
    if name.endswith("pid"):  # a hand-edited gains file is never exported as the design (its SHA-256)
        from ..tuning.gains_file import verify_gains_file

        verify_gains_file(designs_dir() / files[0] if design is None else design)
    from ..model.fingerprint import check_design_plant

    path = designs_dir() / files[0] if design is None else Path(design)
    if not name.endswith("pid"):
        from ..ann.network import load_weights

        load_weights(path)  # its checksum first: the fingerprint below is read from a verified file
    check_design_plant(path, design_plant(path), plant, explicit=design is not None,
                       remedy="pass --design DIR (the folder holding it) to export it anyway")
    mod, _, func = target.partition(":")
    factory = getattr(importlib.import_module(mod), func)
    if design is None:
        return factory(plant)
    key = "path" if name.endswith("pid") else "weights"
    return factory(plant, **{key: Path(design)})


def _header(p: str, precision: str, name: str, limits: dict, state: list, f_sw_hz: float) -> str:
    P = p.upper()
    real = "double" if precision == "double" else "float"
    time = "double" if precision == "double" else "uint32_t"
    lines = [f"#define {P}_{k} {literal(v, precision)} /* [{unit}] {what} */" for k, (v, unit, what) in limits.items()]
    fields = "\n".join(f"    {p}_real_t {f};" for f in MEASUREMENT)
    members = "\n".join("    " + s.replace("wb_real_t", f"{p}_real_t").replace("wb_time_t", f"{p}_time_t")
                        for s in state)
    return f"""/* {p}.h: the workbench's '{name}' controller, exported by `workbench export-c` ({precision}).
 * Generated; do not edit.  Units SI: V, A, s, W/m2, degC; duty ratios [-].
 *
 * Call {p}_reset once with the first measurement and the duty applied before the first output,
 * then {p}_step once per switching period ({f_sw_hz:g} Hz, the sample at the start of the period);
 * its duty applies to the next period.  The state lives in a {p}_state_t the caller owns (a
 * static variable): no dynamic memory, no stdio.  A non-finite input sets the fault flag
 * ({p}_fault) and holds the previous duty.
 */
#ifndef {P}_H
#define {P}_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {{
#endif

typedef {real} {p}_real_t;
typedef {time} {p}_time_t; /* {"the measurement's t_s [s]" if time == "double" else "calls since reset"} */

#define {P}_F_SW_HZ {literal(f_sw_hz, precision)} /* [Hz] switching (and sampling) frequency */
{chr(10).join(lines)}

/* What the controller reads at a sampling instant (a subset of workbench.sim.interface.Measurement).
 * t_s [s] is read in double precision only; the float build counts calls instead. */
typedef struct {{
{fields}
}} {p}_measurement_t;

typedef struct {{
{members}
}} {p}_state_t;

void {p}_reset({p}_state_t *state, const {p}_measurement_t *measurement, {p}_real_t duty0);
{p}_real_t {p}_step({p}_state_t *state, const {p}_measurement_t *measurement);
unsigned {p}_fault(const {p}_state_t *state);
size_t {p}_state_size(void);

#ifdef __cplusplus
}}
#endif

#endif
"""


def _tail(p: str) -> str:
    return f"""
unsigned {p}_fault(const {p}_state_t *st)
{{
    return st->fault;
}}

size_t {p}_state_size(void)
{{
    return sizeof({p}_state_t);
}}
"""


def generate(ctrl, name: str, precision: str, f_sw_hz: float) -> tuple[str, str, str]:
    """``(prefix, header text, source text)`` of the Python controller ``ctrl`` registered as ``name``."""
    from ..ann.controller import AnnController
    from ..controllers.pid import DiscretePID
    from .ann_c import ann_source
    from .pid_c import pid_source

    if precision not in PRECISIONS:
        raise ParameterError(f"precision = {precision!r} is unknown; allowed: {', '.join(PRECISIONS)}")
    p = c_prefix(name)
    if isinstance(ctrl, DiscretePID):
        src, limits, state = pid_source(ctrl, p, precision)
    elif isinstance(ctrl, AnnController):
        src, limits, state = ann_source(ctrl, p, precision, f_sw_hz)
    else:
        raise ParameterError(f"no C emitter for a {type(ctrl).__name__}")
    head = f"/* {p}.c: the workbench's '{name}' controller ({precision}); generated by `workbench export-c`. */\n"
    return p, _header(p, precision, name, limits, state, f_sw_hz), head + src + _tail(p)


def export_c(name: str, plant, out_dir: str | os.PathLike, *, precision: str = "double",
             design: str | os.PathLike | None = None, check=None) -> Path:
    """Write controller ``name`` as C into ``out_dir`` (created; replaced if it is an export).

    Parameters
    ----------
    name : str
        ``pid``, ``baseline-pid``, ``ann`` or ``ann-improved``.
    plant : Plant
    out_dir : path-like
    precision : str
        ``"double"`` or ``"float"``.
    design : path-like, optional
        Design file (gains or weights); default the shipped one.
    check : callable, optional
        ``check(folder) -> dict`` run on the complete export before it is moved into place (a
        compilation); what it returns is stored as the manifest's ``"checks"``, and if it raises,
        nothing is written.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    ParameterError, DatasetMismatch, ModelFileError, OutputError
        Unknown controller or precision, a design that fails its checksum, an output folder that
        cannot be written (nothing is left behind then).
    """
    if precision not in PRECISIONS:
        raise ParameterError(f"precision = {precision!r} is unknown; allowed: {', '.join(PRECISIONS)}")
    ctrl = build_exportable(name, plant, design)
    files = [Path(design)] if design is not None else [designs_dir() / f for f in EXPORTABLE[name][1]]
    return export_controller(ctrl, name, plant, out_dir, precision=precision, design_files=files, check=check)


def export_controller(ctrl, name: str, plant, out_dir: str | os.PathLike, *, precision: str = "double",
                      design_files=(), check=None) -> Path:
    """Write a Python controller object (a ``DiscretePID`` or an ``AnnController``) as C.

    :func:`export_c` for a controller built in a script (other gains, another option); ``name``
    gives the C prefix, ``design_files`` the files whose SHA-256 the manifest records.
    """
    if precision not in PRECISIONS:
        raise ParameterError(f"precision = {precision!r} is unknown; allowed: {', '.join(PRECISIONS)}")
    f_sw = plant.converter.f_sw
    p, header, source = generate(ctrl, name, precision, f_sw)
    files = [Path(f) for f in design_files]
    manifest = {"format": "workbench-export-c", "version": 1, "controller": name, "prefix": p,
                "precision": precision, "sampling_period_s": 1.0 / f_sw, "f_sw_hz": f_sw,
                "d_min": plant.converter.d_min, "d_max": plant.converter.d_max,
                "initial_duty": float(ctrl.initial_duty),
                "design_files": {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files},
                "plant": plant.name, "plant_sha256": plant_fingerprint(plant),
                "design_plants": {f.name: design_plant(f) for f in files},
                "files": [f"{p}.h", f"{p}.c"], "cflags_check": list(CFLAGS),
                "api": {"reset": f"{p}_reset", "step": f"{p}_step", "fault": f"{p}_fault",
                        "state_size": f"{p}_state_size", "measurement": list(MEASUREMENT)}}
    out = Path(out_dir)
    with atomic_dir(out, (f"{p}.h", f"{p}.c", "manifest.json")) as tmp:
        (tmp / f"{p}.h").write_text(header)
        (tmp / f"{p}.c").write_text(source)
        _write_manifest(tmp, manifest)
        if check is not None:
            manifest["checks"] = check(tmp)
            _write_manifest(tmp, manifest)
    return out
