"""outputs never replace devices, sockets, pipes, symlinks or inputs; folder
outputs are checked before the work and written as a set; small output cases.

Every path is in ``tmp_path``; the device file is a character device made there (as root only),
never a system path.
"""

import json
import os
import shutil
import socket
import stat

import pytest

from workbench.cli.main import main
from workbench.core.errors import OutputError
from workbench.core.io import atomic_dir, atomic_path, atomic_write_text
from workbench.core.paths import data_path, models_dir

SIM = ["simulate", "--irradiance", "1000", "--duty", "0.5", "--t-end", "0.0005"]


def _run(argv, capsys):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _one_line_error(code, err, match):
    import re

    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert re.search(match, lines[0]), lines[0]


# ------------------------------------------------------------------ 1. non-regular targets
def test_fifo_socket_folder_refused(tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    sock = tmp_path / "s.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(sock))
    try:
        for target, kind in ((fifo, "a named pipe"), (sock, "a socket"), (tmp_path, "a folder")):
            code, out, err = _run([*SIM, "--out", target], capsys)
            _one_line_error(code, err, rf"cannot write .*: it is {kind}, not a regular file")
        assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and stat.S_ISSOCK(os.lstat(sock).st_mode)
    finally:
        s.close()


@pytest.mark.skipif(os.geteuid() != 0, reason="making a device file (os.mknod) needs root; CI runs as root")
def test_fake_device_file_stays_a_device(tmp_path, capsys):
    dev = tmp_path / "fake-null"
    os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a character device in tmp_path
    for argv in ([*SIM, "--out", dev], ["netlist", *SIM[1:], "--out", dev]):
        code, out, err = _run(argv, capsys)
        _one_line_error(code, err, r"it is a character device, not a regular file")
    with pytest.raises(OutputError, match="character device"):
        atomic_write_text(dev, "x")
    assert stat.S_ISCHR(os.lstat(dev).st_mode)


def test_symlink_refused_unless_asked(tmp_path, capsys):
    target = tmp_path / "real.csv"
    target.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    code, out, err = _run([*SIM, "--out", link], capsys)
    _one_line_error(code, err, r"link\.csv: it is a symbolic link .*--follow-symlinks")
    assert target.read_text() == "old\n"
    code, out, err = _run(["--follow-symlinks", *SIM, "--out", link], capsys)
    assert code == 0, err
    assert link.is_symlink() and target.read_text().startswith("t_s,v_out_V")


# ------------------------------------------------------------------ 2. an output never replaces an input
def test_output_cannot_replace_its_model_file(tmp_path, capsys):
    conv = tmp_path / "my.toml"
    shutil.copy(models_dir() / "converters" / "hgbc_paper.toml", conv)
    before = conv.read_bytes()
    code, out, err = _run([*SIM, "--converter", conv, "--out", conv], capsys)
    _one_line_error(code, err, r"cannot write .*my\.toml: it is an input of this command")
    assert conv.read_bytes() == before


def test_output_cannot_go_into_the_dataset_or_package_data(tmp_path, capsys):
    ds = tmp_path / "D"
    shutil.copytree(data_path("designs", "dataset"), ds)
    before = (ds / "manifest.json").read_bytes()
    code, out, err = _run(["train-ann", "--dataset", ds, "--out", ds / "manifest.json", "--epochs", "1"], capsys)
    _one_line_error(code, err, r"manifest\.json: it is inside the input folder .*D")
    assert (ds / "manifest.json").read_bytes() == before
    shipped = data_path("designs", "dataset")
    stamp = {p.name: p.stat().st_mtime_ns for p in shipped.iterdir()}
    code, out, err = _run(["dataset", "--plan", "smoke", "--out", shipped], capsys)
    _one_line_error(code, err, r"inside the input folder .*workbench/data")
    assert {p.name: p.stat().st_mtime_ns for p in shipped.iterdir()} == stamp


def test_npz_without_manifest_is_not_regenerated_over(tmp_path, capsys):
    ds = tmp_path / "D"
    ds.mkdir()
    shutil.copy(data_path("designs", "dataset", "dataset.npz"), ds / "dataset.npz")
    before = (ds / "dataset.npz").read_bytes()
    code, out, err = _run(["train-ann", "--dataset", ds, "--out", tmp_path / "w.json"], capsys)
    _one_line_error(code, err, r"holds dataset\.npz but no manifest\.json: not regenerating over it")
    assert (ds / "dataset.npz").read_bytes() == before and sorted(os.listdir(ds)) == ["dataset.npz"]


# ------------------------------------------------------------------ 3. folder outputs
@pytest.mark.parametrize("cmd", [["verify", "--scenario", "paper-a", "--controller", "pi"],
                                 ["cosim", "--scenario", "paper-a", "--controller", "pi"],
                                 ["dataset", "--plan", "smoke"]])
def test_folder_output_that_is_a_file_fails_before_the_work(cmd, tmp_path, capsys):
    f = tmp_path / "o"
    f.write_text("mine\n")
    code, out, err = _run([*cmd, "--out", f], capsys)
    _one_line_error(code, err, r"cannot write the folder .*o: it is a file")
    assert f.read_text() == "mine\n" and sorted(os.listdir(tmp_path)) == ["o"]


def test_folder_with_a_folder_where_a_file_goes_is_refused_and_untouched(tmp_path, capsys):
    o = tmp_path / "o"
    (o / "metrics.json").mkdir(parents=True)
    code, out, err = _run(["verify", "--scenario", "paper-a", "--controller", "pi", "--out", o], capsys)
    _one_line_error(code, err, r"o/metrics\.json is not a regular file")
    assert sorted(os.listdir(o)) == ["metrics.json"]


def test_folder_with_other_files_is_refused(tmp_path, capsys):
    o = tmp_path / "o"
    o.mkdir()
    (o / "notes.txt").write_text("keep\n")
    code, out, err = _run(["verify", "--scenario", "paper-a", "--controller", "pi", "--out", o], capsys)
    _one_line_error(code, err, r"it holds notes\.txt, which this command does not write")
    assert (o / "notes.txt").read_text() == "keep\n"


def test_folder_is_replaced_as_a_set_and_kept_on_failure(tmp_path):
    out = tmp_path / "o"
    with atomic_dir(out, ("a.txt", "b.txt")) as tmp:
        (tmp / "a.txt").write_text("1")
        (tmp / "b.txt").write_text("1")
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out, ("a.txt", "b.txt")) as tmp:
            (tmp / "a.txt").write_text("2")
            raise KeyboardInterrupt
    assert (out / "a.txt").read_text() == "1" and (out / "b.txt").read_text() == "1"
    with atomic_dir(out, ("a.txt", "b.txt")) as tmp:
        (tmp / "a.txt").write_text("3")
    assert sorted(os.listdir(out)) == ["a.txt"] and (out / "a.txt").read_text() == "3"
    assert sorted(os.listdir(tmp_path)) == ["o"]  # no temporary folder left


