"""The C engine: streaming :class:`Estimator` and batch estimation on the compiled core.

The arithmetic lives in ``csrc/optosphere.c`` (the library firmware links as is), compiled
into :mod:`optosphere._core`.  This module gives it a NumPy face: it turns a
:class:`~optosphere.Layout` into the C layout, allocates output arrays and checks shapes.
The NumPy engine (:mod:`._engine_numpy`) stays the readable reference; both agree to 1e-12
(``tests/test_core.py``).  The C recursive least squares is in :mod:`optosphere.calibration.rls`.

>>> import numpy as np, optosphere as osp
>>> est = osp.Estimator(osp.Layout.octant())
>>> est.update(np.zeros((8, 2)))          # no motion: identity
(1.0, 0.0, 0.0, 0.0)
>>> row = np.full((8, 2), np.nan)         # no sensor has a reading: data, not an error
>>> est.update(row)[0], est.flags
(nan, 1)
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .. import _native
from .._native import available, warn_fallback
from ..geometry.layout import Layout
from ..io.log import GAP_FACTOR, Log
from . import coning
from .monitor import MonitorConfig, check_redundancy, thresholds, warn_unresolved_count
from .track import Track, flag_after_gap

_core = _native.core

__all__ = ["Estimator", "Outputs", "available", "supports", "supports_monitor", "warn_fallback", "run",
           "estimate_unmonitored", "resolve_threads", "Times", "scan_times", "MAX_SENSORS", "MONITOR_MAX_WINDOW"]

#: Most sensors the compiled core takes (its sensor pattern is a 32-bit mask).
MAX_SENSORS = _core.MAX_SENSORS if _core is not None else 0
#: Longest window test of the compiled monitor, rows (OSP_MONITOR_MAX_WINDOW).
MONITOR_MAX_WINDOW = _core.MONITOR_MAX_WINDOW if _core is not None else 0


def supports(layout: Layout) -> bool:
    """True if the compiled core is available and takes ``layout`` (at most MAX_SENSORS)."""
    return _core is not None and layout.n_sensors <= MAX_SENSORS


def supports_monitor(layout: Layout, config: MonitorConfig) -> bool:
    """True if the compiled core can monitor ``layout`` with ``config`` (window short enough)."""
    return supports(layout) and config.window <= MONITOR_MAX_WINDOW


class Outputs:
    """Arrays :meth:`Estimator.batch` writes the rows of a batch into (its ``out``), made by
    :meth:`Estimator.outputs` for batches of up to ``rows`` output rows.

    For a caller that estimates a long log piece after piece and is done with a piece's
    track before it estimates into the same arrays again (``estimate_pieces``: once the
    track is written): the same memory for every piece.  Fresh arrays for every piece are
    ~57 MB for 262 144 rows with monitor and 1-sigma, memory the C library returns to the
    system when they are freed and the kernel zeroes page by page when the next piece writes
    them (~0.03-0.1 ms a MB in the 2 MB pages NumPy asks the kernel for, ~0.4 ms in 4 KB pages,
    on the 2-core VMs of the benchmarks).  The track that ``batch`` returns
    with ``out`` is views of these arrays: valid until they are given to ``batch`` again.

    Attributes
    ----------
    rows : int
        Capacity, output rows.
    uncertainty, monitoring : bool
        The estimator settings the arrays are for (``cov_c`` and ``sigma_euler_deg``; the
        monitor's ``chi2``, ``chi2_dof`` and ``excluded``; None without).
    t, quat, euler_deg, phi_c, cov_c, sigma_euler_deg, n_used, flags, chi2, chi2_dof, excluded : ndarray
        Shapes as the :class:`Track`'s with ``rows`` rows.
    """

    __slots__ = ("rows", "uncertainty", "monitoring", "t", "quat", "euler_deg", "phi_c", "cov_c", "sigma_euler_deg",
                 "n_used", "flags", "chi2", "chi2_dof", "excluded")

    def __init__(self, rows: int, uncertainty: bool, monitoring: bool):
        n = int(rows)
        self.rows, self.uncertainty, self.monitoring = n, bool(uncertainty), bool(monitoring)
        self.t = np.empty(n)
        self.quat = np.empty((n, 4))
        self.euler_deg = np.empty((n, 3))
        self.phi_c = np.empty((n, 3))
        self.cov_c = np.empty((n, 3, 3)) if uncertainty else None
        self.sigma_euler_deg = np.empty((n, 3)) if uncertainty else None
        self.n_used = np.empty(n, dtype=np.int64)
        self.flags = np.empty(n, dtype=np.int64)
        self.chi2 = np.empty(n) if monitoring else None
        self.chi2_dof = np.empty(n, dtype=np.int64) if monitoring else None
        self.excluded = np.empty(n, dtype=np.int64) if monitoring else None

    def fits(self, rows: int, uncertainty: bool, monitoring: bool) -> bool:
        """True if a batch of ``rows`` output rows of an estimator with these settings fits."""
        return rows <= self.rows and self.uncertainty == bool(uncertainty) and self.monitoring == bool(monitoring)


_Base = _core.Estimator if _core is not None else object


class Estimator(_Base):
    """Streaming attitude estimator running the C core, one sample or many at a time.

    Parameters
    ----------
    layout : Layout
        Geometry, resolution, noise (weights) and calibration (misalignment, scale) of
        the sensors, at most :data:`MAX_SENSORS` of them.
    uncertainty : bool
        Propagate the attitude covariance (``cov_c``, rad^2) and the Euler angles'
        1-sigma (``sigma_euler_deg``), as :func:`optosphere.estimate` does.
    monitor : bool or MonitorConfig
        Integrity monitoring in the C core (``csrc/osp_monitor.h``, the same decisions as
        :mod:`optosphere.estimation.monitor`): every sample is tested, faulty sensors are excluded
        before the increment is solved and re-admitted later.  False (default): off;
        True: the default :class:`~optosphere.MonitorConfig`.  The default differs from
        :func:`optosphere.estimate` (on) on purpose: ``Estimator`` is the face of the C
        library's per-sample call, where firmware opts into the monitor (``osp_update`` vs.
        ``osp_update_monitored``, its own state and thresholds); ``estimate`` is the
        user-level call, where monitoring is on (docs/conventions.md §5).  Warns (or raises, with
        ``strict``) when the layout has too little redundancy to isolate faults.
    motion_model : {"continuous", "fixed-axis"}
        How the increments follow from the integrated rates the sensors measure
        (:mod:`optosphere.estimation.coning`, docs/motion.md): ``"continuous"`` (default)
        corrects for coning from the previous samples (causal, as the batch estimate);
        ``"fixed-axis"`` takes them as they are (the paper's model).
    decimate : int
        Samples folded into one output interval (fast loop / slow loop): ``update`` returns
        None until the interval is complete, ``batch`` returns one row per completed
        interval; ``pending`` counts the samples of the interval not yet complete.
    threads : int or None
        Cores :meth:`batch` uses (None: all this process may run on; 1, the default: the
        sequential loop of the firmware library).  See the attribute ``threads``.
        Any motion model and decimation; the result is the sequential loop's bit for bit.

    Notes
    -----
    The estimator starts at the identity attitude (docs/conventions.md §1: S coincides with C before
    the first sample).  ``update(counts_row)`` takes one (N, 2) row of counts (NaN = no
    reading) and returns the attitude quaternion ``(w, x, y, z)`` as a tuple; the other
    results of that sample are the properties ``euler_deg``, ``phi_c``, ``flags``,
    ``n_used``, ``cov_c`` and ``sigma_euler_deg`` (tuples); with monitoring also
    ``chi2``, ``chi2_dof`` and ``excluded`` (bit mask), and ``flags`` carries the monitor's
    bits.  ``update(counts_row, squal)`` passes the row's surface quality (N,) for the
    monitor's gate.  A call costs well under a microsecond for a C-contiguous float64 row
    (about one with monitoring).  :meth:`batch` processes an array of rows with the same
    code, so ``batch`` and repeated ``update`` agree bit for bit, and both continue from the
    current state.  :meth:`reset` restarts the monitor too.

    A row whose sensors with a reading cannot observe all three rotation axes is not an
    error: it is flagged (``flags & 1``), its attitude is NaN, and the estimator carries
    on as if the shell had not turned during that interval.
    """

    def __init__(self, layout: Layout, uncertainty: bool = True, monitor: "bool | MonitorConfig" = False,
                 *, motion_model: str = "continuous", decimate: int = 1, threads: int | None = 1,
                 _stacklevel: int = 2):
        _native.require()
        if layout.n_sensors > MAX_SENSORS:
            raise ValueError(f"the C core takes at most {MAX_SENSORS} sensors, the layout has {layout.n_sensors}")
        f = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        super().__init__(
            f(layout.position_mm), f(layout.x_axis), f(layout.y_axis), f(layout.counts_per_mm),
            f(layout.noise_mm), f(layout.misalignment_deg), f(layout.scale), bool(uncertainty),
            f(layout.rounding), None if layout.calibration_cov is None else f(
                layout.calibration_cov if layout.calibration_cov_full is None else layout.calibration_cov_full),
        )
        self.layout = layout
        if int(decimate) != decimate or decimate < 1:
            raise ValueError(f"decimate must be a whole number >= 1, got {decimate!r}")
        self._set_motion(coning.motion_code(motion_model), int(decimate))
        #: The motion model of the increments (``"continuous"`` or ``"fixed-axis"``).
        self.motion_model = motion_model
        #: Threads of :meth:`batch` (None: all cores). 1 (default): the firmware's sequential
        #: loop, bit for bit the same as repeated :meth:`update`; more: blocks of rows in parallel
        #: (``csrc/osp_batch.h``), with the same result bit for bit.
        self.threads = resolve_threads(threads)
        self.monitor_config = None
        self.exclusion = False
        if monitor is not False:
            cfg = monitor if isinstance(monitor, MonitorConfig) else MonitorConfig()
            if cfg.window > MONITOR_MAX_WINDOW:
                raise ValueError(f"the C monitor's window takes at most {MONITOR_MAX_WINDOW} rows, got {cfg.window} "
                                 "(rebuild with a larger OSP_MONITOR_MAX_WINDOW, or use backend='numpy')")
            check_redundancy(layout, cfg, stacklevel=_stacklevel + 1)
            T, t_fault2, t_ok2 = thresholds(cfg, layout.n_sensors)
            can_isolate, undetectable, exclusion = self._set_monitor(
                f(T[1:2 * layout.n_sensors - 2]), t_fault2, t_ok2, int(cfg.hold_off), int(cfg.readmit_after),
                int(cfg.max_excluded), int(cfg.window), -np.inf if cfg.min_squal is None else float(cfg.min_squal),
                int(cfg.mismatch_rows))
            #: What the C monitor found the layout's redundancy to be (as monitor.redundancy).
            self.can_isolate, self.undetectable = bool(can_isolate), int(undetectable)
            #: True if the monitor excludes (it can isolate and max_excluded > 0); else it flags only.
            self.exclusion = bool(exclusion)
            self.monitor_config = cfg

    def reset(self, quat: ArrayLike | None = None, cov_c: ArrayLike | None = None) -> None:
        """Restart at attitude ``quat`` (4,) w first (default identity) with covariance
        ``cov_c`` (3, 3) rad^2 (default zero); the monitor restarts too.

        Raises ValueError for a non-finite or zero quaternion, or a covariance that is not
        finite, symmetric and positive semi-definite (the state is then unchanged).
        """
        f = lambda a: None if a is None else np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        super().reset(f(quat), f(cov_c))

    def time(self, t_s: float) -> bool:
        """The time of the next sample, s, for the time-gap rule of the C core
        (``osp_estimator_time``, docs/conventions.md §3.2 *Time gaps*): call it before
        :meth:`update` of that sample.  Returns True if the interval ending at ``t_s`` is a
        jump in ``t`` (beyond ``gap_factor`` times the median of the up to 16 intervals before
        it); that sample and every later one then carry ``FLAG_AFTER_GAP`` until :meth:`reset`.
        :meth:`batch` with ``t`` does this for every row.  ValueError if ``t_s`` is not finite
        or not after the previous time."""
        gap = np.zeros(1, dtype=np.int64)
        self._times(np.array([t_s], dtype=np.float64), gap)
        return bool(gap[0])

    def outputs(self, rows: int) -> Outputs:
        """Output arrays for batches of up to ``rows`` output rows of this estimator (its
        uncertainty and monitoring), to give to :meth:`batch` as ``out`` again and again."""
        return Outputs(rows, self.uncertainty, self.monitoring)

    def batch(self, counts: ArrayLike, t: ArrayLike | None = None, *, euler: bool = True,
              squal: ArrayLike | None = None, restart: ArrayLike | None = None, out: Outputs | None = None,
              _time_rule: bool = True, _t_out: np.ndarray | None = None) -> Track:
        """Process many samples, continuing from the current state.

        Parameters
        ----------
        counts : array_like, shape (n, N, 2)
            Counts per interval, NaN where a sensor gave no reading.
        t : array_like, shape (n,), optional
            Times of the samples, s, strictly increasing (also across calls); default: the
            sample numbers since the estimator started (1, 2, ...).  Given, they also feed
            the C core's time-gap rule (:meth:`time`): from a jump in ``t`` on, every row
            carries ``FLAG_AFTER_GAP``, as :func:`optosphere.estimate` flags it.
        euler : bool
            Compute Euler angles (``euler_deg``; NaN-filled if False).
        squal : array_like, shape (n, N), optional
            Surface quality for the monitor's gate (NaN: not logged); ignored without
            monitoring or without ``min_squal``.
        restart : array_like of bool, shape (n,), optional
            Rows before which the coning history is forgotten (:meth:`restart_coning`: a
            time gap, a dropped sample; :func:`optosphere.estimation.coning.restarts`).
        out : Outputs, optional
            Arrays to write the rows into (:meth:`outputs`, with room for the batch's output
            rows): the returned track's arrays are then views of them, valid until ``out``
            is used again.  Default: new arrays.
        _t_out : ndarray, optional
            The track's times ``t[e0::decimate]`` already copied (:func:`scan_times`, in
            parallel): taken as the track's ``t`` (without ``out``; a new estimator: e0 =
            decimate - 1).

        Returns
        -------
        Track
            ``quat`` (n, 4), ``euler_deg`` (n, 3), ``phi_c`` (n, 3) rad, ``cov_c``
            (n, 3, 3) rad^2 and ``sigma_euler_deg`` (n, 3) deg (None without
            uncertainty), ``n_used`` (n,), ``flags`` (n,); with monitoring ``chi2``,
            ``chi2_dof`` and ``excluded`` (n,) too.  Decimating, one row per completed
            output interval (at the time of its last sample).
        """
        c = np.ascontiguousarray(counts, dtype=np.float64)
        N = self.n_sensors
        if c.ndim != 3 or c.shape[1:] != (N, 2):
            raise ValueError(f"counts must have shape (n, {N}, 2), got {c.shape}")
        n_in = len(c)
        start = self.n_samples
        k = self.decimate
        if t is not None:
            t = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
            if len(t) != n_in:
                raise ValueError(f"t has {len(t)} values for {n_in} rows")
            if _time_rule:  # (osp.estimate applies the same rule to the whole log at once, vectorised)
                self._times(t, np.zeros(n_in, dtype=np.int64))
        # Rows completing an output: those with (pending + row + 1) % k == 0, every k-th from e0
        # (a slice, not an index array: 2 M rows cost ~40 ms in index arithmetic and a gather).
        e0 = (-self.pending - 1) % k
        n = max(0, (n_in - e0 + k - 1) // k)
        own = out is None
        if own:
            out = self.outputs(n)
            part = lambda a: a  # noqa: E731  (the track's own arrays, whole)
        elif not out.fits(n, self.uncertainty, self.monitoring):
            raise ValueError(f"out has room for {out.rows} rows (uncertainty {out.uncertainty}, monitoring "
                             f"{out.monitoring}); this batch gives {n} (uncertainty {self.uncertainty}, monitoring "
                             f"{self.monitoring})")
        else:
            # Leading rows of C-contiguous arrays: C-contiguous views, as the core takes them.
            part = lambda a: None if a is None else a[:n]  # noqa: E731
        quat, eul, phi, cov, sig = (part(out.quat), part(out.euler_deg), part(out.phi_c), part(out.cov_c),
                                    part(out.sigma_euler_deg))
        n_used, flags = part(out.n_used), part(out.flags)
        rs = None
        if restart is not None:
            rs = np.ascontiguousarray(restart, dtype=bool).reshape(-1)
            if len(rs) != n_in:
                raise ValueError(f"restart has {len(rs)} values for {n_in} rows")
            if not rs.any():
                rs = None
        mon = (None, None, None, None)
        if self.monitoring:
            sq = None
            if squal is not None and self.monitor_config.min_squal is not None:
                sq = np.ascontiguousarray(squal, dtype=np.float64)
                if sq.shape != (n_in, N):
                    raise ValueError(f"squal must have shape ({n_in}, {N}), got {sq.shape}")
            mon = (sq, part(out.chi2), part(out.chi2_dof), part(out.excluded))
        #: Output rows of the last batch flagged FLAG_UNRESOLVED (counted by the core in its
        #: parallel outputs pass; the warning of too many needs no pass over the flags).
        self._unresolved = self._run(c, quat, eul if (euler or self.uncertainty) else None, phi, cov, sig, n_used, flags,
                                     *mon, rs)[1]
        if not euler and not self.uncertainty:
            eul.fill(np.nan)
        if t is None:
            t = np.arange(start + 1, start + n_in + 1, dtype=np.float64)
        if self.gap_sample:
            # The C step flags the samples from the jump on; the threaded blocks (own estimators)
            # are flagged here by the same sample numbers.
            # Output row i ends at input row e0 + i k, sample start + e0 + i k + 1.
            flag_after_gap(flags, self.gap_sample - start - 1, e0, k)
        if _t_out is not None and own and len(_t_out) == n and e0 == k - 1:
            t = _t_out  # copied by scan_times already, on both cores
        else:
            t_out = part(out.t)
            t_out[:] = t[e0::k]  # the track's own times, not a view of the caller's
            t = t_out
        if self.monitoring:
            return Track(t, quat, eul, phi, cov, sig, n_used, flags, mon[1], mon[2], mon[3])
        return Track(t, quat, eul, phi, cov, sig, n_used, flags)


def resolve_threads(threads: int | None) -> int:
    """``threads`` as a count: None means every core this process may run on."""
    if threads is None:
        try:
            return max(1, min(64, len(os.sched_getaffinity(0))))
        except (AttributeError, OSError):
            return max(1, min(64, os.cpu_count() or 1))
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or not 1 <= threads <= 64:
        raise ValueError(f"threads must be a whole number 1 .. 64 or None (all cores), got {threads!r}")
    return int(threads)


def estimate_unmonitored(t: np.ndarray, counts: np.ndarray, layout: Layout, uncertainty: bool,
                         threads: int | None = 1, *, motion_model: str = "continuous", decimate: int = 1,
                         restart: np.ndarray | None = None, _t_out: np.ndarray | None = None) -> Track:
    """Every sensor with a reading, no monitor: the C counterpart of
    :func:`._engine_numpy.estimate_unmonitored` (``_t_out``: as :meth:`Estimator.batch`)."""
    est = Estimator(layout, uncertainty=uncertainty, motion_model=motion_model, decimate=decimate, threads=threads)
    # The front applies the time-gap rule.
    return est.batch(counts, t, restart=restart, _time_rule=False, _t_out=_t_out)


class Times(NamedTuple):
    """What estimation needs of a whole log's times besides the estimator (:func:`scan_times`)."""

    #: (n,) bool, the rows before which the coning history restarts
    #: (:func:`~optosphere.estimation.coning.restarts`), or None if there are none.
    restart: np.ndarray | None
    #: (n // decimate,) s: the times of the output rows, ``t[decimate - 1::decimate]`` (a new array).
    t_out: np.ndarray
    #: False only if :func:`~optosphere.io.log.time_gaps` finds no jump in ``t`` (then it
    #: need not run); True: it may find one.
    gap_possible: bool


