"""The link protocol (docs/link.md): frame encoding and a streaming decoder.

The C codec (``csrc/osp_link.c``, compiled into :mod:`optosphere.io._link`) is what the host
uses; the pure-Python functions here are the readable reference it is tested against
(``tests/test_link.py``) and the fallback of a source checkout without a build.

Decoded frames come out as rows of ``uint32`` (``width`` values each), see :data:`REC_DATA`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

try:
    from . import _link
except ImportError:  # pragma: no cover - a source checkout without a build
    _link = None

__all__ = ["VERSION", "TYPE_HEADER", "TYPE_DATA", "ST_VALID", "ST_LIFT", "ST_OVERFLOW", "ST_NO_SENSOR", "ST_SQUAL",
           "HF_SQUAL", "MAX_SENSORS", "REC_HEADER", "REC_DATA", "REC_VERSION", "REC_TOO_WIDE", "crc32c", "layout_id",
           "cobs_encode", "cobs_decode", "encode_header", "encode_data", "Decoder", "PyDecoder", "record_width",
           "frame_len", "available"]

VERSION = 1
TYPE_HEADER, TYPE_DATA = 1, 2
HEADER_LEN = 20
SENSOR_LEN = 10
ST_VALID, ST_LIFT, ST_OVERFLOW, ST_NO_SENSOR, ST_SQUAL = 0x01, 0x02, 0x04, 0x08, 0x10
HF_SQUAL = 0x01
#: Most sensors a data frame carries in this build (OSP_LINK_MAX_SENSORS).
MAX_SENSORS = 32
#: Decoded row kinds (first value of a row).
REC_HEADER, REC_DATA, REC_VERSION, REC_TOO_WIDE = 1, 2, 3, 4
STAT_NAMES = ("bytes", "headers", "data", "crc_errors", "cobs_errors", "format_errors", "overflows",
              "version_errors", "resyncs", "pending")


def available() -> bool:
    """True if the C codec is built."""
    return _link is not None


def data_len(n_sensors: int) -> int:
    return 10 + SENSOR_LEN * n_sensors


def frame_len_max(n_sensors: int) -> int:
    """Longest wire frame of ``n_sensors`` sensors, bytes (COBS overhead and delimiter included)."""
    m = data_len(n_sensors) + 4
    return m + m // 254 + 2


def frame_len(n_sensors: int) -> int:
    """Upper bound used for buffers: the longest frame of the build."""
    return frame_len_max(MAX_SENSORS)


def record_width(n_sensors: int) -> int:
    """Values per decoded row for frames of ``n_sensors`` sensors."""
    return max(8, 4 + 4 * n_sensors)


# ---------------------------------------------------------------------- CRC, COBS (reference)


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ (0x82F63B78 if c & 1 else 0)
        table.append(c)
    return table


_TABLE = _crc_table()


def py_crc32c(data: bytes, crc: int = 0) -> int:
    """CRC-32C of ``data`` continuing from ``crc`` (the reference; ``crc32c`` is the fast one)."""
    crc ^= 0xFFFFFFFF
    t = _TABLE
    for b in data:
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc ^ 0xFFFFFFFF


def crc32c(data: bytes, crc: int = 0) -> int:
    """CRC-32C (Castagnoli) of ``data``: ``crc32c(b"123456789") == 0xE3069283``."""
    return _link.crc32c(data, crc) if _link is not None else py_crc32c(bytes(data), crc)


def layout_id(names: Sequence[str]) -> int:
    """The layout identifier of a header: CRC-32C of the sensor names in frame order, each
    followed by a newline (``"s1\\ns2\\n..."``); 0 is reserved (not set) and becomes 1."""
    v = crc32c("".join(f"{n}\n" for n in names).encode("utf-8"))
    return v or 1


def cobs_encode(raw: bytes) -> bytes:
    """COBS encoding of ``raw`` (no zero byte in the result; the delimiter is not added)."""
    out = bytearray([0])
    code_at, code = 0, 1
    for b in raw:
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at, code = len(out), 1
                out.append(0)
    out[code_at] = code
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; None if ``enc`` is not a COBS encoding."""
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        i += 1
        if code == 0 or i + code - 1 > n:
            return None
        out += enc[i : i + code - 1]
        i += code - 1
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _frame(payload: bytes) -> bytes:
    return cobs_encode(payload + crc32c(payload).to_bytes(4, "little")) + b"\x00"


