"""Quantisation in the loop: the ADC's resolution on the measured signals, the PWM timer's on the duty.

A microcontroller sees each measured signal through an ADC of ``bits`` over a full-scale range, and
sets the duty as a compare value of a timer that counts ``f_timer / f_sw`` ticks per switching
period.  :class:`QuantisedController` wraps any controller of the interface
(:class:`~workbench.sim.interface.Controller`) with both: the measurement handed to it carries the
quantised signals (mid-tread rounding to the nearest code, clipped to the codes), and the duty it
returns is rounded to the nearest timer count, which is the duty the switched simulation then
applies.  At 294-1206 V of output per unit duty, one count of a 100 MHz timer at 30 kHz (3333
counts) is 0.09-0.36 V of output.

Examples
--------
>>> Adc(bits=12, full_scale=400.0)(250.04)
250.0
>>> q = Quantisation(adc={"v_out": Adc(12, 400.0)}, timer_hz=100e6)
>>> q.counts(30e3)
3333
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from ..core.errors import ParameterError
from ..core.validation import check_positive, check_real

__all__ = ["Adc", "Quantisation", "QuantisedController", "SIGNALS", "parse_adc"]

#: Signal name -> Measurement attribute an ADC may quantise.
SIGNALS = {"v_out": "v_out_V", "v_pv": "v_pv_V", "i_pv": "i_pv_A", "i_L1": "i_L1_A", "i_L2": "i_L2_A",
           "i_L3": "i_L3_A", "v_C1": "v_C1_V", "v_Cin": "v_Cin_V", "v_Co": "v_Co_V",
           "irradiance": "irradiance_W_m2", "temperature": "temperature_C"}


@dataclass(frozen=True)
class Adc:
    """An ADC channel: ``bits`` over ``[low, low + full_scale]`` (the signal's unit).

    Parameters
    ----------
    bits : int
        Resolution, 1-24.
    full_scale : float
        Width of the input range [unit of the signal], > 0.
    low : float
        Lowest value of the range [unit of the signal].
    """

    bits: int
    full_scale: float
    low: float = 0.0

    def __post_init__(self):
        if isinstance(self.bits, bool) or not isinstance(self.bits, int) or not 1 <= self.bits <= 24:
            raise ParameterError(f"ADC bits must be an integer in [1, 24], got {self.bits!r}")
        check_positive("ADC full_scale", self.full_scale)
        check_real("ADC low", self.low)

    @property
    def lsb(self) -> float:
        """One code [unit of the signal]."""
        return self.full_scale / (1 << self.bits)

    def __call__(self, value: float) -> float:
        """The value the ADC reports for ``value`` (NaN stays NaN: no reading)."""
        if not math.isfinite(value):
            return value
        code = math.floor((value - self.low) / self.lsb + 0.5)
        return self.low + min(max(code, 0), (1 << self.bits) - 1) * self.lsb


@dataclass(frozen=True)
class Quantisation:
    """ADC channels per measured signal and the PWM timer.

    Parameters
    ----------
    adc : dict
        Signal name (:data:`SIGNALS`) -> :class:`Adc`; signals not named pass unchanged.
    timer_hz : float or None
        PWM timer clock [Hz]; the duty is rounded to ``1 / round(timer_hz / f_sw)``.  None: not
        quantised.
    """

    adc: dict = field(default_factory=dict)
    timer_hz: float | None = None

    def __post_init__(self):
        unknown = set(self.adc) - set(SIGNALS)
        if unknown:
            raise ParameterError(f"ADC on unknown signals {sorted(unknown)}; known: {', '.join(SIGNALS)}")
        for a in self.adc.values():
            if not isinstance(a, Adc):
                raise ParameterError(f"ADC channels must be Adc objects, got {type(a).__name__}")
        if self.timer_hz is not None:
            check_positive("PWM timer clock", self.timer_hz, "Hz")

    def counts(self, f_sw: float) -> int | None:
        """Timer counts per switching period at ``f_sw`` [Hz] (None without a timer)."""
        if self.timer_hz is None:
            return None
        n = int(round(self.timer_hz / f_sw))
        if n < 2:
            raise ParameterError(f"a PWM timer of {self.timer_hz:g} Hz gives {n} counts per {f_sw:g} Hz period")
        return n

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"adc": {k: dataclasses.asdict(v) for k, v in self.adc.items()}, "timer_hz": self.timer_hz}


def parse_adc(text: str) -> tuple[str, Adc]:
    """``SIGNAL=BITS:FULL_SCALE[:LOW]`` (the CLI's ``--adc``) as ``(signal, Adc)``."""
    try:
        sig, _, spec = text.partition("=")
        parts = spec.split(":")
        bits, fs = int(parts[0]), float(parts[1])
        low = float(parts[2]) if len(parts) > 2 else 0.0
        if len(parts) > 3 or not sig:
            raise ValueError
    except (ValueError, IndexError):
        raise ParameterError(f"--adc {text!r}: write SIGNAL=BITS:FULL_SCALE[:LOW], e.g. v_out=12:400") from None
    if sig not in SIGNALS:
        raise ParameterError(f"--adc {text!r}: unknown signal '{sig}'; known: {', '.join(SIGNALS)}")
    return sig, Adc(bits, fs, low)


class QuantisedController:
    """``controller`` seen through the ADCs and driving the PWM timer of ``quantisation``.

    Parameters
    ----------
    controller : Controller
    quantisation : Quantisation
    f_sw_hz : float
        Switching frequency [Hz].
    """

    def __init__(self, controller, quantisation: Quantisation, f_sw_hz: float):
        self.inner = controller
        self.quantisation = quantisation
        self.n_counts = quantisation.counts(f_sw_hz)
        self._fields = [(SIGNALS[s], a) for s, a in quantisation.adc.items()]

    @property
    def initial_duty(self):
        """The wrapped controller's initial duty [-] (quantised)."""
        return self._duty(self.inner.initial_duty)  # AttributeError when the wrapped one has none

    def _measure(self, m):
        if not self._fields:
            return m
        return dataclasses.replace(m, **{f: a(getattr(m, f)) for f, a in self._fields})

    def _duty(self, d: float) -> float:
        if self.n_counts is None or not math.isfinite(d):
            return d
        return math.floor(d * self.n_counts + 0.5) / self.n_counts

    def reset(self, measurement, duty0: float) -> None:
        self.inner.reset(self._measure(measurement), duty0)

    def step(self, measurement) -> float:
        return self._duty(float(self.inner.step(self._measure(measurement))))

    def __repr__(self) -> str:
        return f"QuantisedController({self.inner!r}, {self.quantisation!r})"
