"""The CLI: JSON keys, human output, exit status 2 with one line on bad input."""

import json
import subprocess
import sys

import pytest

from workbench.cli.main import main


def run(*args):
    p = subprocess.run([sys.executable, "-m", "workbench.cli.main", *args], capture_output=True, text=True)
    return p.returncode, p.stdout, p.stderr


def test_pv_json(capsys):
    assert main(["pv", "--irradiance", "1000", "--temperature", "25", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert {"i_sc_A", "v_oc_V", "p_mp_W", "v_mp_V", "i_mp_A"} <= set(d)
    assert d["i_sc_A"] == pytest.approx(9.38, rel=5e-3)
    assert d["v_oc_V"] == pytest.approx(38.7, rel=5e-3)
    assert d["p_mp_W"] == pytest.approx(275.0, rel=5e-3)


def test_operating_point_json(capsys):
    assert main(["operating-point", "--irradiance", "500", "--vref", "250", "--load", "445", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("feasible", "duty", "v_out_V", "v_pv_V", "i_pv_A", "p_pv_W", "v_out_max_V",
              "v_Cin_V", "i_L1_A", "v_C1_V", "i_L2_A", "i_L3_A", "v_Co_V", "load_ohm"):
        assert k in d
    assert d["feasible"] is False and d["v_out_max_V"] < 250.0


def test_linearise_json_and_plot(capsys, tmp_path):
    png = tmp_path / "b.png"
    assert main(["linearise", "--irradiance", "1000", "--vref", "250", "--plot", str(png), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert all(len(p) == 2 for p in d["poles"]) and len(d["poles"]) == 6
    assert any(z[0] > 0 for z in d["zeros"])
    assert d["dc_gain_V_per_duty"] > 0
    assert png.exists()


def test_model_json(capsys):
    assert main(["model", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    keys = ("L1 L2 L3 Cin C1 Co R_load f_sw r_ds_on diode_v_f diode_r_d r_L1 r_L2 r_L3 esr_Cin esr_C1 "
            "esr_Co i_l_ref i_o_ref r_s r_sh_ref a_ref n_s alpha_sc t_ref_C").split()
    assert set(keys) <= set(d)
    assert d["L1"] == 3e-3 and d["Co"] == pytest.approx(260e-6) and d["f_sw"] == 30e3


def test_human_output(capsys):
    assert main(["operating-point", "--irradiance", "1000", "--vref", "250"]) == 0
    out = capsys.readouterr().out
    assert "feasible" in out and "duty" in out


@pytest.mark.parametrize("args,match", [
    (["pv", "--irradiance", "-5"], "irradiance = -5"),
    (["pv", "--irradiance", "nan"], "irradiance"),
    (["pv", "--irradiance", "1000", "--temperature", "400"], "temperature"),
    (["pv", "--irradiance", "1000", "--module", "nope"], "unknown pv_module 'nope'"),
    (["operating-point", "--irradiance", "1000", "--vref", "-1"], "v_ref"),
    (["linearise", "--irradiance", "1000", "--vref", "250", "--load", "0"], "load"),
    (["pv"], "required"),
])
def test_bad_input_exit_2_one_line(args, match):
    code, out, err = run(*args)
    assert code == 2
    assert match in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
