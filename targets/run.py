"""Build a C program with the optosphere core for a Cortex-M target and run it under QEMU.

    python targets/run.py m4 tests/c/target_run.c       # Cortex-M4F on mps2-an386
    python targets/run.py m7 tests/c/target_run.c -O3   # Cortex-M7 on mps2-an500, extra flags

Needs the Debian packages gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm.
QEMU runs with ``-icount shift=0`` (virtual time advances 1 ns per instruction, so the
board's timer counts instructions, not cycles) and semihosting (console and exit status).
Used by tests/test_targets.py and benchmarks/bench_targets.py.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CSRC = ROOT / "csrc"
BOARD = ROOT / "targets" / "mps2"
CORE_SOURCES = [CSRC / "optosphere.c", CSRC / "osp_monitor.c"]
WARNINGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion", "-pedantic"]


@dataclass(frozen=True)
class Target:
    name: str
    machine: str
    cpu_flags: tuple[str, ...]


TARGETS = {
    # Single-precision FPU: every double is emulated in software (libgcc's __aeabi_d*).
    "m4": Target("Cortex-M4F", "mps2-an386", ("-mthumb", "-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")),
    # Double-precision FPU.
    "m7": Target("Cortex-M7", "mps2-an500", ("-mthumb", "-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard")),
}


def missing_tools() -> str | None:
    """None if the cross toolchain and QEMU are installed, else what is missing."""
    need = {"arm-none-eabi-gcc": "gcc-arm-none-eabi", "qemu-system-arm": "qemu-system-arm"}
    lacking = [pkg for exe, pkg in need.items() if shutil.which(exe) is None]
    if lacking:
        return "not installed: " + ", ".join(lacking) + " (Debian packages; also libnewlib-arm-none-eabi)"
    probe = subprocess.run(["arm-none-eabi-gcc", "--specs=nano.specs", "-print-file-name=libc_nano.a"],
                           capture_output=True, text=True)
    if probe.returncode != 0 or not Path(probe.stdout.strip()).is_file():
        return "newlib for arm-none-eabi is not installed (Debian package libnewlib-arm-none-eabi)"
    return None


def build(target: str, sources, out: Path, flags=(), defines=("OSP_MAX_SENSORS=8",), opt: str = "-O2") -> Path:
    """Compile and link `sources` + the core + the board support into an ELF for `target`.

    Every warning is an error; -fstack-usage writes each function's frame into .su files
    next to `out` (the static stack figures)."""
    t = TARGETS[target]
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = (["arm-none-eabi-gcc", *t.cpu_flags, *WARNINGS, opt, "-ffunction-sections", "-fdata-sections",
            "-fstack-usage", *[f"-D{d}" for d in defines], f"-I{CSRC}", f"-I{BOARD}", *flags,
            *[str(s) for s in sources], *[str(s) for s in CORE_SOURCES], str(BOARD / "board_mps2.c"),
            "-nostartfiles", "-T", str(BOARD / "mps2.ld"), "--specs=nano.specs", "-Wl,--gc-sections",
            "-lm", "-o", str(out)])
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=out.parent)
    if res.returncode != 0 or "warning" in res.stderr:
        raise RuntimeError(f"{' '.join(cmd)}\n{res.stdout}{res.stderr}")
    return out


def run(target: str, elf: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run an ELF under QEMU; the program's console is stdout, its exit status QEMU's."""
    cmd = ["qemu-system-arm", "-machine", TARGETS[target].machine, "-nographic", "-monitor", "none",
           "-serial", "none", "-chardev", "stdio,id=con,mux=off",
           "-semihosting-config", "enable=on,target=native,chardev=con", "-icount", "shift=0",
           "-kernel", str(elf)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2 or argv[0] not in TARGETS:
        print(__doc__, file=sys.stderr)
        return 2
    why = missing_tools()
    if why:
        print(why, file=sys.stderr)
        return 2
    import tempfile

    with tempfile.TemporaryDirectory() as td:
        elf = build(argv[0], [Path(argv[1]).resolve()], Path(td) / "program.elf", flags=argv[2:])
        res = run(argv[0], elf)
    sys.stdout.write(res.stdout)
    sys.stderr.write(res.stderr)
    return res.returncode


if __name__ == "__main__":
    raise SystemExit(main())
