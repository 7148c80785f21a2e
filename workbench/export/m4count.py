"""Instructions per controller step on the Cortex-M4 build itself: the export in qemu-system-arm's ``mps2-an386``.

:func:`count_export` links an export folder's C (``arm-none-eabi-gcc`` with
:data:`~workbench.export.build.M4_FLAGS`, newlib's ``libm``) with a bare-metal harness (vector table,
reset handler that enables the FPU, semihosting for the results and the exit), runs it on QEMU's
Cortex-M4 board ``mps2-an386`` and returns the instructions each call of ``<prefix>_step`` executed,
for every step of a recorded sequence of measurements (:func:`workbench.study.recorded.recorded_rows`: the ``reset``/``step``
calls of a closed-loop run, as the C's SIL tests replay them).

How it counts.  QEMU's ``-icount shift=S`` advances the guest's virtual clock by exactly ``2**S`` ns
per executed instruction, and every peripheral reads that clock; the harness reads the Cortex-M4's
own SysTick counter (processor clock source, which QEMU's ``mps2-an386`` clocks at the board's
25 MHz) immediately before and after each call.  With ``S = 8`` one instruction is 256 ns, 6.4
SysTick ticks, so the ticks between the two reads, divided by :data:`TICKS_PER_INSTRUCTION`, are a
whole number of instructions within the counter's one-tick phase jitter (0.16 instruction), and the
rounding is exact (checked on every call: a remainder above 0.3 instruction raises).  The same timed
call site runs an empty step (one ``bx lr``) first; its count is the harness's own instructions
between the two reads, so a step's count is ``n(step) - n(empty) + 1``: the instructions from the
step's first to its return, the callees (``tanhf``, the soft-float routines of a double build)
included, as callgrind's inclusive count of the host build.

Why this and not the alternatives: Debian's ``qemu-system-arm`` ships no TCG plugins (no
``libinsn.so``; ``-plugin`` is not built in), QEMU's Cortex-M model does not implement the DWT
cycle counter (``DWT->CYCCNT`` reads 0), and ``-d exec`` logs translation blocks, not calls.  The
count is of instructions, not cycles: the Cortex-M4 takes one cycle for most integer and
single-precision instructions but 2 for a ``vldr``, 3 for a ``vmla``, 14 for a ``vdiv`` or
``vsqrt`` and 2-4 for a taken branch, and flash wait states add more at 168 MHz.

The SysTick counter has 24 bits: one call of more than ``2**24 / 6.4`` = 2.6 million instructions
would wrap twice and is not measurable (a double-precision ANN step takes about 0.2 million).
"""

from __future__ import annotations

import dataclasses
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..core.errors import ParameterError, SolverFailed
from .build import M4_FLAGS, read_manifest, tool

__all__ = ["BOARD", "ICOUNT_SHIFT", "SYSTICK_HZ", "TICKS_PER_INSTRUCTION", "MAX_ROWS", "M4Count",
           "harness_sources", "build_harness", "run_harness", "count_sources", "count_export", "qemu_version"]

#: QEMU's Cortex-M4 board (ARM's MPS2 FPGA image AN386: a Cortex-M4 with its FPU).
BOARD = "mps2-an386"
#: ``-icount shift``: each executed instruction advances the virtual clock by ``2**ICOUNT_SHIFT`` ns.
ICOUNT_SHIFT = 8
#: The SysTick's processor clock on QEMU's mps2-an386 (the board's SYSCLK) [Hz].
SYSTICK_HZ = 25e6
#: SysTick ticks per executed instruction under ``-icount shift=ICOUNT_SHIFT`` [-] (6.4).
TICKS_PER_INSTRUCTION = 2.0 ** ICOUNT_SHIFT * 1e-9 * SYSTICK_HZ
#: Empty-step calls timed before the steps (the harness's own instructions between the reads).
N_EMPTY = 64

# RAM of the mps2-an386 (SSRAM2/3, 4 MB at 0x20000000): the first MB holds the harness's data and
# stack; the input rows are loaded at _ROWS_ADDR by QEMU's generic loader and the results are
# written after them.
_RAM_END = 0x20400000
_ROWS_ADDR = 0x20100000
_HEAD_BYTES = 16
_ROW_BYTES = 64  # 8 doubles: kind, t_s, v_ref_V, v_out_V, v_pv_V, irradiance_W_m2, temperature_C, duty0
_OUT_BYTES = 12  # per step: the duty as a double and the ticks as a uint32
_MAGIC = 0x574D3443  # "WM4C"
#: Most rows (reset and step calls) one run holds: what fits in the board's RAM after the harness.
MAX_ROWS = (_RAM_END - _ROWS_ADDR - _HEAD_BYTES - 16 - 8 * N_EMPTY) // (_ROW_BYTES + _OUT_BYTES)

