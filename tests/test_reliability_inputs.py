"""bad or meaningless input is one line naming the parameter, its value and
the allowed range (exit 2), before any work; no tracebacks.

In-process through :func:`workbench.cli.main.main`; every file in ``tmp_path``.
"""

import re
import shutil

import pytest

from workbench.cli.main import main
from workbench.core.paths import models_dir

SIM = ["--irradiance", "1000", "--duty", "0.5", "--t-end", "0.001"]
OP = ["--irradiance", "1000", "--vref", "250"]


def _model(kind, name):
    return (models_dir() / kind / f"{name}.toml").read_text()


def _scenario(tmp_path, name="s.toml", **repl):
    text = ('[scenario]\nt_end_s = 0.004\n\n[[segments]]\nt_start_s = 0.0\nv_ref_V = 250.0\n'
            'irradiance_W_m2 = 1000.0\n')
    for old, new in repl.items():
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text)
    return p


def _fails(argv, match, capsys, tmp_path):
    before = sorted(p.name for p in tmp_path.iterdir())
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert code == 2, cap.err
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert re.search(match, lines[0]), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "an output appeared"


# ------------------------------------------------------------------ 5. tracebacks that became one line
@pytest.mark.parametrize("option", ["--plant", "--converter", "--scenario", "--plan", "--spec"])
def test_a_folder_named_like_a_model_file(option, tmp_path, capsys):
    (tmp_path / "x.toml").mkdir()
    cmd = {"--plant": ["model"], "--converter": ["model"],
           "--scenario": ["verify", "--controller", "pi", "--out", tmp_path / "o"],
           "--plan": ["dataset", "--out", tmp_path / "o"], "--spec": ["tune-pid"]}[option]
    _fails([*cmd, option, tmp_path / "x.toml"], r"x\.toml.* (is not a regular file|is a folder)", capsys, tmp_path)


@pytest.mark.parametrize("option", ["--plant", "--converter", "--module", "--scenario", "--plan", "--spec"])
def test_a_model_file_that_is_not_utf8(option, tmp_path, capsys):
    (tmp_path / "bad.toml").write_bytes(b"\xff\xfe[plant]\n")
    cmd = {"--scenario": ["verify", "--controller", "pi", "--out", tmp_path / "o"],
           "--plan": ["dataset", "--out", tmp_path / "o"], "--spec": ["tune-pid"]}.get(option, ["model"])
    _fails([*cmd, option, tmp_path / "bad.toml"], r"bad\.toml.*not UTF-8 text.{0,2}byte 0", capsys, tmp_path)


def test_spec_with_a_number_where_a_table_goes(tmp_path, capsys):
    (tmp_path / "spec.toml").write_text("margins = 5\n")
    _fails(["tune-pid", "--spec", tmp_path / "spec.toml"], r"spec\.toml: margins = 5 must be a table \[margins\]",
           capsys, tmp_path)


@pytest.mark.parametrize("g", ["1e-300", "5e-7"])
def test_pv_at_a_vanishing_irradiance(g, tmp_path, capsys):
    _fails(["pv", "--irradiance", g], rf"irradiance = {float(g):g} W/m2 is out of range: allowed 0 \(dark\) or \[1e-06, 1500\]",
           capsys, tmp_path)


def test_pv_in_the_dark_is_still_answered(capsys):
    assert main(["pv", "--irradiance", "0", "--json"]) == 0
    assert '"p_mp_W": 0.0' in capsys.readouterr().out


# ------------------------------------------------------------------ 6. the plant's physical limits, up front
@pytest.mark.parametrize("argv,match", [
    (["operating-point", "--irradiance", "1000", "--vref", "450", "--load", "5000"],
     r"v_ref = 450 V is out of range: allowed \(0, 400\] V \(v_out_max of converter hgbc_paper\)"),
    (["operating-point", *OP, "--load", "1e-6"],
     r"load = 1e-06 ohm at 1000 W/m2: no operating point within the duty range \[0, 0\.8\]"),
    (["linearise", "--irradiance", "1000", "--vref", "401"], r"v_ref = 401 V is out of range: allowed \(0, 400\]"),
    (["operating-point", "--irradiance", "0", "--vref", "250"], r"irradiance = 0 W/m2 is out of range: allowed \[1, 1500\]"),
    (["simulate", *SIM, "--start", "pss", "--load", "1e12", "--out", "@/s.csv"], r"load = 1e\+12 ohm at 1000 W/m2: no operating point"),
    (["simulate", *SIM[:2], "--duty", "0.95", *SIM[4:], "--out", "@/s.csv"],
     r"duty = 0\.95 is out of range: allowed \[0, 0\.8\] \(the duty limits of converter hgbc_paper\)"),
    (["netlist", *SIM[:2], "--duty", "0.99", *SIM[4:]], r"duty = 0\.99 is out of range: allowed \[0, 0\.8\]"),
])
def test_physical_limits(argv, match, tmp_path, capsys):
    _fails([a.replace("@", str(tmp_path)) for a in argv], match, capsys, tmp_path)


