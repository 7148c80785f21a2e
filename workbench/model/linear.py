"""Linearisation of the averaged plant at an operating point, by CasADi Jacobians.

The averaged model ``xdot = f(x, u)``, ``y = h(x, u)`` with ``u = (d, G)`` (duty [-], irradiance
[W/m2]) and ``y = (v_out, v_pv, i_pv)`` is differentiated exactly (algorithmic differentiation,
including the implicit PV current through its Newton form) at a steady state from
:func:`workbench.model.operating.operating_point`, and returned as python-control systems.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import casadi as ca
import control
import numpy as np

from ..core.validation import REAL, check_args
from .averaged import OUTPUT_NAMES, averaged_model
from .operating import OperatingPoint, operating_point
from .plant import Plant
from .topology import N_STATES, STATE_NAMES

__all__ = ["Linearisation", "linearise", "linearise_at", "INPUT_NAMES", "bode_plot"]

INPUT_NAMES = ("duty", "irradiance")


@functools.lru_cache(maxsize=32)
def _jacobian_function(plant: Plant) -> ca.Function:
    am = averaged_model(plant)
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", 2)
    T = ca.SX.sym("T")
    R = ca.SX.sym("R")
    xdot = am.f(x, u[0], u[1], T, R)
    y = am.h(x, u[0], u[1], T, R)
    return ca.Function("hgbc_jac", [x, u, T, R],
                       [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(y, x), ca.jacobian(y, u)],
                       ["x", "u", "T_C", "R"], ["A", "B", "C", "D"])


@dataclass(frozen=True)
class Linearisation:
    """Small-signal model of the averaged plant at one operating point.

    Attributes
    ----------
    op : OperatingPoint
        Where the model was linearised (if ``op.feasible`` is False: at the best reachable point).
    A, B, C, D : ndarray
        State-space matrices; states :data:`~workbench.model.topology.STATE_NAMES`, inputs
        ``(duty [-], irradiance [W/m2])``, outputs ``(v_out [V], v_pv [V], i_pv [A])``.
    """

    op: OperatingPoint
    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)
    D: np.ndarray = field(repr=False)

    @property
    def ss(self) -> control.StateSpace:
        """The full MIMO python-control state-space system."""
        return control.ss(self.A, self.B, self.C, self.D, inputs=list(INPUT_NAMES),
                          outputs=list(OUTPUT_NAMES), states=list(STATE_NAMES))

    def siso(self, input: str = "duty", output: str = "v_out") -> control.StateSpace:
        """One input-output channel as a state-space system."""
        i, o = INPUT_NAMES.index(input), OUTPUT_NAMES.index(output)
        return control.ss(self.A, self.B[:, [i]], self.C[[o], :], self.D[[o]][:, [i]])

    def tf(self, input: str = "duty", output: str = "v_out") -> control.TransferFunction:
        """One channel as a transfer function."""
        return control.ss2tf(self.siso(input, output))

    @property
    def duty_to_vout(self) -> control.StateSpace:
        """Control path d -> v_out [V per unit duty]."""
        return self.siso("duty", "v_out")

    @property
    def irradiance_to_vout(self) -> control.StateSpace:
        """Disturbance path G -> v_out [V per W/m2]."""
        return self.siso("irradiance", "v_out")

    @property
    def duty_to_vpv(self) -> control.StateSpace:
        """d -> v_pv [V per unit duty]."""
        return self.siso("duty", "v_pv")

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of A [rad/s], sorted by imaginary then real part."""
        p = np.linalg.eigvals(self.A)
        return p[np.lexsort((p.real, p.imag))]

    def zeros(self, input: str = "duty", output: str = "v_out") -> np.ndarray:
        """Transmission zeros of one channel [rad/s]."""
        z = np.asarray(control.zeros(self.siso(input, output)), dtype=complex)
        return z[np.lexsort((z.real, z.imag))]

    def dc_gain(self, input: str = "duty", output: str = "v_out") -> float:
        """Static gain of one channel (units of the output per unit of the input)."""
        i, o = INPUT_NAMES.index(input), OUTPUT_NAMES.index(output)
        return float(self.D[o, i] - self.C[o] @ np.linalg.solve(self.A, self.B[:, i]))

    def to_dict(self) -> dict:
        """JSON-ready summary: poles/zeros as [re, im] in rad/s, gains, operating point."""
        pair = lambda arr: [[float(v.real), float(v.imag)] for v in arr]  # noqa: E731
        return {
            "operating_point": self.op.to_dict(),
            "poles": pair(self.poles),
            "zeros": pair(self.zeros()),
            "zeros_duty_to_vpv": pair(self.zeros("duty", "v_pv")),
            "dc_gain_V_per_duty": self.dc_gain(),
            "dc_gain_vpv_V_per_duty": self.dc_gain("duty", "v_pv"),
            "dc_gain_V_per_W_m2": self.dc_gain("irradiance", "v_out"),
        }


def linearise_at(plant: Plant, op: OperatingPoint) -> Linearisation:
    """Linearise the averaged plant at a given operating point."""
    jac = _jacobian_function(plant)
    A, B, C, D = (np.array(m) for m in jac(op.x, [op.duty, op.irradiance_W_m2], op.temperature_C, op.load_ohm))
    return Linearisation(op, A, B, C, D)


def linearise(plant: Plant, irradiance: float, v_ref: float, temperature_C: float | None = None,
              R_load: float | None = None) -> Linearisation:
    """Solve the operating point for ``v_ref`` and linearise there.

    Parameters
    ----------
    plant : Plant
    irradiance : float
        [W/m2].
    v_ref : float
        Output reference [V]; if it is out of reach the model is taken at the best reachable
        point and ``result.op.feasible`` is False.
    temperature_C, R_load : float, optional
        Cell temperature [degC] and load [ohm]; default the plant's.
    """
    check_args("linearise", plant=(plant, Plant), irradiance=(irradiance, REAL), v_ref=(v_ref, REAL),
               temperature_C=(temperature_C, (REAL, None)), R_load=(R_load, (REAL, None)))
    return linearise_at(plant, operating_point(plant, irradiance, v_ref, temperature_C, R_load))


def bode_plot(systems, labels, path=None, *, omega=None, title=None):
    """Bode magnitude/phase of SISO systems (magnitude in dB, phase in deg, frequency in Hz).

    Returns the matplotlib figure; writes it atomically to ``path`` if given.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.io import atomic_savefig

    omega = np.logspace(1, 5.5, 600) if omega is None else omega
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 6))
    for sys, lab in zip(systems, labels):
        resp = control.frequency_response(sys, omega)
        h = np.asarray(resp.complex).ravel()
        ax_m.semilogx(omega / (2 * np.pi), 20 * np.log10(np.abs(h)), label=lab)
        ax_p.semilogx(omega / (2 * np.pi), np.degrees(np.unwrap(np.angle(h))), label=lab)
    ax_m.set_ylabel("magnitude [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    if len(labels) <= 12:
        ax_m.legend(fontsize=7)
    if title:
        ax_m.set_title(title)
    fig.tight_layout()
    if path is not None:
        atomic_savefig(fig, path, dpi=120)
    return fig
