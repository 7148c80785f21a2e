"""Scenario files: the paper's four, the format's rules, bad files."""

import pytest

from workbench.core.errors import ModelFileError
from workbench.study.scenarios import known_scenarios, load_scenario


def test_paper_scenarios_exist_and_match_the_paper():
    assert {"paper-a", "paper-b", "paper-c", "paper-d"} <= set(known_scenarios())
    b = load_scenario("paper-b")
    assert [s.v_ref_V for s in b.segments] == [250.0, 200.0, 220.0]
    assert {s.irradiance_W_m2 for s in b.segments} == {1000.0}
    c = load_scenario("paper-c")
    assert [s.irradiance_W_m2 for s in c.segments] == [1000.0, 500.0, 800.0]
    d = load_scenario("paper-d")
    assert [(s.irradiance_W_m2, s.v_ref_V) for s in d.segments] == [(700.0, 250.0), (500.0, 200.0), (800.0, 220.0)]
    for name in ("paper-a", "paper-b", "paper-c", "paper-d"):
        s = load_scenario(name)
        assert s.start == "discharged"
        assert all(e - b0 >= 0.5 for b0, e in s.segment_bounds())


def test_profiles_are_steps(plant):
    p = load_scenario("paper-b").profiles(plant)
    assert p["v_ref"].at(0.599) == 250.0 and p["v_ref"].at(0.601) == 200.0 and p["v_ref"].at(1.5) == 220.0
    assert p["load"].at(1.0) == plant.load.R_load


def _write(tmp_path, body):
    f = tmp_path / "s.toml"
    f.write_text(body)
    return str(f)


BASE = "[scenario]\nt_end_s = 1.0\n[[segments]]\nt_start_s = 0.0\nv_ref_V = 200.0\nirradiance_W_m2 = 800.0\n"


def test_user_file_with_ramp(tmp_path, plant):
    s = load_scenario(_write(tmp_path, BASE + "[[segments]]\nt_start_s = 0.5\nv_ref_V = 220.0\n"
                             "irradiance_W_m2 = 400.0\nramp_s = 0.1\n"))
    g = s.profiles(plant)["irradiance"]
    assert g.at(0.55) == pytest.approx(600.0)
    assert s.segment_bounds() == [(0.0, 0.5), (pytest.approx(0.6), 1.0)]


@pytest.mark.parametrize("extra,match", [
    ("[[segments]]\nt_start_s = 0.3\nv_ref_V = 220.0\nirradiance_W_m2 = -5.0\n", r"irradiance_W_m2 = -5.0 is out of range"),
    ("[[segments]]\nt_start_s = 0.0\nv_ref_V = 220.0\nirradiance_W_m2 = 500.0\n", "out of order"),
    ("[[segments]]\nt_start_s = 0.5\nvref = 220.0\nirradiance_W_m2 = 500.0\n", "unknown key.*vref"),
    ("[[segments]]\nt_start_s = 1.5\nv_ref_V = 220.0\nirradiance_W_m2 = 500.0\n", "does not end before"),
])
def test_bad_files(tmp_path, extra, match):
    with pytest.raises(ModelFileError, match=match):
        load_scenario(_write(tmp_path, BASE + extra))


def test_unknown_scenario_lists_known():
    with pytest.raises(ModelFileError, match="unknown scenario 'paper-z'; known: paper-a, paper-b"):
        load_scenario("paper-z")