_SEMIHOSTING_OUT = "m4count.out"

_LINK_LD = f"""/* mps2-an386: 4 MB SSRAM1 at 0 (code, loaded by QEMU), 4 MB SSRAM2/3 at 0x20000000 */
MEMORY
{{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    RAM (rwx) : ORIGIN = 0x20000000, LENGTH = {_ROWS_ADDR - 0x20000000:#x}
}}
ENTRY(wb_reset_handler)
SECTIONS
{{
    .text : {{ KEEP(*(.wb_vectors)) *(.text*) *(.rodata*) }} > FLASH
    .ARM.exidx : {{ *(.ARM.exidx*) }} > FLASH
    .data : {{ *(.data*) }} > RAM
    .bss (NOLOAD) : {{ . = ALIGN(4); __wb_bss_start = .; *(.bss*) *(COMMON) . = ALIGN(4); __wb_bss_end = .; }} > RAM
    __wb_stack_top = ORIGIN(RAM) + LENGTH(RAM);
}}
"""

# The startup: the vector table (stack top, reset, faults), the reset handler (zero .bss, enable the
# FPU's coprocessors CP10/CP11 in CPACR, call main, exit through semihosting), a fault handler that
# exits with an error, and the semihosting calls (bkpt 0xab; SYS_OPEN, SYS_WRITE, SYS_CLOSE, SYS_EXIT).
_STARTUP_C = r"""
#include <stdint.h>

extern uint32_t __wb_stack_top, __wb_bss_start, __wb_bss_end;
int main(void);
void wb_reset_handler(void);
void wb_exit(uint32_t reason);
int wb_write_file(const char *name, const void *buf, uint32_t n);

#define WB_EXIT_OK 0x20026u    /* ADP_Stopped_ApplicationExit: QEMU exits with status 0 */
#define WB_EXIT_ERROR 0x20023u /* ADP_Stopped_RunTimeErrorUnknown: status 1 */

static void wb_fault(void)
{
    wb_exit(WB_EXIT_ERROR);
}

__attribute__((section(".wb_vectors"), used)) static void (*const wb_vectors[16])(void) = {
    (void (*)(void))&__wb_stack_top, wb_reset_handler, wb_fault, wb_fault, wb_fault, wb_fault, wb_fault,
    0, 0, 0, 0, wb_fault, wb_fault, 0, wb_fault, wb_fault};

static int wb_semihost(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void wb_exit(uint32_t reason)
{
    wb_semihost(0x18, (const void *)reason);
    for (;;) {
    }
}

int wb_write_file(const char *name, const void *buf, uint32_t n)
{
    uint32_t a[3];
    int h;
    a[0] = (uint32_t)name;
    a[1] = 5u; /* "wb" */
    a[2] = 0u;
    while (name[a[2]] != '\0') {
        a[2]++;
    }
    h = wb_semihost(0x01, a);
    if (h < 0) {
        return -1;
    }
    a[0] = (uint32_t)h;
    a[1] = (uint32_t)buf;
    a[2] = n;
    if (wb_semihost(0x05, a) != 0) {
        return -1;
    }
    a[0] = (uint32_t)h;
    return wb_semihost(0x02, a);
}

void wb_reset_handler(void)
{
    uint32_t *p;
    for (p = &__wb_bss_start; p < &__wb_bss_end; p++) {
        *p = 0u;
    }
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20; /* CPACR: CP10 and CP11 full access */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    wb_exit(main() == 0 ? WB_EXIT_OK : WB_EXIT_ERROR);
}
"""

