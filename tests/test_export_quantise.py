"""ADC and PWM-timer quantisation in the loop (workbench.sim.quantise)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workbench.core.errors import ParameterError
from workbench.sim.interface import ConstantDuty, Measurement
from workbench.sim.quantise import Adc, Quantisation, QuantisedController, parse_adc


def _m(v_out=250.04, v_pv=36.123):
    return Measurement(t_s=0.0, v_ref_V=250.0, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=1.0, i_L2_A=1.0, i_L3_A=1.0,
                       v_C1_V=10.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=1000.0, duty_applied=0.5)


def test_adc_rounds_to_codes_and_clips():
    a = Adc(12, 400.0)
    assert a.lsb == 400.0 / 4096
    assert a(250.04) == round(250.04 / a.lsb) * a.lsb
    assert abs(a(123.456) - 123.456) <= a.lsb / 2
    assert a(-5.0) == 0.0 and a(1e4) == 4095 * a.lsb
    assert math.isnan(a(math.nan))
    assert Adc(12, 150.0, -50.0)(25.0) == pytest.approx(25.0, abs=150 / 4096)
    with pytest.raises(ParameterError):
        Adc(0, 1.0)
    with pytest.raises(ParameterError):
        Adc(12, -1.0)


class _Echo:
    """Returns the measured output voltage as a 'duty' (to see what the controller saw)."""

    initial_duty = 0.1

    def reset(self, m, d0):
        self.seen = m

    def step(self, m):
        self.seen = m
        return 0.123456789


def test_wrapper_quantises_measurement_and_duty():
    q = Quantisation(adc={"v_out": Adc(12, 400.0)}, timer_hz=100e6)
    assert q.counts(30e3) == 3333
    inner = _Echo()
    c = QuantisedController(inner, q, 30e3)
    d = c.step(_m())
    assert d == round(0.123456789 * 3333) / 3333 and d != 0.123456789
    assert inner.seen.v_out_V == Adc(12, 400.0)(250.04) and inner.seen.v_pv_V == 36.123
    assert c.initial_duty == round(0.1 * 3333) / 3333
    assert not hasattr(QuantisedController(ConstantDuty(0.5), Quantisation(), 30e3).inner, "seen")


def test_bad_quantisation_input():
    with pytest.raises(ParameterError, match="unknown signals"):
        Quantisation(adc={"v_foo": Adc(12, 1.0)})
    with pytest.raises(ParameterError, match="counts"):
        Quantisation(timer_hz=40e3).counts(30e3)
    assert parse_adc("v_pv=12:50") == ("v_pv", Adc(12, 50.0))
    for bad in ("v_out=12", "v_out=x:4", "nope=12:4", "=12:4"):
        with pytest.raises(ParameterError):
            parse_adc(bad)


def test_verify_applies_quantisation_in_the_switched_simulation():
    from workbench.model.plant import load_plant
    from workbench.study.verify import verify

    plant = load_plant()
    q = Quantisation(adc={"v_out": Adc(12, 400.0), "v_pv": Adc(12, 50.0)}, timer_hz=100e6)
    v = verify(plant, "paper-a", "pid", quantisation=q)
    duty = v.result.period.duty
    counts = duty * 3333
    assert np.all(np.abs(counts - np.round(counts)) < 1e-6)  # every applied duty is a whole timer count
    seg = v.segments[0].metrics
    assert seg.settled and abs(seg.steady_state_error_V) < 0.5
