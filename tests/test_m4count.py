"""Instructions per step on the Cortex-M4 build (workbench.export.m4count) and the float ANN's tanh."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from workbench.core.errors import ExternalToolMissing, ParameterError
from workbench.export.ann_c import TANH_ERROR_BOUND, TANH_XMAX
from workbench.export.build import tool
from workbench.export.emit import export_c
from workbench.export.m4count import count_export, count_sources
from workbench.export.sil import CController
from workbench.model.plant import load_plant
from workbench.sim.interface import Measurement
from workbench.study.recorded import recorded_rows

needs_m4 = pytest.mark.skipif(
    shutil.which("qemu-system-arm") is None or shutil.which("arm-none-eabi-gcc") is None,
    reason="qemu-system-arm or arm-none-eabi-gcc is not installed "
           "(apt-get install -y qemu-system-arm gcc-arm-none-eabi; .ci/run installs them)")
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None,
                               reason="gcc is not installed (apt-get install -y gcc; .ci/run installs it)")

#: The issue's budget: half the 33.3 us switching period at 168 MHz, one instruction per cycle.
BUDGET = 2800

# A step of known length: the API of an export, the step in assembly so its instructions are fixed.
# Call n (counted from the reset) executes 5 + 2 (k + 1) + 1 = 8 + 2 k instructions, k = n mod 8.
KNOWN_H = r"""
#ifndef KNOWN_H
#define KNOWN_H
#include <stdint.h>
typedef float known_real_t;
typedef struct { known_real_t t_s, v_ref_V, v_out_V, v_pv_V, irradiance_W_m2, temperature_C; } known_measurement_t;
typedef struct { uint32_t n; } known_state_t;
void known_reset(known_state_t *state, const known_measurement_t *measurement, known_real_t duty0);
known_real_t known_step(known_state_t *state, const known_measurement_t *measurement);
unsigned known_fault(const known_state_t *state);
#endif
"""
KNOWN_C = r"""
#include "known.h"
void known_reset(known_state_t *state, const known_measurement_t *measurement, known_real_t duty0)
{
    (void)measurement;
    (void)duty0;
    state->n = 0u;
}
unsigned known_fault(const known_state_t *state)
{
    (void)state;
    return 0u;
}
__asm__(".syntax unified\n\t.thumb\n\t.text\n\t.global known_step\n\t.type known_step, %function\n\t.thumb_func\n"
        "known_step:\n"
        "\tldr r2, [r0]\n"
        "\tadds r3, r2, #1\n"
        "\tstr r3, [r0]\n"
        "\tand r2, r2, #7\n"
        "\tadds r2, r2, #1\n"
        "1:\tsubs r2, r2, #1\n"
        "\tbne 1b\n"
        "\tbx lr\n"
        "\t.size known_step, . - known_step\n");
