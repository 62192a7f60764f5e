"""The C core as a C library: its unit tests, strict-C99 builds, sanitizers, the firmware example.

Each test compiles with the system's C compiler (``$CC``, else ``cc``), as a firmware
author would; nothing here needs the Python extension.
"""

from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from toolchain import missing

ROOT = Path(__file__).resolve().parents[1]
CSRC = ROOT / "csrc"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror"]


def _compiler(name: str | None = None) -> str:
    cc = name or os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if not cc or not shutil.which(cc.split()[0]):
        pytest.skip("no C compiler found")
    return cc


def _build(cc: str, sources, out: Path, flags=(), libs=("-lm",)) -> None:
    cmd = cc.split() + list(flags) + [f"-I{CSRC}"] + [str(s) for s in sources] + ["-o", str(out)] + list(libs)
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, f"{' '.join(cmd)}\n{res.stdout}{res.stderr}"
    # -Werror turns warnings into errors; this also catches warnings with flags that lack it.
    assert "warning" not in res.stderr, res.stderr


def _run(exe: Path, *args, stdin: str | None = None, env=None) -> subprocess.CompletedProcess:
    res = subprocess.run([str(exe), *args], input=stdin, capture_output=True, text=True, timeout=120, env=env)
    return res


def test_extension_is_built():
    """The package's C core is compiled and importable (a missing build fails here, once)."""
    from optosphere.estimation import _engine_c as core

    assert core.available(), f"optosphere._core is not built ({core._native.IMPORT_ERROR}): run `pip install -e .`"
    assert core.MAX_SENSORS == 32


CORE_SOURCES = [CSRC / "optosphere.c", CSRC / "osp_monitor.c"]
UNITS = {
    "core": [ROOT / "tests" / "c" / "test_core.c", CSRC / "optosphere.c"],
    "monitor": [ROOT / "tests" / "c" / "test_monitor.c", *CORE_SOURCES],
}


@pytest.mark.parametrize("unit", UNITS)
@pytest.mark.parametrize("opt", ["-O0", "-O2", "-O2 -DOSP_SP_FPU=1"])
def test_c_unit_tests(tmp_path, opt, unit):
    """Also in the Cortex-M4F configuration (OSP_SP_FPU: fixed-point solve, float monitor
    statistics), on the host: the same decisions, the statistics to their stated bound."""
    cc = _compiler()
    exe = tmp_path / f"test_{unit}"
    _build(cc, UNITS[unit], exe, STRICT + opt.split())
    res = _run(exe)
    assert res.returncode == 0, res.stdout + res.stderr
    m = re.search(r"(\d+) checks, 0 failures", res.stdout)
    assert m and int(m.group(1)) > 1000, res.stdout


