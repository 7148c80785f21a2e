"""Frequency response of the switched model (an "AC sweep"), compared with the averaged linearisation.

At the periodic steady state of an operating point, the duty is perturbed sinusoidally,
``d_k = D + a sin(omega k T)`` for the period starting at ``k T`` (the modulator holds each duty for
a whole period, as a digital controller does), and the fundamental of the output is extracted by a
discrete Fourier transform of the exact per-period averages over an integer number of cycles,
after the start transient has decayed.

The averaged model sees the held duty: a zero-order hold of the samples,
``ZOH(j omega) = (1 - exp(-j omega T)) / (j omega T)`` (phase ``-omega T / 2``: 18 deg at
``f_sw / 10``), so the switched response is compared with ``H_avg(j omega) ZOH(j omega)``.
Per-period averages timestamped at mid-period scale a sinusoid by ``sinc(omega T / 2)`` (no phase),
which is divided out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from ..core.validation import check_range
from ..model.linear import linearise
from ..model.plant import Plant

__all__ = ["FrequencySweep", "switched_frequency_response", "zoh_response", "sweep_frequencies"]


def zoh_response(omega, t_s: float) -> np.ndarray:
    """Frequency response of a zero-order hold of period ``t_s`` [s] (unity DC gain)."""
    w = np.asarray(omega, dtype=float)
    x = w * t_s
    out = np.ones_like(x, dtype=complex)
    nz = x != 0
    out[nz] = (1 - np.exp(-1j * x[nz])) / (1j * x[nz])
    return out


def sweep_frequencies(f_sw: float, f_min: float = 10.0, f_max: float | None = None, n: int = 14) -> np.ndarray:
    """Log-spaced frequencies [Hz] whose periods are whole numbers of switching periods."""
    f_max = f_sw / 10 if f_max is None else f_max
    target = np.geomspace(f_min, f_max, n)
    periods = np.unique(np.round(f_sw / target).astype(int))[::-1]
    return f_sw / periods


class _SineDuty:
    """Open loop duty ``d0 + a sin(omega t)`` sampled at every period start."""

    def __init__(self, d0: float, amplitude: float, omega: float):
        self.d0, self.a, self.w = d0, amplitude, omega
        self.initial_duty = d0

    def reset(self, measurement, duty0: float) -> None:
        return None

    def step(self, measurement) -> float:
        return self.d0 + self.a * math.sin(self.w * measurement.t_s)


@dataclass(frozen=True)
class FrequencySweep:
    """Switched-model frequency response duty -> v_out and its averaged-model predictions.

    Attributes
    ----------
    f_hz : ndarray
        Frequencies [Hz].
    switched : ndarray (complex)
        Measured response [V per unit duty].
    averaged : ndarray (complex)
        Averaged linearisation ``H_avg(j omega)``.
    averaged_zoh : ndarray (complex)
        ``H_avg(j omega) ZOH(j omega)``: the prediction for a held duty.
    irradiance_W_m2, v_ref_V, duty, amplitude : float
        The operating point [W/m2, V, -] and the perturbation amplitude [-].
    f_sw_hz : float
        Switching frequency [Hz].
    plant_tf : control.StateSpace
        The averaged model's duty -> v_out channel (for :meth:`plot`).
    """

    f_hz: np.ndarray
    switched: np.ndarray = field(repr=False)
    averaged: np.ndarray = field(repr=False)
    averaged_zoh: np.ndarray = field(repr=False)
    irradiance_W_m2: float = 0.0
    v_ref_V: float = 0.0
    duty: float = 0.0
    amplitude: float = 0.0
    f_sw_hz: float = 0.0
    plant_tf: object = field(default=None, repr=False)

    @property
    def error_db(self) -> np.ndarray:
        """Magnitude error of the switched response vs the prediction with the hold [dB]."""
        return 20 * np.log10(np.abs(self.switched) / np.abs(self.averaged_zoh))

    @property
    def error_deg(self) -> np.ndarray:
        """Phase error vs the prediction with the hold [deg], wrapped to (-180, 180]."""
        return np.degrees(np.angle(self.switched / self.averaged_zoh))

    def to_dict(self) -> dict:
        db = lambda h: (20 * np.log10(np.abs(h))).tolist()  # noqa: E731
        deg = lambda h: np.degrees(np.unwrap(np.angle(h))).tolist()  # noqa: E731
        return {"irradiance_W_m2": self.irradiance_W_m2, "v_ref_V": self.v_ref_V, "duty": self.duty,
                "amplitude": self.amplitude, "f_hz": self.f_hz.tolist(),
                "switched_db": db(self.switched), "switched_deg": deg(self.switched),
                "averaged_db": db(self.averaged), "averaged_deg": deg(self.averaged),
                "averaged_zoh_db": db(self.averaged_zoh), "averaged_zoh_deg": deg(self.averaged_zoh),
                "max_error_db": float(np.max(np.abs(self.error_db))),
                "max_error_deg": float(np.max(np.abs(self.error_deg)))}

    def plot(self, path=None):
        """Overlay of the switched sweep, the averaged model and the averaged model with the hold."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from ..core.io import atomic_savefig

        fig, (am, ap) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 6))
        f_dense = np.geomspace(self.f_hz[0], self.f_hz[-1], 400)
        h = np.asarray(control.frequency_response(self.plant_tf, 2 * np.pi * f_dense).complex).ravel()
        hz = h * zoh_response(2 * np.pi * f_dense, 1.0 / self.f_sw_hz)
        for y, lab, sty in ((h, "averaged model", "--"), (hz, "averaged model x ZOH", "-")):
            am.semilogx(f_dense, 20 * np.log10(np.abs(y)), sty, label=lab)
            ap.semilogx(f_dense, np.degrees(np.unwrap(np.angle(y))), sty, label=lab)
        am.semilogx(self.f_hz, 20 * np.log10(np.abs(self.switched)), "o", label="switched simulation")
        ph = np.degrees(np.unwrap(np.angle(self.switched)))
        ap.semilogx(self.f_hz, ph, "o", label="switched simulation")
        am.set_ylabel("|v_out / d| [dB]")
        ap.set_ylabel("phase [deg]")
        ap.set_xlabel("frequency [Hz]")
        am.set_title(f"duty -> v_out at {self.irradiance_W_m2:g} W/m2, {self.v_ref_V:g} V (D = {self.duty:.4f})")
        for a in (am, ap):
            a.grid(True, which="both", alpha=0.3)
            a.legend(fontsize=8)
        fig.tight_layout()
        if path is not None:
            atomic_savefig(fig, path, dpi=120)
        return fig