"""


def _rows(kinds) -> np.ndarray:
    r = np.zeros((len(kinds), 8))
    r[:, 0] = kinds
    r[:, 1] = np.arange(len(kinds)) / 30e3
    r[:, 2:5] = (250.0, 240.0, 35.0)
    r[:, 5:7] = (1000.0, 25.0)
    return r


@pytest.fixture(scope="module")
def plant():
    return load_plant()


@needs_m4
def test_a_step_of_known_length_is_counted_exactly(tmp_path):
    """Every call counted to the instruction: 8 + 2 (n mod 8) for the n-th call after a reset, a
    reset in the middle restarting n and itself not counted; the step's 8 instructions checked in
    its disassembly, so the hand count is of the code that ran."""
    (tmp_path / "known.h").write_text(KNOWN_H)
    (tmp_path / "known.c").write_text(KNOWN_C)
    kinds = [0] + [1] * 21 + [0] + [1] * 13
    c = count_sources("known", [tmp_path / "known.c"], tmp_path, _rows(kinds), work=tmp_path / "w")
    n = np.concatenate([np.arange(21), np.arange(13)])
    assert c.instructions.tolist() == (8 + 2 * (n % 8)).tolist()
    assert c.steps == 34 and not c.fault and c.max == 22

    obj = tmp_path / "w" / "known.o"
    subprocess.run([tool("arm-none-eabi-gcc"), "-mcpu=cortex-m4", "-mthumb", "-c", "-o", str(obj),
                    str(tmp_path / "known.c")], check=True, cwd=tmp_path)
    dis = subprocess.run([tool("arm-none-eabi-objdump"), "-d", str(obj)], capture_output=True, text=True,
                         check=True).stdout
    body = dis.split("<known_step>:")[1].split("\n\n")[0]
    ops = [m.group(1) for m in re.finditer(r"^\s+[0-9a-f]+:\s+(?:[0-9a-f]{4}\s?){1,2}\s+(\S+)", body, re.M)]
    assert ops == ["ldr", "adds", "str", "and.w", "adds", "subs", "bne.n", "bx"], ops


@needs_m4
def test_missing_qemu_is_one_line_naming_the_package(tmp_path, monkeypatch):
    (tmp_path / "known.h").write_text(KNOWN_H)
    (tmp_path / "known.c").write_text(KNOWN_C)
    real = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name: None if name == "qemu-system-arm" else real(name))
    with pytest.raises(ExternalToolMissing, match="apt-get install -y qemu-system-arm"):
        count_sources("known", [tmp_path / "known.c"], tmp_path, _rows([0, 1]), work=tmp_path / "w")


def test_bad_rows_are_refused(tmp_path):
    with pytest.raises(ParameterError, match="shape"):
        count_sources("known", [], tmp_path, np.zeros((3, 7)))
    with pytest.raises(ParameterError, match="kind"):
        count_sources("known", [], tmp_path, _rows([0, 2]))
    with pytest.raises(ParameterError, match="no step"):
        count_sources("known", [], tmp_path, _rows([0, 0]))


@pytest.fixture(scope="module")
def ann_improved_m4(plant, tmp_path_factory):
    if shutil.which("qemu-system-arm") is None or shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("qemu-system-arm or arm-none-eabi-gcc is not installed "
                    "(apt-get install -y qemu-system-arm gcc-arm-none-eabi; .ci/run installs them)")
    root = tmp_path_factory.mktemp("m4")
    d = export_c("ann-improved", plant, root / "ann-improved-float", precision="float")
    rows = recorded_rows(plant, "ann-improved")  # paper-a: interlock, charge mode, ramp, voltage loop
    return d, rows, count_export(d, rows, work=root / "work")


@needs_m4
@needs_gcc
def test_the_m4_build_returns_the_host_builds_duties(plant, ann_improved_m4):
    """The M4 build replaying paper-a's measurements returns, step for step, the duties of the same C
    compiled for the host (the SIL's build): IEEE float operations, fmaf and sqrtf are exact on both,
    so they are bit-identical, and the count is of the code the SIL checks."""
    d, rows, c = ann_improved_m4
    host, nan = CController(d, plant), float("nan")
    duties = []
    for r in rows:
        m = Measurement(t_s=r[1], v_ref_V=r[2], v_out_V=r[3], v_pv_V=r[4], i_L1_A=nan, i_L2_A=nan, i_L3_A=nan,
                        v_C1_V=nan, v_Cin_V=nan, v_Co_V=nan, irradiance_W_m2=r[5], duty_applied=nan,
                        temperature_C=r[6])
        if r[0] == 0.0:
            host.reset(m, r[7])
        else:
            duties.append(host.step(m))
    assert c.steps == len(duties) == 18000 and not c.fault
    assert np.array_equal(c.duties, np.array(duties))
    assert np.unique(c.duties).size > 1000


#: Worst step of the float ann-improved on the M4 build as it stands (5,209 instructions counted):
#: a change that makes it dearer fails here; the budget below is the target, not met yet.
PRESENT = 5300


@needs_m4
def test_ann_improved_stays_within_its_present_count(ann_improved_m4):
    """No regression: the worst step of the float ann-improved on the M4 build within PRESENT."""
    _d, _rows, c = ann_improved_m4
    assert c.max <= PRESENT, (f"float ann-improved on the Cortex-M4 build: worst step {c.max} instructions, "
                              f"mean {c.mean:.0f}, over its present count of {PRESENT}")


@needs_m4
@pytest.mark.xfail(strict=True, reason="the float ann-improved takes about 5,200 instructions a step on "
                                       "the M4 build against the 2,800 of half a period at 168 MHz; not met yet")
def test_ann_improved_fits_half_the_switching_period(ann_improved_m4):
    """The budget: the exported float ann-improved within 2,800 instructions in every step counted on
    the M4 build (half the 33.3 us period at 168 MHz).  Expected to fail (strictly) until it does."""
    _d, _rows, c = ann_improved_m4
    assert c.max <= BUDGET, (f"float ann-improved on the Cortex-M4 build: worst step {c.max} instructions, "
                             f"mean {c.mean:.0f}, over the budget of {BUDGET}")


@needs_gcc
def test_float_tanh_within_its_bound(plant, tmp_path):
    """wb_tanh of the float export against the double tanh of the C library at every 61st float of
    [0, 9.5] and around every segment boundary: within TANH_ERROR_BOUND (6.6e-8 scanned over every
    float); odd; +-1 beyond TANH_XMAX; NaN stays NaN."""
    d = export_c("ann-improved", plant, tmp_path / "e", precision="float")
    (tmp_path / "scan.c").write_text(r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "ann_improved.c"
static double worst = 0.0;
static int check(float x)
{
    double e = fabs((double)wb_tanh(x) - tanh((double)x));
    if (e > worst) {
        worst = e;
    }
    return wb_tanh(-x) == -wb_tanh(x);
}
int main(void)
{
    unsigned b, end;
    int odd = 1, k;
    float x;
    const float top = 9.5f;
    memcpy(&end, &top, sizeof end);
    for (b = 0u; b <= end; b += 61u) {
        memcpy(&x, &b, sizeof x);
        odd &= check(x);
    }
    for (k = 1; k <= 160; k++) {
        x = (float)k / 16.0f;
        odd &= check(nextafterf(x, 0.0f)) & check(x) & check(nextafterf(x, 10.0f));
    }
    printf("%.9e %d %a %a %d\n", worst, odd, (double)wb_tanh(INFINITY), (double)wb_tanh(-1e30f), isnan(wb_tanh(NAN)) != 0);
    return 0;
}
""")
    exe = tmp_path / "scan"
    subprocess.run([tool("gcc"), "-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-I", str(d),
                    "-o", str(exe), str(tmp_path / "scan.c"), "-lm"], check=True, capture_output=True)
    worst, odd, pinf, minf, nan = subprocess.run([str(exe)], capture_output=True, text=True,
                                                 check=True).stdout.split()
    assert 1e-9 < float(worst) <= TANH_ERROR_BOUND
    assert odd == "1" and float.fromhex(pinf) == 1.0 and float.fromhex(minf) == -1.0 and nan == "1"
    assert 1.0 - np.tanh(TANH_XMAX) < TANH_ERROR_BOUND  # +-1 beyond TANH_XMAX is within the bound
