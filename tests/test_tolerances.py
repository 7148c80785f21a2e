"""Tolerances and sensors as data, plant variants drawn from them, and variants written as model files
(workbench.model.tolerances, workbench.model.sensors, workbench.model.writer).

The draws are checked against scipy's distributions (Kolmogorov-Smirnov: a stratified design of
n points is within 1/n of every marginal's CDF, which an independent random sample of 256 points
misses by an order of magnitude), the variants' values against the nominal plant and the drawn
deviations recomputed here, the module's scaling against the single-diode solver, and a written
variant against the loader and ``workbench verify``.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from workbench.core.errors import DesignMismatch, ModelFileError, OutputError, ParameterError, ParameterTypeError
from workbench.model import sensors as sen
from workbench.model import tolerances as tol
from workbench.model.fingerprint import check_design_plant, plant_fingerprint, plant_stamp
from workbench.model.plant import load_plant
from workbench.model.pv import characteristic, current
from workbench.model.writer import write_plant
from workbench.study.registry import make_controller

N = 256  # a power of 2: the Sobol design is balanced in every marginal


@pytest.fixture(scope="module")
def default_set():
    return tol.load_tolerances()


@pytest.fixture(scope="module")
def variants(plant, default_set):
    return tol.draw_variants(plant, default_set, N, seed=11)


def _write(tmp_path, text, name="t.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _entry(**kw):
    return "{ " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in kw.items()) + " }"


U10 = dict(distribution="uniform", low=-10, high=10, unit="%", source="test")


# --- the shipped files -----------------------------------------------------------------------------

def test_default_files_load_with_sources_and_check_against_the_default_plant(plant, default_set):
    default_set.check(plant)
    assert default_set.source == "workbench/data/designs/tolerances.toml"
    assert all(e.source.strip() for e in default_set.entries)
    targets = {e.target for e in default_set.entries}
    for p in ("L1", "L2", "L3", "Cin", "C1", "Co", "r_ds_on", "diode_v_f", "esr_Co", "r_L1"):
        assert f"converter.{p}" in targets
    assert {"module.power", "module.degradation"} <= targets
    groups = {e.group for e in default_set.entries if e.group}
    assert groups == {"L23_batch", "L23_bias"}
    sensors = sen.load_sensors()
    assert sensors.source == "workbench/data/designs/sensors.toml"
    # every channel a shipped controller reads, plus the input current
    assert {"v_out", "v_pv", "irradiance", "temperature", "i_L1"} <= {s.channel for s in sensors.channels}
    v_out = sensors.channel("v_out")
    assert v_out.noise_rms >= 0.5 and v_out.adc_bits == 12 and v_out.full_scale == 400.0
    assert v_out.filter_tau == pytest.approx(10e-6)
    assert sensors.channel("temperature").low == -50.0
    for s in sensors.channels:
        assert s.gain_error and s.offset and s.noise_rms > 0 and s.lsb > 0
        assert {k for k, _ in s.sources} == {"noise_rms", "adc_bits", "full_scale", "low", "filter_tau"}
        assert all(src.strip() for _, src in s.sources)


def test_channels_are_the_quantiser_signals():
    from workbench.sim.interface import Measurement
    from workbench.sim.quantise import SIGNALS

    assert {k: v[0] for k, v in sen.CHANNELS.items()} == SIGNALS
    fields = {f.name for f in dataclasses.fields(Measurement)}
    assert {v[0] for v in sen.CHANNELS.values()} <= fields


# --- bad input: one line naming the entry ----------------------------------------------------------

CONV = "[converter]\n"
BAD_FILES = [
    ("unknown-table", "[load]\nR_load = 1\n", r"unknown table\(s\) load; allowed: meta, converter, module"),
    ("unknown-parameter", CONV + f"L9 = {_entry(**U10)}\n", r"\[converter\] L9: unknown parameter; allowed: L1"),
    ("limit-not-a-part", CONV + f"d_max = {_entry(**U10)}\n", r"\[converter\] d_max: unknown parameter"),
    ("unknown-module-parameter", f"[module]\nvoltage = {_entry(**U10)}\n", r"\[module\] voltage: unknown parameter"),
    ("unknown-distribution", CONV + f"L1 = {_entry(**{**U10, 'distribution': 'gauss'})}\n",
     r"\[converter\] L1: distribution = 'gauss' is unknown; allowed: uniform, normal, truncnorm"),
    ("negative-sigma", CONV + f"L1 = {_entry(distribution='truncnorm', sigma=-3, low=-10, high=10, unit='%', source='s')}\n",
     r"\[converter\] L1: sigma = -3 % is out of range: it must be > 0"),
    ("zero-sigma", CONV + f"Co = {_entry(distribution='normal', sigma=0, unit='uF', source='s')}\n",
     r"\[converter\] Co: sigma = 0 uF is out of range"),
    ("normal-with-bounds", CONV + f"Co = {_entry(distribution='normal', sigma=1, low=-1, high=1, unit='%', source='s')}\n",
     r"\[converter\] Co: a normal distribution takes no low \(a normal distribution with bounds is truncnorm\)"),
    ("low-above-high", CONV + f"L1 = {_entry(**{**U10, 'low': 5, 'high': 5})}\n",
     r"\[converter\] L1: low = 5 % must be below high = 5 %"),
    ("mean-outside", CONV + f"L1 = {_entry(distribution='truncnorm', sigma=1, mean=20, low=-10, high=10, unit='%', source='s')}\n",
     r"\[converter\] L1: mean = 20 % lies outside"),
    ("relative-to-zero", CONV + f"Cin = {_entry(**{**U10, 'low': -100})}\n",
     r"\[converter\] Cin: reaches -100 %, which makes the value zero or negative"),
    ("normal-reach-to-zero", CONV + f"Cin = {_entry(distribution='normal', sigma=20, unit='%', source='s')}\n",
     r"\[converter\] Cin: reaches -120 %, which makes the value zero or negative"),
    ("wrong-unit", CONV + f"L1 = {_entry(**{**U10, 'unit': 'V'})}\n", r"\[converter\] L1: unit 'V' is neither % nor a unit of H"),
    ("no-source", CONV + f"L1 = {_entry(distribution='uniform', low=-1, high=1, unit='%')}\n",
     r"\[converter\] L1: source = None: a string is required"),
    ("unknown-key", CONV + f"L1 = {_entry(**U10, sigmaa=1)}\n", r"\[converter\] L1: unknown key\(s\) sigmaa"),
    ("causes-needed", CONV + f"L1 = [{_entry(**U10)}, {_entry(**U10)}]\n",
     r"\[converter\] L1: with 2 contributions each needs a cause"),
    ("cause-twice", CONV + f"L1 = [{_entry(cause='a', **U10)}, {_entry(cause='a', **U10)}]\n",
     r"\[converter\] L1: cause 'a' is given twice"),
    ("group-different-units", CONV + f"L2 = {_entry(group='g', **U10)}\nr_L2 = {_entry(group='g', **U10)}\n",
     r"group 'g': converter\.L2 is relative in H and converter\.r_L2 is relative in ohm; the members of a "
     r"correlated group must share one unit"),
    ("group-relative-and-absolute", CONV + f"L2 = {_entry(group='g', **U10)}\n"
     f"L3 = {_entry(group='g', distribution='uniform', low=-0.1, high=0.1, unit='mH', source='s')}\n",
     r"group 'g': converter\.L2 is relative in H and converter\.L3 is absolute in H"),
    ("degradation-without-years", f"[module]\ndegradation = {_entry(distribution='uniform', low=0, high=1, unit='%/year', source='s')}\n",
     r"\[module\] degradation: a degradation rate needs years"),
    ("degradation-to-nothing", f"[module]\ndegradation = {_entry(distribution='uniform', low=0, high=5, unit='%/year', years=25, source='s')}\n",
     r"\[module\] degradation: reaches a loss of 125 %, which leaves nothing"),
    ("years-elsewhere", CONV + f"L1 = {_entry(**U10, years=3)}\n", r"\[converter\] L1: years applies to module\.degradation only"),
    ("malformed", "[converter\n", r"malformed TOML"),
]


@pytest.mark.parametrize("text, pattern", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_bad_tolerance_file_is_refused_with_one_line_naming_the_entry(tmp_path, text, pattern):
    path = _write(tmp_path, text)
    with pytest.raises(ModelFileError, match=pattern) as info:
        tol.load_tolerances(path)
    assert "\n" not in str(info.value)


BAD_AGAINST_PLANT = [
    ("absolute-to-negative", CONV + f"diode_v_f = {_entry(distribution='uniform', low=-1.0, high=0.0, unit='V', source='s')}\n",
     r": converter\.diode_v_f reaches -0\.123 V at its lower end from 0\.877 V in converter "
     r"'hgbc_paper': diode_v_f = -0\.123 V is out of range"),
    ("absolute-to-zero", CONV + f"L1 = {_entry(distribution='uniform', low=-3.0, high=0.0, unit='mH', source='s')}\n",
     r"converter\.L1 .*reaches 0 H at its lower end from 0\.003 H .*L1 = 0 H is out of range: it must be > 0"),
    ("contributions-together", CONV + f"L1 = [{_entry(cause='a', distribution='uniform', low=-2.0, high=0.0, unit='mH', source='s')}, "
     f"{_entry(cause='b', distribution='uniform', low=-1.5, high=0.0, unit='mH', source='s')}]\n",
     r"converter\.L1 \(converter\.L1\.a, converter\.L1\.b\) reaches -0\.0005 H"),
    ("past-the-converter-range", CONV + f"f_sw = {_entry(distribution='uniform', low=0, high=4000, unit='%', source='s')}\n",
     r"converter\.f_sw .*reaches 1\.23e\+06 Hz at its upper end.*f_sw = 1\.23e\+06 Hz is out of range: allowed \[1000, 1e\+06\]"),
    ("module-past-its-range", f"[module]\npower = {_entry(distribution='uniform', low=0, high=2000, unit='%', source='s')}\n",
     r": module \(module\.power\) scales module 'jkm275pp60_paper' by 21: i_l_ref = .* is out of range"),
]


@pytest.mark.parametrize("text, pattern", [c[1:] for c in BAD_AGAINST_PLANT], ids=[c[0] for c in BAD_AGAINST_PLANT])
def test_tolerance_that_breaks_the_plant_is_refused_before_any_draw(tmp_path, plant, text, pattern):
    path = _write(tmp_path, text)
    loaded = tol.load_tolerances(path)  # the file alone is well formed
    for call in (lambda: tol.load_tolerances(path, plant=plant), lambda: tol.draw_variants(plant, loaded, 4, 0)):
        with pytest.raises(ParameterError, match=pattern) as info:
            call()
        assert "\n" not in str(info.value) and str(path) in str(info.value)


BAD_SENSORS = [
    ("unknown-channel", "[sensors.v_bus]\nnoise_rms = { value = 1, unit = \"V\", source = \"s\" }\n",
     r"\[sensors\.v_bus\]: unknown channel; allowed: v_out, v_pv"),
    ("negative-noise", "[sensors.v_out]\nnoise_rms = { value = -0.5, unit = \"V\", source = \"s\" }\n",
     r"\[sensors\.v_out\]: noise_rms = -0\.5 V is out of range: it must be >= 0"),
    ("noise-in-another-unit", "[sensors.v_out]\nnoise_rms = { value = 0.5, unit = \"A\", source = \"s\" }\n",
     r"\[sensors\.v_out\]: 'noise_rms' is in 'A', which is not convertible to 'V'"),
    ("unknown-key", "[sensors.v_out]\nnoise = { value = 0.5, unit = \"V\", source = \"s\" }\n",
     r"\[sensors\.v_out\]: unknown key\(s\) noise"),
    ("adc-bits", "[sensors.v_out]\nadc_bits = { value = 30, unit = \"1\", source = \"s\" }\n"
     "full_scale = { value = 400, unit = \"V\", source = \"s\" }\n",
     r"\[sensors\.v_out\]: adc_bits = 30\.0 is out of range: allowed integers \[1, 24\]"),
    ("full-scale-alone", "[sensors.v_out]\nfull_scale = { value = 400, unit = \"V\", source = \"s\" }\n",
     r"\[sensors\.v_out\]: full_scale is given without adc_bits"),
    ("offset-unit", f"[sensors.i_L1]\noffset = {_entry(distribution='uniform', low=-1, high=1, unit='V', source='s')}\n",
     r"\[sensors\.i_L1\] offset: unit 'V' does not convert to A"),
    ("temperature-offset-in-degC", f"[sensors.temperature]\noffset = {_entry(distribution='uniform', low=-1, high=1, unit='degC', source='s')}\n",
     r"\[sensors\.temperature\] offset: unit 'degC' does not convert to K"),
    ("gain-sigma", f"[sensors.v_out]\ngain_error = {_entry(distribution='normal', sigma=-0.1, unit='%', source='s')}\n",
     r"\[sensors\.v_out\] gain_error: sigma = -0\.1 % is out of range"),
    ("group-across-units", f"[sensors.v_out]\noffset = {_entry(group='g', distribution='uniform', low=-1, high=1, unit='V', source='s')}\n"
     f"[sensors.i_L1]\noffset = {_entry(group='g', distribution='uniform', low=-1, high=1, unit='A', source='s')}\n",
     r"group 'g': sensors\.v_out\.offset is absolute in V and sensors\.i_L1\.offset is absolute in A"),
    ("filter", "[sensors.v_out]\nfilter_tau = { value = -1, unit = \"us\", source = \"s\" }\n",
     r"\[sensors\.v_out\]: filter_tau = -1e-06 s is out of range"),
]


@pytest.mark.parametrize("text, pattern", [c[1:] for c in BAD_SENSORS], ids=[c[0] for c in BAD_SENSORS])
def test_bad_sensor_file_is_refused_with_one_line_naming_the_channel(tmp_path, text, pattern):
    path = _write(tmp_path, text)
    with pytest.raises(ModelFileError, match=pattern) as info:
        sen.load_sensors(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("kw, pattern", [
    ({"n": 0}, r"draw_variants: n = 0 is out of range: draw at least 1"),
    ({"seed": -1}, r"seed = -1 is out of range"),
    ({"method": "halton"}, r"method = 'halton' is unknown; allowed: sobol, lhs"),
])
def test_bad_draw_arguments(plant, default_set, kw, pattern):
    args = {"n": 4, "seed": 0, "method": "sobol"} | kw
    with pytest.raises(ParameterError, match=pattern):
        tol.draw_variants(plant, default_set, **args)


def test_draw_checks_argument_types(plant, default_set):
    with pytest.raises(ParameterTypeError, match="draw_variants: plant must be a Plant, got str"):
        tol.draw_variants("default", default_set, 4, 0)
    with pytest.raises(ParameterTypeError, match="draw_variants: n must be an integer, got float"):
        tol.draw_variants(plant, default_set, 4.0, 0)
    with pytest.raises(ParameterTypeError, match="load_tolerances: path must be a path"):
        tol.load_tolerances(3)


# --- draws -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", tol.METHODS)
def test_draws_are_seeded_and_repeatable(default_set, method):
    a = tol.draw_deviations(default_set, 64, seed=5, method=method)
    b = tol.draw_deviations(default_set, 64, seed=5, method=method)
    c = tol.draw_deviations(default_set, 64, seed=6, method=method)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("method", tol.METHODS)
def test_every_marginal_is_stratified_against_its_distribution(default_set, method):
    """KS distance of each column to scipy's CDF of its entry within 1/n: one point per quantile
    interval (Sobol with n = 2^m, Latin hypercube always); an independent sample's distance is
    about 0.87/sqrt(n) = 0.054 at the median."""
    x = tol.draw_deviations(default_set, N, seed=3, method=method)
    for j, e in enumerate(default_set.entries):
        res = stats.kstest(x[:, j], e.frozen().cdf)
        assert res.statistic <= 1.0 / N + 1e-9, (e.id, res.statistic)
        assert res.pvalue > 0.99
        lo, hi = e.support()
        assert lo <= x[:, j].min() and x[:, j].max() <= hi


def test_an_independent_sample_fails_the_stratification_bound(default_set):
    """The bound above discriminates: plain pseudo-random quantiles break it."""
    rng = np.random.default_rng(0)
    e = default_set.entries[0]
    d = stats.kstest(e.ppf(rng.random(N)), e.frozen().cdf).statistic
    assert d > 2.0 / N


def test_sobol_covers_the_box_jointly(default_set):
    """Every pair of the first dimensions has a point in each of the 16 x 16 cells of its quantiles."""
    x = tol.draw_deviations(default_set, N, seed=3)
    layout = default_set.layout()
    q = np.column_stack([default_set.entries[d[0]].frozen().cdf(x[:, d[0]]) for d in layout[:2]])
    cells = {(int(a * 16), int(b * 16)) for a, b in q}
    assert len(cells) == 256


def test_correlated_parameters_move_together(default_set, variants, plant):
    x = tol.draw_deviations(default_set, N, seed=11)
    ids = default_set.ids
    for a, b in (("converter.L2.batch", "converter.L3.batch"), ("converter.L2.dc_bias", "converter.L3.dc_bias")):
        assert np.array_equal(x[:, ids.index(a)], x[:, ids.index(b)])
    assert not np.array_equal(x[:, ids.index("converter.L2.matching")], x[:, ids.index("converter.L3.matching")])
    L1, L2, L3 = (np.array([getattr(v.converter, k) for v in variants]) for k in ("L1", "L2", "L3"))
    assert stats.spearmanr(L2, L3).statistic > 0.95
    assert abs(stats.spearmanr(L1, L2).statistic) < 0.2
    # the batch makes the pair closer to each other than to the nominal
    assert np.std(L2 / L3) < 0.5 * np.std(L2 / plant.converter.L2)


def test_a_group_of_different_distributions_shares_one_quantile(tmp_path):
    path = _write(tmp_path, CONV + f"L2 = {_entry(group='g', **U10)}\n"
                  f"L3 = {_entry(group='g', distribution='truncnorm', sigma=2, mean=1, low=-4, high=6, unit='%', source='s')}\n")
    t = tol.load_tolerances(path)
    assert len(t.layout()) == 1
    x = tol.draw_deviations(t, 64, seed=2, method="lhs")
    a, b = t.entries
    assert np.allclose(a.frozen().cdf(x[:, 0]), b.frozen().cdf(x[:, 1]), atol=1e-9)


def test_truncated_normal_stays_in_its_bounds_and_follows_scipy(tmp_path, plant):
    path = _write(tmp_path, CONV + f"Co = {_entry(distribution='truncnorm', mean=2, sigma=5, low=-1, high=3, unit='%', source='s')}\n"
                  f"diode_v_f = {_entry(distribution='normal', mean=-0.01, sigma=0.02, unit='V', source='s')}\n")
    t = tol.load_tolerances(path, plant=plant)
    vs = tol.draw_variants(plant, t, 1000, seed=4, method="lhs")
    co = np.array([v.converter.Co for v in vs]) / plant.converter.Co - 1.0
    assert co.min() >= -0.01 and co.max() <= 0.03
    ref = stats.truncnorm((-1 - 2) / 5, (3 - 2) / 5, loc=0.02, scale=0.05)
    assert stats.kstest(co, ref.cdf).statistic <= 1.0 / 1000 + 1e-6
    vf = np.array([v.converter.diode_v_f for v in vs]) - plant.converter.diode_v_f
    assert stats.kstest(vf, stats.norm(-0.01, 0.02).cdf).statistic <= 1.0 / 1000 + 1e-6


def test_a_variant_is_the_nominal_plant_at_its_deviations(plant, default_set, variants):
    """Each converter value recomputed from the recorded deviations: product of the relative ones
    plus the sum of the absolute ones; untouched parameters and the load stay nominal."""
    kinds = {e.id: e.kind for e in default_set.entries}
    for v in variants[:16]:
        dev = dict(v.variant_of.deviations)
        for p in ("L1", "L2", "Co", "esr_Co", "r_ds_on", "diode_v_f"):
            mine = {k: x for k, x in dev.items() if k == f"converter.{p}" or k.startswith(f"converter.{p}.")}
            want = getattr(plant.converter, p) * np.prod([1 + x for k, x in mine.items() if kinds[k] == "relative"])
            want += sum(x for k, x in mine.items() if kinds[k] == "absolute")
            assert getattr(v.converter, p) == pytest.approx(want, rel=1e-14)
        assert v.converter.f_sw == plant.converter.f_sw and v.converter.d_max == plant.converter.d_max
        assert v.load == plant.load and v.devices == plant.devices
        k = (1 + dev["module.power"]) * (1 - dev["module.degradation"])
        assert 0.75 <= k <= 1.03
        # the module's current is k times the nominal one at every voltage, so is its power
        vgrid = np.linspace(0.0, 38.0, 9)
        p_nom, p_var = plant.pv.at(800.0, 40.0), v.pv.at(800.0, 40.0)
        assert np.allclose(current(vgrid, p_var), k * current(vgrid, p_nom), rtol=1e-9, atol=1e-12)
        c_nom, c_var = characteristic(plant.pv, 800.0, 40.0), characteristic(v.pv, 800.0, 40.0)
        assert c_var.p_mp_W == pytest.approx(k * c_nom.p_mp_W, rel=1e-9)
        assert c_var.v_mp_V == pytest.approx(c_nom.v_mp_V, rel=1e-7)


def test_sensor_errors_are_drawn_per_board_and_repeatable():
    sensors = sen.load_sensors()
    a = sen.draw_sensor_errors(sensors, 32, seed=1)
    assert a == sen.draw_sensor_errors(sensors, 32, seed=1)
    gains = np.array([b.of("v_out")[0] for b in a])
    offsets = np.array([b.of("irradiance")[1] for b in a])
    assert gains.min() >= -0.005 and gains.max() <= 0.005 and gains.std() > 0.002
    assert offsets.min() >= -5.0 and offsets.max() <= 5.0
    assert a[0].of("v_C1") == (0.0, 0.0)
    assert stats.kstest(gains, stats.uniform(-0.005, 0.01).cdf).statistic <= 1 / 32 + 1e-9


# --- variants and designs --------------------------------------------------------------------------

def test_a_variant_carries_its_nominal_plants_fingerprint(plant, variants):
    nominal = plant_fingerprint(plant)
    fps = {plant_fingerprint(v) for v in variants}
    assert len(fps) == N and nominal not in fps
    for i, v in enumerate(variants[:8]):
        assert v.variant_of.nominal_fingerprint == nominal
        assert v.variant_of.fingerprint == plant_fingerprint(v)
        assert v.variant_of.index == i and v.name == f"default-v{i:04d}"
        assert v.variant_of.tolerances == "default (workbench/data/designs/tolerances.toml)"
        assert v == dataclasses.replace(v, variant_of=None)  # a record, not a parameter


def test_the_shipped_pid_runs_on_a_variant_and_not_on_another_plant(plant, variants):
    ctrl = make_controller("pid", variants[5])
    assert type(ctrl) is type(make_controller("pid", plant))
    with pytest.raises(DesignMismatch, match=r"pid_gains\.json was made for plant .*this run's plant is"):
        make_controller("pid", plant.with_converter(Co=200e-6))
    # edited after the draw: another plant again
    with pytest.raises(DesignMismatch, match=r"a variant of it whose parameters changed after it was drawn"):
        make_controller("pid", variants[5].with_converter(L1=2.0e-3))
    # a variant of another nominal plant
    other = tol.draw_variants(plant.with_converter(Co=200e-6), tol.load_tolerances(), 2, seed=0)[1]
    with pytest.raises(DesignMismatch, match=r"was made for plant"):
        make_controller("pid", other)
    # data made for a plant is that plant's: a dataset is not accepted on a variant
    with pytest.raises(DesignMismatch, match=r"^dataset "):
        check_design_plant("ds", plant_stamp(plant), variants[5], what="dataset")
    assert check_design_plant("ds", plant_stamp(plant), variants[5], what="dataset", variants=True)


def test_a_variant_is_not_drawn_from_again(variants, default_set):
    with pytest.raises(ParameterError, match=r"is itself a variant .*draw variants from the nominal plant"):
        tol.draw_variants(variants[0], default_set, 2, 0)


def test_written_variant_loads_back_to_the_same_plant(tmp_path, plant, variants):
    v = variants[7]
    path = write_plant(v, tmp_path / "out")
    back = load_plant(path)
    assert plant_fingerprint(back) == plant_fingerprint(v)
    assert back.converter == v.converter and back.pv == v.pv and back.load == v.load
    assert back.name == v.name and back.converter.name == v.converter.name and back.pv.name == v.pv.name
    assert back.variant_of == v.variant_of
    assert back.device_table == v.device_table
    make_controller("pid", back)
    # writing again changes nothing; another plant's file of the same name is not overwritten
    assert write_plant(v, tmp_path / "out") == path
    with pytest.raises(OutputError, match=r"exists with other content"):
        write_plant(dataclasses.replace(v, converter=dataclasses.replace(v.converter, L1=1e-3)), tmp_path / "out")


def test_a_written_plant_of_a_fitted_cec_module_round_trips(tmp_path):
    nominal = load_plant("default", pv_module="jkm275pp60_cec")
    t = tol.load_tolerances()
    v = tol.draw_variants(nominal, t, 2, seed=9)[1]
    back = load_plant(write_plant(v, tmp_path))
    assert plant_fingerprint(back) == plant_fingerprint(v)
    for f in dataclasses.fields(v.pv):
        a, b = getattr(v.pv, f.name), getattr(back.pv, f.name)
        assert a == b or a == pytest.approx(b, rel=1e-15), f.name
    # a nominal plant is written without a variant record
    plain = load_plant(write_plant(nominal, tmp_path / "nominal"))
    assert plain.variant_of is None and plant_fingerprint(plain) == plant_fingerprint(nominal)


def test_verify_replays_a_written_variant_and_refuses_an_edited_one(tmp_path, variants):
    path = write_plant(variants[3], tmp_path / "variant")
    run = tmp_path / "elsewhere"
    run.mkdir()
    cmd = [sys.executable, "-m", "workbench.cli.main", "verify", "--plant", str(path), "--scenario", "paper-a",
           "--controller", "pid", "--out", str(run / "v")]
    proc = subprocess.run(cmd, cwd=run, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((run / "v" / "metrics.json").read_text())
    assert metrics
    conv = next((tmp_path / "variant" / "converters").glob("*.toml"))
    text = conv.read_text()
    conv.write_text(text.replace("L1 = { value = ", "L1 = { value = 1.0e-3, unit = \"H\", source = \"edited\" }\n# ", 1))
    proc = subprocess.run(cmd[:-1] + [str(run / "w")], cwd=run, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "changed after it was drawn" in lines[0], proc.stderr
    assert not (run / "w").exists()


def test_a_plant_file_recording_half_a_variant_is_refused(tmp_path, variants):
    path = write_plant(variants[2], tmp_path)
    text = path.read_text()
    path.write_text("\n".join(line for line in text.splitlines() if not line.startswith("variant_fingerprint")) + "\n")
    with pytest.raises(ModelFileError, match=r"\[meta\]: a variant records nominal_fingerprint and variant_fingerprint; "
                                             r"variant_fingerprint is missing"):
        load_plant(path)