def test_verify_writes_its_set(tmp_path, capsys):
    scn = tmp_path / "short.toml"
    scn.write_text('[scenario]\nt_end_s = 0.004\n\n[[segments]]\nt_start_s = 0.0\nv_ref_V = 250.0\n'
                   'irradiance_W_m2 = 1000.0\n')
    o = tmp_path / "o"
    code, out, err = _run(["verify", "--scenario", scn, "--controller", "pi", "--out", o], capsys)
    assert code == 0, err
    assert sorted(os.listdir(o)) == ["metrics.json", "run.json", "waveform.csv"]
    assert sorted(os.listdir(tmp_path)) == ["o", "short.toml"]


# ------------------------------------------------------------------ 9. small output cases
def test_long_legal_file_name(tmp_path, capsys):
    name = "w" * 246 + ".csv"  # 250 bytes: legal, the temporary name must not be longer than 255
    code, out, err = _run([*SIM, "--out", tmp_path / name], capsys)
    assert code == 0, err
    assert sorted(os.listdir(tmp_path)) == [name]
    code, out, err = _run([*SIM, "--out", tmp_path / ("w" * 256)], capsys)
    _one_line_error(code, err, r"file name is 256 bytes long \(at most 255\)")


def test_empty_out_is_named(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for argv in ([*SIM, "--out", ""], ["verify", "--scenario", "paper-a", "--controller", "pi", "--out", ""]):
        code, out, err = _run(argv, capsys)
        _one_line_error(code, err, r"--out '' is empty: give a (file|folder)")
    assert os.listdir(tmp_path) == []


def test_failed_write_leaves_no_empty_folders(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "a" / "b" / "c.csv") as tmp:
            tmp.write_text("x")
            raise RuntimeError("the run failed")
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "d" / "e") as tmp:
            raise RuntimeError("the run failed")
    assert os.listdir(tmp_path) == []


