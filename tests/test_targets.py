"""The C core on the processors it is written for: Cortex-M4F and Cortex-M7 under QEMU.

tests/c/target_run.c (the octant layout, 8 sensors, 2000 samples of whole counts with
dropouts, a sensor that loses tracking and one that sticks) is built for the build
machine and, with the Debian cross toolchain and newlib, for mps2-an386 (M4F: double in
software) and mps2-an500 (M7: double-precision FPU), every warning an error including
-Wdouble-promotion; the targets run under QEMU with semihosting. Each program is built
and run once per session (module fixtures); the whole module takes a few seconds.

Without the toolchain these tests skip and say why; under CI=true they fail instead.
"""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from toolchain import missing

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "targets"))
import run as targets  # noqa: E402  (targets/run.py)

PROGRAM = ROOT / "tests" / "c" / "target_run.c"

# Budget of issue 11 on a 168 MHz M4F at 1 kHz, in instructions (QEMU counts instructions,
# not cycles): the worst monitored row within half the period, the average a small share,
# the monitor's set-up within 100 ms.
BUDGET_M4 = {"worst": 84_000, "mean": 25_000, "setup": 17_000_000}


def _f64(h: str) -> float:
    return struct.unpack(">d", bytes.fromhex(h))[0]


def parse(text: str) -> dict:
    """The program's output: rows (monitored), raws (unmonitored), costs, stacks, sizes."""
    out = {"row": [], "raw": [], "cost": {}, "stack": {}, "done": None}
    for line in text.splitlines():
        f = line.split()
        if not f:
            continue
        if f[0] == "row":
            out["row"].append(([_f64(h) for h in f[2:16]], [int(v) for v in f[16:20]]))
            out.setdefault("row_insns", []).append(int(f[20]))
        elif f[0] == "raw":
            out["raw"].append(([_f64(h) for h in f[2:9]], [int(v) for v in f[9:]]))
        elif f[0] == "cost":
            out["cost"][f[1]] = {"calls": int(f[2]), "mean": int(f[3]), "max": int(f[4])}
        elif f[0] == "stack":
            out["stack"][f[1]] = int(f[2])
        elif f[0] == "sizeof":
            out["sizeof"] = dict(zip(f[1::2], map(int, f[2::2])))
        elif f[0] == "done":
            out["done"] = (int(f[1]), int(f[2]))
    return out


_HOST: dict = {}


def _host_run(tmp_path_factory, sp: bool) -> dict:
    """The program on the build machine: the double build, or (sp) the build a
    single-precision FPU gets (-DOSP_SP_FPU=1: fixed-point solve, float statistics), whose
    integer and float arithmetic is IEEE on both machines."""
    from test_c_core import STRICT, _build, _compiler

    if sp not in _HOST:
        cc = _compiler()
        exe = tmp_path_factory.mktemp("host") / "target_run"
        _build(cc, [PROGRAM, ROOT / "tests" / "c" / "board_host.c", *targets.CORE_SOURCES], exe,
               STRICT + ["-O2", "-Wdouble-promotion", "-DOSP_MAX_SENSORS=8", f"-DOSP_SP_FPU={int(sp)}",
                         f"-I{targets.BOARD}"])
        res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr
        _HOST[sp] = parse(res.stdout)
    return _HOST[sp]


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    return _host_run(tmp_path_factory, sp=False)


@pytest.fixture(scope="module")
def host_sp(tmp_path_factory):
    return _host_run(tmp_path_factory, sp=True)


_RUNS: dict = {}


@pytest.fixture(scope="module", params=sorted(targets.TARGETS))
def target(request, tmp_path_factory):
    why = targets.missing_tools()
    if why:
        missing(why)
    name = request.param
    if name not in _RUNS:
        elf = targets.build(name, [PROGRAM], tmp_path_factory.mktemp(name) / "target_run.elf")
        res = targets.run(name, elf)
        assert res.returncode == 0, f"QEMU exit {res.returncode}\n{res.stdout[-2000:]}{res.stderr}"
        _RUNS[name] = parse(res.stdout)
    return name, _RUNS[name]


def test_the_scenario_exercises_the_monitor(host):
    """The host run itself: all checks pass, the stuck and the zero sensors are caught."""
    assert host["done"] == (host["done"][0], 0) and len(host["row"]) == 2000
    excluded = np.array([r[1][1] for r in host["row"]])
    flags = np.array([r[1][0] for r in host["row"]])
    assert np.all(excluded[810:1190] & 16)  # s5 (bit 4) out while it reports zeros
    assert np.any(excluded[1500:1600] & 2)  # s2 out while stuck
    assert np.count_nonzero(flags & 1) > 0 or np.count_nonzero(flags & 2) > 0


def test_target_results_equal_the_host_build(host, host_sp, target):
    """Same decisions bit for bit; every double within 1e-12 (libm's last digits differ:
    newlib's sin/atan2/sqrt against glibc's). The M4F builds the single-precision-FPU
    variant by default (OSP_SP_FPU): compared with the host's build of the same."""
    name, t = target
    if name == "m4":
        host = host_sp
    assert t["done"] == host["done"]
    assert len(t["row"]) == len(host["row"]) == 2000 and len(t["raw"]) == 2000
    ints_t = np.array([r[1] for r in t["row"]])
    ints_h = np.array([r[1] for r in host["row"]])
    np.testing.assert_array_equal(ints_t, ints_h)  # flags, excluded, used, dof
    for key in ("row", "raw"):
        a = np.array([r[0] for r in t[key]])
        b = np.array([r[0] for r in host[key]])
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        ok = ~np.isnan(b)
        scale = np.where(np.abs(b) > 1.0, np.abs(b), 1.0)  # 1e-12 relative above 1 (deg, chi2)
        assert np.all(np.abs(a - b)[ok] <= 1e-12 * scale[ok]), (name, key, np.max((np.abs(a - b) / scale)[ok]))
    assert np.array_equal([r[1] for r in t["raw"]], [r[1] for r in host["raw"]])


