"""Fuzzing the file loaders: truncated or randomly damaged files raise WorkbenchError, nothing else."""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench.core.errors import WorkbenchError
from workbench.core.paths import models_dir
from workbench.model.plant import load_converter, load_load, load_plant
from workbench.model.pv import load_pv_module
from workbench.study.scenarios import load_scenario
from workbench.tuning.pid_design import load_spec

LOADERS = {
    "converters/hgbc_paper.toml": load_converter,
    "loads/paper_default.toml": load_load,
    "plants/default.toml": load_plant,
    "pv_modules/jkm275pp60_cec.toml": load_pv_module,
    "pv_modules/jkm275pp60_paper.toml": load_pv_module,
    "scenarios/paper-a.toml": load_scenario,
    "scenarios/paper-c.toml": load_scenario,
}


def _load(loader, path):
    try:
        loader(str(path))
    except WorkbenchError as err:
        assert str(err) and "\n" not in str(err).strip()


@pytest.mark.parametrize("rel", sorted(LOADERS))
def test_every_truncation(rel, tmp_path):
    text = (models_dir() / rel).read_text()
    path = tmp_path / "cut.toml"
    for n in range(0, len(text), max(1, len(text) // 60)):
        path.write_text(text[:n])
        _load(LOADERS[rel], path)


_FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("rel", sorted(LOADERS))
@_FUZZ
@given(data=st.data())
def test_random_damage(rel, tmp_path, data):
    text = (models_dir() / rel).read_text()
    k = data.draw(st.integers(0, len(text) - 1))
    junk = data.draw(st.text(alphabet='=[]{}"#.,-+e0123456789 \nxyz_', max_size=8))
    path = tmp_path / "damaged.toml"
    path.write_text(text[:k] + junk + text[k + 1:])
    _load(LOADERS[rel], path)


@_FUZZ
@given(text=st.text(alphabet='[]{}="#.,-+e0123456789 \nabcdefgmnprstv_', max_size=200))
def test_random_pid_spec(tmp_path, text):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    _load(load_spec, path)
