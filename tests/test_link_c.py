"""The link codec as a C library: its unit tests (10^6 bit-flipped frames, a 10^7-byte fuzz),
under ASan/UBSan, strict builds, and the firmware example's frames decoded by the host."""

from __future__ import annotations

import os
import re
import subprocess

import numpy as np
import pytest

from test_c_core import CSRC, ROOT, STRICT, _build, _compiler, _run

LINK = CSRC / "osp_link.c"
UNIT = [ROOT / "tests" / "c" / "test_link.c", LINK]
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]


def _check_output(res):
    assert res.returncode == 0, res.stdout + res.stderr
    m = re.search(r"(\d+) checks, 0 failures", res.stdout)
    assert m and int(m.group(1)) > 10**6, res.stdout
    flips = re.search(r"bit flips: (\d+) frames, .* (\d+) corrupted accepted", res.stdout)
    assert flips and int(flips.group(1)) >= 10**6 and flips.group(2) == "0", res.stdout
    fuzz = re.search(r"fuzz: (\d+) bytes, (\d+) frames accepted from random bytes.* (\d+) not as sent", res.stdout)
    assert fuzz and int(fuzz.group(1)) >= 10**7 and fuzz.group(2) == "0" and fuzz.group(3) == "0", res.stdout


def test_link_unit_tests(tmp_path):
    exe = tmp_path / "test_link"
    _build(_compiler(), UNIT, exe, STRICT + ["-O2", f"-I{ROOT / 'tests' / 'c'}"], libs=())
    _check_output(_run(exe))


def test_link_unit_tests_and_fuzz_under_asan_ubsan(tmp_path):
    cc = _compiler()
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    ok = subprocess.run(cc.split() + SAN + [str(probe), "-o", str(tmp_path / "probe")], capture_output=True)
    if ok.returncode != 0 or _run(tmp_path / "probe", env=env).returncode != 0:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{cc} cannot build or run -fsanitize=address,undefined programs on CI")
        pytest.skip(f"{cc} cannot build or run -fsanitize=address,undefined programs here")
    exe = tmp_path / "test_link_san"
    _build(cc, UNIT, exe, STRICT + SAN + [f"-I{ROOT / 'tests' / 'c'}"], libs=())
    res = _run(exe, env=env)
    assert "runtime error" not in res.stderr, res.stderr
    _check_output(res)


@pytest.mark.parametrize("max_sensors", ["1", "8", "32", "255"])
def test_link_compiles_strict_for_any_sensor_limit(tmp_path, max_sensors):
    flags = STRICT + ["-O2", "-Wshadow", "-Wconversion", "-Wstrict-prototypes", "-Wcast-qual",
                      f"-DOSP_LINK_MAX_SENSORS={max_sensors}", "-c"]
    _build(_compiler(), [LINK], tmp_path / "x.o", flags, libs=())


def test_link_header_is_self_contained(tmp_path):
    src = tmp_path / "only_header.c"
    src.write_text('#include "osp_link.h"\nint f(void) { return (int)sizeof(osp_link_decoder) + OSP_LINK_DATA; }\n')
    _build(_compiler(), [src], tmp_path / "only_header.o", STRICT + ["-c"], libs=())


def test_firmware_pmw3360_hal_compiles(tmp_path):
    """The hardware branch of the example compiles (with a stand-in for the SROM blob it cannot ship)."""
    (tmp_path / "pmw3360_srom.h").write_text("static const uint8_t pmw3360_srom[] = {0x01, 0x04};\n")
    flags = STRICT + ["-O2", "-Wshadow", "-Wconversion", "-DOSP_HAL_PMW3360", f"-I{tmp_path}", "-c"]
    _build(_compiler(), [ROOT / "examples" / "firmware" / "link_stream.c"], tmp_path / "fw.o", flags, libs=())


def test_firmware_example_frames_decode_on_the_host(tmp_path):
    from optosphere.io import link
    from optosphere.io.assembly import Assembler

    exe = tmp_path / "link_stream"
    _build(_compiler(), [ROOT / "examples" / "firmware" / "link_stream.c", LINK], exe,
           STRICT + ["-O2", "-Wconversion"], libs=())
    res = subprocess.run([str(exe), "300"], capture_output=True, timeout=60)
    assert res.returncode == 0, res.stderr
    names = [f"s{i + 1}" for i in range(8)]
    dec = link.Decoder(8)
    recs = dec.feed(res.stdout)
    assert dec.stats["resyncs"] == 0 and dec.stats["data"] == 300 and dec.stats["headers"] == 3
    hdr = recs[recs[:, 0] == link.REC_HEADER]
    assert hdr[0, 1:8].tolist() == [8, link.HF_SQUAL, 1_000_000, link.layout_id(names), 0x12345678, 0, 1]
    asm = Assembler(8, link.layout_id(names))
    asm.connect()
    rows = asm.feed(recs)
    assert len(rows) == 300 and asm.c.lost == 0
    k = np.arange(300)[:, None]
    s = np.arange(8)[None, :]
    dx = (7 * k + 3 * s) % 11 - 5
    dy = (5 * k + s) % 7 - 3
    want = np.stack([dx, dy], axis=2).astype(float)
    want[100:150, 2] = np.nan  # s3 lifted: no reading, nothing added to its totals
    assert np.array_equal(rows.counts, want, equal_nan=True)
    assert np.allclose(rows.t, (k[:, 0] + 1) * 1e-3, rtol=0, atol=1e-12)
    assert np.array_equal(rows.squal[0], 40 + np.arange(8.0))


def test_firmware_example_link_stream_builds_through_cmake(tmp_path):
    """csrc/CMakeLists.txt's optosphere_link library and the example's CMake build give the same frames."""
    import shutil

    if shutil.which("cmake") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("cmake is not installed on CI (Debian package cmake)")
        pytest.skip("cmake is not installed (Debian package cmake)")
    build = tmp_path / "build"
    for cmd in (["cmake", "-S", str(ROOT / "examples" / "firmware"), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"],
                ["cmake", "--build", str(build), "--target", "link_stream"]):
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "warning" not in res.stdout.lower() + res.stderr.lower(), res.stdout + res.stderr
    direct = tmp_path / "direct"
    _build(_compiler(), [ROOT / "examples" / "firmware" / "link_stream.c", LINK], direct, STRICT + ["-O2"], libs=())
    a = subprocess.run([str(build / "link_stream"), "250"], capture_output=True, timeout=60).stdout
    b = subprocess.run([str(direct), "250"], capture_output=True, timeout=60).stdout
    assert a == b and len(a) > 250 * 90