def test_single_precision_fpu_build_is_within_its_stated_bound(host, host_sp):
    """OSP_SP_FPU (the M4F default) against the double build: the same decisions; each
    sample's increment within 1e-9 rad (fixed-point solve); chi2 within 1e-4 relative
    (float statistics: ~2^-24 |counts| / sigma); the attitude within the sum of the
    increments' bound."""
    d, f = host, host_sp
    np.testing.assert_array_equal([r[1] for r in f["row"]], [r[1] for r in d["row"]])
    a, b = np.array([r[0] for r in f["row"]]), np.array([r[0] for r in d["row"]])
    ok = ~np.isnan(b[:, 0])
    dphi = np.abs(a[ok, 10:13] - b[ok, 10:13]).max()
    assert 0 < dphi <= 1e-9, dphi  # > 0: the variant is really a different computation
    assert np.nanmax(np.abs(a[:, 13] / b[:, 13] - 1)) <= 1e-4
    assert np.abs(a[ok, 0:4] - b[ok, 0:4]).max() <= 1e-9 * len(a)


def test_m4f_within_the_1_khz_budget(target):
    """Instruction counts (deterministic under -icount: not a timed test) on the M4F, 8
    sensors, quaternion output (est.with_euler = 0): what issue 11 budgets for a 168 MHz
    part at 1 kHz (Euler angles per sample: docs/c-core.md gives their cost)."""
    name, t = target
    c = t["cost"]
    mon = c["osp_update_monitored"]
    assert mon["calls"] == 2000
    if name != "m4":
        assert mon["max"] <= BUDGET_M4["worst"]  # the M7 has a double FPU: far below
        return
    setup = c["osp_monitor_config_init"]["max"] + c["osp_monitor_init"]["max"]
    assert mon["max"] <= BUDGET_M4["worst"], mon
    assert mon["mean"] <= BUDGET_M4["mean"], mon
    assert setup <= BUDGET_M4["setup"], setup


def test_stack_is_measured_and_bounded(target):
    """Stack painting sees every entry point's use; the monitored update stays small."""
    name, t = target
    s = t["stack"]
    assert 0 < s["osp_update"] <= s["osp_update_monitored"] <= 4096, s


# ---------------------------------------------------------------------- CMake, the firmware example

EXAMPLE = ROOT / "examples" / "firmware"


def _cmake_build(build: Path, *args: str) -> Path:
    import os
    import shutil

    if shutil.which("cmake") is None:
        missing("cmake is not installed (Debian package cmake)")
    env = dict(os.environ, CFLAGS="-Werror")  # CMake adds $CFLAGS to the toolchain's flags
    for cmd in (["cmake", "-S", str(EXAMPLE), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release", *args],
                ["cmake", "--build", str(build)]):
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
        assert res.returncode == 0, f"{' '.join(cmd)}\n{res.stdout[-3000:]}{res.stderr[-3000:]}"
        assert "warning" not in res.stdout + res.stderr, res.stdout + res.stderr
    return build / "attitude"


def _example_rows(text: str) -> np.ndarray:
    return np.array([[float(v) for v in line.split()] for line in text.strip().splitlines()])


@pytest.fixture(scope="module")
def example_host(tmp_path_factory):
    exe = _cmake_build(tmp_path_factory.mktemp("cmake") / "host")
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return _example_rows(res.stdout)


def test_firmware_example_builds_through_cmake_for_the_host(example_host):
    """add_subdirectory(csrc): the same demo as the one-line build (tests/test_c_core.py)."""
    assert [int(n) for n in example_host[:, 0]] == [100, 200, 300, 400, 450, 500, 600, 700, 800, 900]
    assert example_host[-1, 5] == pytest.approx(90.0, abs=1.5e-3)


def test_firmware_example_builds_through_cmake_and_runs_on_the_targets(example_host, target, tmp_path):
    """The toolchain file and the board's CMake target: the example on each target gives the
    host's output (to the printed digits; the M4F's fixed-point solve differs
    by ~1e-12 rad per sample), the same decisions."""
    name, _ = target
    elf = _cmake_build(tmp_path / name, f"-DCMAKE_TOOLCHAIN_FILE={ROOT / 'targets' / 'arm-none-eabi.cmake'}",
                       f"-DOSP_CPU={name}")
    res = targets.run(name, elf)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = _example_rows(res.stdout)
    assert rows.shape == example_host.shape
    ints = [0, 9, 10, 11, 13]  # sample, used, flags, excluded, dof
    np.testing.assert_array_equal(rows[:, ints], example_host[:, ints])
    np.testing.assert_allclose(rows[:, 1:5], example_host[:, 1:5], rtol=0, atol=1e-8)  # printed %.12f
    np.testing.assert_allclose(rows[:, 5:8], example_host[:, 5:8], rtol=0, atol=1.5e-6)  # printed %.6f
    np.testing.assert_allclose(rows[:, 12], example_host[:, 12], rtol=1e-3, atol=2e-3)  # chi2, float on the M4F
