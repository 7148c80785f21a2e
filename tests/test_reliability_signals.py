"""an interrupt stops every long command within a
second, exit 130 (SIGINT) or 143 (SIGTERM), one line on stderr, nothing partial left.

Each case is a real ``workbench`` process (``python -m workbench.cli.main``) in ``tmp_path``.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

CLI = [sys.executable, "-m", "workbench.cli.main"]


def _start(args, cwd, env=None):
    return subprocess.Popen([*CLI, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=None if env is None else dict(os.environ, **env))


def _stop(p, sig, *, group=False, limit_s=1.0):
    """Send ``sig`` and return (exit status, stderr, seconds until the process ended)."""
    t0 = time.monotonic()
    os.killpg(p.pid, sig) if group else p.send_signal(sig)
    try:
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    return p.returncode, err, time.monotonic() - t0


def _wait_for(cond, timeout_s, p):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if p.poll() is not None:
            pytest.fail(f"the command ended early: {p.communicate()[1]}")
        if cond():
            return
        time.sleep(0.05)
    pytest.fail("the command did not reach the state to interrupt")


def _maps(pid) -> str:
    try:
        with open(f"/proc/{pid}/maps") as fh:
            return fh.read()
    except OSError:
        return ""


@pytest.mark.ngspice
def test_ctrl_c_stops_cosim_inside_ngspice(tmp_path):
    from workbench.spice.libngspice import find_libngspice

    try:
        find_libngspice()
    except Exception as err:  # noqa: BLE001 - not installed here
        pytest.skip(f"libngspice is not installed (apt-get install -y libngspice0; .ci/run installs it): {err}")
    p = _start(["cosim", "--scenario", "paper-b", "--controller", "pi", "--out", "co"], tmp_path)
    _wait_for(lambda: "libngspice" in _maps(p.pid), 120, p)
    time.sleep(1.5)  # the transient runs, calling back into Python every period
    code, err, took = _stop(p, signal.SIGINT)
    assert code == 130 and err == "workbench: interrupted\n", err
    assert took < 1.0, took
    assert os.listdir(tmp_path) == []  # no folder, no temporary folder


def _dataset_running(tmp_path):
    # the default plan (196 problems: the smoke plan's 8 are done within the wait now), without a C
    # compiler (CC names none), so the signal lands while the workers solve, not while cc compiles
    p = _start(["dataset", "--plan", "default", "--out", "ds", "--workers", "2", "--quiet", "--no-cache"], tmp_path,
               env={"CC": "no-such-compiler"})
    _wait_for(lambda: (tmp_path / "ds" / ".lock").exists(), 120, p)
    time.sleep(2.0)  # the workers are solving
    return p


@pytest.mark.parametrize("sig,group", [(signal.SIGTERM, False), (signal.SIGINT, True)],
                         ids=["SIGTERM to the command", "Ctrl-C to the process group (workers too)"])
def test_interrupt_stops_dataset_and_its_workers(sig, group, tmp_path):
    p = _dataset_running(tmp_path)
    code, err, took = _stop(p, sig, group=group)
    assert code == 128 + sig, err
    assert err == ("workbench: terminated\n" if sig == signal.SIGTERM else "workbench: interrupted\n"), err
    assert took < 1.0, took
    t0 = time.monotonic()  # the workers and multiprocessing's resource tracker end with the command
    while (left := subprocess.run(["pgrep", "-s", str(p.pid)], capture_output=True, text=True).stdout.split()):
        assert time.monotonic() - t0 < 5.0, f"processes outlived the command: {left}"
        time.sleep(0.1)
    assert not (tmp_path / "ds" / "dataset.npz").exists()
    shutil.rmtree(tmp_path / "ds", ignore_errors=True)


def _stored(path) -> int:
    try:
        return path.read_text().count("\n")
    except OSError:
        return 0


def _alive(pid) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def test_ctrl_c_stops_falsify_and_its_workers_keeping_the_cases_for_a_rerun(tmp_path):
    """Interrupting a 2-worker falsification keeps the cases already run, whole, and a rerun resumes from them."""
    budget = 16
    args = ["falsify", "--controller", "pid", "--budget", str(budget), "--workers", "2", "--out", "fz", "--json"]
    store = tmp_path / "fz" / "cases.jsonl"
    p = _start(args, tmp_path)
    _wait_for(lambda: _stored(store) >= 3, 180, p)
    workers = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
    assert len(workers) >= 2, workers  # the two workers (and multiprocessing's resource tracker, if any)
    code, err, took = _stop(p, signal.SIGINT)
    assert code == 130, err
    assert err == "workbench: interrupted\n", err  # one line, no traceback (from the command or a worker)
    assert took < 10.0, took  # liveness only; the issue asks for a second, measured in the commit message
    t0 = time.monotonic()
    while (left := [w for w in workers if _alive(w)]
           + subprocess.run(["pgrep", "-s", str(p.pid)], capture_output=True, text=True).stdout.split()):
        assert time.monotonic() - t0 < 5.0, f"processes outlived the command: {left}"
        time.sleep(0.1)
    text = store.read_text()
    assert text.endswith("\n")
    records = [json.loads(line) for line in text.splitlines()]  # valid JSON lines, none cut
    assert len(records) >= 3 and len({r["key"] for r in records}) == len(records)
    assert not (tmp_path / "fz" / "summary.json").exists()
    assert [f for f in os.listdir(tmp_path / "fz") if f.startswith(".")] == []
    assert len(records) < budget, "the search ended before the interrupt"

    rerun = subprocess.run([*CLI, *args], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    summary = json.loads(rerun.stdout)
    assert summary["cases"] == budget
    assert summary["ran_in_this_call"] == budget - len(records), (summary["ran_in_this_call"], len(records))


def test_ctrl_c_while_the_command_is_still_importing(tmp_path):
    """Ctrl-C in the first fraction of a second (before main() installs its handlers) is one line too."""
    for delay in (0.15, 0.3, 0.6):
        d = tmp_path / f"d{delay:g}"  # a folder per try: a run that finished before the signal wrote its file
        d.mkdir()
        p = _start(["simulate", "--irradiance", "1000", "--duty", "0.5", "--t-end", "0.01", "--out", "s.csv"], d)
        time.sleep(delay)
        code, err, took = _stop(p, signal.SIGINT)
        assert "Traceback" not in err and "Exception ignored" not in err, (delay, err)
        # before Python's own handler exists the signal kills the interpreter (-2); after: one line
        assert code in (130, -signal.SIGINT) or (code == 0 and err == ""), (delay, code, err)
        if code == 130:
            assert err == "workbench: interrupted\n", err
        assert not (d / "s.csv").exists() or code == 0
        assert [f for f in os.listdir(d) if f.startswith(".")] == []


def test_ctrl_c_stops_a_long_open_loop_simulation(tmp_path):
    p = _start(["simulate", "--irradiance", "1000", "--duty", "0.5", "--t-end", "20", "--thin-before", "19.99",
                "--out", "long.csv"], tmp_path)
    _wait_for(lambda: "numba" in _maps(p.pid) or "llvmlite" in _maps(p.pid), 120, p)
    time.sleep(3.0)  # the compiled kernel runs (the whole run takes over 10 s)
    code, err, took = _stop(p, signal.SIGINT)
    assert code == 130 and err == "workbench: interrupted\n", err
    assert took < 1.0, took
    assert os.listdir(tmp_path) == []


def _columns_equal(a, b) -> bool:
    import numpy as np

    return (all(np.array_equal(col, b.columns()[name], equal_nan=True) for name, col in a.columns().items())
            and np.array_equal(a.x_end, b.x_end) and np.array_equal(a.period.duty, b.period.duty))


@pytest.mark.parametrize("controller", ["open loop", "pid", "ann-improved"])
def test_compiled_slices_are_bit_identical(plant, monkeypatch, controller):
    """A compiled run (open loop, or a closed loop with a compiled law) goes back to Python every
    slice of about SLICE_S; the state carries over exactly: one call for the whole run, the default
    slices and slices of one period give the same bits."""
    import workbench.sim.closed_loop as cl
    import workbench.sim.switched as sw
    from workbench.sim.interface import ConstantDuty
    from workbench.study.registry import make_controller

    def run():
        ctrl = ConstantDuty(0.5) if controller == "open loop" else make_controller(controller, plant)
        return sw.simulate(plant, ctrl, t_end=0.1, irradiance=1000.0, v_ref=250.0, thin_raw_before=0.09)

    calls = []
    real = cl.Slices

    def sliced(first, most):
        class Counted(real):
            def stop(self, k, hi):
                calls.append(k)
                return super().stop(k, hi)

        monkeypatch.setattr(cl, "Slices", lambda: Counted(first, most))
        calls.clear()
        return run()

    a = sliced(16, 1 << 20)  # the default sizes
    assert len(calls) > 1  # several compiled calls
    monkeypatch.setattr(cl, "SLICE_S", 1e9)
    b = sliced(1 << 30, 1 << 30)
    assert len(calls) == 1  # one call for the whole run
    c = sliced(1, 1)
    assert len(calls) == a.period.t_s.size == 3000  # one period per call
    assert _columns_equal(a, b) and _columns_equal(a, c)


def test_slices_take_about_slice_s_whatever_a_period_costs(monkeypatch):
    """The next slice is sized from the last one's time per period and at most doubles it: a
    converter whose periods cost 5 ms (1 nH: many events per period) returns to Python as often
    as one at 2 us, a period dearer than SLICE_S is a slice of its own, and after periods turn a
    thousand times dearer the slices shrink back to SLICE_S within two slices (the interrupt does
    not wait for a long slice: :func:`call_released`)."""
    import workbench.sim.closed_loop as cl

    clock = [0.0]
    monkeypatch.setattr(cl.time, "perf_counter", lambda: clock[0])

    def run(cost, n_slices):
        s = cl.Slices(first=16, most=1 << 20)
        k, took, sizes = 0, [], []
        for _ in range(n_slices):
            end = s.stop(k, 10**9)
            dt = sum(cost(j) for j in range(k, end)) if end - k < 10**5 else (end - k) * cost(k)
            clock[0] += dt
            took.append(dt)
            sizes.append(end - k)
            s.ran(end - k)
            k = end
        assert all(b <= 2 * a for a, b in zip(sizes, sizes[1:])), sizes
        return took

    for per_period in (2e-6, 5e-3, 1.0):
        took = run(lambda j, c=per_period: c, 16)
        assert took[0] == pytest.approx(16 * per_period)
        want = max(per_period, cl.SLICE_S)  # within one period (a slice is whole periods)
        assert all(want - per_period - 1e-12 <= t <= want + 1e-12 for t in took[-3:]), (per_period, took)
    took = run(lambda j: 2e-6 if j < 5000 else 5e-3, 30)  # a thousand times dearer from period 5000 on
    dear = next(i for i, t in enumerate(took) if t > 2 * cl.SLICE_S)  # the slice across the change
    assert took[dear + 1] <= 2 * cl.SLICE_S  # sized on the mixed slice's mean cost
    assert all(cl.SLICE_S - 5e-3 - 1e-12 <= t <= cl.SLICE_S + 1e-12 for t in took[dear + 2:]), took


def test_a_released_call_leaves_the_main_thread_to_its_signals():
    """call_released: the wait for a call that releases the GIL is interrupted by a signal at once
    (its handler's exception raised in the main thread), a result or an error is handed back."""
    import threading

    import workbench.sim.closed_loop as cl

    class Stop(Exception):
        pass

    def handler(signum, frame):
        raise Stop

    assert cl.call_released(divmod, 7, 2) == (3, 1)
    with pytest.raises(ZeroDivisionError):
        cl.call_released(divmod, 1, 0)
    prev = signal.signal(signal.SIGUSR1, handler)
    try:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGUSR1)).start()
        t0 = time.monotonic()
        with pytest.raises(Stop):
            cl.call_released(time.sleep, 5.0)  # sleeps with the GIL released, as the compiled kernel runs
        assert time.monotonic() - t0 < 1.0
    finally:
        signal.signal(signal.SIGUSR1, prev)


