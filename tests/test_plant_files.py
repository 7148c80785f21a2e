"""Model files: values, units, strict keys, and bad input."""

import math

import pytest

from workbench.core.errors import ModelFileError, ParameterError
from workbench.model.files import read_quantities, to_si
from workbench.model.plant import ConverterParams, LoadParams, load_converter, load_load, load_plant


def test_default_plant_values(plant):
    c = plant.converter
    assert (c.L1, c.L2, c.L3) == (3e-3, 3e-3, 3e-3)
    assert math.isclose(c.Cin, 260e-6) and math.isclose(c.C1, 260e-6) and math.isclose(c.Co, 260e-6)
    assert c.f_sw == 30e3
    assert math.isclose(c.r_ds_on, 0.062) and math.isclose(c.diode_v_f, 0.877)
    assert math.isclose(c.diode_r_d, 0.053)
    assert plant.load.R_load == 445.0
    assert plant.pv.n_s == 60


@pytest.mark.parametrize("unit,si,factor", [("mH", "H", 1e-3), ("uF", "F", 1e-6), ("kHz", "Hz", 1e3),
                                            ("mohm", "ohm", 1e-3), ("%/K", "1/K", 0.01), ("V", "V", 1.0)])
def test_unit_conversion(unit, si, factor):
    assert to_si(unit) == (si, factor)


def test_unknown_key_named():
    with pytest.raises(ModelFileError, match="unknown key.*Lx"):
        read_quantities({"Lx": {"value": 1, "unit": "H"}}, {"L1": "H"}, "file.toml")


def test_missing_key_named():
    with pytest.raises(ModelFileError, match="missing key.*L1"):
        read_quantities({}, {"L1": "H"}, "file.toml")


def test_wrong_unit_named():
    with pytest.raises(ModelFileError, match="L1.*'uF'.*'H'"):
        read_quantities({"L1": {"value": 1, "unit": "uF"}}, {"L1": "H"}, "file.toml")


def test_malformed_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[components\nL1 = 3")
    with pytest.raises(ModelFileError, match="malformed TOML"):
        load_converter(str(bad))
    with pytest.raises(ModelFileError, match="unknown converter 'nope'"):
        load_converter("nope")
    with pytest.raises(ModelFileError, match="unknown pv_module 'nope'"):
        load_plant(pv_module="nope")


def test_non_positive_component_in_file(tmp_path):
    from workbench.core.paths import models_dir

    text = (models_dir() / "converters" / "hgbc_paper.toml").read_text()
    bad = tmp_path / "neg.toml"
    bad.write_text(text.replace('L2  = { value = 3.0', 'L2  = { value = -3.0'))
    with pytest.raises(ModelFileError, match="L2 = -0.003 H is out of range"):
        load_converter(str(bad))


@pytest.mark.parametrize("field,value,match", [("L1", 0.0, "L1"), ("Co", -1e-6, "Co"),
                                               ("r_ds_on", -0.1, "r_ds_on"), ("f_sw", float("nan"), "f_sw"),
                                               ("d_max", 1.0, "d_max")])
def test_converter_validation(plant, field, value, match):
    kw = plant.converter.to_dict()
    kw[field] = value
    with pytest.raises(ParameterError, match=match):
        ConverterParams(**kw)


def test_load_validation():
    with pytest.raises(ParameterError, match="R_load"):
        LoadParams(R_load=0.0)
    with pytest.raises(ParameterError, match="temperature_C = 300"):
        LoadParams(R_load=445.0, temperature_C=300.0)
    assert load_load().R_load == 445.0
