"""Messages through :mod:`logging`, the command's ``--quiet`` / ``--verbose`` and the progress bar.

The library reports through loggers below ``workbench`` and installs no handler; the command
prints the records on stderr (an info record as its message, others ``workbench: <level>: ...``);
``--quiet`` keeps warnings and errors only, ``--verbose`` adds the debug records, both together are
refused; :func:`workbench.core.progress.progress_bar` is off below info and writes whole lines, no
carriage return, when stderr is not a terminal.
"""

import io
import logging
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from workbench.cli.main import build_parser, main
from workbench.core.errors import DesignMismatch
from workbench.core.paths import data_path
from workbench.core.progress import CommandFormatter, logging_configured, progress_bar
from workbench.model.fingerprint import DESCRIPTION_KEY, FINGERPRINT_KEY, check_design_plant
from workbench.model.plant import load_plant

SPEC = ("[envelope]\nirradiance_W_m2 = [1000.0]\nv_ref_V = [250.0]\nload_factor = [1.0]\n"
        "[controller]\nderivative_filter_samples = [1.0]\n[solver]\nn_frequencies = 200\n")


class _Terminal(io.StringIO):
    def isatty(self):
        return True


# ------------------------------------------------------------------ the library: records, no handler
def test_a_library_warning_is_a_log_record_with_the_commands_text(caplog, capsys):
    """A design made for another plant, chosen explicitly: a WARNING record whose text is the first
    part of the refusal's message and "used anyway (--design)"; formatted for the command it is the
    line the library wrote on stderr before; the library itself writes nothing on stderr."""
    plant = load_plant("default")
    recorded = {FINGERPRINT_KEY: "0" * 64, DESCRIPTION_KEY: "another plant"}
    with pytest.raises(DesignMismatch) as refused:
        check_design_plant("gains.json", recorded, plant)
    expected = str(refused.value).split("; ")[0] + "; used anyway (--design)"
    caplog.set_level(logging.INFO, logger="workbench")
    assert check_design_plant("gains.json", recorded, plant, explicit=True) is False
    recs = [r for r in caplog.records if r.name.startswith("workbench")]
    assert [(r.levelno, r.name, r.getMessage()) for r in recs] == [
        (logging.WARNING, "workbench.model.fingerprint", expected)]
    assert expected.startswith("design gains.json was made for plant 00000000 (another plant), this run's plant is")
    assert CommandFormatter().format(recs[0]) == "workbench: warning: " + expected
    assert capsys.readouterr().err == ""


def test_training_progress_is_whole_lines_without_a_terminal(capsys):
    """The epochs' bar of ``train`` on a captured stderr (not a terminal): lines ending with the last
    epoch's count and MSE, no carriage return; nothing with progress=False or when quiet."""
    from workbench.ann.train import TrainConfig, TrainingData, train

    rng = np.random.default_rng(0)

    def part(n):
        x = rng.uniform(-1.0, 1.0, (n, 4))
        return x, 0.4 + 0.1 * np.tanh(x[:, 0] - x[:, 1])

    data = TrainingData(*part(256), *part(64), *part(64))
    cfg = TrainConfig(hidden=(3, 3), epochs=3, batch_size=64, seed=1)
    with logging_configured(logging.INFO):
        r = train(data, cfg, label="[1/1 3x3] ")
    err = capsys.readouterr().err
    assert "\r" not in err
    last = err.splitlines()[-1]
    assert last.startswith("[1/1 3x3] training: 3/3 (100 %)"), err
    assert f"val MSE {r.val_mse[-1]:.3e}" in last
    with logging_configured(logging.INFO):
        train(data, cfg, progress=False)
    with logging_configured(logging.WARNING):
        train(data, cfg)
    assert capsys.readouterr().err == ""


# ------------------------------------------------------------------ the progress bar itself
def test_progress_bar_lines_on_a_pipe_redraws_on_a_terminal_nothing_when_quiet(capsys, monkeypatch):
    def run(every_s=0.0):
        with progress_bar(3, "demo", unit="case", every_s=every_s) as bar:
            for k in range(3):
                bar.set_postfix_str(f"worst {k}", refresh=False)
                bar.update(1)
        return bar

    with logging_configured(logging.INFO):
        run()
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert lines[-1].startswith("demo: 3/3 (100 %)") and lines[-1].endswith(", worst 2")
    assert any(ln.startswith("demo: 1/3 (33 %)") for ln in lines)
    with logging_configured(logging.INFO):
        run(every_s=3600.0)  # no line before the end
    assert [ln.split(",")[0] for ln in capsys.readouterr().err.splitlines()] == ["demo: 3/3 (100 %)"]

    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    with logging_configured(logging.INFO):
        run()
    monkeypatch.undo()
    assert "\r" in tty.getvalue() and "3/3" in tty.getvalue()

    for level in (logging.WARNING, None):  # --quiet; logging never configured (the root's WARNING)
        with logging_configured(logging.INFO):
            if level is None:
                logging.getLogger("workbench").handlers.clear()
                logging.getLogger("workbench").setLevel(logging.NOTSET)
            else:
                logging.getLogger("workbench").setLevel(level)
            assert run().disable
    assert capsys.readouterr().err == ""


