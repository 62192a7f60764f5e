"""The figures people size hardware by: the C core on Cortex-M4F and Cortex-M7 (QEMU).

    python benchmarks/bench_targets.py            # both targets, 8 sensors, markdown tables

Needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm (see targets/run.py).
For each target it prints
- code size of the core (.text incl. read-only data, and .data), -O2, OSP_MAX_SENSORS = 8;
- RAM of each struct for OSP_MAX_SENSORS = 4, 8, 16 (window 64 rows);
- worst stack per entry point: static (-fstack-usage frames along -fcallgraph-info's call
  graph; calls into libm/libgcc count as 0, marked +) and measured (stack painting);
- instructions per call, mean and worst, of tests/c/target_run.c's scenario (octant
  layout, 8 sensors, 2000 samples of whole counts, dropouts, a sensor losing tracking and
  one sticking), and the issue-11 budget of a 168 MHz M4F at 1 kHz.

QEMU with -icount shift=0 counts instructions, not cycles: flash wait states, pipeline
stalls, caches, soft-double branches and FPU latencies are not modelled. Instruction counts
are read from a 25 MHz timer at 1 ns of virtual time per instruction: 40 instructions
resolution per reading.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "targets"))
sys.path.insert(0, str(ROOT / "tests"))
import run as targets  # noqa: E402
from test_targets import PROGRAM, parse  # noqa: E402

ENTRY_POINTS = ["osp_layout_init", "osp_monitor_config_init", "osp_monitor_init", "osp_estimator_init", "osp_update",
                "osp_update_monitored", "osp_layout_gain", "osp_chi2_isf", "osp_run", "osp_run_monitored"]
STRUCTS = ["osp_layout", "osp_estimator", "osp_sample", "osp_monitor", "osp_monitor_config", "osp_decision"]
BUDGET = {"worst": 84_000, "mean": 25_000, "setup": 17_000_000}


def cc(target: str, *args: str, cwd: Path) -> str:
    cmd = ["arm-none-eabi-gcc", *targets.TARGETS[target].cpu_flags, *targets.WARNINGS, *args]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if res.returncode != 0:
        raise RuntimeError(" ".join(cmd) + "\n" + res.stderr)
    return res.stdout


def code_size(target: str, tmp: Path) -> dict:
    cc(target, "-O2", "-ffunction-sections", "-DOSP_MAX_SENSORS=8", f"-I{targets.CSRC}", "-c",
       *map(str, targets.CORE_SOURCES), cwd=tmp)
    out = subprocess.run(["arm-none-eabi-size", "optosphere.o", "osp_monitor.o"], capture_output=True, text=True,
                         cwd=tmp, check=True).stdout
    text = data = 0
    for line in out.splitlines()[1:]:
        f = line.split()
        text, data = text + int(f[0]), data + int(f[1])
    return {"text": text, "data": data}


def struct_sizes(target: str, n: int, tmp: Path) -> dict:
    src = tmp / "sizes.c"
    src.write_text('#include "osp_monitor.h"\n' + "".join(f"char size_{s}[sizeof({s})];\n" for s in STRUCTS))
    cc(target, "-O0", f"-DOSP_MAX_SENSORS={n}", f"-I{targets.CSRC}", "-c", str(src), "-o", "sizes.o", cwd=tmp)
    out = subprocess.run(["arm-none-eabi-nm", "-S", "--size-sort", "sizes.o"], capture_output=True, text=True,
                         cwd=tmp, check=True).stdout
    return {f.split()[-1][5:]: int(f.split()[1], 16) for f in out.splitlines()}


def static_stack(target: str, tmp: Path) -> dict:
    """Worst path through -fcallgraph-info=su's graph, frames from -fstack-usage."""
    cc(target, "-O2", "-DOSP_MAX_SENSORS=8", "-fcallgraph-info=su", f"-I{targets.CSRC}", "-c",
       *map(str, targets.CORE_SOURCES), cwd=tmp)
    frame, edges = {}, {}
    for ci in tmp.glob("*.ci"):
        for line in ci.read_text().splitlines():
            m = re.match(r'node: \{ title: "([^"]+)" label: "[^\\]*\\n[^\\]*\\n(\d+) bytes', line)
            if m:
                frame[m.group(1).split(":")[-1]] = int(m.group(2))
            m = re.match(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', line)
            if m:
                edges.setdefault(m.group(1).split(":")[-1], set()).add(m.group(2).split(":")[-1])

    def worst(fn: str, seen=()) -> tuple[int, bool]:
        if fn not in frame:
            return 0, True  # outside the core (libm, libgcc, memset): not counted
        best, ext = 0, False
        for callee in edges.get(fn, ()):
            if callee in seen:
                continue
            d, e = worst(callee, seen + (fn,))
            if d > best:
                best = d
            ext = ext or e
        return frame[fn] + best, ext

    return {fn: worst(fn) for fn in ENTRY_POINTS}


def main() -> int:
    why = targets.missing_tools()
    if why:
        sys.exit(why)
    results = {}
    with tempfile.TemporaryDirectory() as td:
        for name in sorted(targets.TARGETS):
            tmp = Path(td) / name
            tmp.mkdir()
            elf = targets.build(name, [PROGRAM], tmp / "target_run.elf")
            res = targets.run(name, elf)
            if res.returncode != 0:
                sys.exit(f"{name}: QEMU exit {res.returncode}\n{res.stderr}")
            results[name] = {"run": parse(res.stdout), "code": code_size(name, tmp),
                             "sizes": {n: struct_sizes(name, n, tmp) for n in (4, 8, 16)},
                             "stack": static_stack(name, tmp)}
    names = sorted(results)
    hdr = " | ".join(targets.TARGETS[n].name for n in names)
    print("Instructions are counted by QEMU (-icount shift=0): not cycles. 8 sensors, -O2.\n")
    print(f"| code size of the core (-O2, OSP_MAX_SENSORS 8) | {hdr} |\n| --- |" + " --- |" * len(names))
    print("| .text + .rodata, bytes | " + " | ".join(f"{results[n]['code']['text']:,}" for n in names) + " |")
    print("| .data, bytes | " + " | ".join(f"{results[n]['code']['data']:,}" for n in names) + " |\n")
    print("| RAM per struct, bytes (OSP_MAX_SENSORS = 4 / 8 / 16) | " + hdr + " |\n| --- |" + " --- |" * len(names))
    for s in STRUCTS:
        print(f"| `{s}` | " + " | ".join(" / ".join(f"{results[n]['sizes'][k][s]:,}" for k in (4, 8, 16))
                                     for n in names) + " |")
    print("\n| worst stack, bytes: static (+: plus libm/libgcc) / measured | " + hdr + " |\n| --- |"
          + " --- |" * len(names))
    for fn in ENTRY_POINTS:
        cells = []
        for n in names:
            st, ext = results[n]["stack"][fn]
            meas = results[n]["run"]["stack"].get(fn)
            cells.append(f"{st}{'+' if ext else ''} / {meas if meas is not None else '-'}")
        print(f"| `{fn}` | " + " | ".join(cells) + " |")
    print("\n| instructions per call, mean / worst | " + hdr + " |\n| --- |" + " --- |" * len(names))
    for fn in results[names[0]]["run"]["cost"]:
        cells = []
        for n in names:
            c = results[n]["run"]["cost"][fn]
            cells.append(f"{c['mean']:,} / {c['max']:,}" if c["calls"] > 1 else f"{c['max']:,}")
        print(f"| `{fn}` | " + " | ".join(cells) + " |")
    if "m4" in results:
        c = results["m4"]["run"]["cost"]
        mon, setup = c["osp_update_monitored"], c["osp_monitor_config_init"]["max"] + c["osp_monitor_init"]["max"]
        ok = mon["max"] <= BUDGET["worst"] and mon["mean"] <= BUDGET["mean"] and setup <= BUDGET["setup"]
        print(f"\nM4F budget (168 MHz, 1 kHz, 8 sensors): monitored update worst {mon['max']:,} (<= {BUDGET['worst']:,}),"
              f" mean {mon['mean']:,} (<= {BUDGET['mean']:,}); monitor set-up {setup:,} (<= {BUDGET['setup']:,}):"
              f" {'met' if ok else 'NOT met'}")
        mhz = 168
        print(f"at {mhz} MHz, one instruction per cycle at best: worst row {mon['max'] / mhz:.0f} us, mean "
              f"{mon['mean'] / mhz:.0f} us of the 1000 us period")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
