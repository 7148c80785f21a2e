"""The scripts in examples/ run as a user runs them and print physically sensible numbers.

Each script runs in a subprocess with ``cwd = tmp_path`` and ``--out`` below it, so nothing is written
into the checkout.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _number(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    assert m, f"pattern {pattern!r} not in the output:\n{text}"
    return float(m.group(1))


def check_operating_point(out: Path, stdout: str) -> None:
    # 1000 W/m2, 250 V: ideal duty 0.526 for the gain 250/36.9, a little more for the losses
    duty = _number(r"duty\s*=\s*([0-9.]+)", stdout)
    assert abs(duty - 0.53) < 0.01
    eff = _number(r"efficiency\s*=\s*([0-9.]+) %", stdout)
    assert 90.0 < eff < 100.0
    f_res = _number(r"resonance\s*=\s*([0-9.]+) Hz", stdout)
    assert 150.0 < f_res < 300.0  # the ~220 Hz input resonance
    assert _number(r"RHP zero\s*=\s*([0-9.]+) Hz", stdout) > f_res
    png = out / "bode_duty_to_vout.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    lin = json.loads((out / "linearisation.json").read_text())
    assert lin["operating_point"]["feasible"] is True
    assert all(re_ < 0 for re_, _ in lin["poles"])


def check_own_controller(out: Path, stdout: str) -> None:
    assert "settled segments: 3/3" in stdout
    settling = [float(x) for x in re.findall(r"settling ([0-9.]+) s", stdout)]
    assert len(settling) == 3 and all(0.0 <= s < 0.3 for s in settling)
    metrics = json.loads((out / "metrics.json").read_text())
    assert [m["settled"] for m in metrics] == [True, True, True]
    assert all(m["steady_state_error_V"] < 1.0 for m in metrics)
    assert json.loads((out / "run.json").read_text())["controller"] == "my-pi"
    assert (out / "waveform.csv").read_text().startswith("t_s,v_ref_V,v_out_V")


def check_tune_pid(out: Path, stdout: str) -> None:
    gains = {}
    for which in ("default", "modified"):
        line = next(ln for ln in stdout.splitlines() if ln.startswith(f"{which} plant, coarse grid"))
        gains[which] = (_number(r"kp = ([0-9.eE+-]+)", line), _number(r"ki = ([0-9.eE+-]+)", line))
    (kp0, ki0), (kp1, ki1) = gains["default"], gains["modified"]
    assert kp0 > 0 and ki0 > 0 and kp1 > 0 and ki1 > 0
    # another converter, another design: the gains move by much more than the solver tolerance
    assert abs(kp1 / kp0 - 1.0) > 0.05 or abs(ki1 / ki0 - 1.0) > 0.05
    res = json.loads((out / "pid_designs.json").read_text())
    for which in ("default", "modified"):
        d = res[which]
        assert d["all_stable"] is True
        assert d["worst_phase_margin_deg"] >= 45.0 - 0.1 and abs(d["worst_gain_margin_db"]) >= 6.0 - 0.1
    assert res["modified"]["converter"]["L1"] == pytest.approx(1.5e-3)
    assert (out / "margins_modified.md").read_text().startswith("| G [W/m2]")


def check_custom_scenario(out: Path, stdout: str) -> None:
    assert "settled segments: 4/4" in stdout
    assert _number(r"largest steady-state error: ([0-9.]+) V", stdout) < 0.5
    assert "[[segments]]" in (out / "my_scenario.toml").read_text()
    metrics = json.loads((out / "verification" / "metrics.json").read_text())
    assert [m["v_ref_V"] for m in metrics] == [230.0, 230.0, 200.0, 240.0]
    assert all(m["settled"] for m in metrics)


CASES = [
    pytest.param("operating_point_and_bode", check_operating_point, id="operating_point_and_bode"),
    pytest.param("own_controller", check_own_controller, id="own_controller", marks=pytest.mark.slow),
    pytest.param("tune_pid_modified_converter", check_tune_pid, id="tune_pid_modified_converter",
                 marks=pytest.mark.slow),
    pytest.param("custom_scenario", check_custom_scenario, id="custom_scenario", marks=pytest.mark.slow),
]


@pytest.mark.parametrize(("script", "check"), CASES)
def test_example(script, check, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(EXAMPLES / f"{script}.py"), "--out", str(out)], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{script} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    check(out, proc.stdout)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing written beside --out


@pytest.mark.parametrize("folder", ["benchmarks", "examples"])
def test_every_script_compiles(folder):
    """Scripts no test runs (the benchmarks) at least parse: a broken one is found here, not by its user."""
    scripts = sorted((Path(__file__).resolve().parent.parent / folder).glob("*.py"))
    assert scripts
    for s in scripts:
        compile(s.read_text(), str(s), "exec")  # raises SyntaxError naming the file and line
