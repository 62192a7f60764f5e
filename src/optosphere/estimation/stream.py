"""Estimation of a log in pieces, for logs larger than memory: the same result as :func:`estimate`.

The C engine's streaming :class:`~._engine_c.Estimator` carries everything a row needs from
the rows before it (the attitude chain, its covariance, the monitor's exclusions, hold-off
counters and window sums), so estimating a log piece by piece gives the rows, bit for bit,
that one :func:`~._front.estimate` call on the whole log gives.  Memory is bounded by the
piece size, whatever the length of the log.

There is no log-level rule: the monitor's protection of a layout that does not fit its sensors
(suspending exclusion where it does not resolve the failures) is decided row by row, from the
rows before, as in firmware, so one pass over the pieces gives the rows of :func:`estimate`.

>>> import optosphere as osp
>>> from optosphere.estimation.stream import estimate_pieces
>>> sim = osp.simulate(osp.Layout.octant(), duration_s=2.0, dt_s=0.01, seed=1)
>>> pieces = lambda: (sim.log.slice(i, i + 64) for i in range(0, len(sim.log), 64))
>>> tracks = []
>>> summary = estimate_pieces(pieces, sim.layout, lambda ts: tracks.extend(ts))
>>> summary.rows, [len(t) for t in tracks]   # a short last piece joins the one before
(200, [64, 64, 72])
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass, field, replace
from typing import Callable, Iterable, Iterator

import numpy as np

from ..geometry.layout import Layout
from ..io.log import GAP_WINDOW, Log, time_gaps
from . import _engine_c, coning
from ._front import estimate, warn_gaps
from .monitor import MonitorConfig, warn_unresolved_count
from .track import FLAG_ALARM, FLAG_UNRESOLVED, FLAG_UNSOLVED, Track, flag_after_gap

__all__ = ["estimate_pieces", "StreamSummary", "TrackBuffers"]


@dataclass
class StreamSummary:
    """What a streamed estimate found over the whole log.

    Attributes
    ----------
    rows : int
    unsolved : int
        Rows whose increment could not be solved.
    alarms, unresolved : int
        Rows with FLAG_ALARM / FLAG_UNRESOLVED (0 without monitoring).
    excluded_any : int
        Bit mask of the sensors excluded in some row (0 without monitoring).
    monitored : bool
    last_sigma_deg : float or None
        1-sigma of the total attitude error at the last row, deg (None without uncertainty).
    relaxed : bool
        Always False: there is no log-level rule any more (kept for callers that read it).
    gaps : int
        Jumps in ``t`` (:func:`~optosphere.io.log.time_gaps`); from ``first_gap_row`` on
        every row is flagged ``FLAG_AFTER_GAP``.
    first_gap_row : int or None
    first_gap_s : float or None
        Length of the first jump, s.
    """

    rows: int = 0
    unsolved: int = 0
    alarms: int = 0
    unresolved: int = 0
    excluded_any: int = 0
    monitored: bool = False
    last_sigma_deg: float | None = None
    relaxed: bool = False
    exclusion: bool = False
    passes: int = field(default=0, repr=False)
    gaps: int = 0
    first_gap_row: int | None = None
    first_gap_s: float | None = None

    def add(self, track: Track) -> None:
        self.rows += len(track)
        self.unsolved += int(np.count_nonzero(track.flags & FLAG_UNSOLVED))
        if track.excluded is not None:
            self.alarms += int(np.count_nonzero(track.flags & FLAG_ALARM))
            self.unresolved += int(np.count_nonzero(track.flags & FLAG_UNRESOLVED))
            self.excluded_any |= int(np.bitwise_or.reduce(track.excluded)) if len(track) else 0
        if track.cov_c is not None and len(track):
            # The last row's only (Track.sigma_deg would take the trace of every row).
            self.last_sigma_deg = float(np.degrees(np.sqrt(np.trace(track.cov_c[-1]))))


class TrackBuffers:
    """The output arrays of a streamed estimate's pieces, used again for a later piece once
    the consumer has said it is done with a piece's track (:meth:`release`).

    Fresh arrays for every piece are ~57 MB for 262 144 rows with monitor and 1-sigma, which
    the C library returns to the system when they are freed and the kernel zeroes page by
    page when the next piece is written into them (~0.03-0.1 ms a MB in the 2 MB pages NumPy asks
    for, ~0.4 ms in 4 KB pages, on the 2-core VMs of the benchmarks: <= 0.1 s of CPU for a
    1-hour log).  A consumer that writes the tracks behind
    the estimate (one being written while the next is estimated) keeps two sets in use (three
    when a short last piece is joined to the one before).  Give it to
    :func:`estimate_pieces` only if the consumer calls :meth:`release` for a track when
    nothing of its own refers to the track's arrays any more; a track not released keeps
    its arrays.  :meth:`release` may be called from another thread than the estimate's.
    """

    def __init__(self):
        self._free: list = []   # Outputs nothing uses
        self._lent: dict = {}   # id of an Outputs' quat array -> the Outputs in a track
        self._lock = threading.Lock()

    def take(self, est: _engine_c.Estimator, rows: int) -> _engine_c.Outputs:
        """Arrays for a batch of ``est`` of up to ``rows`` output rows: free ones that fit, else new."""
        with self._lock:
            out = next((o for o in self._free if o.fits(rows, est.uncertainty, est.monitoring)), None)
            if out is not None:
                self._free.remove(out)
        if out is None:
            out = est.outputs(rows)
        with self._lock:
            self._lent[id(out.quat)] = out
        return out

    def release(self, track: Track) -> None:
        """The consumer is done with ``track``: its arrays may be written again (a track whose
        arrays are not from :meth:`take` is left alone)."""
        base = track.quat.base if track.quat.base is not None else track.quat
        with self._lock:
            out = self._lent.pop(id(base), None)
            if out is not None:
                self._free.append(out)


def _config(monitor) -> MonitorConfig | None:
    return None if monitor is False else (monitor if isinstance(monitor, MonitorConfig) else MonitorConfig())


def _pass(pieces: Iterable[Log], layout: Layout, config: MonitorConfig | None, uncertainty: bool, threads,
          summary: StreamSummary, motion_model: str | None, decimate: int,
          buffers: TrackBuffers | None = None) -> Iterator[Track]:
    est = None
    summary.monitored = config is not None
    t_before = np.zeros(0)  # the last two times of the pieces before: intervals across a boundary
    tail = None
    log_rows = 0  # log rows before this piece (summary.rows counts output rows, fewer when decimating)
    for log in _join_short(pieces, SHORT_ROWS):
        if log.names is not None and tuple(log.names) != tuple(layout.names):
            raise ValueError("log and layout name the sensors differently; read the log with this layout")
        if est is None:  # the first piece says the log's motion model, if the file does
            model = motion_model or log.motion_model or "continuous"
            est = _engine_c.Estimator(layout, uncertainty=uncertainty, monitor=False if config is None else config,
                                      motion_model=model, decimate=decimate, threads=threads, _stacklevel=6)
            summary.exclusion = est.exclusion
        if len(t_before) and len(log.t) and not log.t[0] > t_before[-1]:
            raise ValueError(f"t = {log.t[0]:.9g} at the start of a piece is not after the time before it "
                             f"({t_before[-1]:.9g})")
        restart = coning.restarts(np.concatenate([t_before, log.t]))[len(t_before):]
        t_before = np.concatenate([t_before, log.t[-2:]])[-2:]  # (a copy: no view keeps the piece)
        # The jumps in t flag the rows after them below, by the vectorised rule of estimate()
        # (the same flags): the core's own row-by-row rule (_time_rule) would only set the same
        # bit again, at ~90 ns a row in the main thread (~0.33 s of a 1-hour log, serial).
        out = None if buffers is None else buffers.take(est, len(log))  # (output rows <= log rows)
        track = replace(est.batch(log.counts, log.t, squal=log.squal, restart=restart, out=out, _time_rule=False),
                        motion_model=est.motion_model, decimate=decimate)
        # Jumps in t (rows lost): the rule of estimate(), which looks only backwards.
        gap = time_gaps(log.t, before=tail)
        if summary.first_gap_row is None and gap.any():
            k = int(np.argmax(gap))
            summary.first_gap_row = log_rows + k
            summary.first_gap_s = float(log.t[k] - (log.t[k - 1] if k > 0 else tail[-1]))
        if summary.first_gap_row is not None:
            # An output row is after the gap when its last log row is: this piece's output row
            # i (summary.rows + i of the log) ends at log row (summary.rows + i + 1) decimate - 1
            # (in place: the track's own arrays).
            flag_after_gap(track.flags, summary.first_gap_row, (summary.rows + 1) * decimate - 1, decimate)
        summary.gaps += int(gap.sum())
        # A copy, as t_before: the reader fills a piece's arrays again only once nothing refers
        # to any of them (a view of t would keep the whole piece, ~34 MB, from being reused).
        tail = log.t[-(GAP_WINDOW + 1):].copy()
        log_rows += len(log)
        del log  # (nor does this frame while the track is written)
        summary.add(track)
        yield track


#: A batch shorter than this runs the sequential loop even with threads (two blocks of the
#: C core's threaded batch, 2 x 8192 rows): a short last piece is joined to the one before,
#: so that the end of a log is not estimated differently from the whole log at once.
SHORT_ROWS = 2 * 8192


def _join_short(pieces: Iterable[Log], short: int) -> Iterator[Log]:
    """The pieces as given, except a last piece shorter than ``short`` rows, which is joined
    to the one before it.

    A piece is held back only until the next one arrives, and that one too only when it is
    short (it may be the last): a piece of ``short`` rows or more is never the one appended
    (though a short last piece after it is appended to it), so the one before it goes on at
    once.  One piece of look-ahead, not two: every piece held here is a
    set of the reader's arrays that it cannot fill again (~34 MB of fresh memory each for
    262 144 rows of 8 sensors, which the kernel zeroes as it is first written)."""
    held: Log | None = None   # the piece before ``short_one``, or the last piece seen
    short_one: Log | None = None  # a short piece after ``held``: joined if it is the last
    for log in pieces:
        if short_one is not None:  # not the last: both go on as they are
            yield held
            held, short_one = short_one, None
        if held is None:
            held = log
        elif len(log) < short:
            short_one = log
        else:
            yield held
            held = log
        del log  # (no reference of this frame keeps the piece from being filled again)
    if short_one is not None:
        a, b = held, short_one
        held = Log(np.concatenate([a.t, b.t]), np.concatenate([a.counts, b.counts]),
                   None if a.squal is None or b.squal is None else np.concatenate([a.squal, b.squal]),
                   a.names, a.source, a.motion_model)
        del a, b, short_one
    if held is not None:
        yield held


def estimate_pieces(open_pieces: Callable[[], Iterable[Log]], layout: Layout,
                    consume: Callable[[Iterator[Track]], None], *, uncertainty: bool = True,
                    monitor: bool | MonitorConfig = True, threads: int | None = None,
                    motion_model: str | None = None, decimate: int = 1,
                    buffers: TrackBuffers | None = None) -> StreamSummary:
    """:func:`~optosphere.estimate` of a log given in pieces, handing the tracks to ``consume``.

    Parameters
    ----------
    open_pieces : callable returning an iterable of Log
        The log's consecutive pieces (e.g. ``lambda: iter_log(path, layout)``); called once.
    layout : Layout
    consume : callable taking an iterator of Track
        Called once with the pieces' tracks, in order (e.g. writes them to a file).  It
        must be done with the iterator when it returns (the iterator and the log's pieces
        are closed then: a consumer that stops early stops the reading too).
    uncertainty, monitor, motion_model, decimate : as :func:`~optosphere.estimate` (the
        default motion model is the log's own, as its first piece says, else continuous)
    threads : int or None
        Cores of the C core (None, the default: all), as :func:`~optosphere.estimate`.  With
        threads the pieces must be whole multiples of the C core's 8192-row blocks for the
        one-piece result bit for bit (for logs of whole counts, as sensors report them; else
        to rounding: a window sum of fractional counts depends on where it was started); a
        last piece shorter than two blocks is joined to the one before.
    buffers : TrackBuffers, optional
        The tracks' arrays come from it, and those of a track ``consume`` releases there are
        written again for a later piece (see :class:`TrackBuffers`).  Default: new arrays
        for every piece.

    Returns
    -------
    StreamSummary
        Of the pass whose tracks ``consume`` got last.

    Notes
    -----
    Needs the compiled core for bounded memory (its streaming estimator carries the state
    between pieces).  Without it, or with a monitor window longer than the core takes, the
    pieces are joined and estimated at once by the NumPy engine (the same result, memory
    proportional to the log).
    """
    config = _config(monitor)
    if not _engine_c.supports(layout) or (config is not None and not _engine_c.supports_monitor(layout, config)):
        summary = StreamSummary(passes=1)
        pieces = list(open_pieces())
        log = Log(np.concatenate([p.t for p in pieces]), np.concatenate([p.counts for p in pieces]),
                  None if pieces[0].squal is None else np.concatenate([p.squal for p in pieces]),
                  pieces[0].names, pieces[0].source, pieces[0].motion_model)
        track = estimate(log, layout, uncertainty=uncertainty, monitor=monitor, motion_model=motion_model,
                         decimate=decimate, threads=threads)
        summary.add(track)
        summary.monitored = track.excluded is not None
        consume(iter([track]))
        return summary
    summary = StreamSummary(passes=1)
    with warnings.catch_warnings(record=True) as held:
        warnings.simplefilter("always")
        pieces = open_pieces()
        tracks = _pass(pieces, layout, config, uncertainty, threads, summary, motion_model, decimate, buffers)
        try:
            consume(tracks)
        finally:
            # A consumer that stopped early (its writer failed) leaves both suspended: closed
            # here, a read-ahead thread stops now (its file closed), not when collected.
            tracks.close()
            close = getattr(pieces, "close", None)
            if close is not None:
                close()
    for w in held:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if summary.gaps:
        warn_gaps(summary.first_gap_row, summary.first_gap_s, summary.gaps, None, stacklevel=2)
    if config is not None:
        warn_unresolved_count(summary.unresolved, summary.rows, config, summary.exclusion, stacklevel=2)
    return summary
