"""CLI sub-command ``cosim``: a closed-loop scenario co-simulated on ngspice, with metrics.

The netlist is the one ``workbench netlist`` writes at the same device level (``--devices``,
default the plant file's): ``ideal`` the workbench's element models, ``capacitive`` with the level's
capacitances, ``full`` the MUR840 / IRFP264 device models.
"""

from __future__ import annotations

from pathlib import Path

from . import options
from .main import design_from_args, emit, plant_from_args

__all__ = ["register", "COSIM_FILES"]

#: The files a co-simulation writes beside :data:`workbench.study.verify.VERIFY_FILES`.
COSIM_FILES = ("netlist.cir", "cosim.json")


def cmd_cosim(args) -> None:
    from ..core.io import atomic_write_json, atomic_write_text
    from ..core.validation import check_positive
    from ..study.cosim import cosim_scenario
    from ..study.verify import VERIFY_FILES
    from .outputs import verify_inputs, write_folder
    from .signals import hard_exit

    plant = plant_from_args(args)
    if args.devices is not None:
        plant = plant.with_devices(args.devices)
    if args.c_oss is not None:
        plant = plant.with_converter(c_oss=check_positive("c_oss", args.c_oss, "F"))
    names = VERIFY_FILES + COSIM_FILES
    design = design_from_args(args)
    scn = verify_inputs(args, plant, names, "cosim")
    with hard_exit():  # ngspice calls back into Python: an interrupt there would only be printed
        v = cosim_scenario(plant, scn, args.controller, t_end=args.t_end, devices=plant.devices,
                           controller_options=design)
    res = v.result
    out = Path(args.out)
    info = {"simulator": "ngspice co-simulation", "devices": res.devices, "t_end_s": res.t_end_s,
            "c_oss_F": plant.converter.c_oss, "ngspice_wall_s": res.wall_s, "ngspice_cpu_s": res.cpu_s,
            "simulated_s_per_wall_s": res.speed, "accepted_points": res.n_points,
            "late_samples": res.late_samples}

    def write(folder):
        v.write(folder)
        atomic_write_text(folder / "netlist.cir", res.netlist)
        atomic_write_json(folder / "cosim.json", info)

    wf, mj = write_folder(out, names, write)[:2]
    lines = [f"{v.scenario.name} with {v.controller} on ngspice ({res.devices} devices): {len(v.segments)} segments, "
             f"{res.t_end_s:g} s simulated in {res.wall_s:.1f} s ({res.speed:.4g} simulated s per s)",
             f"  wrote {wf}, {mj}, {out / 'cosim.json'} and {out / 'netlist.cir'}"]
    lines += [s.summary_line(3) for s in v.segments]
    data = v.to_dict()
    data.update(info)
    emit(args, data, "\n".join(lines))


def register(sub, common) -> None:
    """Add ``cosim`` to the ``workbench`` parser."""
    sp = sub.add_parser("cosim", help="closed-loop scenario co-simulated on ngspice (libngspice), with metrics")
    common(sp)
    options.add_input(sp, "--scenario", "model", "scenario name (models/scenarios) or file", models="scenarios",
                      required=True, metavar=None)
    sp.add_argument("--controller", required=True, help="controller name (see the registry), or c:DIR (an export-c folder)")
    options.add_out(sp, "folder", "output folder (new, empty, or an earlier cosim output, which is replaced)")
    options.add_devices(sp, "device level of the netlist (ideal: the workbench's element models, capacitive: with "
                            "the level's capacitances, full: the MUR840/IRFP264 models)")
    sp.add_argument("--t-end", type=float, default=None, help="stop early [s] (the scenario is cut there)")
    sp.add_argument("--c-oss", type=float, default=None,
                    help="switch output capacitance [F] (default the plant's; 1e-11 for comparisons with the "
                         "switched simulation at the ideal level)")
    options.add_design(sp)
    sp.set_defaults(func=cmd_cosim)
