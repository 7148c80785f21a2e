"""A normal (non-editable) install finds its own data and runs from outside the checkout.

The package is built into a wheel, installed into a fresh folder, and run from a working directory
outside the repository, with that folder first on the path (the editable install of the
development environment is shadowed; the test checks that the installed copy is the one used).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(wheels), str(ROOT)], check=True, cwd=tmp)
    (wheel,) = wheels.glob("*.whl")
    site = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, cwd=tmp)
    work = tmp / "work"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site), MPLBACKEND="Agg")
    env.pop("WORKBENCH_MODELS", None)
    return {"wheel": wheel, "site": site, "work": work, "env": env}


def _run(inst, *args, check=True):
    return subprocess.run([sys.executable, *args], cwd=inst["work"], env=inst["env"], capture_output=True,
                          text=True, check=check, timeout=600)


def test_wheel_ships_the_data(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for need in ("workbench/data/models/plants/default.toml", "workbench/data/models/scenarios/paper-b.toml",
                 "workbench/data/paper/tables.json", "workbench/data/designs/pid_gains.json",
                 "workbench/data/designs/ann_weights.json", "workbench/data/designs/ann_improved.json",
                 "workbench/data/designs/dataset/dataset.npz", "workbench/data/designs/dataset_plan_default.toml",
                 "workbench/model/plant.py", "workbench/cli/main.py"):
        assert need in names, need


def test_installed_copy_is_used_and_loads_the_default_plant(installed):
    out = _run(installed, "-c", "import workbench; print(workbench.__file__); print(workbench.__version__)").stdout
    path, version = out.split()
    assert Path(path).resolve().is_relative_to(installed["site"].resolve())
    assert version != "0+unknown"
    model = json.loads(_run(installed, "-m", "workbench", "model", "--json").stdout)
    assert model["f_sw"] == pytest.approx(30e3) and model["R_load"] == pytest.approx(445.0)


def test_installed_verify_runs_the_pid_on_paper_b(installed):
    out = installed["work"] / "verify-b"
    _run(installed, "-m", "workbench", "verify", "--scenario", "paper-b", "--controller", "pid", "--out", str(out))
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics) == 3, metrics  # paper-b: 250 -> 200 -> 220 V
    assert all(s["settled"] for s in metrics)
    assert metrics[0]["v_target_V"] == pytest.approx(250.0)


def test_installed_example_runs(installed):
    script = ROOT / "examples" / "operating_point_and_bode.py"
    r = _run(installed, str(script), "--out", str(installed["work"] / "example"))
    assert "duty" in r.stdout.lower()
