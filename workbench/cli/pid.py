"""CLI sub-command of the PID design: ``tune-pid``."""

from __future__ import annotations

from . import options
from .main import emit, plant_from_args

__all__ = ["register"]


def cmd_tune_pid(args) -> None:
    import logging
    from dataclasses import replace

    from ..core.paths import designs_dir
    from ..tuning.pid_design import design_pid, load_spec

    plant = plant_from_args(args)
    # the shipped spec, the one the shipped gains were designed with (workbench/pipeline/steps/pid.py)
    spec = load_spec(designs_dir() / "pid_spec.toml" if args.spec is None else args.spec)
    if args.no_validation:
        spec = replace(spec, validation_irradiances=(), validation_v_refs=(), validation_load_factors=())
    progress = None if args.json else logging.getLogger(__name__).info
    d = design_pid(plant, spec, progress=progress)
    data = d.summary()
    data["elapsed_s"] = d.elapsed_s
    text = (f"PID over {data['n_points']} feasible grid points ({d.elapsed_s:.1f} s):\n"
            f"  kp = {d.gains.kp:.6g} 1/V   ki = {d.gains.ki:.6g} 1/(V s)   kd = {d.gains.kd:.6g} s/V   "
            f"Tf = {d.gains.tf_s:.4g} s\n"
            f"  worst PM = {data['worst_phase_margin_deg']:.2f} deg ({data['worst_phase_margin_at']})\n"
            f"  worst GM = {data['worst_gain_margin_db']:.2f} dB ({data['worst_gain_margin_at']})\n"
            f"  worst Ms = {data['worst_ms']:.3f} ({data['worst_ms_at']})\n"
            f"  slowest crossover = {data['slowest_crossover_rad_s']:.1f} rad/s\n"
            + "".join(f"  {b}\n" for b in data["binding"])).rstrip()
    emit(args, data, text)


def register(sub, common) -> None:
    """Add ``tune-pid`` to the ``workbench`` parser."""
    sp = sub.add_parser("tune-pid", help="tune the PID over the envelope (convex-concave) and print its margins")
    common(sp)
    options.add_input(sp, "--spec", "file", "PID spec file (TOML); default the shipped "
                      "workbench/data/designs/pid_spec.toml (PM >= 45 deg, GM >= 6 dB, Ms <= 1.7, Mt <= 1.3), "
                      "the spec of the shipped gains", default=None)
    sp.add_argument("--no-validation", action="store_true",
                    help="skip the spec's denser validation grid (the design grid and the rest of the spec stay)")
    sp.set_defaults(func=cmd_tune_pid)
