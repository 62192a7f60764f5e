"""An instrument emulator: a simulated run streamed as link frames (docs/link.md), with link faults.

The emulated instrument does what firmware does: it keeps running totals of each sensor's
counts (whole counts; the sub-count remainder stays in the sensor, as ``simulate(rounding=True)``
models), and sends a data frame per sample interval with the totals, the surface quality and
the status bits, plus a header at start, periodically and after every reconnection.

:meth:`Emulator.instrument_log` is the log the instrument measured (every interval, integer
counts): what a perfect link would deliver, row for row.  Link faults (:class:`LinkFaults`) are
drawn per frame from a seeded generator and recorded (:attr:`Emulator.fault_log`).

Transports: :class:`TcpLink` (a TCP server, one client at a time; pyserial opens it as
``socket://HOST:PORT``) and :class:`PtyLink` (a pseudo-terminal behind a fixed symlink, which
pyserial opens like a serial port; a disconnection replaces the pty).
"""

from __future__ import annotations

import os
import secrets
import socket
import time
import tty
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.layout import Layout
from ..io.link import HF_SQUAL, ST_LIFT, ST_SQUAL, ST_VALID, encode_data, encode_header, layout_id
from ..io.log import Log
from .faults import NOMINAL_SQUAL

__all__ = ["LinkFaults", "Emulator", "TcpLink", "PtyLink", "LinkClosed"]


class LinkClosed(Exception):
    """The other end went away."""