def switched_frequency_response(plant: Plant, irradiance: float, v_ref: float, f_hz=None, *,
                                amplitude: float = 0.001, settle_s: float = 0.12, min_window_s: float = 0.03,
                                temperature_C: float | None = None) -> FrequencySweep:
    """Measure duty -> v_out of the switched simulation at an operating point.

    Parameters
    ----------
    plant : Plant
    irradiance, v_ref : float
        Operating point [W/m2, V] (must be feasible).
    f_hz : array_like, optional
        Frequencies [Hz]; rounded so that a cycle is a whole number of switching periods.
        Default: 14 log-spaced from 10 Hz to f_sw / 10.
    amplitude : float
        Duty perturbation amplitude [-].  Small-signal means small: at the 220 Hz resonance an
        amplitude of 0.004 already drives the L2/L3 loop current into discontinuous conduction
        (-2.7 dB at the peak); 0.001 stays linear (errors below 0.01 dB there).
    settle_s : float
        Time [s] left for the start transient to decay before the measurement window.
    min_window_s : float
        Shortest measurement window [s]; the window is a whole number of cycles.
    """
    from .switched import periodic_steady_state, simulate

    amplitude = check_range("amplitude", amplitude, 0.0, 0.05, low_inclusive=False)
    lin = linearise(plant, irradiance, v_ref, temperature_C)
    op = lin.op
    if not op.feasible:
        from ..core.errors import InfeasibleOperatingPoint

        raise InfeasibleOperatingPoint(f"the sweep needs a feasible point; {irradiance:g} W/m2, {v_ref:g} V is {op.reason}")
    f_sw = plant.converter.f_sw
    T = 1.0 / f_sw
    if f_hz is None:
        f_hz = sweep_frequencies(f_sw)
    else:
        f_hz = f_sw / np.round(f_sw / np.asarray(f_hz, dtype=float))
    x0 = periodic_steady_state(plant, op.duty, irradiance, op.temperature_C, op.load_ohm)
    meas = []
    for f in f_hz:
        n_cycle = int(round(f_sw / f))
        w = 2 * np.pi * f
        n_settle = int(math.ceil(settle_s / (n_cycle * T))) * n_cycle
        n_win = max(1, int(math.ceil(min_window_s / (n_cycle * T)))) * n_cycle
        res = simulate(plant, _SineDuty(op.duty, amplitude, w), t_end=(n_settle + n_win) * T,
                       irradiance=irradiance, load=op.load_ohm, temperature_C=op.temperature_C, x0=x0,
                       duty0=op.duty, delay_periods=0, record_raw=False)
        v = res.period.v_out_V[n_settle:n_settle + n_win]
        t_mid = (np.arange(n_settle, n_settle + n_win) + 0.5) * T
        y = 2.0 / n_win * np.sum((v - v.mean()) * np.exp(-1j * w * t_mid))
        sinc = math.sin(w * T / 2) / (w * T / 2)
        meas.append(y / (-1j * amplitude) / sinc)
    w = 2 * np.pi * f_hz
    h_avg = np.asarray(control.frequency_response(lin.duty_to_vout, w).complex).ravel()
    return FrequencySweep(f_hz, np.array(meas), h_avg, h_avg * zoh_response(w, T), float(irradiance),
                          float(v_ref), op.duty, amplitude, f_sw, lin.duty_to_vout)
