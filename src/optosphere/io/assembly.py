"""Decoded link frames -> log rows: sequence numbers, wrapping totals and time, reconnects, resets.

The :class:`Assembler` turns the rows of :class:`~optosphere.io.link.Decoder` into the rows of a
sensor log (docs/conventions.md §3): ``t`` from the sensor-side timestamp (unwrapped modulo 2^32 us), counts as
the difference of consecutive running totals modulo 2^32 (a lost frame's counts are in the next
frame's difference: time resolution is lost, rotation is not), NaN where a sensor reported no
valid reading.  It counts what the link lost (by sequence number) and records every gap.

Rules (docs/link.md, "Host rules"):

- Nothing is written before a header has been seen on a connection: data frames that come
  first are held and then processed (the header says whether the instrument was reset).
- The first data frame of a recording gives a row only if it is the first after boot
  (``seq`` 0: its totals count from zero); otherwise it is the reference the next frame is
  differenced against.
- A frame whose ``seq`` or ``t_us`` does not advance (a duplicate, or one older than the last)
  is skipped and counted; no row is ever written twice.
- A header with a new ``boot_id`` (the instrument was reset) restarts the totals at zero; the
  time between the last frame and the reset is unknown, so ``t`` continues from the last row
  plus the host-measured gap, and the rotation during the reset is lost (a ``reset`` gap).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .link import REC_DATA, REC_HEADER, REC_TOO_WIDE, REC_VERSION, ST_SQUAL, ST_VALID, VERSION

__all__ = ["Assembler", "Rows", "LinkMismatch", "Gap"]

M32 = 1 << 32
HALF = 1 << 31
#: Data frames held while waiting for a connection's header before giving up.
MAX_PENDING = 1_000_000


class LinkMismatch(InputError):
    """The device's header does not match the layout, or it speaks another protocol version."""


@dataclass
class Rows:
    """Log rows: ``t`` (k,) s, ``counts`` (k, N, 2) float (NaN = no reading), ``squal`` (k, N)."""

    t: np.ndarray
    counts: np.ndarray
    squal: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class Gap:
    """A gap in the recording: before the row at ``t_s``, ``lost`` frames from ``seq`` on."""

    t_s: float
    seq: int
    lost: int
    kind: str  # "lost" (sequence gap), "reconnect" (the link was down), "reset" (the instrument restarted)


@dataclass
class _Counters:
    frames: int = 0
    rows: int = 0
    lost: int = 0
    duplicates: int = 0
    headers: int = 0
    reconnects: int = 0
    resets: int = 0
    joined_at_seq: int | None = None
    gaps: list = field(default_factory=list)


