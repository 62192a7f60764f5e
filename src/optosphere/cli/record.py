"""``optosphere record``: record an instrument's link stream durably, with the live attitude."""

from __future__ import annotations

import queue
import signal
import sys
import time
from pathlib import Path

from ..errors import InputError
from ._common import EXIT_OK, add_out, add_verbosity, load_layout, positive


def add_parser(sub):
    r = sub.add_parser(
        "record", help="record from an instrument (serial port or URL): raw bytes, log, live attitude",
        description="Read link frames (docs/link.md) from SOURCE, a serial port (/dev/ttyACM0, COM3) or a pyserial "
                    "URL (socket://127.0.0.1:7000, rfc2217://...), and write into DIR: raw.bin (the bytes as received) "
                    "and raw-events.csv, log.csv (the sensor log), attitude.csv (the live attitude, fault monitor on), "
                    "gaps.csv and summary.json. Files are flushed every 50 ms and synced every second. Reconnects "
                    "when the device disappears. Ctrl-C ends it.")
    r.add_argument("source", metavar="SOURCE", help="serial port or pyserial URL")
    r.add_argument("--layout", required=True, metavar="L.toml", help="the instrument (docs/conventions.md §3.1)")
    add_out(r, "DIR", "a new (or empty) folder")
    r.add_argument("--duration", type=positive, default=None, metavar="S", help="stop after S seconds")
    r.add_argument("--idle-exit", type=positive, default=None, metavar="S",
                   help="stop when nothing arrived for S seconds (default: keep waiting and reconnecting)")
    r.add_argument("--header-timeout", type=positive, default=5.0, metavar="S",
                   help="how long to wait for the device's first header (default 5)")
    r.add_argument("--no-monitor", action="store_true", help="live attitude without the fault monitor")
    add_verbosity(r)
    return r


def check_new_folder(path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError("--out must be a folder; this is a file", path=out)
    if out.is_dir() and any(out.iterdir()):
        raise InputError("--out already has files; record into a new or empty folder (nothing is overwritten)",
                         path=out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.exists():
        raise InputError("the folder to create --out in does not exist", path=parent)
    return out


def _attitude(layout, a):
    import warnings

    from ..estimation.live import LiveAttitude

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the redundancy warning: said once by the monitor's summary
        return LiveAttitude(layout, monitor=not a.no_monitor)


class _Status:
    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.t_last = time.monotonic()
        self.frames_last = 0
        self.every = 0.5 if self.tty else 10.0

    def maybe(self, proc, attitude, reader, force: bool = False):
        now = time.monotonic()
        if self.quiet or (not force and now - self.t_last < self.every):
            return
        c = proc.asm.c
        rate = (c.frames - self.frames_last) / max(now - self.t_last, 1e-9)
        self.t_last, self.frames_last = now, c.frames
        st = proc.decoder.stats
        line = (f"{rate:7.0f} frames/s, {c.frames} frames, lost {c.lost}, CRC errors {st['crc_errors']}, "
                f"reconnects {c.reconnects}, {attitude.status()}")
        if reader.dropped:
            line += f", DISK TOO SLOW: {reader.dropped} bytes dropped"
        print(("\r" + line + "\033[K") if self.tty else line, end="" if self.tty else "\n", file=sys.stderr,
              flush=True)


def run(a) -> int:
    from ..io.recorder import PortReader, Processor, open_port, probe

    layout = load_layout(a.layout)
    out = check_new_folder(a.out)
    port = open_port(a.source)
    t0 = time.time()
    try:
        first = probe(port, a.source, layout, a.layout, a.header_timeout)
    except BaseException:
        port.close()
        raise
    out.mkdir(exist_ok=True)
    attitude = _attitude(layout, a)
    proc = Processor(layout, out, attitude, layout_name=a.layout)
    proc.connect(t0, a.source)
    reader = PortReader(port, a.source)
    status = _Status(a.quiet)
    old_term = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    failure = None
    try:
        proc.data(first)
        reader.start()
        t_sync = time.monotonic()
        t_stop = None if a.duration is None else time.monotonic() + a.duration
        while True:
            try:
                item = reader.q.get(timeout=0.05)
                t_budget = time.monotonic() + 0.05
                while True:
                    _handle(proc, reader, item)
                    if time.monotonic() > t_budget:
                        break
                    item = reader.q.get_nowait()
            except queue.Empty:
                pass
            proc.flush()
            now = time.monotonic()
            if now - t_sync >= 0.5:
                proc.sync(time.time())
                t_sync = now
            status.maybe(proc, attitude, reader)
            if t_stop is not None and now >= t_stop:
                break
            if a.idle_exit is not None and now - reader.last_data > a.idle_exit and reader.q.empty():
                break
    except KeyboardInterrupt:
        pass
    except InputError as exc:  # e.g. another device plugged in mid-recording
        failure = exc
    finally:
        signal.signal(signal.SIGTERM, old_term)
        reader.stop_event.set()
        if reader.is_alive():
            reader.join(2.0)
        if failure is None:
            try:
                while True:
                    _handle(proc, reader, reader.q.get_nowait())
            except (queue.Empty, InputError):
                pass
        proc.end(time.time())
        proc.close()
    if failure is not None:
        raise InputError(f"{failure} (the recording so far is in {out}/)")
    status.maybe(proc, attitude, reader, force=True)
    if status.tty and not a.quiet:
        print(file=sys.stderr)
    s = proc.summary()
    print(f"{s['rows']} rows of {layout.n_sensors} sensors -> {out}/; {s['frames']} frames, lost {s['lost']}, "
          f"CRC errors {s['crc_errors']}, resyncs {s['resyncs']}, reconnects {s['reconnects']}, resets {s['resets']}"
          + (f", {s['queue_dropped_bytes']} bytes dropped (disk too slow)" if s["queue_dropped_bytes"] else ""),
          flush=True)
    return EXIT_OK


def _handle(proc, reader, item) -> None:
    kind, host_time, value = item
    if kind == "data":
        reader.taken(len(value))
        proc.data(value)
    elif kind == "connect":
        proc.connect(host_time, value)
    elif kind == "disconnect":
        proc.disconnect(host_time, value)
    elif kind == "drop":
        proc.drop(host_time, value)