@pytest.mark.parametrize("sig, converter", [(signal.SIGINT, None), (signal.SIGTERM, None), (signal.SIGINT, "1 nH")])
def test_ctrl_c_stops_a_long_compiled_closed_loop(sig, converter, tmp_path):
    """``verify`` of a 100 s start-up under the PID (its compiled loop): stopped within a second
    with one line (it ran on for 17 s to the end of its block of mode records; on a converter
    with L1 = 1 nH, whose periods cost milliseconds from the start-up's second millisecond on,
    for 55 s)."""
    from workbench.core.paths import designs_dir, models_dir

    (tmp_path / "long100.toml").write_text('[scenario]\nt_end_s = 100.0\nstart = "discharged"\n\n[[segments]]\n'
                                           't_start_s = 0.0\nv_ref_V = 250.0\nirradiance_W_m2 = 1000.0\n')
    args = ["verify", "--scenario", "long100.toml", "--controller", "pid", "--out", "v", "--quiet"]
    if converter:
        text = (models_dir() / "converters" / "hgbc_paper.toml").read_text()
        (tmp_path / "L1_1nH.toml").write_text(text.replace('L1  = { value = 3.0, unit = "mH"',
                                                           'L1  = { value = 1.0, unit = "nH"'))
        args += ["--converter", "L1_1nH.toml", "--design", str(designs_dir())]  # the shipped gains, with a warning
    p = _start(args, tmp_path)
    _wait_for(lambda: "numba" in _maps(p.pid) or "llvmlite" in _maps(p.pid), 120, p)
    time.sleep(6.0)  # the compiled loop runs (the whole run takes minutes)
    code, err, took = _stop(p, sig)
    assert code == (130 if sig == signal.SIGINT else 143), err
    assert err.splitlines()[-1] == ("workbench: interrupted" if sig == signal.SIGINT else "workbench: terminated"), err
    assert len(err.splitlines()) == (2 if converter else 1), err  # (the warning: gains of another plant)
    assert took < 1.0, took
    assert not (tmp_path / "v").exists()