class Assembler:
    """Frames to log rows for a layout of ``n_sensors`` sensors.

    Parameters
    ----------
    n_sensors : int
    layout_id : int or None
        :func:`~optosphere.io.link.layout_id` of the layout's names; a header carrying another
        (non-zero) identifier raises :class:`LinkMismatch`.
    layout_name : str
        For messages (the layout file).
    """

    def __init__(self, n_sensors: int, layout_id: int | None = None, layout_name: str = "the layout"):
        self.n = n_sensors
        self.layout_id = layout_id
        self.layout_name = layout_name
        self.rate_mhz: int | None = None
        self.boot_id: int | None = None
        self.awaiting_header = True
        self._pending: list[np.ndarray] = []
        self._n_pending = 0
        self._seq: int | None = None  # last frame's seq (reference), or None before any
        self._t_us = 0
        self._tot = np.zeros((n_sensors, 2), dtype=np.int64)
        self._t_abs_us = 0  # unwrapped time of the reference frame, us
        self._connected_once = False
        self._after_connect = False
        self._host_gap_us = 0
        self.c = _Counters()

    # ------------------------------------------------------------------ events

    def connect(self, host_gap_s: float | None = None) -> None:
        """A (re)connection: wait for a header; ``host_gap_s`` how long the link was down."""
        if self._connected_once:
            self.c.reconnects += 1
            self._after_connect = True
        self._connected_once = True
        self._host_gap_us = max(0, int(round((host_gap_s or 0.0) * 1e6)))
        self.awaiting_header = True

    def feed(self, recs: np.ndarray) -> Rows:
        """Log rows from decoded frames ``recs`` (k, width) uint32, in order."""
        out: list[Rows] = []
        kinds = recs[:, 0] if len(recs) else np.empty(0, dtype=np.uint32)
        other = np.flatnonzero(kinds != REC_DATA)
        start = 0
        for j in list(other) + [len(recs)]:
            if j > start:
                self._data_or_hold(recs[start:j], out)
            if j < len(recs):
                self._control(recs[j], out)
            start = j + 1
        return self._join(out)

    def _join(self, out: list[Rows]) -> Rows:
        out = [r for r in out if len(r)]
        if not out:
            return Rows(np.empty(0), np.empty((0, self.n, 2)), np.empty((0, self.n)))
        if len(out) == 1:
            return out[0]
        return Rows(np.concatenate([r.t for r in out]), np.concatenate([r.counts for r in out]),
                    np.concatenate([r.squal for r in out]))

    def _control(self, row: np.ndarray, out: list[Rows]) -> None:
        kind = int(row[0])
        if kind == REC_VERSION:
            raise LinkMismatch(f"the device speaks link protocol version {int(row[1])}; this optosphere reads version "
                               f"{VERSION}: update optosphere or the firmware so that they match")
        if kind == REC_TOO_WIDE:
            raise LinkMismatch(f"the device sends {int(row[1])} sensors; {self.layout_name} has {self.n}: "
                               "give the layout of this instrument")
        if kind == REC_HEADER:
            self._header(row, out)

    def _header(self, row: np.ndarray, out: list[Rows]) -> None:
        n, rate, lid, boot = int(row[1]), int(row[3]), int(row[4]), int(row[5])
        if n != self.n:
            raise LinkMismatch(f"the device reports {n} sensors; {self.layout_name} has {self.n}: "
                               "give the layout of this instrument")
        if lid != 0 and self.layout_id is not None and lid != self.layout_id:
            raise LinkMismatch(f"the device's layout identifier is {lid:08x}, {self.layout_name} gives "
                               f"{self.layout_id:08x}: its sensor names or their order differ from the firmware's "
                               "(docs/link.md, layout identifier)")
        self.c.headers += 1
        self.rate_mhz = rate
        if self.boot_id is not None and boot != self.boot_id:
            # The instrument restarted: totals and seq start again from zero at its boot.
            self.c.resets += 1
            self._reset_reference()
            self._pending_reset = True
        self.boot_id = boot
        self.awaiting_header = False
        if self._pending:
            held = np.concatenate(self._pending)
            self._pending, self._n_pending = [], 0
            self._data(held, out)

    _pending_reset = False

    def _reset_reference(self) -> None:
        period_us = int(round(1e9 / self.rate_mhz)) if self.rate_mhz else 1
        self._t_abs_us = self._t_abs_us + max(self._host_gap_us, period_us, 1)
        self._seq = M32 - 1  # so that seq 0 follows
        self._t_us = 0
        self._tot = np.zeros((self.n, 2), dtype=np.int64)

    def _data_or_hold(self, recs: np.ndarray, out: list[Rows]) -> None:
        if self.awaiting_header:
            self._pending.append(recs.copy())
            self._n_pending += len(recs)
            if self._n_pending > MAX_PENDING:
                raise LinkMismatch(f"{self._n_pending} data frames without a header frame: the device does not send "
                                   "headers (docs/link.md: at start and periodically)")
            return
        self._data(recs, out)

    # ------------------------------------------------------------------ data frames

    def _data(self, recs: np.ndarray, out: list[Rows]) -> None:
        bad_n = recs[:, 3] != self.n
        if bad_n.any():
            raise LinkMismatch(f"the device sends {int(recs[bad_n][0, 3])} sensors; {self.layout_name} has {self.n}: "
                               "give the layout of this instrument")
        if self._seq is None:
            first = recs[0]
            if int(first[1]) == 0:
                self._seq, self._t_us, self._t_abs_us = M32 - 1, 0, 0
            else:  # joined late: this frame is the reference
                self._seq, self._t_us = int(first[1]), int(first[2])
                self._t_abs_us = self._t_us
                self._tot = first[4 : 4 + 4 * self.n].reshape(self.n, 4)[:, :2].astype(np.int64)
                self.c.joined_at_seq = self._seq
                self.c.frames += 1
                self._after_connect = False
                recs = recs[1:]
                if not len(recs):
                    return
        seq = recs[:, 1].astype(np.int64)
        t_us = recs[:, 2].astype(np.int64)
        d_seq = np.diff(seq, prepend=self._seq) % M32
        d_t = np.diff(t_us, prepend=self._t_us) % M32
        ok = (d_seq >= 1) & (d_seq < HALF) & (d_t >= 1) & (d_t < HALF)
        if not ok.all():
            # Rare: a duplicate or an old frame.  One frame at a time, each against the last kept.
            for k in range(len(recs)):
                s = (int(seq[k]) - self._seq) % M32
                dt = (int(t_us[k]) - self._t_us) % M32
                if 1 <= s < HALF and 1 <= dt < HALF:
                    self._data(recs[k : k + 1], out)
                else:
                    self.c.duplicates += 1
            return
        k = len(recs)
        sens = recs[:, 4 : 4 + 4 * self.n].reshape(k, self.n, 4).astype(np.int64)
        tot = sens[:, :, :2]
        dc = np.diff(tot, axis=0, prepend=self._tot[None]) % M32
        dc = np.where(dc >= HALF, dc - M32, dc).astype(np.float64)
        status = sens[:, :, 3]
        valid = (status & ST_VALID) != 0
        dc[~valid] = np.nan
        squal = np.where(valid & ((status & ST_SQUAL) != 0), sens[:, :, 2], np.nan).astype(np.float64)
        t_abs = self._t_abs_us + np.cumsum(d_t)
        t = t_abs / 1e6
        lost_at = np.flatnonzero(d_seq > 1)
        self.c.lost += int(np.sum(d_seq - 1))
        prev_seq = np.concatenate([[self._seq], seq[:-1]])
        kinds = {}
        if self._after_connect or self._pending_reset:
            kinds[0] = "reset" if self._pending_reset else "reconnect"
            self._after_connect = self._pending_reset = False
        for j in sorted(set(lost_at.tolist()) | set(kinds)):
            self.c.gaps.append(Gap(float(t[j]), int((prev_seq[j] + 1) % M32), int(d_seq[j] - 1), kinds.get(j, "lost")))
        self._seq, self._t_us, self._t_abs_us = int(seq[-1]), int(t_us[-1]), int(t_abs[-1])
        self._tot = tot[-1].copy()
        self.c.frames += k
        self.c.rows += k
        out.append(Rows(t, dc, squal))

    def take_gaps(self) -> list[Gap]:
        """Gaps recorded since the last call."""
        g, self.c.gaps = self.c.gaps, []
        return g
