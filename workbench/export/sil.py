"""Software in the loop: an exported controller's C, compiled by the host gcc, as a Python controller.

:class:`CController` builds the export folder's C into a shared library
(:func:`workbench.export.build.build_shared`, flags :data:`workbench.export.emit.CFLAGS`), loads it with
:mod:`ctypes` and implements :class:`workbench.sim.interface.Controller`: ``reset(measurement,
duty0)`` and ``step(measurement) -> duty`` pass the measurement's fields to the C structs (as
float in a float export) and return the C's duty.  ``workbench verify --controller c:DIR`` and
``workbench cosim --controller c:DIR`` reach it through the controller registry
(:func:`load_c_controller`).  A fault flag raised by the C (a non-finite input) raises
:class:`~workbench.core.errors.ParameterError`, as the Python controllers do.
"""

from __future__ import annotations

import ctypes
import logging
import math
import shutil
import tempfile
import weakref
from pathlib import Path

import numpy as np

from ..core.errors import ParameterError
from ..sim.quantise import Quantisation, QuantisedController
from .build import build_shared, read_manifest

log = logging.getLogger(__name__)

__all__ = ["CController", "load_c_controller", "Lockstep", "Float32Measurements"]


class CController:
    """An export folder's controller, compiled and loaded (implements the controller interface).

    Parameters
    ----------
    export_dir : path-like
        A folder written by :func:`workbench.export.emit.export_c`.
    plant : Plant, optional
        Checked against the manifest's duty limits and switching frequency.
    sanitize : bool
        Build with ``-fsanitize=address,undefined`` (needs the sanitizer runtime preloaded).
    """

    def __init__(self, export_dir, plant=None, *, sanitize: bool = False):
        self.export_dir = Path(export_dir)
        self.manifest = man = read_manifest(self.export_dir)
        self.plant_matches = None  # no plant given: not checked
        if plant is not None:
            c = plant.converter
            if (abs(c.f_sw - man["f_sw_hz"]) > 1e-9 * c.f_sw or c.d_min != man["d_min"] or c.d_max != man["d_max"]):
                raise ParameterError(f"{self.export_dir} was exported for f_sw = {man['f_sw_hz']:g} Hz, duty "
                                     f"[{man['d_min']}, {man['d_max']}]; the plant has {c.f_sw:g} Hz, "
                                     f"[{c.d_min}, {c.d_max}]")
            self.plant_matches = _check_export_plant(self.export_dir, man, plant)
        self.name = f"c:{man['controller']}"
        self.precision = man["precision"]
        self._tmp = tempfile.mkdtemp(prefix="wb-sil-")
        weakref.finalize(self, shutil.rmtree, self._tmp, True)
        so = build_shared(self.export_dir, Path(self._tmp) / f"lib{man['prefix']}.so", sanitize=sanitize)
        self._lib = lib = ctypes.CDLL(str(so))
        real = ctypes.c_double if self.precision == "double" else ctypes.c_float
        self._real = real

        class _M(ctypes.Structure):
            _fields_ = [(f, real) for f in man["api"]["measurement"]]

        self._M = _M
        p = man["prefix"]
        lib[f"{p}_state_size"].restype = ctypes.c_size_t
        self._state = ctypes.create_string_buffer(int(lib[f"{p}_state_size"]()))
        self._reset = lib[f"{p}_reset"]
        self._reset.argtypes = [ctypes.c_void_p, ctypes.POINTER(_M), real]
        self._reset.restype = None
        self._step = lib[f"{p}_step"]
        self._step.argtypes = [ctypes.c_void_p, ctypes.POINTER(_M)]
        self._step.restype = real
        self._fault = lib[f"{p}_fault"]
        self._fault.argtypes = [ctypes.c_void_p]
        self._fault.restype = ctypes.c_uint
        self._m = _M()
        self._mp = ctypes.pointer(self._m)
        self._sp = ctypes.cast(self._state, ctypes.c_void_p)

    @property
    def initial_duty(self) -> float:
        """Duty before the first output [-] (the Python controller's)."""
        return float(self.manifest["initial_duty"])

    def _load(self, m) -> None:
        s = self._m
        s.t_s, s.v_ref_V, s.v_out_V, s.v_pv_V = m.t_s, m.v_ref_V, m.v_out_V, m.v_pv_V
        s.irradiance_W_m2 = m.irradiance_W_m2
        s.temperature_C = getattr(m, "temperature_C", math.nan)

    def _check(self, m) -> None:
        if self._fault(self._sp):
            raise ParameterError(f"C controller {self.manifest['controller']} at t = {m.t_s:g} s: non-finite input "
                                 f"(v_ref = {m.v_ref_V}, v_out = {m.v_out_V}, v_pv = {m.v_pv_V})")

    def reset(self, measurement, duty0: float) -> None:
        """Start a run (the C's ``reset``)."""
        self._load(measurement)
        self._reset(self._sp, self._mp, float(duty0))
        self._check(measurement)

    def step(self, measurement) -> float:
        """Next duty [-] (the C's ``step``), as a Python float."""
        self._load(measurement)
        d = float(self._step(self._sp, self._mp))
        self._check(measurement)
        return d

    def __repr__(self) -> str:
        return f"CController({str(self.export_dir)!r}, {self.manifest['controller']}, {self.precision})"