# The timed loop: every call of the step goes through one call site (wb_timed), which reads the
# SysTick's current value before and after; wb_empty_step (one bx lr) through the same site gives
# the harness's share.
_HARNESS_C = r"""
#include <stdint.h>
#include "@P@.h"

int wb_write_file(const char *name, const void *buf, uint32_t n);

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

typedef @P@_real_t (*wb_step_fn)(@P@_state_t *, const @P@_measurement_t *);
@P@_real_t wb_empty_step(@P@_state_t *state, const @P@_measurement_t *measurement);
__asm__(".syntax unified\n\t.thumb\n\t.text\n\t.global wb_empty_step\n\t.type wb_empty_step, %function\n"
        "\t.thumb_func\nwb_empty_step:\n\tbx lr\n\t.size wb_empty_step, . - wb_empty_step\n");

typedef struct {
    uint32_t magic, n_rows, n_steps, n_empty;
} wb_head_t;

typedef struct {
    double kind, t_s, v_ref_V, v_out_V, v_pv_V, irradiance_W_m2, temperature_C, duty0;
} wb_row_t;

static @P@_state_t wb_state;
static @P@_measurement_t wb_m;

__attribute__((noinline)) static uint32_t wb_timed(wb_step_fn f, @P@_real_t *duty)
{
    uint32_t t0, t1;
    t0 = SYST_CVR;
    *duty = f(&wb_state, &wb_m);
    t1 = SYST_CVR;
    return (t0 - t1) & 0xFFFFFFu; /* the counter counts down, modulo 2^24 */
}

int main(void)
{
    const wb_head_t *h = (const wb_head_t *)@ROWS@u;
    const wb_row_t *rows = (const wb_row_t *)(@ROWS@u + 16u);
    uint32_t *out_head = (uint32_t *)(rows + h->n_rows);
    double *duties = (double *)(out_head + 4);
    uint32_t *ticks = (uint32_t *)(duties + h->n_steps);
    uint32_t i, k;
    @P@_real_t d;
    if (h->magic != @MAGIC@u) {
        return 1;
    }
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    for (i = 0u; i < h->n_empty; i++) {
        ticks[i] = wb_timed(wb_empty_step, &d);
    }
    k = 0u;
    for (i = 0u; i < h->n_rows; i++) {
        const wb_row_t *r = &rows[i];
        wb_m.t_s = (@P@_real_t)r->t_s;
        wb_m.v_ref_V = (@P@_real_t)r->v_ref_V;
        wb_m.v_out_V = (@P@_real_t)r->v_out_V;
        wb_m.v_pv_V = (@P@_real_t)r->v_pv_V;
        wb_m.irradiance_W_m2 = (@P@_real_t)r->irradiance_W_m2;
        wb_m.temperature_C = (@P@_real_t)r->temperature_C;
        if (r->kind == 0.0) {
            @P@_reset(&wb_state, &wb_m, (@P@_real_t)r->duty0);
        } else {
            ticks[h->n_empty + k] = wb_timed(@P@_step, &d);
            duties[k] = (double)d;
            k++;
        }
    }
    out_head[0] = @MAGIC@u;
    out_head[1] = k;
    out_head[2] = @P@_fault(&wb_state);
    out_head[3] = 0u;
    return wb_write_file("@OUT@", out_head, 16u + 12u * k + 4u * h->n_empty) == 0 ? 0 : 1;
}
"""


@dataclasses.dataclass(frozen=True, eq=False)
class M4Count:
    """Instructions of every step call on the Cortex-M4 build (:func:`count_export`).

    Attributes
    ----------
    controller : str
        The export's controller name.
    precision : str
        ``"double"`` or ``"float"``.
    instructions : numpy.ndarray
        Instructions each step call executed, the callees included [-] (int64, one per step row).
    duties : numpy.ndarray
        The duty each step returned on the M4 build [-].
    harness_instructions : int
        The harness's own instructions between the two counter reads (subtracted) [-].
    fault : bool
        The controller's fault flag after the run.
    """

    controller: str
    precision: str
    instructions: np.ndarray
    duties: np.ndarray
    harness_instructions: int
    fault: bool

    @property
    def steps(self) -> int:
        """Step calls counted."""
        return int(self.instructions.size)

    @property
    def mean(self) -> float:
        """Mean instructions per step [-]."""
        return float(np.mean(self.instructions))

    @property
    def max(self) -> int:
        """Most instructions of one step [-] (the budget a period must hold)."""
        return int(np.max(self.instructions))

    def summary(self, clock_hz: float = 168e6) -> dict:
        """JSON-ready figures: mean, median, 99th percentile and maximum instructions per step, and
        the maximum as time at ``clock_hz`` [Hz] at one instruction per cycle [us]."""
        if not clock_hz > 0:
            raise ParameterError(f"clock_hz = {clock_hz!r} must be positive [Hz]")
        n = self.instructions
        return {"controller": self.controller, "precision": self.precision, "steps": self.steps,
                "m4_mean": self.mean, "m4_median": float(np.median(n)), "m4_p99": float(np.percentile(n, 99)),
                "m4_max": self.max, "m4_min": int(np.min(n)), "m4_max_us_at_clock": self.max / clock_hz * 1e6,
                "harness_instructions": self.harness_instructions, "fault": self.fault}