@pytest.mark.parametrize("unit", UNITS)
def test_c_unit_tests_under_asan_ubsan(tmp_path, unit):
    cc = _compiler()
    san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    ok = subprocess.run(cc.split() + san + [str(probe), "-o", str(tmp_path / "probe")], capture_output=True)
    if ok.returncode != 0 or _run(tmp_path / "probe", env=env).returncode != 0:
        pytest.skip(f"{cc} cannot build or run -fsanitize=address,undefined programs here")
    exe = tmp_path / f"test_{unit}_san"
    _build(cc, UNITS[unit], exe, STRICT + san)
    res = _run(exe, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 failures" in res.stdout
    assert "runtime error" not in res.stderr, res.stderr


def test_fast_window_test_decides_as_the_residuals_every_row(tmp_path):
    """OSP_MONITOR_FAST_WINDOW (the window statistic's short form with its rounding bound,
    and the test skipped while a bound carried by the triangle inequality passes) against
    the residuals computed in every row: every row's flags, sensors, dof, chi2 and attitude
    the same, in scenarios where the window test alarms and excludes (tests/c/monitor_trace.c:
    missing readings, a slow bias, 40000-count readings, whole counts with rounding)."""
    cc = _compiler()
    out = {}
    for fast in (0, 1):
        exe = tmp_path / f"trace{fast}"
        _build(cc, [ROOT / "tests" / "c" / "monitor_trace.c", *CORE_SOURCES], exe,
               STRICT + ["-O2", f"-DOSP_MONITOR_FAST_WINDOW={fast}"])
        res = _run(exe)
        assert res.returncode == 0, res.stderr
        out[fast] = res.stdout.splitlines()
    assert out[1] == out[0]
    m = re.fullmatch(r"window_alarms (\d+) rows (\d+)", out[1][-1])
    assert m and int(m.group(1)) >= 5 and int(m.group(2)) == 18000, out[1][-1]  # the window test does alarm
    rows = [line for line in out[1][:-1] if not line.startswith("flip")]
    assert sum(line.split()[3] != "0" for line in rows) > 100  # and exclusions follow


def test_pattern_cache_layout_changes_no_decision(tmp_path):
    """The monitor's pattern cache (OSP_MONITOR_CACHE slots, in hashed sets of
    OSP_MONITOR_CACHE_WAYS) only saves set-ups: a fully associative cache of 8 (the firmware
    default), sets of 4 that churn, and the Python build's 128 decide every row of
    tests/c/monitor_trace.c alike (2 % of readings missing: the window's pattern changes
    every few rows among dozens), chi2 and attitude to the bit."""
    cc = _compiler()
    out = []
    for flags in ([], ["-DOSP_MONITOR_CACHE=32", "-DOSP_MONITOR_CACHE_WAYS=4"], ["-DOSP_MONITOR_CACHE=128"]):
        exe = tmp_path / f"trace{len(out)}"
        _build(cc, [ROOT / "tests" / "c" / "monitor_trace.c", *CORE_SOURCES], exe, STRICT + ["-O2", *flags])
        res = _run(exe)
        assert res.returncode == 0, res.stderr
        out.append(res.stdout.splitlines())
    assert len(out[0]) == 18041
    assert out[1] == out[0] and out[2] == out[0]


def test_avx2_clone_decides_as_the_sse2_code_to_the_bit(tmp_path):
    """The per-row path's AVX2 clone (chosen at run time on x86 with GNU C: the same
    operations in VEX encoding, no FMA) against the plain SSE2 build (-DOSP_NO_AVX2): every
    row of tests/c/monitor_trace.c the same flags, sensors, dof, chi2 and attitude, to the
    bit, and the same flip points: the thresholds, found by bisection, at which a window test
    near its threshold changes its verdict (the clone's own four-lane sums decide only far
    below the threshold; review found a statistic at its threshold decided otherwise when its
    residuals came from them). Needs a CPU with AVX2 (otherwise both builds run the same code)."""
    cc = _compiler()
    out, clone = [], []
    for flags in ([], ["-DOSP_NO_AVX2"]):
        exe = tmp_path / f"trace{len(out)}"
        _build(cc, [ROOT / "tests" / "c" / "monitor_trace.c", *CORE_SOURCES], exe, STRICT + ["-O2", *flags])
        res = _run(exe)
        assert res.returncode == 0, res.stderr
        out.append(res.stdout.splitlines())
        clone.append(res.stderr.split())
    assert clone[1] == ["avx2", "0"]
    if clone[0] != ["avx2", "1"]:
        if os.environ.get("CI") == "true" and platform.machine() in ("x86_64", "AMD64"):
            pytest.fail(f"the AVX2 clone did not run on this x86-64 machine: {clone[0]}")
        pytest.skip("no AVX2 clone here (not x86 with GNU C, or the CPU lacks AVX2)")
    assert len(out[0]) == 18041 and out[0] == out[1]
    flips = [line.split() for line in out[0] if line.startswith("flip")]
    # 40 rows; in some the window decides (flags & 16, SLOW), in some the row test.
    assert len(flips) == 40 and 5 <= sum(int(f[4]) & 16 != 0 for f in flips) <= 35


def test_entry_points_are_reentrant_under_thread_sanitizer(tmp_path):
    """No globals: threads with their own structs, all at once, under ThreadSanitizer.

    Catches hidden shared state in the core or in what it calls (osp_chi2_isf used
    lgamma, which writes libm's global ``signgam``); each thread's results must also equal
    the same work done alone.
    """
    cc = _compiler()
    san = ["-fsanitize=thread", "-g", "-O1", "-pthread"]
    probe = tmp_path / "probe.c"
    probe.write_text("#include <pthread.h>\nstatic void *f(void *a) { return a; }\n"
                     "int main(void) { pthread_t t; pthread_create(&t, 0, f, 0); return pthread_join(t, 0); }\n")
    ok = subprocess.run(cc.split() + san + [str(probe), "-o", str(tmp_path / "probe")], capture_output=True)
    if ok.returncode != 0 or _run(tmp_path / "probe").returncode != 0:
        missing(f"{cc} cannot build or run -fsanitize=thread programs here")
    exe = tmp_path / "test_threads"
    _build(cc, [ROOT / "tests" / "c" / "test_threads.c", *CORE_SOURCES], exe, STRICT + san)
    res = _run(exe, env=dict(os.environ, TSAN_OPTIONS="halt_on_error=1 exitcode=66"))
    assert "ThreadSanitizer" not in res.stderr, res.stderr
    assert res.returncode == 0, res.stdout + res.stderr
    assert re.search(r"(\d+) checks, 0 failures", res.stdout), res.stdout


@pytest.mark.parametrize("sp_fpu", ["0", "1"])
@pytest.mark.parametrize("source", ["optosphere.c", "osp_monitor.c", "osp_batch.c"])
@pytest.mark.parametrize("max_sensors, window", [("1", "1"), ("8", "64"), ("32", "256")])
def test_core_compiles_strict_for_any_sensor_limit(tmp_path, max_sensors, window, source, sp_fpu):
    cc = _compiler()
    flags = STRICT + [f"-DOSP_SP_FPU={sp_fpu}", "-O2", "-Wshadow", "-Wconversion", "-Wstrict-prototypes", "-Wdouble-promotion", f"-DOSP_MAX_SENSORS={max_sensors}",
                      f"-DOSP_MONITOR_MAX_WINDOW={window}", "-c"]
    _build(cc, [CSRC / source], tmp_path / "x.o", flags, libs=())


@pytest.mark.parametrize("header, struct", [("optosphere.h", "osp_estimator"), ("osp_monitor.h", "osp_monitor"),
                                            ("osp_batch.h", "osp_monitor")])
def test_header_is_self_contained(tmp_path, header, struct):
    """Each header alone is self-contained (includes what it uses)."""
    cc = _compiler()
    src = tmp_path / "only_header.c"
    src.write_text(f'#include "{header}"\nint f(void) {{ return (int)sizeof({struct}) + OSP_OK; }}\n')
    _build(cc, [src], tmp_path / "only_header.o", STRICT + ["-c"], libs=())


def test_bad_sensor_limit_is_a_compile_error(tmp_path):
    cc = _compiler()
    cmd = cc.split() + STRICT + ["-DOSP_MAX_SENSORS=33", f"-I{CSRC}", "-c", str(CSRC / "optosphere.c"), "-o", str(tmp_path / "x.o")]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode != 0 and "OSP_MAX_SENSORS" in res.stderr


def test_clang_builds_warning_free(tmp_path):
    if not shutil.which("clang"):
        missing("clang is not installed (apt-get install clang)")
    exe = tmp_path / "test_core_clang"
    for unit, sources in UNITS.items():
        _build("clang", sources, exe, STRICT + ["-O2"])
        res = _run(exe)
        assert res.returncode == 0, unit + res.stdout + res.stderr


# ---------------------------------------------------------------------- firmware example


@pytest.fixture(scope="module")
def firmware_exe(tmp_path_factory):
    cc = _compiler()
    ex = ROOT / "examples" / "firmware"
    exe = tmp_path_factory.mktemp("fw") / "attitude"
    # The documented one-line build, plus -Werror.
    _build(cc, [ex / "attitude.c", *CORE_SOURCES], exe, STRICT + ["-O2"])
    return exe


def _rows(text: str):
    return [[float(v) for v in line.split()] for line in text.strip().splitlines()]


def test_firmware_example_demo_ends_at_90_deg_and_excludes_the_faulty_sensor(firmware_exe):
    res = _run(firmware_exe)
    assert res.returncode == 0, res.stderr
    rows = _rows(res.stdout)
    assert [int(r[0]) for r in rows] == [100, 200, 300, 400, 450, 500, 600, 700, 800, 900]
    for r in rows:
        n, q, euler, sigma, used, flags, excluded, dof = r[0], r[1:5], r[5:8], r[8], r[9], r[10], r[11], r[13]
        # 0.1 deg per sample about z. The sensors report whole counts and carry the
        # remainder, so the error stays below one count's worth of rotation:
        # 1 count / (393.7 counts/mm * 100 mm) = 2.5e-5 rad = 1.5e-3 deg.
        assert euler[0] == pytest.approx(0.1 * n, abs=1.5e-3)
        assert abs(euler[1]) < 1.5e-3 and abs(euler[2]) < 1.5e-3
        assert q[0] >= 0 and sum(v * v for v in q) == pytest.approx(1.0, abs=1e-11)
        # s3 gives no reading for samples 300..399 (no fault); s5 reports zeros for 450..649:
        # caught in its first sample (flag 2), kept out while faulty and for the hold-off and
        # window after, re-admitted by 800.
        faulty = 450 <= n <= 700
        assert excluded == (16 if faulty else 0)
        assert flags == (2 if n == 450 else 0)
        assert used == (7 if n == 300 or faulty else 8)
        assert dof == 2 * used - 3
    assert rows[-1][5] == pytest.approx(90.0, abs=1.5e-3)
    assert abs(rows[-1][14] - 90.0) > 1.0  # without monitoring the zeros cost degrees
    sig = [r[8] for r in rows]
    assert all(b > a for a, b in zip(sig, sig[1:]))  # uncertainty grows as a random walk


def test_firmware_example_reads_counts_from_stdin(firmware_exe):
    zero = " ".join(["0"] * 16)
    one_sensor = "nan nan 1 2 " + " ".join(["nan"] * 12)
    res = _run(firmware_exe, "-", stdin=f"{zero}\n# a comment\n{one_sensor}\n{zero}\n")
    assert res.returncode == 0, res.stderr
    rows = _rows(res.stdout)
    assert len(rows) == 3
    assert rows[0][1:8] == [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert rows[1][9:11] == [1.0, 1.0]  # one sensor: unsolved, flagged, not an error
    assert all(v != v for v in rows[1][1:8])  # NaN attitude
    assert rows[2][1] == 1.0 and rows[2][10] == 32.0  # and the next row carries on, flagged: after a gap
    bad = _run(firmware_exe, "-", stdin="1 2 3\n")
    assert bad.returncode == 2 and "expected 16 numbers" in bad.stderr