def _check_export_plant(folder, manifest: dict, plant) -> bool:
    """Whether the export was made for ``plant`` (its manifest's ``plant_sha256``); a warning on
    stderr naming both plants when not.  Not an error: running a controller on a plant it was not
    designed for (component tolerances, another module) is a legitimate robustness check, and the
    hard incompatibilities (switching frequency, duty limits) are refused before."""
    from ..model.fingerprint import plant_description
    from ..model.fingerprint import plant_fingerprint as fingerprint

    fp = fingerprint(plant)
    have = manifest.get("plant_sha256")
    if have == fp:
        return True
    made = (f"plant {have[:8]} ({manifest.get('plant', 'unnamed')})" if isinstance(have, str)
            else "no recorded plant")
    log.warning("C export %s was made for %s, this run's plant is %s (%s); running it on this plant",
                folder, made, fp[:8], plant_description(plant))
    return False


def load_c_controller(spec: str, plant) -> CController:
    """The controller of ``c:DIR`` (an export folder) for ``plant``."""
    if not spec.startswith("c:") or len(spec) <= 2:
        raise ParameterError(f"'{spec}' is not a C controller; write c:DIR with DIR an export-c folder")
    return CController(spec[2:], plant)


class Lockstep:
    """Two controllers fed the same measurements; the first one's duty drives the loop.

    Both duty sequences are recorded (``duties_a``, ``duties_b``), so a run compares the two
    controllers step by step on identical inputs (the SIL's bit-for-bit check).

    Parameters
    ----------
    a, b : Controller
    """

    def __init__(self, a, b):
        self.a, self.b = a, b
        self.duties_a: list[float] = []
        self.duties_b: list[float] = []

    @property
    def initial_duty(self) -> float:
        """The first controller's initial duty [-]."""
        return self.a.initial_duty

    def reset(self, measurement, duty0: float) -> None:
        self.a.reset(measurement, duty0)
        self.b.reset(measurement, duty0)

    def step(self, measurement) -> float:
        da = self.a.step(measurement)
        self.duties_b.append(float(self.b.step(measurement)))
        self.duties_a.append(float(da))
        return da


def _float32(x: float) -> float:
    return float(np.float32(x))


class Float32Measurements(QuantisedController):
    """A controller fed its measurements rounded to float32, as a float export receives them.

    ``v_ref``, ``v_out``, ``v_pv``, the irradiance and the temperature are rounded to the nearest
    float32 (the fields of a float export's measurement struct); the time stays as it is (a float
    export counts periods), the duty passes unchanged.  The Python controller behind it then shows
    what the float rounding of the measurement alone does to the duty in closed loop: a floor
    under any float build's difference from the double controller, whatever its arithmetic.  It is
    :class:`~workbench.sim.quantise.QuantisedController` with float32 rounding for the ADCs and no
    PWM timer.

    Parameters
    ----------
    controller : Controller
    """

    def __init__(self, controller):
        super().__init__(controller, Quantisation(), 1.0)
        self._fields = [(f, _float32) for f in ("v_ref_V", "v_out_V", "v_pv_V", "irradiance_W_m2", "temperature_C")]
