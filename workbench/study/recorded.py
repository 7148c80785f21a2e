"""The controller calls of a closed-loop run, recorded to be replayed elsewhere (the Cortex-M4 build's
instruction count, :mod:`workbench.export.m4count`)."""

from __future__ import annotations

import numpy as np

__all__ = ["recorded_rows"]


def recorded_rows(plant, name: str, scenario: str = "paper-a", controller=None) -> np.ndarray:
    """The ``reset`` and ``step`` calls of a closed-loop run of the Python controller, as rows.

    The Python controller ``name`` (or ``controller``) runs ``scenario`` in the switched simulation
    (:func:`workbench.study.verify.verify`); each call it receives is one row ``(kind, t_s, v_ref_V,
    v_out_V, v_pv_V, irradiance_W_m2, temperature_C, duty0)`` with kind 0 for ``reset`` (``duty0``
    its duty) and 1 for ``step`` (``duty0`` 0).

    Parameters
    ----------
    plant : Plant
    name : str
        An exportable controller (:data:`workbench.export.emit.EXPORTABLE`).
    scenario : str
        A bundled scenario or a scenario file.
    controller : object, optional
        The Python controller to run instead of the shipped design of ``name``.

    Returns
    -------
    numpy.ndarray
        ``(calls, 8)`` float64; t_s [s], voltages [V], irradiance [W/m2], temperature [degC], duty [-].
    """
    from ..export.emit import build_exportable
    from .verify import verify

    ctrl = build_exportable(name, plant) if controller is None else controller
    rows: list = []

    class _Recorder:
        initial_duty = ctrl.initial_duty

        def reset(self, m, duty0):
            rows.append((0.0, m, float(duty0)))
            ctrl.reset(m, duty0)

        def step(self, m):
            rows.append((1.0, m, 0.0))
            return ctrl.step(m)

    verify(plant, scenario, _Recorder())
    return np.array([(k, m.t_s, m.v_ref_V, m.v_out_V, m.v_pv_V, m.irradiance_W_m2, m.temperature_C, d0)
                     for k, m, d0 in rows], dtype=np.float64)
