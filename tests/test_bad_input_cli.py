"""Bad input on every ``workbench`` sub-command: exit status 2, one line naming the problem, no file.

Each case runs in-process through :func:`workbench.cli.main.main` (fast); a few also run as a real
``python -m workbench.cli.main`` process to check the exit path end to end.  Every ``--out`` points
into ``tmp_path``, and after the run ``tmp_path`` must hold only the input files the case wrote.
"""

import subprocess
import sys

import pytest

from workbench.cli.main import main
from workbench.core.paths import models_dir

MALFORMED = "a = [1,\n"


def _model(kind, name, old, new):
    """A bundled model file with ``old`` replaced by ``new`` (which must change it)."""
    text = (models_dir() / kind / f"{name}.toml").read_text()
    assert old in text
    return text.replace(old, new, 1)


# Input files a case may use: {placeholder: (file name, text)}.  "@missing" names no file.
FILES = {
    "@malformed": ("malformed.toml", MALFORMED),
    "@conv_key": ("conv.toml", _model("converters", "hgbc_paper", "[components]\n",
                                      '[components]\nLx = { value = 1.0, unit = "mH" }\n')),
    "@conv_table": ("conv2.toml", _model("converters", "hgbc_paper", "[components]\n",
                                         "[component]\nx = 1\n[components]\n")),
    "@conv_unit": ("conv3.toml", _model("converters", "hgbc_paper", 'L1  = { value = 3.0, unit = "mH"',
                                        'L1  = { value = 3.0, unit = "uF"')),
    "@pv_key": ("pv.toml", _model("pv_modules", "jkm275pp60_cec", "[parameters]\n",
                                  '[parameters]\nr_sx = { value = 1.0, unit = "ohm" }\n')),
    "@pv_meta": ("pv2.toml", _model("pv_modules", "jkm275pp60_cec", "[meta]\n", '[meta]\nauthor = "me"\n')),
    "@plant_key": ("plant.toml", '[plant]\npv_module = "jkm275pp60_paper"\nconverterr = "hgbc_paper"\n'
                                 'load = "paper_default"\n'),
    "@scn_key": ("scn.toml", _model("scenarios", "paper-a", "[scenario]\n", "[scenario]\nt_stop_s = 1.0\n")),
    "@scn_seg": ("scn2.toml", _model("scenarios", "paper-a", "v_ref_V = 250.0", "vref_V = 250.0")),
    "@spec_key": ("spec.toml", "[margins]\nphase_margin = 45.0\n"),
    "@spec_table": ("spec2.toml", "[margin]\nms_max = 1.7\n"),
    "@missing": ("missing.toml", None),
    "@nodir": ("no_such_dataset", None),
    "@baddata": ("baddata", None),  # a folder with a truncated manifest and dataset
}

OP = ["--irradiance", "1000", "--vref", "250"]
SIM = ["--irradiance", "1000", "--duty", "0.5", "--t-end", "0.001"]

