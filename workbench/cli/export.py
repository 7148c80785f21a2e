"""CLI sub-command ``export-c``: a designed controller as C99 for a microcontroller.

``--design DIR`` is the folder holding the controller's design file, as on ``verify``, ``cosim``
and ``falsify`` (``DIR/pid_gains.json`` for ``pid`` and ``baseline-pid``, ``DIR/ann_weights.json``
for ``ann``, ``DIR/ann_improved.json`` for ``ann-improved``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from . import options
from .main import emit, plant_from_args

__all__ = ["register", "cmd_export_c"]


def _checks(host: bool, m4: bool):
    """The compilations ``export-c`` runs on the finished folder before moving it into place."""
    from ..export.build import build_shared, cross_compile, tool

    if host:
        tool("gcc")
    if m4:
        tool("arm-none-eabi-gcc")
        tool("arm-none-eabi-size")

    def check(folder) -> dict:
        out = {}
        with tempfile.TemporaryDirectory(prefix="wb-export-") as tmp:
            if host:
                build_shared(folder, Path(tmp) / "libcheck.so")
                out["host_gcc"] = "compiled with -std=c99 -Wall -Wextra -Werror -pedantic"
            if m4:
                size = cross_compile(folder, Path(tmp) / "m4.o")
                out["cortex_m4f"] = {k: size[k] for k in ("text_bytes", "data_bytes", "bss_bytes", "undefined", "flags")}
        return out

    return check if (host or m4) else None


def cmd_export_c(args) -> None:
    from ..core.errors import ParameterError
    from ..export.emit import EXPORTABLE, c_prefix, export_c
    from .outputs import check_out_folder

    if args.controller not in EXPORTABLE:
        raise ParameterError(f"controller '{args.controller}' cannot be exported; exportable: {', '.join(EXPORTABLE)}")
    check = _checks(not args.no_check, args.m4)
    plant = plant_from_args(args)
    p = c_prefix(args.controller)
    check_out_folder(args.out, "export-c", (f"{p}.h", f"{p}.c", "manifest.json"))
    design_file = None
    if args.design is not None:  # DIR/<the controller's design file>, checked as verify checks it
        from ..study.registry import design_options

        design_file = next(iter(design_options(args.controller, args.design).values()))
    out = export_c(args.controller, plant, args.out, precision=args.precision, design=design_file, check=check)
    data = {"out": str(out), "controller": args.controller, "precision": args.precision}
    lines = [f"wrote {args.controller} ({args.precision}) as C to {out}"]
    if not args.no_check:
        lines.append("  compiled by the host gcc (-std=c99 -Wall -Wextra -Werror -pedantic): ok")
    if args.m4:
        import json

        size = json.loads((out / "manifest.json").read_text())["checks"]["cortex_m4f"]
        data["cortex_m4f"] = size
        lines.append(f"  Cortex-M4F (arm-none-eabi-gcc -O2): text {size['text_bytes']} B, data {size['data_bytes']} B, "
                     f"bss {size['bss_bytes']} B")
    emit(args, data, "\n".join(lines))


def register(sub, common) -> None:
    """Add ``export-c`` to the ``workbench`` parser."""
    sp = sub.add_parser("export-c", help="a designed controller as C99 (no dynamic memory, no stdio) with a manifest")
    common(sp)
    sp.add_argument("--controller", required=True, help="pid, baseline-pid, ann or ann-improved")
    sp.add_argument("--precision", choices=("double", "float"), default="double", help="arithmetic of the C")
    options.add_out(sp, "folder", "output folder (new, empty, or an earlier export of the same controller; written "
                                  "whole or not at all)")
    options.add_design(sp)
    sp.add_argument("--no-check", action="store_true", help="do not compile the export with the host gcc")
    sp.add_argument("--m4", action="store_true",
                    help="also cross-compile for a Cortex-M4F (arm-none-eabi-gcc) and record the sizes in the manifest")
    sp.set_defaults(func=cmd_export_c)
