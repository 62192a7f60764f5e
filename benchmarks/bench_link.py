"""Link benchmarks: decoder throughput (C vs Python) and a live recording through a pty.

    python benchmarks/bench_link.py                 # decoder throughput + 8 sensors at 8 kHz for 60 s
    python benchmarks/bench_link.py --duration 10   # a shorter live run
    python benchmarks/bench_link.py --decoder-only

The live run starts `optosphere emulate --pty` (8 sensors, 8 kHz frames, real time) and
`optosphere record` on that pty, as two processes; it reports frames recorded, frames lost
(must be 0), the recorder's CPU share (user + system time of the recorder process over the
wall time of the run, from its rusage) and the emulator's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def decoder_throughput(n_frames: int = 200_000, n_sensors: int = 8) -> dict:
    from optosphere.io import link

    rng = np.random.default_rng(0)
    t = np.cumsum(np.full(n_frames, 125))
    tot = np.cumsum(rng.integers(-50, 50, (n_frames, n_sensors, 2)), axis=0)
    q = np.full((n_frames, n_sensors), 60)
    s = np.full((n_frames, n_sensors), link.ST_VALID | link.ST_SQUAL)
    wire = bytes(link.encode_data(0, t, tot, q, s)[0])
    out = {"frame_bytes": len(wire) / n_frames}
    best = np.inf
    for _ in range(3):
        dec = link.Decoder(n_sensors)
        t0 = time.perf_counter()
        rows = dec.feed(wire)
        best = min(best, time.perf_counter() - t0)
    assert len(rows) == n_frames
    out["c_frames_per_s"] = n_frames / best
    out["c_MB_per_s"] = len(wire) / best / 1e6
    k = min(n_frames, 5_000)
    dec = link.PyDecoder(n_sensors)
    part = wire[: int(out["frame_bytes"] * k)]
    t0 = time.perf_counter()
    rows = dec.feed(part)
    dt = time.perf_counter() - t0
    out["python_frames_per_s"] = len(rows) / dt
    # Decoding and assembling into log rows, as the recorder does (C decoder + NumPy assembly).
    from optosphere.io.assembly import Assembler

    asm = Assembler(n_sensors)
    asm.connect()
    dec = link.Decoder(n_sensors)
    hdr = link.encode_header(n_sensors, 8_000_000, 0, 1, 0)
    t0 = time.perf_counter()
    chunk = 96 * 400  # 50 ms at 8 kHz
    stream = hdr + wire
    for i in range(0, len(stream), chunk):
        asm.feed(dec.feed(stream[i : i + chunk]))
    out["c_decode_and_assemble_frames_per_s"] = n_frames / (time.perf_counter() - t0)
    return out


def live(duration_s: float, rate_hz: float = 8000.0, n_sensors: int = 8) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench-link-"))
    pty = tmp / "ttyEMU"
    env = dict(os.environ)
    emu = subprocess.Popen([sys.executable, "-m", "optosphere", "emulate", "--pty", str(pty), "--duration",
                            str(duration_s), "--dt", str(1.0 / rate_hz), "--out", str(tmp / "emu"), "--quiet"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    line = emu.stdout.readline().decode().strip()
    assert line == str(pty), (line, emu.stderr.read())
    t0 = time.monotonic()
    rec = subprocess.Popen([sys.executable, "-m", "optosphere", "record", str(pty), "--layout",
                            str(tmp / "emu" / "layout.toml"), "--out", str(tmp / "rec"), "--idle-exit", "2", "--quiet"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    _, status, ru = os.wait4(rec.pid, 0)
    wall = time.monotonic() - t0
    _, e_status, e_ru = os.wait4(emu.pid, 0)
    s = json.loads((tmp / "rec" / "summary.json").read_text())
    return {
        "duration_s": duration_s, "rate_hz": rate_hz, "n_sensors": n_sensors,
        "frames_sent": int(round(duration_s * rate_hz)), "rows_recorded": s["rows"], "lost": s["lost"],
        "crc_errors": s["crc_errors"], "queue_dropped_bytes": s["queue_dropped_bytes"],
        "recorder_wall_s": round(wall, 2),
        "recorder_cpu_share": round((ru.ru_utime + ru.ru_stime) / wall, 3),
        "recorder_max_rss_MB": round(ru.ru_maxrss / 1024, 1),
        "emulator_cpu_s": round(e_ru.ru_utime + e_ru.ru_stime, 2),
        "exit_status": [status >> 8, e_status >> 8], "folder": str(tmp),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--decoder-only", action="store_true")
    a = p.parse_args()
    print(json.dumps(decoder_throughput(), indent=1))
    if not a.decoder_only:
        r = live(a.duration)
        print(json.dumps(r, indent=1))
        if r["lost"] or r["rows_recorded"] != r["frames_sent"]:
            sys.exit("frames were lost")


if __name__ == "__main__":
    main()