# (sub-command and arguments, regular expression the one stderr line must match)
CASES = [
    # pv
    (["pv", "--irradiance", "nan"], r"irradiance must be finite .*nan"),
    (["pv", "--irradiance", "-5"], r"irradiance = -5 W/m2 is out of range: allowed \[0, 1500\]"),
    (["pv", "--irradiance", "1000", "--temperature", "300"], r"temperature_C = 300 degC is out of range"),
    (["pv", "--irradiance", "1000", "--module", "nope"], r"unknown pv_module 'nope'; known: [a-z0-9_, ]*jkm275pp60"),
    (["pv", "--irradiance", "1000", "--module", "@missing"], r"pv_module file not found: .*missing\.toml"),
    (["pv", "--irradiance", "1000", "--module", "@pv_key"], r"pv\.toml \[parameters\]: unknown key.*r_sx"),
    (["pv", "--irradiance", "1000", "--module", "@pv_meta"], r"pv2\.toml \[meta\]: unknown key.*author"),
    (["pv", "--irradiance", "1000", "--plant", "@malformed"], r"malformed TOML in .*malformed\.toml"),
    (["pv"], r"required: --irradiance"),
    # operating-point
    (["operating-point", "--irradiance", "nan", "--vref", "250"], r"irradiance must be finite"),
    (["operating-point", *OP, "--temperature", "300"], r"temperature = 300 degC is out of range"),
    (["operating-point", "--irradiance", "1000", "--vref", "-1"], r"v_ref = -1 V"),
    (["operating-point", *OP, "--load", "-3"], r"load = -3 ohm is out of range: it must be > 0"),
    (["operating-point", *OP, "--converter", "@conv_key"], r"conv\.toml.*unknown key.*Lx"),
    (["operating-point", *OP, "--converter", "@conv_table"], r"conv2\.toml: unknown table.*component\b"),
    (["operating-point", *OP, "--converter", "@conv_unit"], r"conv3\.toml.*L1.*'uF'"),
    (["operating-point", *OP, "--irradiance", "abc"], r"argument --irradiance: invalid float value: 'abc'"),
    # linearise
    (["linearise", "--irradiance", "-1", "--vref", "250", "--plot", "@out/b.png"], r"irradiance = -1 W/m2"),
    (["linearise", *OP, "--load", "0", "--plot", "@out/b.png"], r"load = 0 ohm"),
    (["linearise", *OP, "--plot", "@out/b.xyz"], r"figure file .*b\.xyz: format 'xyz' is not supported; allowed: .*png"),
    # model
    (["model", "--plant", "@plant_key"], r"plant\.toml \[plant\]: unknown key.*converterr"),
    (["model", "--plant", "@missing"], r"plant file not found: .*missing\.toml"),
    (["model", "--converter", "nope"], r"unknown converter 'nope'; known: hgbc_paper"),
    # simulate
    (["simulate", *SIM[:2], "--duty", "1.2", "--t-end", "0.001", "--out", "@out/s.csv"],
     r"duty = 1\.2 is out of range: allowed \[0, 0\.8\] \(the duty limits of converter hgbc_paper\)"),
    (["simulate", *SIM[:4], "--t-end", "-1", "--out", "@out/s.csv"], r"t_end = -1 s is out of range"),
    (["simulate", *SIM, "--load", "0", "--out", "@out/s.csv"], r"^workbench: error: load = 0 ohm is out of range: it must be > 0 \(in ohm\)$"),
    (["simulate", *SIM, "--temperature", "300", "--out", "@out/s.csv"], r"temperature_C = 300 degC"),
    (["simulate", "--irradiance", "nan", *SIM[2:], "--out", "@out/s.csv"], r"irradiance must be finite"),
    (["simulate", *SIM, "--samples-per-period", "0", "--out", "@out/s.csv"], r"samples_per_period = 0"),
    (["simulate", *SIM[:4], "--t-end", "1e6", "--out", "@out/s.csv"], r"t_end = 1e\+06 s is out of range: at most 100 s"),
    (["simulate", *SIM[:4], "--t-end", "50", "--out", "@out/s.csv"], r"needs 3e\+07 raw samples.*--thin-before"),
    (["simulate", *SIM, "--thin-before", "-1", "--out", "@out/s.csv"], r"thin_raw_before = -1 s"),
    (["simulate", *SIM, "--out", "@malformed/s.csv"], r"cannot write .*malformed\.toml/s\.csv: .*malformed\.toml is a file, not a folder"),
    # netlist
    (["netlist", *SIM[:2], "--duty", "1.2", "--t-end", "0.001", "--out", "@out/n.cir"], r"duty = 1\.2"),
    (["netlist", *SIM[:4], "--t-end", "-1", "--out", "@out/n.cir"], r"t_end = -1 s"),
    (["netlist", "--irradiance", "-5", *SIM[2:], "--out", "@out/n.cir"], r"irradiance = -5 W/m2"),
    # verify
    (["verify", "--scenario", "nope", "--controller", "pid", "--out", "@out/v"], r"unknown scenario 'nope'; known: paper-a"),
    (["verify", "--scenario", "paper-a", "--controller", "nope", "--out", "@out/v"], r"unknown controller 'nope'; known: "),
    (["verify", "--scenario", "@malformed", "--controller", "pid", "--out", "@out/v"], r"malformed TOML in .*malformed\.toml"),
    (["verify", "--scenario", "@missing", "--controller", "pid", "--out", "@out/v"], r"scenario file not found: .*missing\.toml"),
    (["verify", "--scenario", "@scn_key", "--controller", "pid", "--out", "@out/v"], r"scn\.toml \[scenario\]: unknown key.*t_stop_s"),
    (["verify", "--scenario", "@scn_seg", "--controller", "pid", "--out", "@out/v"], r"scn2\.toml segments\[0\]: unknown key.*vref_V"),
    (["verify", "--scenario", "paper-a", "--controller", "pid", "--control-every", "0", "--out", "@out/v"], r"control_every = 0"),
    # tune-pid
    (["tune-pid", "--spec", "@malformed"], r"malformed\.toml: not valid TOML"),
    (["tune-pid", "--spec", "@missing"], r"missing\.toml: specification file not found"),
    (["tune-pid", "--spec", "@spec_key"], r"spec\.toml \[margins\]: unknown key.*phase_margin\b"),
    (["tune-pid", "--spec", "@spec_table"], r"spec2\.toml: unknown table.*margin\b"),
    (["tune-pid", "--module", "nope"], r"unknown pv_module 'nope'"),
    # train-ann (every case fails before a dataset is generated or torch trains)
    (["train-ann", "--dataset", "@nodir", "--out", "@out/w.json"], r"dataset folder not found: .*no_such_dataset"),
    (["train-ann", "--dataset", "@nodir", "--hidden", "0x3", "--out", "@out/w.json"], r"--hidden '0x3'"),
    (["train-ann", "--dataset", "@nodir", "--epochs", "0", "--out", "@out/w.json"], r"epochs = 0"),
    (["train-ann", "--plan", "nope", "--out", "@out/w.json"], r"unknown dataset plan 'nope'"),
    (["train-ann", "--dataset", "@baddata", "--out", "@out/w.json"], r"baddata"),
    # dataset
    (["dataset", "--plan", "nope", "--out", "@out/d"], r"unknown dataset plan 'nope'; known: default, smoke"),
    (["dataset", "--plan", "@malformed", "--out", "@out/d"], r"malformed TOML in .*malformed\.toml"),
    (["dataset", "--plan", "@missing", "--out", "@out/d"], r"plan file not found: .*missing\.toml"),
    (["dataset", "--plan", "smoke", "--workers", "0", "--out", "@out/d"], r"--workers 0 is out of range: allowed \[1, 64\]"),
    # cosim (all rejected before ngspice starts)
    (["cosim", "--scenario", "nope", "--controller", "pid", "--out", "@out/c"], r"unknown scenario 'nope'"),
    (["cosim", "--scenario", "paper-a", "--controller", "nope", "--out", "@out/c"], r"unknown controller 'nope'"),
    (["cosim", "--scenario", "paper-a", "--controller", "pid", "--t-end", "-1", "--out", "@out/c"], r"t_end = -1 s"),
    (["cosim", "--scenario", "paper-a", "--controller", "pid", "--c-oss", "-1", "--out", "@out/c"], r"c_oss = -1 F"),
    (["cosim", "--scenario", "@scn_key", "--controller", "pid", "--out", "@out/c"], r"scn\.toml.*unknown key.*t_stop_s"),
    # report (rejected before any step runs)
    (["report", "--scenarios", "nope"], r"unknown scenario 'nope'"),
    (["report", "--controllers", "nope"], r"unknown controller\(s\) nope; known: "),
    # no such sub-command
    (["simulat"], r"invalid choice: 'simulat'"),
]