@pytest.mark.parametrize("repl,match", [
    ({"t_end_s = 0.004": "t_end_s = true"}, r"t_end_s = True must be a number, not bool"),
    ({"v_ref_V = 250.0": 'v_ref_V = "250"'}, r"v_ref_V = '250' must be a number, not str"),
    ({"t_end_s = 0.004": 't_end_s = "0.004"'}, r"t_end_s = '0\.004' must be a number, not str"),
    ({"t_end_s = 0.004": 't_end_s = 0.004\nstart = 1'}, r"start = 1 must be a string"),
    ({"irradiance_W_m2 = 1000.0": "irradiance_W_m2 = 0.0"},
     r"segments\[0\]\.irradiance_W_m2 = 0 W/m2 is out of range: allowed \[1, 1500\]"),
    ({"v_ref_V = 250.0": "v_ref_V = 450.0"}, r"segments\[0\]\.v_ref_V = 450 V is out of range: allowed \(0, 400\]"),
    ({"irradiance_W_m2 = 1000.0": "irradiance_W_m2 = 1000.0\nload_ohm = 1e12"},
     r"segments\[0\]\.load_ohm = 1e\+12 ohm is out of range"),
])
@pytest.mark.parametrize("cmd", ["verify", "cosim"])
def test_scenario_values_checked_before_the_run(cmd, repl, match, tmp_path, capsys):
    scn = _scenario(tmp_path, **repl)
    _fails([cmd, "--scenario", scn, "--controller", "pi", "--out", tmp_path / "o"], match, capsys, tmp_path)


def test_scenario_limits_hold_for_the_library_too(plant):
    from workbench.core.errors import ParameterError
    from workbench.study.scenarios import Scenario, Segment
    from workbench.study.verify import verify

    scn = Scenario("zero", "", 0.004, (Segment(0.0, 250.0, 0.0),))
    with pytest.raises(ParameterError, match=r"irradiance_W_m2 = 0 W/m2"):
        verify(plant, scn, "pi")


# ------------------------------------------------------------------ 7. bounds
@pytest.mark.parametrize("f_sw", ["30.0, unit = \"MHz\"", "1.0, unit = \"GHz\"", "100.0, unit = \"Hz\""])
def test_switching_frequency_bounded(f_sw, tmp_path, capsys):
    text = _model("converters", "hgbc_paper")
    conv = tmp_path / "conv.toml"
    conv.write_text(re.sub(r'f_sw = \{ value = [^,]+, unit = "kHz"', "f_sw = { value = " + f_sw, text))
    if "GHz" in f_sw:  # not a unit the model files know
        _fails(["model", "--converter", conv], r"'f_sw' has unknown unit 'GHz'", capsys, tmp_path)
    else:
        _fails(["model", "--converter", conv], r"f_sw = [0-9e+.]+ Hz is out of range: allowed \[1000, 1e\+06\] \(in Hz\)",
               capsys, tmp_path)


def test_netlist_t_end_bounded(tmp_path, capsys):
    _fails(["netlist", *SIM[:4], "--t-end", "1e12"], r"t_end = 1e\+12 s is out of range: allowed \(0, 3\.33333\] \(in s\)",
           capsys, tmp_path)


def test_control_every_bounded(tmp_path, capsys):
    _fails(["verify", "--scenario", _scenario(tmp_path), "--controller", "pi", "--control-every", "1000000000",
            "--out", tmp_path / "o"], r"control_every = 1000000000 is out of range: allowed \[1, 120\]", capsys, tmp_path)


# ------------------------------------------------------------------ 9. small input cases
def test_empty_converter_is_refused(tmp_path, capsys):
    _fails(["model", "--converter", ""], r"--converter '' is empty", capsys, tmp_path)


def test_a_path_without_toml_suffix_is_a_path(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copy(models_dir() / "converters" / "hgbc_paper.toml", tmp_path / "myconv.txt")
    assert main(["model", "--converter", "./myconv.txt", "--json"]) == 0
    assert '"name": "myconv"' in capsys.readouterr().out
    _fails(["model", "--converter", "./other.txt"], r"converter file not found: \./other\.txt", capsys, tmp_path)


def test_run_inputs_are_checked_in_one_place(plant, monkeypatch):
    """The switched simulation, the averaged loop and the co-simulation share one run-input check."""
    import workbench.sim.run_inputs as ri
    from workbench.controllers.pi import simple_pi
    from workbench.core.errors import ParameterError
    from workbench.sim.averaged_loop import simulate_averaged
    from workbench.sim.switched import simulate
    from workbench.study.cosim import cosimulate

    calls = []
    real = ri.check_run_inputs

    def spy(*a, **k):
        calls.append(k.get("temperature_C"))
        return real(*a, **k)

    for mod in ("workbench.sim.switched", "workbench.sim.averaged_loop", "workbench.study.cosim"):
        monkeypatch.setattr(f"{mod}.check_run_inputs", spy)
    for run in (simulate, simulate_averaged, cosimulate):
        with pytest.raises(ParameterError, match=r"temperature_C = 300 degC is out of range"):
            run(plant, simple_pi(plant), t_end=1e-3, irradiance=1000.0, v_ref=250.0, temperature_C=300.0)
        with pytest.raises(ParameterError, match=r"controller must have reset\(measurement, duty0\) and step"):
            run(plant, object(), t_end=1e-3, irradiance=1000.0, v_ref=250.0)
    assert calls.count(300.0) == 3  # each of the three runs went through the one check
