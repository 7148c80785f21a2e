"""The command line, third reliability round: one folder rule, one input rule, one meaning per
option, one-line errors.

Numbered by the round's findings: 6 (folder outputs never delete or overwrite a user's files), 10
(a named pipe, a device or a folder where a file is read is refused at once), 11 (seeds and
``FILE/sub``), 12-14 (one set of device levels, recorded in every output; ``netlist --start pss`` at
its own level; one parser helper per option kind), 15 (open-loop runs take any physical load), 16
(four messages).  In-process through :func:`workbench.cli.main.main`; every file is in ``tmp_path``
(a FIFO by ``os.mkfifo``, a device by ``os.mknod`` as root only), never a system path.
"""

import argparse
import json
import os
import re
import shutil
import signal
import stat

import numpy as np
import pytest

from workbench.cli.main import build_parser, main
from workbench.cli.options import DEVICE_LEVELS, MAX_WORKERS, SEED_MAX
from workbench.core.paths import DATA_DIR, data_path, designs_dir
from workbench.model.plant import load_plant

SHORT = ('[scenario]\nt_end_s = 0.004\n\n[[segments]]\nt_start_s = 0.0\nv_ref_V = 250.0\n'
         'irradiance_W_m2 = 1000.0\n')


class _Blocked(Exception):
    pass


