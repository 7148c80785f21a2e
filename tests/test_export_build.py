"""The export's build: single-precision math only, the sanitizer build, the Cortex-M4F object, bad input."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from workbench.export.build import build_driver, compile_object, cross_compile, undefined_symbols
from workbench.export.emit import EXPORTABLE, export_c
from workbench.export.sil import CController
from workbench.model.plant import load_plant
from workbench.sim.interface import Measurement

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed (apt-get install -y gcc; .ci/run installs it)")
needs_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                               reason="arm-none-eabi-gcc is not installed (apt-get install -y gcc-arm-none-eabi; .ci/run installs it)")
MATH = {"double": {"tanh", "sqrt", "pow"}, "float": {"fmaf", "sqrtf", "powf"}}  # the float ANN's tanh is its own


@pytest.fixture(scope="module")
def plant():
    return load_plant()


@pytest.fixture(scope="module")
def exports(plant, tmp_path_factory):
    root = tmp_path_factory.mktemp("exports")
    return {(n, p): export_c(n, plant, root / f"{n}-{p}", precision=p) for n in EXPORTABLE for p in ("double", "float")}


@needs_gcc
def test_only_the_precisions_math_is_called(exports, tmp_path):
    """nm: a float export calls only fmaf/sqrtf/powf (its ANN's tanh is workbench.export.ann_c's
    wb_tanh), a double one only tanh/sqrt/pow; nothing else (no malloc, no stdio)."""
    seen = set()
    for (name, prec), d in exports.items():
        und = undefined_symbols(compile_object(d, tmp_path / f"{name}-{prec}.o"))
        assert und <= MATH[prec], (name, prec, und)
        seen |= und
        if name.startswith("ann"):
            assert ("fmaf" if prec == "float" else "tanh") in und
    assert {"tanh", "fmaf", "pow"} <= seen


def _record(plant, name):
    """Measurements of a short closed-loop run (the Python controller), as the driver reads them."""
    from workbench.export.emit import build_exportable
    from workbench.study.verify import verify

    class Rec:
        def __init__(self, c):
            self.c, self.rows = c, []
            self.initial_duty = c.initial_duty

        def reset(self, m, d0):
            self.rows.append((0, m, d0))
            self.c.reset(m, d0)

        def step(self, m):
            self.rows.append((1, m, 0.0))
            return self.c.step(m)

    rec = Rec(build_exportable(name, plant))
    verify(plant, "paper-a", rec)
    return rec.rows[:6000]


@needs_gcc
@pytest.mark.parametrize("name,prec", [("ann-improved", "double"), ("pid", "float")])
def test_sanitizer_build_is_clean_and_equal(plant, exports, tmp_path, name, prec):
    rows = _record(plant, name)
    lines = [str(len(rows))]
    for kind, m, d0 in rows:
        vals = (m.t_s, m.v_ref_V, m.v_out_V, m.v_pv_V, m.irradiance_W_m2, m.temperature_C, d0)
        lines.append(f"{kind} " + " ".join(float(v).hex() for v in vals))
    exe = build_driver(exports[name, prec], tmp_path / "drv", sanitize=True)
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0", UBSAN_OPTIONS="halt_on_error=1")
    r = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr
    got = np.array([float.fromhex(v) for v in r.stdout.split()])
    c = CController(exports[name, prec], plant)
    want = []
    for kind, m, d0 in rows:
        if kind == 0:
            c.reset(m, d0)
        else:
            want.append(c.step(m))
    assert got.size == len(want) > 5000
    assert np.array_equal(got, np.array(want))


@needs_arm
def test_cortex_m4f_cross_compile(exports, tmp_path):
    for name in ("pid", "ann-improved"):
        f = cross_compile(exports[name, "float"], tmp_path / f"{name}.o")
        assert 500 < f["text_bytes"] < 64_000 and f["data_bytes"] == 0
        assert not [s for s in f["undefined"] if s.startswith("__aeabi_d")], f["undefined"]  # no soft double
        assert set(f["undefined"]) <= MATH["float"]
    d = cross_compile(exports["ann-improved", "double"], tmp_path / "d.o")
    assert any(s.startswith("__aeabi_d") for s in d["undefined"])  # the M4F has no double FPU


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "workbench", *args], capture_output=True, text=True, env=env)


@needs_gcc
def test_cli_export_and_bad_input(tmp_path):
    out = tmp_path / "pid"
    r = _cli("export-c", "--controller", "pid", "--precision", "float", "--out", str(out))
    assert r.returncode == 0, r.stderr
    man = json.loads((out / "manifest.json").read_text())
    assert man["precision"] == "float" and len(man["design_files"]["pid_gains.json"]) == 64
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "pid.c", "pid.h"]
    src = (out / "pid.c").read_text() + (out / "pid.h").read_text()
    assert "malloc" not in src and "<stdio.h>" not in src and "printf" not in src

    r = _cli("export-c", "--controller", "pi", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "cannot be exported" in r.stderr and len(r.stderr.splitlines()) == 1
    assert not (tmp_path / "x").exists()

    from workbench.core.paths import designs_dir

    bad = tmp_path / "bad"  # --design DIR: the folder holding the edited design file
    bad.mkdir()
    doc = json.loads((designs_dir() / "ann_improved.json").read_text())
    doc["payload"]["layers"][0]["b"][0] += 1e-3
    (bad / "ann_improved.json").write_text(json.dumps(doc))
    r = _cli("export-c", "--controller", "ann-improved", "--design", str(bad), "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "SHA-256" in r.stderr and not (tmp_path / "y").exists()

    gains = json.loads((designs_dir() / "pid_gains.json").read_text())
    gains["pid"]["gains"]["kp"] *= 1.01
    (bad / "pid_gains.json").write_text(json.dumps(gains))
    r = _cli("export-c", "--controller", "pid", "--design", str(bad), "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "SHA-256" in r.stderr and not (tmp_path / "y").exists()

    r = _cli("export-c", "--controller", "pid", "--out", "/proc/nope/x")
    assert r.returncode == 2 and r.stderr.startswith("workbench: error:")

    env = dict(os.environ, PATH=str(tmp_path / "empty"))
    r = subprocess.run([sys.executable, "-m", "workbench", "export-c", "--controller", "pid", "--out",
                        str(tmp_path / "z")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "apt-get install -y gcc" in r.stderr and not (tmp_path / "z").exists()
    r = subprocess.run([sys.executable, "-m", "workbench", "export-c", "--controller", "pid", "--no-check", "--m4",
                        "--out", str(tmp_path / "z")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "gcc-arm-none-eabi" in r.stderr and not (tmp_path / "z").exists()


@needs_gcc
def test_verify_cli_runs_c_dir_with_quantisation(tmp_path, exports):
    out = tmp_path / "v"
    r = _cli("verify", "--scenario", "paper-a", "--controller", f"c:{exports['ann', 'float']}", "--out", str(out),
             "--adc", "v_out=12:400", "--adc", "v_pv=12:50", "--pwm-timer-hz", "100e6", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["controller"].startswith("c:")
    r = _cli("verify", "--scenario", "paper-a", "--controller", "pid", "--out", str(out), "--adc", "v_out=12")
    assert r.returncode == 2 and "SIGNAL=BITS:FULL_SCALE" in r.stderr


def test_measurement_fields_match_the_interface():
    from workbench.export.emit import MEASUREMENT

    assert set(MEASUREMENT) <= set(Measurement.__dataclass_fields__)


def test_an_unknown_parameter_field_is_refused():
    """A field the C mirror does not know (a new mode of the Python step) stops the export."""
    from workbench.core.errors import ParameterError
    from workbench.export.ctext import check_known

    check_known("PIDGains", {"kp": 1.0}, {"kp", "ki"})
    with pytest.raises(ParameterError, match="does not know the PIDGains field"):
        check_known("PIDGains", {"kp": 1.0, "new_mode_V": 3.0}, {"kp", "ki"})