def py_encode_header(n_sensors: int, rate_mhz: int, layout: int, boot_id: int, next_seq: int, flags: int = HF_SQUAL,
                     version: int = VERSION) -> bytes:
    """A header frame on the wire (reference encoder)."""
    p = bytes([(version << 4) | TYPE_HEADER, n_sensors, flags, 0])
    p += b"".join(int(v).to_bytes(4, "little") for v in (rate_mhz, layout, boot_id, next_seq))
    return _frame(p)


def py_encode_data(seq: int, t_us: int, totals, squal, status) -> bytes:
    """A data frame on the wire (reference encoder): ``totals`` (N, 2) wrapping counters,
    ``squal`` and ``status`` (N,) bytes."""
    totals = np.asarray(totals, dtype=np.int64) & 0xFFFFFFFF
    n = len(totals)
    p = bytearray([(VERSION << 4) | TYPE_DATA, n])
    p += (seq & 0xFFFFFFFF).to_bytes(4, "little") + (t_us & 0xFFFFFFFF).to_bytes(4, "little")
    for i in range(n):
        p += int(totals[i, 0]).to_bytes(4, "little") + int(totals[i, 1]).to_bytes(4, "little")
        p += bytes([int(squal[i]), int(status[i])])
    return _frame(bytes(p))


# ---------------------------------------------------------------------- encoding (C)


def encode_header(n_sensors: int, rate_mhz: int, layout: int, boot_id: int, next_seq: int, flags: int = HF_SQUAL,
                  version: int = VERSION) -> bytes:
    """A header frame on the wire: COBS bytes and the 0x00 delimiter."""
    if _link is None:
        return py_encode_header(n_sensors, rate_mhz, layout, boot_id, next_seq, flags, version)
    return _link.encode_header(version, n_sensors, flags, rate_mhz & 0xFFFFFFFF, layout & 0xFFFFFFFF,
                               boot_id & 0xFFFFFFFF, next_seq & 0xFFFFFFFF)