@dataclass(frozen=True)
class LinkFaults:
    """Link faults, each a probability per data frame (0..1), and disconnections.

    drop : the frame is not sent
    flip : 1 to 3 random bits of the frame's bytes are flipped (delimiter included)
    garbage : 1 to 64 random bytes are sent before the frame (no delimiter: usually the frame is lost too)
    truncate : the frame is cut at a random byte; its delimiter is sent
    disconnect_every_s : the link goes down every so many seconds of sensor time (0: never)
    down_frames : frames the instrument measures while the link is down (they are never sent)
    seed : of the generator drawing the faults
    """

    drop: float = 0.0
    flip: float = 0.0
    garbage: float = 0.0
    truncate: float = 0.0
    disconnect_every_s: float = 0.0
    down_frames: int = 10
    seed: int = 0

    def __post_init__(self):
        for name in ("drop", "flip", "garbage", "truncate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"link fault {name} must be a probability in [0, 1], got {v}")
        if self.disconnect_every_s < 0 or self.down_frames < 0:
            raise ValueError("disconnect_every_s and down_frames must be >= 0")


class Emulator:
    """Link frames of an instrument that measured ``log``.

    Parameters
    ----------
    log : Log
        What the sensors measured (counts may be fractional: the instrument reports whole
        counts of the running sums); NaN = no valid reading (status LIFT, totals unchanged).
    layout : Layout
        Names (the header's layout identifier) and the number of sensors.
    faults : LinkFaults
    header_every : int, optional
        Data frames between headers (default: one second's worth).
    boot_id : int, optional
        The header's boot identifier (default random).
    """

    def __init__(self, log: Log, layout: Layout, faults: LinkFaults | None = None, header_every: int | None = None,
                 boot_id: int | None = None):
        self.layout = layout
        self.n = layout.n_sensors
        self.t_us = np.round(log.t * 1e6).astype(np.int64)
        if np.any(np.diff(self.t_us) < 1) or self.t_us[0] < 1:
            raise ValueError("the log's intervals must be at least 1 us")
        dt = np.diff(self.t_us, prepend=0)
        self.rate_mhz = int(round(1e9 / float(np.median(dt))))
        self.header_every = header_every or max(1, int(round(self.rate_mhz / 1000.0)))
        valid = ~np.isnan(log.counts[:, :, 0])
        c = np.where(valid[:, :, None], log.counts, 0.0)
        totals = np.round(np.cumsum(c, axis=0)).astype(np.int64)
        self.totals = totals
        deltas = np.diff(totals, axis=0, prepend=np.zeros((1, self.n, 2), np.int64)).astype(float)
        deltas[~valid] = np.nan
        q = np.full(valid.shape, NOMINAL_SQUAL) if log.squal is None else np.nan_to_num(log.squal, nan=0.0)
        q = np.clip(np.round(q), 0, 255)
        self.squal = np.where(valid, q, 0).astype(np.uint8)
        self.status = np.where(valid, ST_VALID | ST_SQUAL, ST_LIFT).astype(np.uint8)
        #: The log as the instrument reports it (integer counts, squal where valid).
        self.instrument_log = Log(self.t_us / 1e6, deltas, np.where(valid, q, np.nan), layout.names)
        self.faults = faults or LinkFaults()
        self.rng = np.random.default_rng(self.faults.seed)
        self.boot_id = secrets.randbits(32) if boot_id is None else boot_id
        self.layout_id = layout_id(layout.names)
        #: (seq, kind) of every fault injected: drop, flip, garbage, truncate, down.
        self.fault_log: list[tuple[int, str]] = []
        self.sent = 0

    def __len__(self) -> int:
        return len(self.t_us)

    def header(self, next_seq: int) -> bytes:
        return encode_header(self.n, self.rate_mhz, self.layout_id, self.boot_id, next_seq, HF_SQUAL)

    def frames(self, start: int, stop: int) -> bytes:
        """Data frames ``start .. stop - 1`` on the wire, with headers every ``header_every``
        frames and the link faults drawn for them."""
        wire, ends = encode_data(start, self.t_us[start:stop], self.totals[start:stop], self.squal[start:stop],
                                 self.status[start:stop])
        starts = np.concatenate([[0], ends[:-1]])
        f = self.faults
        k = stop - start
        r = self.rng
        drop = r.random(k) < f.drop if f.drop else np.zeros(k, bool)
        flip = r.random(k) < f.flip if f.flip else np.zeros(k, bool)
        garb = r.random(k) < f.garbage if f.garbage else np.zeros(k, bool)
        trunc = r.random(k) < f.truncate if f.truncate else np.zeros(k, bool)
        heads = [j for j in range(k) if (start + j) % self.header_every == 0]
        if not (drop.any() or flip.any() or garb.any() or trunc.any() or heads):
            return wire.tobytes()
        out = []
        for j in range(k):
            seq = start + j
            if seq % self.header_every == 0:
                out.append(self.header(seq))
            if drop[j]:
                self.fault_log.append((seq, "drop"))
                continue
            frame = wire[starts[j] : ends[j]]
            if garb[j]:
                self.fault_log.append((seq, "garbage"))
                out.append(r.integers(0, 256, int(r.integers(1, 65)), dtype=np.uint8).tobytes())
            if flip[j]:
                self.fault_log.append((seq, "flip"))
                frame = frame.copy()
                for _ in range(int(r.integers(1, 4))):
                    frame[r.integers(0, len(frame))] ^= np.uint8(1 << int(r.integers(0, 8)))
            if trunc[j]:
                self.fault_log.append((seq, "truncate"))
                frame = np.concatenate([frame[: int(r.integers(1, len(frame) - 1))], [0]]).astype(np.uint8)
            out.append(frame.tobytes())
        return b"".join(out)

    def stream(self, link, realtime: bool = True, chunk_s: float = 0.005, progress=None, stop=None) -> None:
        """Send every frame through ``link`` (``write(bytes)``, ``reopen()``), in real time
        (paced by the sensor timestamps) or as fast as the reader takes them; ``stop`` (a
        threading.Event) ends it early."""
        n = len(self)
        f = self.faults
        stop_event = stop
        link.stop = stop
        down_at = set()
        if f.disconnect_every_s > 0:
            period = f.disconnect_every_s * 1e6
            marks = np.arange(period, self.t_us[-1], period)
            down_at = set(np.searchsorted(self.t_us, marks).tolist())
        k = 0
        link.write(b"\x00" + self.header(0))
        t0 = time.monotonic()
        t_origin = 0
        batch = max(1, int(round(self.rate_mhz / 1000.0 * chunk_s)))
        while k < n and not (stop_event is not None and stop_event.is_set()):
            stop = min(n, k + batch)
            nxt = [d for d in down_at if k < d < stop]
            if nxt:
                stop = min(nxt)
            if realtime:
                due = t0 + (self.t_us[stop - 1] - t_origin) / 1e6
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            data = self.frames(k, stop)
            try:
                link.write(data)
            except LinkClosed:  # the reader left: wait for the next one, then go on
                try:
                    link.reopen()
                    link.write(b"\x00" + self.header(stop))
                except LinkClosed:
                    break  # told to stop while waiting
            self.sent = stop
            k = stop
            if progress:
                progress(k, n)
            if k in down_at and k < n:
                link.drain()  # what was sent arrives; only the frames measured while down are lost
                link.close()
                lost = min(f.down_frames, n - k)
                self.fault_log.extend((s, "down") for s in range(k, k + lost))
                k += lost
                if realtime:
                    time.sleep(lost * 1e9 / self.rate_mhz / 1e6)
                try:
                    link.reopen()
                    link.write(b"\x00" + self.header(k))
                except LinkClosed:
                    break
        try:
            link.write(self.header(n))
        except LinkClosed:
            pass


class TcpLink:
    """A TCP server for one client at a time (``socket://HOST:PORT`` for pyserial)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.server = socket.create_server((host, port))
        self.host, self.port = self.server.getsockname()[:2]
        self.conn: socket.socket | None = None

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    stop = None  # a threading.Event: give up waiting for a client

    def accept(self) -> None:
        self.server.settimeout(0.2)
        while True:
            try:
                self.conn, _ = self.server.accept()
                break
            except (socket.timeout, TimeoutError):
                if self.stop is not None and self.stop.is_set():
                    raise LinkClosed("stopped") from None
        self.conn.settimeout(None)
        self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def write(self, data: bytes) -> None:
        if self.conn is None:
            self.accept()
        try:
            self.conn.sendall(data)
        except OSError as exc:
            self.close()
            raise LinkClosed(str(exc)) from None

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.conn.close()
            self.conn = None

    def reopen(self) -> None:
        self.close()
        self.accept()

    def drain(self) -> None:
        pass  # a TCP close delivers what was sent

    def finish(self, linger_s: float = 0.2) -> None:
        time.sleep(linger_s)
        self.close()
        self.server.close()


class PtyLink:
    """A pseudo-terminal behind the symlink ``path`` (pyserial opens it like a serial port).

    A disconnection closes the pty (the reader's next read fails, as when a USB device is
    unplugged) and makes a new one behind the same path."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.master: int | None = None
        self.slave: int | None = None
        self._open()

    def _open(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # bytes as they are: no newline translation, no echo
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}")
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.path)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except OSError as exc:
                raise LinkClosed(str(exc)) from None
            view = view[n:]

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None

    def reopen(self) -> None:
        self.close()
        self._open()

    def pending(self) -> int:
        """Bytes written that the reader has not read yet."""
        import fcntl
        import struct
        import termios

        try:
            return struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]
        except OSError:
            return 0

    def drain(self, timeout_s: float = 5.0) -> None:
        """Wait (a while) until the reader has read what is in the pty's buffer."""
        t_end = time.monotonic() + timeout_s
        while self.pending() > 0 and time.monotonic() < t_end:
            time.sleep(0.005)
        time.sleep(0.02)

    def finish(self, linger_s: float = 5.0) -> None:
        # Closing discards what is in the pty's buffer.
        self.drain(linger_s)
        self.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass
