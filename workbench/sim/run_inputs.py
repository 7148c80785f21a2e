"""The inputs every closed-loop run checks, written once: the switched simulation, the averaged loop
and the co-simulation on ngspice take them through :func:`check_run_inputs`.

A run needs a controller with ``reset(measurement, duty0)`` and ``step(measurement)``, a cell
temperature in [-40, 100] degC (default the plant's), an irradiance profile in [0, 1500] W/m2, a
positive load profile (default the plant's load), optionally a positive reference profile, and
an initial duty in [0, 1) clamped to the converter's ``[d_min, d_max]`` (default the controller's
``initial_duty``, else ``d_min``).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import ParameterError
from ..core.validation import check_duty, check_range
from .profiles import Profile, as_profile

__all__ = ["RunInputs", "check_controller", "check_run_inputs"]


@dataclass(frozen=True)
class RunInputs:
    """Checked run inputs.

    Attributes
    ----------
    temperature_C : float
        Cell temperature [degC].
    irradiance_W_m2, load_ohm : Profile
        Irradiance [W/m2] and load resistance [ohm] over time.
    v_ref_V : Profile or None
        Output reference [V] over time (None: not given).
    duty0 : float
        Initial duty [-], within the converter's limits.
    """

    temperature_C: float
    irradiance_W_m2: Profile
    load_ohm: Profile
    v_ref_V: Profile | None
    duty0: float


def check_controller(controller) -> None:
    """Raise :class:`ParameterError` unless ``controller`` has ``reset`` and ``step``."""
    if not (callable(getattr(controller, "step", None)) and callable(getattr(controller, "reset", None))):
        raise ParameterError(f"controller must have reset(measurement, duty0) and step(measurement); "
                             f"got {type(controller).__name__}")


def check_run_inputs(plant, controller, *, irradiance, load=None, v_ref=None, temperature_C=None,
                     duty0=None, v_ref_required: bool = False) -> RunInputs:
    """Check a closed-loop run's inputs (see the module docstring) and fill in the plant's defaults.

    Parameters
    ----------
    plant : Plant
    controller : Controller
    irradiance, load, v_ref : float or Profile
        ``load`` defaults to the plant's; ``v_ref`` may be None unless ``v_ref_required``.
    temperature_C : float, optional
        Default the plant's.
    duty0 : float, optional
        Default the controller's ``initial_duty``, else the converter's ``d_min``.
    v_ref_required : bool
        Whether a missing ``v_ref`` is an error.

    Raises
    ------
    ParameterError
        Naming the input, its value and the allowed range.
    """
    check_controller(controller)
    conv = plant.converter
    T_C = plant.load.temperature_C if temperature_C is None else temperature_C
    T_C = check_range("temperature_C", T_C, -40.0, 100.0, "degC")
    g_prof = as_profile(irradiance, "irradiance").check_range(0.0, 1500.0, "W/m2")
    r_prof = as_profile(plant.load.R_load if load is None else load, "load")
    r_prof.check_positive("ohm")
    if v_ref is None and v_ref_required:
        raise ParameterError("v_ref must be a number or a Profile, got NoneType")
    vr_prof = None if v_ref is None else as_profile(v_ref, "v_ref")
    if vr_prof is not None:
        vr_prof.check_positive("V")
    if duty0 is None:
        duty0 = getattr(controller, "initial_duty", conv.d_min)
    duty0 = min(max(check_duty("duty0", duty0), conv.d_min), conv.d_max)
    return RunInputs(T_C, g_prof, r_prof, vr_prof, duty0)
