"""``--devices`` on simulate, netlist and verify; device levels in the plant file; bad device input
(negative capacitances or energies, a level the converter file cannot express): exit 2, one line."""

import json

import pytest

from workbench.cli.main import main
from workbench.core.paths import models_dir
from workbench.model.plant import load_plant


def _conv(old, new):
    text = (models_dir() / "converters" / "hgbc_paper.toml").read_text()
    assert old in text
    return text.replace(old, new, 1)


def _no_devices_table():
    text = (models_dir() / "converters" / "hgbc_paper.toml").read_text()
    return text[:text.index("[devices]")]


def test_simulate_at_a_device_level(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["simulate", "--duty", "0.53", "--irradiance", "1000", "--t-end", "0.002", "--start", "steady",
                 "--out", str(out), "--devices", "capacitive", "--json"]) in (0, None)
    d = json.loads(capsys.readouterr().out)
    assert d["devices"] == "capacitive" and out.exists()
    assert 240.0 < d["v_out_mean_last20pct_V"] < 260.0


def test_netlist_levels(tmp_path):
    for level, marker in (("capacitive", "COSS1"), ("full", "IRFP264")):
        out = tmp_path / f"{level}.cir"
        assert main(["netlist", "--duty", "0.53", "--irradiance", "1000", "--t-end", "0.001", "--devices", level,
                     "--out", str(out)]) in (0, None)
        text = out.read_text()
        assert marker in text and f"Device level '{level}'" in text


def test_plant_file_selects_the_level(tmp_path):
    f = tmp_path / "plant.toml"
    f.write_text('[plant]\npv_module = "jkm275pp60_paper"\nconverter = "hgbc_paper"\nload = "paper_default"\n'
                 'devices = "full"\n')
    assert load_plant(str(f)).devices == "full"
    f.write_text('[plant]\npv_module = "jkm275pp60_paper"\nconverter = "hgbc_paper"\nload = "paper_default"\n'
                 'devices = "exact"\n')
    from workbench.core.errors import ModelFileError

    with pytest.raises(ModelFileError, match="devices"):
        load_plant(str(f))


@pytest.mark.parametrize("command,level,text,match", [
    ("simulate", "capacitive", _conv('c_oss     = { value = 1.0', 'c_oss     = { value = 0.0'), "c_oss > 0"),
    ("simulate", "full", _conv('c_oss_S2 = { value = 0.644', 'c_oss_S2 = { value = -0.644'), "c_oss_S2"),
    ("simulate", "full", _conv('e_off    = { value = 4.08', 'e_off    = { value = -4.08'), "e_off"),
    ("simulate", "full", _no_devices_table(), r"\[devices\] table"),
    ("netlist", "capacitive", _conv('c_oss     = { value = 1.0', 'c_oss     = { value = 0.0'), "c_oss > 0"),
    ("verify", "full", _no_devices_table(), r"\[devices\] table"),
])
def test_bad_device_input_exits_2(tmp_path, capsys, command, level, text, match):
    conv = tmp_path / "conv.toml"
    conv.write_text(text)
    args = {"simulate": ["--duty", "0.53", "--irradiance", "1000", "--t-end", "0.001", "--out", str(tmp_path / "o.csv")],
            "netlist": ["--duty", "0.53", "--irradiance", "1000", "--t-end", "0.001", "--out", str(tmp_path / "o.cir")],
            "verify": ["--scenario", "paper-b", "--controller", "pi", "--out", str(tmp_path / "v")]}[command]
    try:
        rc = main([command, *args, "--converter", str(conv), "--devices", level])
    except SystemExit as e:
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    import re

    assert re.search(match, err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["conv.toml"]
