"""The front of estimation: :func:`estimate` validates its input and dispatches to an engine.

Engines (same interface: ``run(log, layout, config, uncertainty) -> (Track, exclusion)``):
:mod:`._engine_c` (the compiled core, the firmware's own code) and :mod:`._engine_numpy`
(the vectorised reference).  Both return :class:`~.track.Track`.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from ..geometry.layout import Layout
from ..io.log import Log
from . import _engine_c, _engine_numpy
from .coning import MOTION_MODELS
from .monitor import MonitorConfig
from .track import Track, flag_after_gap

__all__ = ["estimate"]

BACKENDS = ("auto", "c", "numpy")


def estimate(log: Log, layout: Layout, *, uncertainty: bool = True,
             monitor: bool | MonitorConfig = True, backend: str = "auto", motion_model: str | None = None,
             decimate: int = 1, threads: int | None = None) -> Track:
    """Attitude of the shell for every row of ``log``.

    Parameters
    ----------
    log : Log
        Counts with shape (n, N, 2) in ``layout``'s sensor order.
    layout : Layout
        Geometry, resolution, noise (weights) and calibration of the sensors.
    uncertainty : bool
        Propagate the per-sample covariance to 1-sigma attitude and Euler angles.
    monitor : bool or MonitorConfig
        Integrity monitoring (:mod:`optosphere.estimation.monitor`): a chi-square test of every row's
        residuals, exclusion of faulty sensors and their re-admission.  True: the default
        :class:`MonitorConfig`; False: every sensor with a reading is used, as in the paper.
        Warns (:class:`~optosphere.estimation.monitor.RedundancyWarning`) when the layout has too
        little redundancy to detect or isolate faults.
    backend : {"auto", "c", "numpy"}
        ``"c"``: the compiled C core (:mod:`optosphere.estimation._engine_c`, the same code as the
        firmware library), monitor included (``csrc/osp_monitor.c``); ``"numpy"``: this
        vectorised reference engine and :mod:`optosphere.estimation.monitor` (the oracle);
        ``"auto"`` (default): C if it is built and takes the layout (at most 32
        sensors; the NumPy monitor if the window is longer than the C core's
        ``MONITOR_MAX_WINDOW``), else NumPy.  Both make the same monitor decisions and
        agree to 1e-12 in attitude.
    motion_model : {"continuous", "fixed-axis"}, optional
        How each interval's rotation follows from the integrated rates the sensors measure
        (:mod:`optosphere.estimation.coning`, docs/motion.md).  ``"continuous"``: physical
        motion, corrected for coning from the previous samples (causal: the batch estimate
        equals the streaming one).  ``"fixed-axis"``: the axis is fixed within each interval
        (the paper's model and simulation).  Default: the log's own ``motion_model`` if it
        has one (a simulated log of the paper's motion says ``"fixed-axis"``), else
        ``"continuous"``.
    decimate : int
        Fold this many rows into one output row (high-rate reads, lower-rate output):
        one row per ``decimate`` log rows, at the time of the last, with the coning and
        composition terms of the fold; the last ``n mod decimate`` rows are not output.
        Monitor flags of an output row are those of all its rows; ``chi2``, ``chi2_dof``
        and ``excluded`` those of its last row.
    threads : int or None
        Cores the C engine uses (None, the default: all this process may run on).  1 is the
        firmware library's sequential loop; with more, blocks of rows run in parallel (under
        either motion model and with decimation) and the chain in order: the sequential
        loop's result bit for bit.  The NumPy engine ignores it.

    Returns
    -------
    Track
        A jump in ``t`` (rows lost: an interval beyond
        :data:`~optosphere.io.log.GAP_FACTOR` times the median of the intervals before it,
        :func:`~optosphere.io.log.time_gaps`) sets ``FLAG_AFTER_GAP`` from that row on, with
        a warning: the rotation during the jump is not in the counts, and the 1-sigma does
        not cover it.  The rule looks only backwards, so
        :func:`~optosphere.estimation.stream.estimate_pieces` applies it piece by piece with
        the same result; :meth:`Estimator.update` takes no times and applies none.
    """
    if log.n_sensors != layout.n_sensors:
        raise ValueError(f"log has {log.n_sensors} sensors, layout {layout.n_sensors}")
    if log.names is not None and tuple(log.names) != tuple(layout.names):
        raise ValueError("log and layout name the sensors differently; read the log with this layout")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'auto', 'c' or 'numpy', got {backend!r}")
    if motion_model is None:
        motion_model = getattr(log, "motion_model", None) or "continuous"
    if motion_model not in MOTION_MODELS:
        raise ValueError(f"motion_model must be one of {', '.join(MOTION_MODELS)}, got {motion_model!r}")
    if isinstance(decimate, bool) or int(decimate) != decimate or decimate < 1:
        raise ValueError(f"decimate must be a whole number >= 1, got {decimate!r}")
    if decimate > len(log.t):
        raise ValueError(f"decimate {decimate} is more than the log's {len(log.t)} rows")
    motion = dict(motion_model=motion_model, decimate=int(decimate))
    config = None if monitor is False else (monitor if isinstance(monitor, MonitorConfig) else MonitorConfig())
    threads = _engine_c.resolve_threads(threads)
    # One rule for batch and streaming: the monitor itself suspends exclusion where it does not
    # resolve the failures (MonitorConfig.mismatch_rows), row by row, as the Estimator and the
    # firmware do; there is no whole-log rule here.
    # The times' restarts, output times and whether a jump is possible, in one pass on every
    # core, if the C engine runs (the whole log at once: its first rows have no times before).
    times = _engine_c.scan_times(log.t, motion["decimate"], threads) if (
        backend != "numpy" and _engine_c.supports(layout)) else None
    track, _ = _estimate_monitored(log, layout, config, uncertainty, backend, motion, threads, times)
    gap = log.time_gaps() if times is None or times.gap_possible else None
    if gap is not None and gap.any():
        k = np.flatnonzero(gap)
        warn_gaps(int(k[0]), float(log.t[k[0]] - log.t[k[0] - 1]), len(k), log.source, stacklevel=2)
        # An output row is after the gap when its last log row is: output row i ends at log
        # row i K + K - 1 (in place: the track's own fresh array).
        K = motion["decimate"]
        flag_after_gap(track.flags, int(k[0]), K - 1, K)
    return replace(track, **motion)


def warn_gaps(row: int, jump_s: float, count: int, source: str | None, stacklevel: int = 2) -> None:
    """The warning of a jump in ``t`` (rows lost), first at ``row`` of ``jump_s`` seconds."""
    warnings.warn(
        f"{source + ': ' if source else ''}t jumps by {jump_s:.6g} s at row {row}"
        + (f" and {count - 1} more time(s)" if count > 1 else "")
        + ", far beyond the sampling interval: rows are missing there and the rotation in between is unknown; "
          "the rows from there on are flagged after-gap (flags & 32) and their 1-sigma does not cover it",
        stacklevel=stacklevel + 1)


def _estimate_monitored(log: Log, layout: Layout, config: MonitorConfig | None, uncertainty: bool,
                        backend: str, motion: dict, threads: int = 1,
                        times: "_engine_c.Times | None" = None) -> tuple[Track, bool]:
    """One pass of :func:`estimate` on the engine ``backend`` selects; also returns whether
    the monitor could exclude.  ``motion``: motion_model and decimate; ``times``:
    :func:`._engine_c.scan_times` of the log (for the C engine; None: it scans)."""
    if backend == "numpy":
        return _engine_numpy.run(log, layout, config, uncertainty, **motion)
    if backend == "auto" and not _engine_c.supports(layout):
        _engine_c.warn_fallback()
        return _engine_numpy.run(log, layout, config, uncertainty, **motion)
    if config is None or backend == "c" or _engine_c.supports_monitor(layout, config):
        return _engine_c.run(log, layout, config, uncertainty, stacklevel=5, threads=threads, times=times, **motion)
    # A window longer than the compiled monitor takes: the NumPy monitor, the C increments.
    return _engine_numpy.run(log, layout, config, uncertainty, solve=_engine_c.estimate_unmonitored, **motion)