def scan_times(t: np.ndarray, decimate: int = 1, threads: int | None = 1) -> Times:
    """:class:`Times` of a whole log's times ``t`` (n,) s, in one pass on ``threads`` cores.

    The same restarts as :func:`~optosphere.estimation.coning.restarts` bit for bit (the C
    binding repeats its arithmetic), and no time gap missed (a necessary condition of
    :func:`~optosphere.io.log.time_gaps`' rule: ``tests/test_time_scan.py``).  In NumPy these
    were three passes over ``t`` on one core while the C batch's other thread waited
    (~6 ms of 2 M rows).
    """
    t = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
    k = int(decimate)
    restart = np.zeros(len(t), dtype=bool)  # the scan writes only its ones
    t_out = np.empty(len(t) // k)
    n_restart, gap_possible = _core.time_scan(t, t_out, k - 1, k, restart, coning.INTERVAL_TOLERANCE, GAP_FACTOR,
                                              resolve_threads(threads))
    return Times(restart if n_restart else None, t_out, bool(gap_possible))


def run(log: Log, layout: Layout, config: MonitorConfig | None, uncertainty: bool, *,
        stacklevel: int = 2, motion_model: str = "continuous", decimate: int = 1,
        threads: int | None = 1, times: Times | None = None) -> tuple[Track, bool]:
    """Estimate ``log`` on the C core (the real-time path: monitor and estimator per sample);
    returns the track and whether the monitor could exclude.  ``times``: :func:`scan_times`
    of ``log.t`` and ``decimate`` if the caller has it already."""
    if times is None:
        times = scan_times(log.t, decimate, threads)
    restart = times.restart
    if config is None:
        return estimate_unmonitored(log.t, log.counts, layout, uncertainty, threads, motion_model=motion_model,
                                    decimate=decimate, restart=restart, _t_out=times.t_out), False
    est = Estimator(layout, uncertainty=uncertainty, monitor=config, motion_model=motion_model, decimate=decimate,
                    threads=threads, _stacklevel=stacklevel)
    # The time-gap rule: the front's (io.log.time_gaps over the whole log, vectorised; the same
    # rows as the C core's per-sample rule, which costs ~0.1 us a row in order).
    track = est.batch(log.counts, log.t, squal=log.squal, restart=restart, _time_rule=False, _t_out=times.t_out)
    warn_unresolved_count(est._unresolved, len(track.flags), config, est.exclusion, stacklevel=stacklevel)
    return track, est.exclusion