def encode_data(seq0: int, t_us: np.ndarray, totals: np.ndarray, squal: np.ndarray,
                status: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive data frames ``seq0, seq0 + 1, ...`` on the wire.

    Parameters
    ----------
    seq0 : sequence number of the first frame
    t_us : (n,) sensor time of each frame, us (taken modulo 2^32)
    totals : (n, N, 2) running totals of dx, dy, counts (taken modulo 2^32)
    squal, status : (n, N) bytes

    Returns
    -------
    wire : (bytes,) uint8, the frames one after the other
    ends : (n,) int64, the end of each frame in ``wire``
    """
    t = (np.asarray(t_us, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint32)
    c = np.ascontiguousarray(np.asarray(totals, dtype=np.int64) & 0xFFFFFFFF, dtype=np.uint32)
    q = np.ascontiguousarray(squal, dtype=np.uint8)
    s = np.ascontiguousarray(status, dtype=np.uint8)
    n, N = c.shape[0], c.shape[1]
    if _link is None:
        frames = [py_encode_data(seq0 + k, int(t[k]), c[k], q[k], s[k]) for k in range(n)]
        ends = np.cumsum([len(f) for f in frames]).astype(np.int64)
        return np.frombuffer(b"".join(frames), dtype=np.uint8), ends
    out = np.empty(max(n, 1) * _link.MAX_FRAME, dtype=np.uint8)
    ends = np.empty(max(n, 1), dtype=np.uint32)
    used = _link.encode_data(seq0 & 0xFFFFFFFF, t, c, q, s, n, N, out, ends)
    return out[:used], ends[:n].astype(np.int64)


# ---------------------------------------------------------------------- decoding


class Decoder:
    """Streaming decoder (the C one): feed any bytes, get the frames they complete.

    Parameters
    ----------
    n_sensors : int
        Sensors of the frames expected; rows have :func:`record_width` values.  A data frame
        with more sensors gives a :data:`REC_TOO_WIDE` row.
    """

    def __init__(self, n_sensors: int):
        if _link is None:
            raise RuntimeError("optosphere.io._link is not built (pip install -e .); use PyDecoder")
        self.width = record_width(n_sensors)
        self._state = np.zeros((_link.decoder_size() + 7) // 8, dtype=np.uint64)
        self._state_bytes = self._state.view(np.uint8)[: _link.decoder_size()]
        _link.decoder_init(self._state_bytes)
        self._out = np.empty((4096, self.width), dtype=np.uint32)

    def reset(self) -> None:
        """Drop a partial frame (a new connection); the statistics are kept."""
        keep = self.stats
        _link.decoder_init(self._state_bytes)
        self._base = {k: v for k, v in keep.items() if k != "pending"}

    _base: dict = {}

    def feed(self, data) -> np.ndarray:
        """Rows (k, width) uint32 of the frames completed by ``data`` (bytes-like)."""
        mv = memoryview(data).cast("B")
        parts = []
        pos = 0
        while pos < len(mv):
            rows, used = _link.decode(self._state_bytes, mv[pos:], self._out, self.width, len(self._out))
            pos += used
            parts.append(self._out[:rows].copy())
        if not parts:
            return np.empty((0, self.width), dtype=np.uint32)
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    @property
    def stats(self) -> dict:
        """Counters: bytes, headers, data, crc_errors, cobs_errors, format_errors, overflows,
        version_errors, resyncs (all dropped stretches), pending (bytes of a partial frame)."""
        v = dict(zip(STAT_NAMES, _link.decoder_stats(self._state_bytes)))
        for k, b in self._base.items():
            v[k] += b
        return v


class PyDecoder:
    """The reference decoder in Python: same rows and counters as :class:`Decoder`."""

    def __init__(self, n_sensors: int):
        self.width = record_width(n_sensors)
        self.max_frame = frame_len_max(MAX_SENSORS)
        self._buf = bytearray()
        self._discarding = False
        self.stats = dict.fromkeys(STAT_NAMES, 0)

    def reset(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self.stats["pending"] = 0

    def _error(self, kind: str):
        self.stats[kind] += 1
        self.stats["resyncs"] += 1

    def _complete(self, enc: bytes):
        raw = cobs_decode(enc)
        if raw is None:
            return self._error("cobs_errors")
        if len(raw) < 6:
            return self._error("format_errors")
        body, crc = raw[:-4], int.from_bytes(raw[-4:], "little")
        if py_crc32c(body) != crc:
            return self._error("crc_errors")
        version, kind = body[0] >> 4, body[0] & 0xF
        row = np.zeros(self.width, dtype=np.uint32)
        if version != VERSION:
            self._error("version_errors")
            row[:2] = (REC_VERSION, version)
            return row
        u32 = lambda k: int.from_bytes(body[k : k + 4], "little")  # noqa: E731
        if kind == TYPE_HEADER:
            if len(body) != HEADER_LEN or body[1] == 0:
                return self._error("format_errors")
            self.stats["headers"] += 1
            row[:8] = (REC_HEADER, body[1], body[2], u32(4), u32(8), u32(12), u32(16), version)
            return row
        if kind == TYPE_DATA:
            n = body[1]
            if n == 0 or n > MAX_SENSORS or len(body) != data_len(n):
                return self._error("format_errors")
            self.stats["data"] += 1
            if 4 + 4 * n > self.width:
                row[:4] = (REC_TOO_WIDE, n, u32(2), u32(6))
                return row
            row[:4] = (REC_DATA, u32(2), u32(6), n)
            for i in range(n):
                q = 10 + SENSOR_LEN * i
                row[4 + 4 * i : 8 + 4 * i] = (u32(q), u32(q + 4), body[q + 8], body[q + 9])
            return row
        return self._error("format_errors")

    def feed(self, data) -> np.ndarray:
        rows = []
        data = bytes(data)
        self.stats["bytes"] += len(data)
        for b in data:
            if b == 0:
                if self._discarding:
                    self._discarding = False
                    self._buf = bytearray()
                    self._error("overflows")
                    continue
                if self._buf:
                    enc, self._buf = bytes(self._buf), bytearray()
                    r = self._complete(enc)
                    if r is not None:
                        rows.append(r)
                continue
            if self._discarding:
                continue
            if len(self._buf) >= self.max_frame - 1:
                self._discarding = True
                self._buf = bytearray()
                continue
            self._buf.append(b)
        self.stats["pending"] = len(self._buf)
        return np.array(rows, dtype=np.uint32).reshape(-1, self.width)