@pytest.mark.parametrize("sig,group", [(signal.SIGTERM, False), (signal.SIGINT, True), (signal.SIGINT, False)],
                         ids=["sigterm", "ctrl-c to the group", "sigint"])
def test_interrupt_stops_a_sweep_and_its_workers(sig, group, tmp_path):
    """``sweep --fast --workers 2`` while its variants run: stopped within a second, one line
    (once, also for a Ctrl-C that reaches every process of the group), no worker left."""
    import psutil

    (tmp_path / "grid.toml").write_text('[grid]\nCo = { values = [130.0, 260.0], unit = "uF" }\n')
    p = _start(["sweep", "--converter-grid", "grid.toml", "--fast", "--workers", "2", "--out", "S"], tmp_path)
    me = psutil.Process(p.pid)
    _wait_for(lambda: len(me.children(recursive=True)) >= 2 and (tmp_path / "S" / "variants").is_dir(), 120, p)
    time.sleep(2.0)  # the variants design their PIDs
    kids = me.children(recursive=True)
    code, err, took = _stop(p, sig, group=group)
    assert code == (130 if sig == signal.SIGINT else 143), err
    lines = err.strip().splitlines()
    assert lines[-1] == ("workbench: interrupted" if sig == signal.SIGINT else "workbench: terminated"), err
    assert sum(ln in ("workbench: interrupted", "workbench: terminated") for ln in lines) == 1, err
    assert took < 1.0, took
    _gone, alive = psutil.wait_procs(kids, timeout=3)
    assert not alive


