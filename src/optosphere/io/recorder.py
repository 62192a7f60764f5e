"""Recording a link stream: durable files, the live port reader, and replay of a raw capture.

A recording folder holds (docs/link.md, "Recording folder"):

``raw.bin``          the bytes exactly as received (for replay and for debugging a decoder)
``raw-events.csv``   where in ``raw.bin`` the link came up, went down, or bytes were dropped
``log.csv``          the sensor log (docs/conventions.md §3): ``t``, ``<s>_dx``, ``<s>_dy``, ``<s>_squal``
``attitude.csv``     the live attitude (when an attitude sink is given)
``gaps.csv``         every gap: frames lost by sequence number, reconnects, resets
``summary.json``     frames, lost, CRC failures, resyncs, reconnects, times
``layout.toml``      the layout the recording was made with

Durability: every file but the summary is only ever appended, in whole lines, with one
``os.write`` per flush; :class:`Processor` flushes whenever it is given data and the live loop
at least every 50 ms, and syncs to disk (``fsync``) at least every second.  The summary is
replaced atomically.  A ``kill -9`` therefore leaves whole lines followed at most by one partial
last line, which :func:`~optosphere.io.read_log` skips with a warning.

The port reader (:class:`PortReader`) only reads and queues: it never touches the disk, so a
slow disk cannot stall the port; if the queue exceeds its bound, the reader drops the bytes,
counts them, and the drop is recorded (``raw-events.csv``, summary).

:func:`replay` runs a raw capture and its events through the same :class:`Processor`, so it
writes the same files, byte for byte.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._csv import _format_rows, atomic_write_text
from .assembly import Assembler, LinkMismatch, Rows
from .link import REC_HEADER, REC_VERSION, VERSION, Decoder, PyDecoder, available, layout_id

__all__ = ["Processor", "Recording", "PortReader", "open_port", "probe", "replay", "events_path", "RAW_NAME",
           "LinkMismatch"]

RAW_NAME, LOG_NAME, ATTITUDE_NAME, GAPS_NAME = "raw.bin", "log.csv", "attitude.csv", "gaps.csv"
SUMMARY_NAME, LAYOUT_NAME = "summary.json", "layout.toml"
OUTPUTS = (RAW_NAME, "raw-events.csv", LOG_NAME, ATTITUDE_NAME, GAPS_NAME, SUMMARY_NAME, LAYOUT_NAME)


def events_path(raw: Path) -> Path:
    """The events file of a raw capture: ``raw.bin`` -> ``raw-events.csv``."""
    raw = Path(raw)
    return raw.with_name(f"{raw.stem}-events.csv")


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="microseconds")


class _Appender:
    """A file only ever appended to, in whole lines: one ``os.write`` per flush."""

    def __init__(self, path: Path, head: bytes = b""):
        self.path = path
        self.head = head
        self.fd: int | None = None
        self.parts: list[bytes] = []
        self.dirty = False

    def write(self, data: bytes) -> None:
        if data:
            self.parts.append(data)

    def flush(self) -> None:
        if not self.parts:
            return
        if self.fd is None:  # created with its first content: an existing file always has a row
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o666)
            self.parts.insert(0, self.head)
        data = b"".join(self.parts)
        self.parts = []
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.dirty = True

    def sync(self) -> None:
        if self.fd is not None and self.dirty:
            os.fsync(self.fd)
            self.dirty = False

    def close(self) -> None:
        self.flush()
        self.sync()
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class Recording:
    """The files of one recording folder (see the module's docstring)."""

    def __init__(self, out_dir: Path, layout, attitude_columns=None):
        self.dir = Path(out_dir)
        names = layout.names
        log_cols = ["t"] + [f"{s}_{a}" for s in names for a in ("dx", "dy")] + [f"{s}_squal" for s in names]
        self.log_decimals = [9] + [0] * (3 * len(names))
        self.raw = _Appender(self.dir / RAW_NAME)
        self.events = _Appender(self.dir / "raw-events.csv", b"offset,host_time,event,value\n")
        self.log = _Appender(self.dir / LOG_NAME, (",".join(log_cols) + "\n").encode())
        self.gaps = _Appender(self.dir / GAPS_NAME, b"t,seq,frames_lost,kind\n")
        self.attitude = None
        if attitude_columns is not None:
            cols, self.att_decimals = attitude_columns
            self.attitude = _Appender(self.dir / ATTITUDE_NAME, (",".join(cols) + "\n").encode())
        self.files = [f for f in (self.raw, self.events, self.log, self.gaps, self.attitude) if f is not None]

    def log_rows(self, rows: Rows) -> None:
        k = len(rows)
        data = np.hstack([rows.t[:, None], rows.counts.reshape(k, -1), rows.squal])
        self.log.write(_format_rows(data, self.log_decimals))

    def attitude_rows(self, data: np.ndarray) -> None:
        self.attitude.write(_format_rows(data, self.att_decimals))

    def flush(self) -> None:
        for f in self.files:
            f.flush()

    def sync(self) -> None:
        for f in self.files:
            f.sync()

    def close(self) -> None:
        for f in self.files:
            f.close()
        try:  # the folder's entries themselves
            fd = os.open(self.dir, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass


class Processor:
    """Bytes and link events -> a recording folder: decode, assemble, write.

    Parameters
    ----------
    layout : Layout
    out_dir : path of the folder (must exist, empty)
    attitude : object, optional
        A live attitude sink with ``columns``, ``decimals`` and ``rows(Rows) -> (k, ncols)``
        (:class:`optosphere.estimation.live.LiveAttitude`).
    layout_name : str
        The layout file, for messages.
    """

    def __init__(self, layout, out_dir, attitude=None, layout_name: str = "the layout", backend: str = "auto"):
        self.layout = layout
        n = layout.n_sensors
        self.decoder = Decoder(n) if (backend == "c" or (backend == "auto" and available())) else PyDecoder(n)
        self.asm = Assembler(n, layout_id(layout.names), layout_name)
        self.attitude = attitude
        cols = None if attitude is None else (attitude.columns, attitude.decimals)
        self.files = Recording(Path(out_dir), layout, cols)
        layout.to_toml(Path(out_dir) / LAYOUT_NAME)
        self.offset = 0
        self.source: str | None = None
        self.t_start: float | None = None
        self.t_end: float | None = None
        self.down_since: float | None = None
        self.queue_dropped = 0
        self.complete = False
        self.t_first: float | None = None
        self.t_last: float | None = None

    # ------------------------------------------------------------------ events

    def _event(self, host_time: float, kind: str, value="") -> float:
        # Host times as the events file holds them (us), so that replay computes the same summary.
        host_time = float(f"{host_time:.6f}")
        self.files.events.write(f"{self.offset},{host_time:.6f},{kind},{value}\n".encode())
        return host_time

    def connect(self, host_time: float, source: str) -> None:
        """The link came up (``source``: the port or URL)."""
        host_time = self._event(host_time, "connect", source)
        if self.t_start is None:
            self.t_start, self.source = host_time, source
        gap = None if self.down_since is None else host_time - self.down_since
        self.down_since = None
        self.decoder.reset()
        self.asm.connect(gap)

    def disconnect(self, host_time: float, why: str = "") -> None:
        self.down_since = self._event(host_time, "disconnect", why.replace(",", ";").replace("\n", " ")[:200])

    def drop(self, host_time: float, n_bytes: int) -> None:
        """The reader dropped ``n_bytes`` (its queue was full): they are not in raw.bin."""
        self._event(host_time, "drop", n_bytes)
        self.queue_dropped += n_bytes

    def data(self, chunk: bytes) -> int:
        """Bytes as received; returns the log rows they completed."""
        if not chunk:
            return 0
        self.files.raw.write(bytes(chunk))
        self.offset += len(chunk)
        rows = self.asm.feed(self.decoder.feed(chunk))
        for g in self.asm.take_gaps():
            self.files.gaps.write(f"{g.t_s:.9f},{g.seq},{g.lost},{g.kind}\n".encode())
        if len(rows):
            if self.t_first is None:
                self.t_first = float(rows.t[0])
            self.t_last = float(rows.t[-1])
            self.files.log_rows(rows)
            if self.attitude is not None:
                self.files.attitude_rows(self.attitude.rows(rows))
        return len(rows)

    def end(self, host_time: float) -> None:
        self.t_end = self._event(host_time, "end")
        self.complete = True

    # ------------------------------------------------------------------ files

    def flush(self) -> None:
        self.files.flush()

    def sync(self, host_time: float | None = None) -> None:
        """fsync the appended files and rewrite the summary (atomically)."""
        self.files.flush()
        self.files.sync()
        self.write_summary(host_time)

    def close(self) -> None:
        self.files.close()
        self.write_summary()

    def summary(self, host_time: float | None = None) -> dict:
        st = self.decoder.stats
        c = self.asm.c
        end = self.t_end if self.t_end is not None else host_time
        return {
            "protocol_version": VERSION,
            "source": self.source,
            "n_sensors": self.layout.n_sensors,
            "sensors": list(self.layout.names),
            "rate_hz": None if self.asm.rate_mhz is None else self.asm.rate_mhz / 1000.0,
            "boot_id": None if self.asm.boot_id is None else f"{self.asm.boot_id:08x}",
            "started": _iso(self.t_start),
            "ended": _iso(end),
            "duration_s": None if (end is None or self.t_start is None) else round(end - self.t_start, 6),
            "t_first_s": self.t_first,
            "t_last_s": self.t_last,
            "bytes": self.offset,
            "frames": c.frames,
            "rows": c.rows,
            "headers": c.headers,
            "lost": c.lost,
            "duplicates": c.duplicates,
            "crc_errors": st["crc_errors"],
            "cobs_errors": st["cobs_errors"],
            "format_errors": st["format_errors"],
            "overflows": st["overflows"],
            "resyncs": st["resyncs"],
            "reconnects": c.reconnects,
            "resets": c.resets,
            "joined_at_seq": c.joined_at_seq,
            "queue_dropped_bytes": self.queue_dropped,
            "complete": self.complete,
        }

    def write_summary(self, host_time: float | None = None) -> None:
        # Durable: the summary is what tells a user after a power cut how much was recorded.
        atomic_write_text(self.files.dir / SUMMARY_NAME, json.dumps(self.summary(host_time), indent=1) + "\n",
                          durable=True)


# ---------------------------------------------------------------------- the live port


def open_port(url: str):
    """Open a serial port or pyserial URL (``/dev/ttyACM0``, ``COM3``, ``socket://``,
    ``rfc2217://``); InputError with what to check if it cannot be opened.

    The port is non-blocking (timeout 0): a read then makes at most one system call and
    returns what has arrived.  (With a timeout, pyserial's socket and serial reads loop, and
    an end of stream in the loop raises and discards the bytes already read.)"""
    try:
        import serial
    except ImportError:
        raise InputError("recording needs pyserial: pip install 'optosphere[serial]'") from None
    try:
        port = serial.serial_for_url(url, timeout=0, do_not_open=True)
        # pyserial empties the input buffer on open (socket:// and POSIX ports): bytes already
        # received would be lost, the header of a reconnected device among them.
        port.reset_input_buffer = port._reset_input_buffer = lambda: None
        port.open()
        return port
    except (serial.SerialException, OSError, ValueError) as exc:
        hint = ("is the instrument plugged in and the name right? on Linux, is your user in the dialout group?"
                if "://" not in url else "is the emulator or device server running at that address?")
        msg = str(exc).replace("\n", " ")
        raise InputError(f"cannot open {url}: {msg} ({hint})") from None


def _serial_errors():
    import serial

    return (serial.SerialException, OSError)


def probe(port, url: str, layout, layout_name: str, timeout_s: float = 5.0) -> bytes:
    """Read from ``port`` until a header frame arrives and check it against ``layout``.

    Returns the bytes read (they belong to the recording).  Raises :class:`LinkMismatch`
    for another protocol version or a header that does not match the layout, and
    InputError if no header comes within ``timeout_s``.
    """
    dec = Decoder(layout.n_sensors) if available() else PyDecoder(layout.n_sensors)
    check = Assembler(layout.n_sensors, layout_id(layout.names), layout_name)
    got = bytearray()
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            chunk = port.read(1 << 16)
        except _serial_errors() as exc:
            raise InputError(f"{url} failed while waiting for the first header: {exc}") from None
        if not chunk:
            time.sleep(0.002)
            continue
        got += chunk
        recs = dec.feed(chunk)
        control = recs[np.isin(recs[:, 0], (REC_HEADER, REC_VERSION))] if len(recs) else recs
        if len(control):
            check.feed(control[:1])  # raises LinkMismatch for a wrong version, count or identifier
            return bytes(got)
    what = f"{len(got)} bytes, none a link frame" if got and dec.stats["data"] == 0 else \
        "data frames but no header" if got else "nothing"
    raise InputError(f"no header frame from {url} within {timeout_s:g} s (received {what}): is this an optosphere "
                     f"link device (protocol version {VERSION}), and is it streaming?")


class PortReader(threading.Thread):
    """Reads the port into a bounded queue; on an error it reopens the port until told to stop.

    Items put: ``("data", host_time, bytes)``, ``("drop", host_time, n_bytes)``,
    ``("disconnect", host_time, why)``, ``("connect", host_time, url)``.
    """

    def __init__(self, port, url: str, max_queued_bytes: int = 64 << 20, reopen_every_s: float = 0.1):
        super().__init__(name="optosphere-port-reader", daemon=True)
        self.port = port
        self.url = url
        self.q: queue.Queue = queue.Queue()
        self.max_bytes = max_queued_bytes
        self.queued = 0
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.reopen_every_s = reopen_every_s
        self.dropped = 0
        self.last_data = time.monotonic()

    def taken(self, n: int) -> None:
        """The consumer took ``n`` bytes off the queue."""
        with self.lock:
            self.queued -= n

    def run(self) -> None:
        errors = _serial_errors()
        pending_drop = 0
        while not self.stop_event.is_set():
            if self.port is None:
                try:
                    self.port = open_port(self.url)
                except InputError:
                    self.stop_event.wait(self.reopen_every_s)
                    continue
                self.q.put(("connect", time.time(), self.url))
            try:
                chunk = self.port.read(1 << 16)
            except errors as exc:
                self.q.put(("disconnect", time.time(), str(exc)))
                try:
                    self.port.close()
                except errors:
                    pass
                self.port = None
                continue
            if not chunk:
                time.sleep(0.002)
                continue
            self.last_data = time.monotonic()
            with self.lock:
                room = self.queued + len(chunk) <= self.max_bytes
                if room:
                    self.queued += len(chunk)
            if room:
                if pending_drop:
                    self.q.put(("drop", time.time(), pending_drop))
                    pending_drop = 0
                self.q.put(("data", time.time(), chunk))
            else:
                pending_drop += len(chunk)
                self.dropped += len(chunk)
        if pending_drop:
            self.q.put(("drop", time.time(), pending_drop))
        if self.port is not None:
            try:
                self.port.close()
            except errors:
                pass


# ---------------------------------------------------------------------- replay


def read_events(path: Path) -> list[tuple[int, float, str, str]]:
    """The events of a raw capture (a partial last line, from a kill, is skipped)."""
    out = []
    try:
        text = path.read_text("utf-8", errors="replace")
    except FileNotFoundError:
        return out
    lines = text.split("\n")
    if lines and lines[-1] != "":
        lines = lines[:-1]  # no newline at the end: cut short
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split(",", 3)
        try:
            out.append((int(parts[0]), float(parts[1]), parts[2], parts[3] if len(parts) > 3 else ""))
        except (ValueError, IndexError):
            raise InputError("not an events line (offset,host_time,event,value)", path=path, row=k) from None
    return out


def replay(raw_path, layout, out_dir, attitude=None, layout_name: str = "the layout", chunk: int = 1 << 16) -> Processor:
    """Run a raw capture (and its events file, if there) into ``out_dir``: the files ``record``
    wrote, byte for byte (without the events file: one connection from the start)."""
    raw_path = Path(raw_path)
    try:
        raw = raw_path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path=raw_path) from None
    events = read_events(events_path(raw_path))
    if not events:
        events = [(0, 0.0, "connect", str(raw_path))]
    proc = Processor(layout, out_dir, attitude, layout_name)
    pos = 0
    ended = False
    for offset, host_time, kind, value in events:
        offset = min(offset, len(raw))
        while pos < offset:
            step = min(chunk, offset - pos)
            proc.data(raw[pos : pos + step])
            pos += step
        if kind == "connect":
            proc.connect(host_time, value)
        elif kind == "disconnect":
            proc.disconnect(host_time, value)
        elif kind == "drop":
            proc.drop(host_time, int(value))
        elif kind == "end":
            proc.end(host_time)
            ended = True
    while pos < len(raw):
        proc.data(raw[pos : pos + chunk])
        pos += chunk
    if not ended:
        proc.t_end = events[-1][1] if events else None
    proc.close()
    return proc
