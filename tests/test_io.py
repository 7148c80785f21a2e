"""Atomic output: a file appears whole or not at all, with the ordinary permissions."""

import os
import stat

import pytest

from workbench.core.io import atomic_path, atomic_write_json, atomic_write_text


def test_interrupted_write_leaves_nothing(tmp_path):
    target = tmp_path / "out.csv"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text("half a fi")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_interrupted_write_keeps_the_old_file(tmp_path):
    target = atomic_write_text(tmp_path / "a.txt", "old\n")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("new")
            raise RuntimeError("killed")
    assert target.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_mode_follows_umask(tmp_path):
    old = os.umask(0o022)
    os.umask(old)
    p = atomic_write_json(tmp_path / "x.json", {"a": 1})
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~old


def test_unwritable_target_is_an_output_error(tmp_path):
    from workbench.core.errors import OutputError

    blocker = atomic_write_text(tmp_path / "file", "x")
    with pytest.raises(OutputError, match=r"cannot write .*file/a\.txt: .*file is a file, not a folder"):
        atomic_write_text(blocker / "a.txt", "y")
    (tmp_path / "folder").mkdir()
    with pytest.raises(OutputError, match=r"cannot write .*folder"):
        atomic_write_text(tmp_path / "folder", "y")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "folder"]


def test_unknown_figure_format_named(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.core.errors import ParameterError
    from workbench.core.io import atomic_savefig

    fig = plt.figure()
    with pytest.raises(ParameterError, match=r"b\.xyz: format 'xyz' is not supported; allowed: .*png"):
        atomic_savefig(fig, tmp_path / "b.xyz")
    assert atomic_savefig(fig, tmp_path / "b.PNG").exists()
    plt.close(fig)
    assert [p.name for p in tmp_path.iterdir()] == ["b.PNG"]