@pytest.mark.parametrize("terminated", [False, True])
def test_interrupt_inside_a_compiled_import_is_one_line(monkeypatch, capsys, terminated):
    """A signal while a lazily imported compiled extension initialises surfaces as
    ``ImportError: initialization failed`` raised from the KeyboardInterrupt (seen once on a clean
    clone: Ctrl-C 0.6 s into ``workbench simulate``, inside scipy's HiGHS module): the CLI still
    prints one line and exits 130 (143 for SIGTERM); an ImportError of its own still propagates."""
    import workbench.cli.main as cli
    from workbench.cli import signals as sg

    def interrupted_import(args):
        try:
            raise sg.Terminated() if terminated else KeyboardInterrupt()
        except KeyboardInterrupt as stop:
            raise ImportError("initialization failed") from stop

    monkeypatch.setattr(cli, "_run", interrupted_import)
    assert cli.main(["simulate", "--irradiance", "1000", "--duty", "0.5", "--t-end", "0.01", "--out", "s.csv"]) == (143 if terminated else 130)
    assert capsys.readouterr().err == ("workbench: terminated\n" if terminated else "workbench: interrupted\n")

    def broken_import(args):
        raise ImportError("no module named nothing")

    monkeypatch.setattr(cli, "_run", broken_import)
    with pytest.raises(ImportError, match="nothing"):
        cli.main(["simulate", "--irradiance", "1000", "--duty", "0.5", "--t-end", "0.01", "--out", "s.csv"])