def test_rename_follows_fsync(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append(("replace", str(a))), real_replace(a, b))[1])
    atomic_write_text(tmp_path / "f.txt", "data")
    kinds = [c[0] for c in calls]
    assert kinds == ["fsync", "replace", "fsync"], calls
    assert calls[0][1] == calls[1][1]  # the temporary file is flushed before it is renamed
    assert calls[2][1] == str(tmp_path)  # then the folder holding the new name


def test_dataset_folder_lock(tmp_path, capsys):
    from workbench.core.lock import folder_lock

    out = tmp_path / "D"
    out.mkdir()
    with folder_lock(out):
        code, o, err = _run(["dataset", "--plan", "smoke", "--out", out, "--quiet"], capsys)
    _one_line_error(code, err, rf"another run \(process {os.getpid()}\) is writing it")
    assert not (out / "dataset.npz").exists()


def test_model_json_to_a_closed_pipe_is_one_line(tmp_path):
    import subprocess
    import sys

    r = subprocess.run(f"{sys.executable} -m workbench.cli.main model --json | head -c 1 >/dev/null",
                       shell=True, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    # head exits after one byte; a small output may still fit in the pipe before it closes
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr
    assert r.stderr == "" or r.stderr.strip().splitlines() == [
        "workbench: error: the output pipe was closed before everything was written (broken pipe)"]


def test_broken_pipe_in_process(monkeypatch, capsys):
    import workbench.cli.main as cli

    def closed(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli, "cmd_model", closed)
    monkeypatch.setattr(os, "dup2", lambda a, b: None)  # leave pytest's stdout alone
    assert cli.main(["model"]) == 2
    assert capsys.readouterr().err == ("workbench: error: the output pipe was closed before everything was "
                                       "written (broken pipe)\n")


def test_waveform_formats_share_columns_and_values(tmp_path, capsys):
    import numpy as np

    from workbench.core.tables import read_table, unit_of

    tables = {}
    for fmt in ("csv", "parquet", "npz"):
        p = tmp_path / f"w.{fmt}"
        code, out, err = _run([*SIM, "--out", p, "--format", fmt], capsys)
        assert code == 0, err
        tables[fmt] = read_table(p, fmt)
    names = list(tables["csv"])
    assert names[:3] == ["t_s", "v_out_V", "v_pv_V"] and names[-1] == "mode"
    assert [unit_of(n) for n in names[:3]] == ["s", "V", "V"] and unit_of("irradiance_W_m2") == "W/m2"
    for fmt in ("parquet", "npz"):
        assert list(tables[fmt]) == names
        for n in names:  # the CSV writes each double in its shortest round-trip form
            np.testing.assert_allclose(tables[fmt][n], tables["csv"][n], rtol=1e-15, atol=0)
    with np.load(tmp_path / "w.npz", allow_pickle=False) as z:
        assert list(z["_columns"]) == names and list(z["_units"]) == [unit_of(n) for n in names]
    import pyarrow.parquet as pq

    schema = pq.read_schema(tmp_path / "w.parquet")
    assert [schema.field(n).metadata[b"unit"].decode() for n in names] == [unit_of(n) for n in names]
    assert json.loads(json.dumps(names))  # plain names, no index column