def harness_sources(prefix: str) -> dict[str, str]:
    """The harness files for an export with C prefix ``prefix``: ``startup.c``, ``harness.c``, ``link.ld``."""
    if not prefix.isidentifier():
        raise ParameterError(f"prefix = {prefix!r} is not a C identifier")
    harness = (_HARNESS_C.replace("@P@", prefix).replace("@ROWS@", f"{_ROWS_ADDR:#x}")
               .replace("@MAGIC@", f"{_MAGIC:#x}").replace("@OUT@", _SEMIHOSTING_OUT))
    return {"startup.c": _STARTUP_C, "harness.c": harness, "link.ld": _LINK_LD}


def _run(cmd: list, what: str, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        msg = (r.stderr or r.stdout).strip().splitlines()
        raise SolverFailed(f"{what} failed (exit {r.returncode}): {msg[0] if msg else 'no message'}")
    return r


def build_harness(prefix: str, sources, include_dir, work, *, flags=M4_FLAGS) -> Path:
    """Link C that implements an export's API with the harness into ``work/harness.elf`` (``arm-none-eabi-gcc``).

    Parameters
    ----------
    prefix : str
        The C prefix: ``include_dir/<prefix>.h`` declares ``<prefix>_state_t``,
        ``<prefix>_measurement_t``, ``<prefix>_real_t`` and ``<prefix>_reset``, ``<prefix>_step``,
        ``<prefix>_fault`` as :mod:`workbench.export.emit` writes them.
    sources : sequence of path-like
        The C files to link (an export's ``<prefix>.c``).
    include_dir : path-like
        Folder of ``<prefix>.h``.
    work : path-like
        A folder for the harness's sources and the executable.
    flags : sequence of str
        Compiler flags (default :data:`~workbench.export.build.M4_FLAGS`, the export's own Cortex-M4F build).

    Returns
    -------
    Path
        The ELF executable.
    """
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    for fname, text in harness_sources(prefix).items():
        (work / fname).write_text(text)
    elf = work / "harness.elf"
    _run([tool("arm-none-eabi-gcc"), *flags, "-nostartfiles", "-T", str(work / "link.ld"), "-Wl,--gc-sections",
          "-I", str(include_dir), "-o", str(elf), str(work / "startup.c"), str(work / "harness.c"),
          *(str(f) for f in sources), "-lm"], "arm-none-eabi-gcc (M4 harness)")
    return elf


def qemu_version() -> str:
    """First line of ``qemu-system-arm --version``."""
    return _run([tool("qemu-system-arm"), "--version"], "qemu-system-arm --version").stdout.splitlines()[0]


def _check_rows(rows) -> np.ndarray:
    a = np.ascontiguousarray(rows, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 8:
        raise ParameterError(f"rows must have shape (calls, 8), got {a.shape}")
    if not np.isin(a[:, 0], (0.0, 1.0)).all():
        raise ParameterError("rows: the kind column (0) holds values other than 0 (reset) and 1 (step)")
    if not (a[:, 0] == 1.0).any():
        raise ParameterError("rows hold no step call (kind 1)")
    if a.shape[0] > MAX_ROWS:
        raise ParameterError(f"rows = {a.shape[0]} calls; at most {MAX_ROWS} fit in the board's RAM")
    return a


def run_harness(elf, rows, work, *, timeout_s: float = 600.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Run the harness ``elf`` on ``rows`` in ``qemu-system-arm -M mps2-an386 -icount shift=8``.

    Parameters
    ----------
    elf : path-like
        From :func:`build_harness`.
    rows : array_like
        ``(calls, 8)`` rows as :func:`workbench.study.recorded.recorded_rows` gives them.
    work : path-like
        Folder for the input image and QEMU's output file.
    timeout_s : float
        Longest run [s].

    Returns
    -------
    empty_ticks, step_ticks, duties, fault
        SysTick ticks between the reads of the :data:`N_EMPTY` empty calls and of each step call,
        each step's duty [-], the fault flag after the run.
    """
    a = _check_rows(rows)
    work = Path(work)
    n_steps = int(np.count_nonzero(a[:, 0] == 1.0))
    image = work / "rows.bin"
    head = np.array([_MAGIC, a.shape[0], n_steps, N_EMPTY], dtype="<u4")
    image.write_bytes(head.tobytes() + a.astype("<f8").tobytes())
    out = work / _SEMIHOSTING_OUT
    out.unlink(missing_ok=True)
    cmd = [tool("qemu-system-arm"), "-M", BOARD, "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-icount", f"shift={ICOUNT_SHIFT},sleep=off",
           "-kernel", str(Path(elf).resolve()),
           "-device", f"loader,file={image.resolve()},addr={_ROWS_ADDR:#x},force-raw=on"]
    try:
        _run(cmd, f"qemu-system-arm -M {BOARD}", cwd=str(work), timeout=timeout_s, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as err:
        raise SolverFailed(f"qemu-system-arm -M {BOARD} did not finish within {timeout_s:g} s") from err
    if not out.exists():
        raise SolverFailed(f"qemu-system-arm -M {BOARD}: the harness wrote no {_SEMIHOSTING_OUT}")
    raw = out.read_bytes()
    oh = np.frombuffer(raw[:16], dtype="<u4")
    if oh.size != 4 or oh[0] != _MAGIC or oh[1] != n_steps or len(raw) != 16 + 12 * n_steps + 4 * N_EMPTY:
        raise SolverFailed(f"qemu-system-arm -M {BOARD}: the harness's {_SEMIHOSTING_OUT} is malformed")
    duties = np.frombuffer(raw[16:16 + 8 * n_steps], dtype="<f8").copy()
    ticks = np.frombuffer(raw[16 + 8 * n_steps:], dtype="<u4").astype(np.int64)
    return ticks[:N_EMPTY], ticks[N_EMPTY:], duties, bool(oh[2])


def _instructions(ticks: np.ndarray, what: str) -> np.ndarray:
    n = ticks / TICKS_PER_INSTRUCTION
    k = np.rint(n)
    off = float(np.max(np.abs(n - k))) if n.size else 0.0
    if off > 0.3:
        raise SolverFailed(f"{what}: SysTick ticks are {off:.2f} instruction off a whole count; the board's "
                           f"clock is not the {SYSTICK_HZ / 1e6:g} MHz this count assumes")
    return k.astype(np.int64)


def count_sources(prefix: str, sources, include_dir, rows, *, work=None, controller: str = "",
                  precision: str = "", timeout_s: float = 600.0) -> M4Count:
    """Instructions of every step call of C implementing an export's API, on the Cortex-M4 build.

    :func:`count_export` for an export folder; this for any C with the export's API (a test's
    function of known length).

    Parameters
    ----------
    prefix, sources, include_dir
        As :func:`build_harness`.
    rows : array_like
        ``(calls, 8)`` reset and step calls (:func:`workbench.study.recorded.recorded_rows`), replayed open loop.
    work : path-like, optional
        Folder for the harness build and run (default a temporary one, removed).
    controller, precision : str
        Recorded in the result.
    timeout_s : float
        Longest QEMU run [s].

    Returns
    -------
    M4Count
    """
    a = _check_rows(rows)
    if work is None:
        with tempfile.TemporaryDirectory(prefix="wb-m4count-") as tmp:
            return count_sources(prefix, sources, include_dir, a, work=tmp, controller=controller,
                                 precision=precision, timeout_s=timeout_s)
    elf = build_harness(prefix, sources, include_dir, work)
    empty, steps, duties, fault = run_harness(elf, a, work, timeout_s=timeout_s)
    e = _instructions(empty, "empty step")
    if np.unique(e).size != 1:
        raise SolverFailed(f"the harness's empty step took {sorted(set(e.tolist()))} instructions: not one count")
    harness = int(e[0])
    n = _instructions(steps, controller or prefix) - harness + 1  # + the empty step's own bx lr
    return M4Count(controller or prefix, precision, n, duties, harness - 1, fault)


def count_export(export_dir, rows, *, work=None, timeout_s: float = 600.0) -> M4Count:
    """Instructions of every step of the export in ``export_dir`` on the Cortex-M4 build, over ``rows``.

    Parameters
    ----------
    export_dir : path-like
        A ``workbench export-c`` folder (double or float), verified by
        :func:`~workbench.export.build.read_manifest`.
    rows : array_like
        ``(calls, 8)`` reset and step calls (:func:`workbench.study.recorded.recorded_rows`), replayed open loop: the
        measurements are the recorded ones, whatever duty the M4 build returns.
    work : path-like, optional
        Folder for the harness build and run (default a temporary one, removed).
    timeout_s : float
        Longest QEMU run [s].

    Returns
    -------
    M4Count

    Raises
    ------
    ExternalToolMissing
        ``arm-none-eabi-gcc`` or ``qemu-system-arm`` is not installed.
    ParameterError
        Malformed rows, or more than :data:`MAX_ROWS`.
    ModelFileError, DatasetMismatch
        Not an export folder, or one edited after the export.
    SolverFailed
        The build or the run failed, or the counter's ticks are not whole instructions.
    """
    d = Path(export_dir)
    man = read_manifest(d)
    return count_sources(man["prefix"], [d / f"{man['prefix']}.c"], d, rows, work=work,
                         controller=man["controller"], precision=man["precision"], timeout_s=timeout_s)