@pytest.fixture
def no_blocking():
    """Fail (instead of hanging) if a command blocks for 30 s, as reading a FIFO would."""
    def alarm(signum, frame):
        raise _Blocked("the command blocked")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(30)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _run(argv, capsys):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _tree(root):
    """Every path below ``root`` with its bytes (files) or None (folders)."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for d in dirs:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = None
        for f in files:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = os.readlink(p) if os.path.islink(p) else (
                open(p, "rb").read() if stat.S_ISREG(os.lstat(p).st_mode) else "special")
    return out


def _refused(argv, capsys, match, root):
    """``argv`` exits 2 with one line matching ``match`` and leaves ``root`` exactly as it was."""
    before = _tree(root)
    code, out, err = _run(argv, capsys)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("workbench: error: ") and re.search(match, lines[0]), lines[0]
    assert _tree(root) == before, "a file was written, changed or removed"
    return lines[0]


def _scenario(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT)
    return p


# ------------------------------------------------------------------ 6. one folder rule for every folder output
def _users_folder(root):
    u = root / "U"
    (u / "figures").mkdir(parents=True)
    (u / "counterexamples").mkdir()
    (u / "notes.txt").write_text("mine\n")
    (u / "figures" / "mine.png").write_bytes(b"\x89PNG mine")
    (u / "counterexamples" / "my_scenario.toml").write_text("# mine\n")
    (u / "summary.json").write_text('{"mine": true}\n')
    return u


def test_falsify_never_touches_a_users_folder(tmp_path, capsys):
    u = _users_folder(tmp_path)
    argv = ["falsify", "--controller", "pi", "--budget", "1", "--out"]
    _refused([*argv, u], capsys, r"cannot write the folder .*U: it holds notes\.txt, which this command does not write",
             tmp_path)
    (u / "notes.txt").unlink()
    _refused([*argv, u], capsys, r"counterexamples/ holds my_scenario\.toml", tmp_path)
    (u / "counterexamples" / "my_scenario.toml").unlink()
    _refused([*argv, u], capsys, r"figures/ holds mine\.png", tmp_path)
    (u / "figures" / "mine.png").unlink()
    # only names a search writes, but no identity.json: not an earlier search
    _refused([*argv, u], capsys, r"holds counterexamples but no identity\.json, so it is not an earlier output of "
                                 r"`workbench falsify`", tmp_path)


@pytest.mark.parametrize("command", [
    ["falsify", "--controller", "pi", "--budget", "1"],
    ["verify", "--scenario", "paper-a", "--controller", "pi"],
    ["cosim", "--scenario", "paper-a", "--controller", "pi"],
    ["export-c", "--controller", "pid", "--no-check"],
    ["dataset", "--plan", "smoke"],
    ["study", "--fast"],
    ["sweep", "--converter-grid", "@grid"],
])
def test_every_folder_output_follows_the_one_rule(command, tmp_path, capsys, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    (work / "notes.txt").write_text("mine\n")
    grid = tmp_path / "grid.toml"
    grid.write_text('[grid]\nCo = { values = [130.0, 260.0], unit = "uF" }\n')
    command = [str(grid) if a == "@grid" else a for a in command]
    monkeypatch.chdir(work)
    _refused([*command, "--out", ""], capsys, r"--out '' is empty", tmp_path)
    _refused([*command, "--out", "."], capsys, r"(names no file or folder of its own|holds|not the folder of an earlier)",
             tmp_path)
    _refused([*command, "--out", str(work)], capsys, r"(working folder|holds notes\.txt|not the folder of an earlier)",
             tmp_path)
    target = tmp_path / "target"
    target.mkdir()
    (work / "link").symlink_to(target)
    _refused([*command, "--out", "link"], capsys, r"symbolic link|--follow-symlinks", tmp_path)
    (work / "link").unlink()
    (tmp_path / "file").write_text("x")
    _refused([*command, "--out", str(tmp_path / "file" / "sub")], capsys, r"file.* (is a file, not a folder|not a folder)",
             tmp_path)


@pytest.mark.parametrize("command", [
    ["falsify", "--controller", "pi", "--budget", "1"],
    ["verify", "--scenario", "paper-a", "--controller", "pi"],
    ["export-c", "--controller", "pid", "--no-check"],
    ["dataset", "--plan", "smoke"],
    ["study", "--fast"],
])
def test_out_inside_the_package_data_leaves_no_folder(command, tmp_path, capsys):
    target = DATA_DIR / "wb-round3-test" / "sub"
    assert not target.parent.exists()
    try:
        code, out, err = _run([*command, "--out", target], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert re.search(r"inside (the input folder|the installed workbench package)", err), err
        assert not target.parent.exists(), "an empty folder was left in the package data"
    finally:
        for p in (target, target.parent):
            if p.is_dir() and not any(p.iterdir()):
                p.rmdir()


def test_an_earlier_output_is_recognised_by_its_marker(tmp_path, capsys):
    scn = _scenario(tmp_path)
    o = tmp_path / "o"
    o.mkdir()
    (o / "metrics.json").write_text("[]\n")  # a name verify writes, but no run.json beside it
    _refused(["verify", "--scenario", scn, "--controller", "pi", "--out", o], capsys,
             r"holds metrics\.json but no run\.json, so it is not an earlier output of `workbench verify`", tmp_path)
    (o / "metrics.json").unlink()
    assert _run(["verify", "--scenario", scn, "--controller", "pi", "--out", o], capsys)[0] == 0
    first = (o / "run.json").read_text()
    assert _run(["verify", "--scenario", scn, "--controller", "pi", "--out", o], capsys)[0] == 0  # replaced whole
    assert sorted(os.listdir(o)) == ["metrics.json", "run.json", "waveform.csv"] and (o / "run.json").read_text() != ""
    assert json.loads(first)["scenario"] == "short"
    # a verify output is not a cosim output (no cosim.json)
    _refused(["cosim", "--scenario", scn, "--controller", "pi", "--out", o], capsys,
             r"holds metrics\.json but no cosim\.json", tmp_path)
    # a dataset folder: a user's README.md alone is not a dataset
    d = tmp_path / "d"
    d.mkdir()
    (d / "README.md").write_text("mine\n")
    _refused(["dataset", "--plan", "smoke", "--out", d], capsys, r"no manifest\.json or \.cache or \.lock", tmp_path)


def test_a_search_folder_is_resumed_with_what_it_holds(tmp_path, capsys):
    from workbench.cli.falsify import falsify_entries
    from workbench.cli.outputs import check_out_folder
    from workbench.core.errors import OutputError

    out = tmp_path / "f"
    code, _, err = _run(["falsify", "--controller", "pi", "--budget", "1", "--out", out, "--json"], capsys)
    assert code == 0, err
    made = sorted(os.listdir(out))
    assert "identity.json" in made and "summary.json" in made
    check_out_folder(out, "falsify", falsify_entries())  # everything a search writes is its own
    (out / ".cases.0123abcd.tmp.jsonl").write_text("")  # a temporary a killed run leaves: allowed
    check_out_folder(out, "falsify", falsify_entries())
    code, stdout, err = _run(["falsify", "--controller", "pi", "--budget", "1", "--out", out, "--json"], capsys)
    assert code == 0 and json.loads(stdout)["ran_in_this_call"] == 0, err  # resumed: nothing to run
    (out / "figures").mkdir(exist_ok=True)
    (out / "figures" / "mine.png").write_bytes(b"mine")
    with pytest.raises(OutputError, match=r"figures/ holds mine\.png"):
        check_out_folder(out, "falsify", falsify_entries())


def test_export_into_another_controllers_export_is_refused(tmp_path, capsys):
    out = tmp_path / "c"
    assert _run(["export-c", "--controller", "pid", "--no-check", "--out", out], capsys)[0] == 0
    _refused(["export-c", "--controller", "ann", "--no-check", "--out", out], capsys,
             r"it holds manifest\.json|it holds pid\.c", tmp_path)
    assert _run(["export-c", "--controller", "pid", "--no-check", "--out", out], capsys)[0] == 0


# ------------------------------------------------------------------ 10. one input rule
def _fifo(tmp_path, name="FIFO"):
    p = tmp_path / name
    os.mkfifo(p)
    return p


@pytest.mark.parametrize("argv,match", [
    (["falsify", "--controller", "pi", "--requirements", "@FIFO", "--out", "@o"], r"--requirements .*FIFO is a named pipe"),
    (["sweep", "--converter-grid", "@grid", "--requirements", "@FIFO", "--out", "@o"], r"--requirements .*is a named pipe"),
    (["sweep", "--converter-grid", "@FIFO", "--out", "@o"], r"--converter-grid .*FIFO is a named pipe"),
    (["export-c", "--controller", "pid", "--design", "@FIFO", "--out", "@o"], r"--design .*FIFO: not an existing folder"),
    (["tune-pid", "--spec", "@FIFO"], r"--spec .*FIFO is a named pipe, not a regular file"),
    (["verify", "--scenario", "@FIFO.toml", "--controller", "pi", "--out", "@o"], r"--scenario .*is a named pipe"),
    (["model", "--plant", "@FIFO.toml"], r"--plant .*is a named pipe"),
    (["model", "--converter", "@FIFO.toml"], r"--converter .*is a named pipe"),
    (["dataset", "--plan", "@FIFO.toml", "--out", "@o"], r"--plan .*is a named pipe"),
    (["study", "--load-file", "@FIFO.toml", "--out", "@o", "--fast"], r"--load-file .*is a named pipe"),
    (["train-ann", "--dataset", "@FIFO", "--out", "@w.json"], r"--dataset .*FIFO is a named pipe, not a folder"),
    (["tune-pid", "--spec", "@dir"], r"--spec .*dir is a folder, not a regular file"),
    (["falsify", "--controller", "pi", "--requirements", "@dir", "--out", "@o"], r"--requirements .*is a folder"),
])
def test_a_pipe_or_folder_where_a_file_is_read_is_refused_at_once(argv, match, tmp_path, capsys, no_blocking):
    _fifo(tmp_path)
    _fifo(tmp_path, "FIFO.toml")
    (tmp_path / "dir").mkdir()
    (tmp_path / "grid.toml").write_text('[grid]\nCo = { values = [130.0, 260.0], unit = "uF" }\n')
    argv = [str(tmp_path / a[1:]) if a.startswith("@") else a for a in argv]
    _refused(argv, capsys, match, tmp_path)


@pytest.mark.skipif(os.geteuid() != 0, reason="making a device file (os.mknod) needs root; CI runs as root")
def test_a_device_where_a_file_is_read_is_refused(tmp_path, capsys, no_blocking):
    dev = tmp_path / "dev.toml"
    os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 5))  # a zero device in tmp_path: reading it never ends
    for argv in (["tune-pid", "--spec", dev], ["model", "--converter", dev],
                 ["falsify", "--controller", "pi", "--requirements", dev, "--out", tmp_path / "o"]):
        _refused(argv, capsys, r"is a character device, not a regular file", tmp_path)


# ------------------------------------------------------------------ 11. seeds and FILE/sub, up front
def test_seed_range_is_the_libraries(tmp_path, capsys):
    import torch
    from scipy.stats import qmc

    # the range every command takes is one numpy, scipy and torch all accept
    np.random.default_rng(SEED_MAX)
    qmc.Sobol(2, scramble=True, seed=SEED_MAX)
    torch.manual_seed(SEED_MAX)
    with pytest.raises(ValueError):
        np.random.RandomState(SEED_MAX + 1)
    out = tmp_path / "f"
    for seed in (str(SEED_MAX + 1), "-1", "x"):
        _refused(["falsify", "--controller", "pi", "--budget", "1", "--seed", seed, "--out", out], capsys,
                 r"--seed .* (is out of range: allowed \[0, 4294967295\]|must be a whole number)", tmp_path)
        _refused(["train-ann", "--seed", seed, "--out", tmp_path / "w.json"], capsys,
                 r"--seed .* (is out of range: allowed \[0, 4294967295\]|must be a whole number)", tmp_path)
    _refused(["train-ann", "--seed", "100000000000000", "--out", tmp_path / "w.json"], capsys,
             r"--seed 100000000000000 is out of range", tmp_path)


def test_falsify_out_below_a_file(tmp_path, capsys):
    (tmp_path / "FILE").write_text("x\n")
    _refused(["falsify", "--controller", "pi", "--budget", "1", "--out", tmp_path / "FILE" / "sub"], capsys,
             r"cannot write .*FILE/sub: .*FILE is a file, not a folder", tmp_path)


# ------------------------------------------------------------------ 12-14. one meaning per option
def _subparsers():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return {name: sp for name, sp in sub.choices.items()}


def _option(sp, flag):
    return next((a for a in sp._actions if flag in a.option_strings), None)


def test_one_meaning_per_option_on_every_command():
    subs = _subparsers()
    with_devices = {n for n, sp in subs.items() if _option(sp, "--devices")}
    assert {"simulate", "netlist", "verify", "cosim"} <= with_devices
    for n in with_devices:
        a = _option(subs[n], "--devices")
        assert tuple(a.choices) == DEVICE_LEVELS and a.default is None, n  # default: the plant file's level
    for flag, good, bad in (("--workers", ("1", str(MAX_WORKERS)), ("0", str(MAX_WORKERS + 1), "x")),
                            ("--seed", ("0", str(SEED_MAX)), ("-1", str(SEED_MAX + 1))),
                            ("--scheduler", ("tcp://127.0.0.1:8786",), ("", "  "))):
        commands = {n for n, sp in subs.items() if _option(sp, flag)}
        assert commands, flag
        for n in commands:
            a = _option(subs[n], flag)
            for v in good:
                a.type(v)
            for v in bad:
                with pytest.raises(Exception) as err:
                    a.type(v)
                assert not isinstance(err.value, ValueError), (n, flag, v)  # argparse passes the message on
    assert {n for n, sp in subs.items() if _option(sp, "--workers")} >= {"falsify", "dataset", "study", "sweep"}
    assert {n for n, sp in subs.items() if _option(sp, "--scheduler")} >= {"falsify", "dataset", "study", "sweep"}
    for n in {n for n, sp in subs.items() if _option(sp, "--design")}:
        assert _option(subs[n], "--design").metavar == "DIR", n
    assert {n for n, sp in subs.items() if _option(sp, "--design")} >= {"verify", "cosim", "falsify", "export-c"}
    for n in {n for n, sp in subs.items() if _option(sp, "--load")} - {"study"}:
        assert _option(subs[n], "--load").type is float, n  # a resistance [ohm]
    assert _option(subs["study"], "--load").help == argparse.SUPPRESS and _option(subs["study"], "--load-file")


@pytest.mark.parametrize("command", [["falsify", "--controller", "pi"], ["dataset", "--plan", "smoke"], ["study", "--fast"],
                                     ["sweep", "--converter-grid", "@grid"]])
def test_workers_and_scheduler_refused_alike(command, tmp_path, capsys):
    (tmp_path / "grid.toml").write_text('[grid]\nCo = { values = [130.0, 260.0], unit = "uF" }\n')
    command = [str(tmp_path / "grid.toml") if a == "@grid" else a for a in command]
    out = tmp_path / "o"
    _refused([*command, "--workers", "65", "--out", out], capsys, r"--workers 65 is out of range: allowed \[1, 64\]",
             tmp_path)
    _refused([*command, "--scheduler", "", "--out", out], capsys, r"--scheduler '' is empty", tmp_path)


def test_report_help_lists_only_what_it_takes(capsys):
    with pytest.raises(SystemExit):
        main(["report", "--help"])
    text = capsys.readouterr().out
    assert "--module" not in text and "--converter " not in text and "--converter\n" not in text
    report = _subparsers()["report"]
    args = report.parse_args(["--plant", "default", "--json", "--controllers", "pid", "--scenarios", "paper-a",
                              "--out", "x", "--force"])
    assert args.plant == "default" and str(args.out) == "x"


def test_study_load_is_no_file(tmp_path, capsys):
    _refused(["study", "--load", "445", "--out", tmp_path / "s", "--fast"], capsys,
             r"--load is a load resistance \[ohm\] .*--load-file", tmp_path)
    _refused(["study", "--load-file", "nope", "--out", tmp_path / "s", "--fast"], capsys, r"unknown load 'nope'",
             tmp_path)


def test_export_design_is_a_folder(tmp_path, capsys):
    (tmp_path / "gains.json").write_text((designs_dir() / "pid_gains.json").read_text())
    _refused(["export-c", "--controller", "pid", "--no-check", "--design", tmp_path / "gains.json", "--out",
              tmp_path / "c"], capsys, r"--design .*gains\.json: not an existing folder", tmp_path)
    d = tmp_path / "designs"
    d.mkdir()
    shutil.copy(designs_dir() / "pid_gains.json", d)
    code, out, err = _run(["export-c", "--controller", "pid", "--no-check", "--design", d, "--out", tmp_path / "c",
                           "--json"], capsys)
    assert code == 0, err
    man = json.loads((tmp_path / "c" / "manifest.json").read_text())
    import hashlib

    assert man["design_files"] == {"pid_gains.json": hashlib.sha256((d / "pid_gains.json").read_bytes()).hexdigest()}


def test_tune_pid_takes_the_shipped_spec(monkeypatch, capsys):
    import workbench.tuning.pid_design as pd

    seen = {}

    class Stop(Exception):
        pass

    def fake(plant, spec, progress=None):
        seen["spec"] = spec
        raise Stop

    from dataclasses import replace

    monkeypatch.setattr(pd, "design_pid", fake)
    shipped = pd.load_spec(designs_dir() / "pid_spec.toml")
    assert shipped != pd.PIDSpec()  # the built-in defaults differ from the shipped file (what --help points to)
    with pytest.raises(Stop):
        main(["tune-pid"])
    assert seen["spec"] == shipped
    with pytest.raises(Stop):
        main(["tune-pid", "--no-validation"])
    assert seen["spec"] == replace(shipped, validation_irradiances=(), validation_v_refs=(), validation_load_factors=())


def test_verify_records_its_device_level(tmp_path, capsys):
    scn = _scenario(tmp_path)
    o = tmp_path / "v"
    code, out, err = _run(["verify", "--scenario", scn, "--controller", "pi", "--devices", "capacitive", "--out", o,
                           "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["devices"] == "capacitive"
    assert json.loads((o / "run.json").read_text())["devices"] == "capacitive"
    code, out, err = _run(["verify", "--scenario", scn, "--controller", "pi", "--out", o, "--json"], capsys)
    assert code == 0 and json.loads(out)["devices"] == "ideal" == json.loads((o / "run.json").read_text())["devices"]


@pytest.mark.ngspice
def test_cosim_honours_the_plant_files_level(tmp_path, capsys):
    plant = tmp_path / "full.toml"
    plant.write_text('[plant]\npv_module = "jkm275pp60_paper"\nconverter = "hgbc_paper"\nload = "paper_default"\n'
                     'devices = "full"\n')
    o = tmp_path / "co"
    code, out, err = _run(["cosim", "--plant", plant, "--scenario", "paper-b", "--controller", "pi", "--t-end", "0.002",
                           "--out", o, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["devices"] == "full"
    assert json.loads((o / "run.json").read_text())["devices"] == "full"
    assert json.loads((o / "cosim.json").read_text())["devices"] == "full"
    net = (o / "netlist.cir").read_text()
    assert "Device level 'full'" in net and "IRFP264" in net


def _initial_v_co(text: str) -> float:
    return float(re.search(r"v_Co = ([-0-9.e+]+) V", text).group(1))


def test_netlist_pss_is_the_levels_own(tmp_path, capsys):
    from workbench.sim.device_switched import device_periodic_steady_state
    from workbench.sim.switched import periodic_steady_state

    plant = load_plant()
    ref = {"ideal": periodic_steady_state(plant, 0.53, 1000.0)[5],
           "capacitive": device_periodic_steady_state(plant.with_devices("capacitive"), 0.53, 1000.0)[5],
           "full": device_periodic_steady_state(plant.with_devices("full"), 0.53, 1000.0)[5]}
    assert ref["full"] - ref["ideal"] > 1.0  # the levels differ by more than the check's tolerance
    for level, v_ref in ref.items():
        code, out, err = _run(["netlist", "--duty", "0.53", "--irradiance", "1000", "--t-end", "0.001", "--start",
                               "pss", "--devices", level], capsys)
        assert code == 0, err
        assert f"Device level '{level}'" in out
        assert abs(_initial_v_co(out) - v_ref) < 1e-3 * v_ref, (level, _initial_v_co(out), v_ref)


# ------------------------------------------------------------------ 15. open-loop runs take any physical load
def test_open_loop_runs_take_a_load_outside_the_envelope(tmp_path, capsys):
    from workbench.sim.switched import periodic_steady_state

    plant = load_plant()
    assert periodic_steady_state(plant, 0.42, 300.0, None, 3000.0)[5] < plant.converter.v_out_max  # physical
    out = tmp_path / "dcm.csv"
    for argv in (["simulate", "--duty", "0.42", "--irradiance", "300", "--load", "3000", "--t-end", "0.002",
                  "--out", out],
                 ["netlist", "--duty", "0.42", "--irradiance", "300", "--load", "3000", "--t-end", "0.001",
                  "--out", tmp_path / "dcm.cir"],
                 ["operating-point", "--irradiance", "300", "--vref", "250", "--load", "3000", "--json"]):
        code, stdout, err = _run(argv, capsys)
        assert code == 0, err
        warn = err.strip().splitlines()
        assert len(warn) == 1 and warn[0].startswith("workbench: warning: load = 3000 ohm is outside the load "
                                                     "envelope of paper_default ([222.5, 890] ohm"), err
    assert out.read_text().startswith("t_s,")
    code, stdout, err = _run(["operating-point", "--irradiance", "300", "--vref", "250", "--load", "445"], capsys)
    assert code == 0 and err == ""  # inside the envelope: no warning


@pytest.mark.parametrize("argv,match", [
    (["simulate", "--duty", "0.5", "--start", "pss", "--load", "1e12", "--out", "@s.csv"],
     r"load = 1e\+12 ohm at 1000 W/m2: no operating point within the duty range \[0, 0\.8\]"),
    (["simulate", "--duty", "0.5", "--load", "1e5", "--out", "@s.csv"],
     r"load = 100000 ohm at 1000 W/m2, duty 0\.5: the steady output would be 13\d\d V .*above v_out_max = 400 V"),
    (["netlist", "--duty", "0.5", "--load", "1e5"], r"the steady output would be 13\d\d V"),
    (["operating-point", "--vref", "250", "--load", "1e-6"],
     r"load = 1e-06 ohm at 1000 W/m2: no operating point .*past its maximum power point at every duty"),
    (["simulate", "--duty", "0.5", "--load", "0", "--out", "@s.csv"], r"load = 0 ohm is out of range: it must be > 0"),
])
def test_open_loop_runs_refuse_only_the_meaningless(argv, match, tmp_path, capsys):
    argv = [str(tmp_path / a[1:]) if a.startswith("@") else a for a in argv]
    argv = argv[:1] + ["--irradiance", "1000", *(["--t-end", "0.001"] if argv[0] != "operating-point" else [])] + argv[1:]
    _refused(argv, capsys, match, tmp_path)


def test_the_refused_output_is_the_switched_models(plant):
    from workbench.sim.switched import periodic_steady_state

    # the reference of the "above v_out_max" refusal, computed here from the simulator itself
    assert periodic_steady_state(plant, 0.5, 1000.0, None, 1e5)[5] > plant.converter.v_out_max


# ------------------------------------------------------------------ 16. messages
def test_messages(tmp_path, capsys):
    line = _refused(["pv", "--irradiance", "1500.0000001"], capsys, r"irradiance = 1500\.0000001 W/m2 is out of range: "
                                                                     r"allowed \[0, 1500\]", tmp_path)
    assert "1500 W/m2 is" not in line
    # a weights file where the gains file goes
    d = tmp_path / "d"
    d.mkdir()
    shutil.copy(designs_dir() / "ann_weights.json", d / "pid_gains.json")
    _refused(["export-c", "--controller", "pid", "--no-check", "--design", d, "--out", tmp_path / "c"], capsys,
             r"is an ANN weights file \(format workbench-ann\), not a PID gains file", tmp_path)
    # a dataset's manifest where the dataset's folder goes
    ds = tmp_path / "D"
    ds.mkdir()
    shutil.copy(data_path("designs", "dataset", "manifest.json"), ds / "manifest.json")
    line = _refused(["train-ann", "--dataset", ds / "manifest.json", "--out", tmp_path / "w.json"], capsys,
                    r"--dataset .*manifest\.json is a file, not a folder: give the folder \(.*D\)", tmp_path)
    assert "workbench dataset --out" not in line
    # a grid file without [grid]: no stray braces
    grid = tmp_path / "g.toml"
    grid.write_text('[sweep]\nplant = "default"\n')
    line = _refused(["sweep", "--converter-grid", grid, "--out", tmp_path / "s"], capsys, r"missing table \[grid\]",
                    tmp_path)
    assert "}}" not in line and line.count("{") == line.count("}")