# Cases also run as a separate process (the real exit path: interpreter exit status, stderr),
# named by their first argument and the regular expression.
_SUBPROCESS = [("pv", r"irradiance must be finite .*nan"), ("pv", r"pv_module file not found"),
               ("simulate", r"load = 0 ohm is out of range: it must be > 0"),
               ("verify", r"scn\.toml \[scenario\]: unknown key"),
               ("train-ann", r"dataset folder not found"), ("dataset", r"malformed TOML")]
SUBPROCESS = {k for k, (argv, match) in enumerate(CASES)
              if any(argv[0] == cmd and part in match for cmd, part in _SUBPROCESS)}
assert len(SUBPROCESS) == len(_SUBPROCESS)


def _materialise(argv, tmp_path):
    out = []
    for a in argv:
        if a.startswith("@out/"):
            out.append(str(tmp_path / "out" / a[5:]))
        elif a.split("/")[0] in FILES and a.split("/")[0] != a:  # a path under an input file
            head, rest = a.split("/", 1)
            out.append(_materialise([head], tmp_path)[0] + "/" + rest)
        elif a in FILES:
            name, text = FILES[a]
            p = tmp_path / name
            if text is not None:
                p.write_text(text)
            elif a == "@baddata":
                p.mkdir()
                (p / "manifest.json").write_text('{"version": 1, "sizes"')
                (p / "dataset.npz").write_bytes(b"PK\x03\x04 truncated")
            out.append(str(p))
        else:
            out.append(a)
    return out


def _inputs(tmp_path):
    return sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))


def _check(code, err, match, before, tmp_path):
    import re

    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / "out").exists(), "an output was created"
    assert _inputs(tmp_path) == before, "files appeared next to the inputs"


@pytest.mark.parametrize("argv,match", CASES, ids=[" ".join(c[0][:3]) for c in CASES])
def test_bad_input_in_process(argv, match, tmp_path, capsys):
    args = _materialise(argv, tmp_path)
    before = _inputs(tmp_path)
    try:
        code = main(args)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    captured = capsys.readouterr()
    _check(code, captured.err, match, before, tmp_path)
    assert captured.out == ""


@pytest.mark.parametrize("k", sorted(SUBPROCESS), ids=[" ".join(CASES[k][0][:3]) for k in sorted(SUBPROCESS)])
def test_bad_input_subprocess(k, tmp_path):
    argv, match = CASES[k]
    args = _materialise(argv, tmp_path)
    before = _inputs(tmp_path)
    p = subprocess.run([sys.executable, "-m", "workbench.cli.main", *args], capture_output=True, text=True, timeout=120)
    _check(p.returncode, p.stderr, match, before, tmp_path)
    assert p.stdout == ""


def test_table_is_large_enough():
    assert len(CASES) >= 30
    commands = {c[0][0] for c in CASES}
    assert {"pv", "operating-point", "linearise", "model", "simulate", "netlist", "verify", "tune-pid",
            "train-ann", "dataset", "cosim", "report"} <= commands


def test_a_bug_keeps_its_traceback(monkeypatch):
    """Only WorkbenchError becomes a one-line message; anything else propagates (exit 1)."""
    import workbench.cli.main as cli

    def boom(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(cli, "cmd_model", boom)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["model"])


def test_ctrl_c_is_one_line_exit_130(monkeypatch, capsys):
    import workbench.cli.main as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_model", interrupted)
    assert cli.main(["model"]) == 130
    assert capsys.readouterr().err == "workbench: interrupted\n"