def test_the_command_restores_the_logging_it_found():
    logger = logging.getLogger("workbench")
    before = (logger.level, list(logger.handlers))
    assert main(["pv", "--irradiance", "800", "--json"]) == 0
    assert (logger.level, list(logger.handlers)) == before


def test_importing_the_command_does_not_load_tqdm():
    code = "import sys, workbench.cli.main, workbench.core.progress; print('tqdm' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr


# ------------------------------------------------------------------ the command's options
def test_every_sub_command_takes_quiet_and_verbose():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, sp in sub.choices.items():
        text = sp.format_help()
        assert "--quiet" in text and "--verbose" in text, name


def test_quiet_drops_progress_and_info_keeps_warnings_and_errors(tmp_path, capsys):
    from workbench.model.files import find_model_file

    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    assert main(["tune-pid", "--spec", str(spec)]) == 0
    loud = capsys.readouterr()
    assert re.search(r"^Tf = 1 samples: kp = \S+, ki = \S+", loud.err, flags=re.M), loud.err
    for argv in (["--quiet", "tune-pid", "--spec", str(spec)], ["tune-pid", "--spec", str(spec), "--quiet"]):
        assert main(argv) == 0
        quiet = capsys.readouterr()
        assert quiet.err == "" and quiet.out.splitlines()[1:] == loud.out.splitlines()[1:]  # the first: its time

    # a design made for another plant, chosen with --design: still warned under --quiet
    text = find_model_file("converters", "hgbc_paper").read_text()
    conv = tmp_path / "conv.toml"
    conv.write_text(re.sub(r"^(Co\s*=\s*\{ value = )260\.0", r"\g<1>280.0", text, flags=re.M))
    scn = tmp_path / "short.toml"
    scn.write_text('[meta]\nname = "short"\ndescription = "20 ms start-up"\n\n'
                   '[scenario]\nt_end_s = 0.02\nstart = "discharged"\ntemperature_C = 25.0\n\n'
                   '[[segments]]\nt_start_s = 0.0\nv_ref_V = 250.0\nirradiance_W_m2 = 1000.0\n')
    design = tmp_path / "design"
    design.mkdir()
    shutil.copy(data_path("designs", "pid_gains.json"), design)
    assert main(["--quiet", "verify", "--converter", str(conv), "--controller", "pid", "--scenario", str(scn),
                 "--out", str(tmp_path / "out"), "--design", str(design)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("workbench: warning: design ") and err[0].endswith("used anyway (--design)")

    assert main(["--quiet", "pv", "--irradiance", "5000"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("workbench: error: irradiance = 5000")


def test_verbose_shows_the_debug_records(tmp_path, capsys):
    plant = data_path("models", "plants", "default.toml")
    assert main(["pv", "--irradiance", "800", "--plant", str(plant)]) == 0
    assert "debug" not in capsys.readouterr().err
    for argv in (["--verbose", "pv", "--irradiance", "800", "--plant", str(plant)],
                 ["pv", "--irradiance", "800", "--plant", str(plant), "--verbose"]):
        assert main(argv) == 0
        err = capsys.readouterr().err.splitlines()
        assert f"workbench: debug: --plant {plant}: an input, no output may replace it" in err
        assert any(re.fullmatch(r"workbench: debug: workbench \S+: pv", ln) for ln in err), err


@pytest.mark.parametrize("argv", [["--quiet", "--verbose", "pv"], ["pv", "--verbose", "--quiet"],
                                  ["--quiet", "pv", "--verbose"], ["--verbose", "pv", "--quiet"]])
def test_quiet_and_verbose_together_are_refused(argv, capsys):
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--irradiance", "800"])
    assert stop.value.code == 2
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert cap.out == "" and len(lines) == 1 and re.fullmatch(r"workbench( pv)?: error: argument --(verbose|quiet): "
                                                              r"not allowed with argument --(quiet|verbose)", lines[0])


def test_quiet_and_verbose_together_exit_2_from_the_shell():
    p = subprocess.run([sys.executable, "-m", "workbench.cli.main", "--quiet", "pv", "--verbose", "--irradiance", "800"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == "" and len(p.stderr.splitlines()) == 1 and "not allowed" in p.stderr
