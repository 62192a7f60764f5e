"""Integrity monitoring: detect, isolate and exclude faulty sensors (RAIM for optical sensors).

With N sensors reading 2 axes each and 3 unknowns per sample, every sample has ``2N - 3``
redundant readings.  Without a fault the weighted residuals of the least-squares
increment are white noise of known size, so per sample

    chi2 = sum_i |c_i - B_i phi|^2 / sigma_i^2   ~   chi-square with 2k - 3 dof

for the ``k`` sensors used (``c_i`` counts, ``B_i`` counts/rad, ``sigma_i^2`` the layout's
per-reading variance :attr:`~optosphere.Layout.reading_var_count2`: white noise plus 1/6
count^2 for a whole-count sensor that carries its remainder).  The distribution does not depend on the motion, so the
threshold ``T(dof) = chi2.isf(p_false_alarm, dof)`` is fixed and the false-alarm rate is
``p_false_alarm`` per sample by construction.

**Per-sensor statistic.**  For sensor ``j`` the 2-dof statistic

    t_j = r_j^T C_j^-1 r_j,   C_j = sigma_j^2 I - B_j P B_j^T      (j used)
    t_j = e_j^T D_j^-1 e_j,   D_j = sigma_j^2 I + B_j P B_j^T      (j not used)

(``r_j`` its residual, ``e_j = c_j - B_j phi`` its prediction error from the others, ``P``
the increment covariance) is chi-square with 2 dof if ``j`` is healthy, and in the first
form ``chi2 - t_j`` is exactly the statistic of the leave-one-out solution without ``j``.
So leave-one-out isolation needs no re-solve: the sensor with the largest ``t_j`` is the
one whose exclusion lowers ``chi2`` most (the "best normalised residual").

**Per sample** (state: the excluded set ``E``; per sensor ``hold``, ``good``):

1. ``U`` = sensors with a reading (and surface quality >= ``min_squal``) not in ``E``.
2. If ``dof(U) >= 1`` and ``chi2(U) > T(dof)`` (an *alarm*): exclude ``argmax t_j`` and
   test again, until the statistic is below the threshold, ``max_excluded`` sensors are
   excluded, or an exclusion would leave no redundancy; in the last two cases the row is
   flagged :data:`FLAG_UNRESOLVED`.
   The window test (the same test on the sums of the last ``window`` rows) takes part in
   the same way: a failure it cannot get rid of by exclusion is UNRESOLVED too.
3. Each sensor excluded before this row is judged by its prediction statistic ``t_j``
   against the solution of ``U``: above ``chi2.isf(p_false_alarm, 2)`` it is faulty again
   (``hold = hold_off``, ``good = 0``); at most ``chi2.isf(p_consistent, 2)`` the sample is
   consistent (``good += 1``), otherwise ``good = 0``; ``hold`` counts down every row.  The
   window's statistic, where the sensor has one (it read all of the last ``window`` rows),
   must pass the same two tests; a row without it is judged by the row alone, so that
   dropouts (which interrupt the window) do not stop re-admission.  The sensor is
   re-admitted (from the next row) when ``hold == 0`` and ``good >= readmit_after``.
4. **Suspension.**  Exclusion assumes at most ``max_excluded`` faulty sensors.  When rows
   stay UNRESOLVED after the allowed exclusions persistently (a score that goes up by one
   per unresolved row and down by one per tested row that is not, reaching
   ``mismatch_rows``), that assumption is refuted: the layout does not fit the sensors (an
   uncalibrated misalignment, a wrong noise model) or more sensors are faulty than can be
   excluded, and the exclusions made are not to be trusted.  The monitor then re-admits
   every sensor and only detects and flags (ALARM | UNRESOLVED) until the score is back at
   zero (one down per tested row that passes with every sensor).  The rule is causal, the
   same in the streaming :class:`~optosphere.Estimator`, in batch and in firmware.

A faulty sensor whose true reading is about zero (slow motion, or the motion happens to
be along its optical axis) looks healthy under ``zero``, ``stuck``, ``saturate`` or
``scale`` faults; that is harmless, because its error is then about zero too.

**Cost.**  One vectorised pass computes ``chi2`` and ``t`` for every row with all its
sensors (the fault-free case ends there).  The state machine then visits only rows that
failed that test and rows while some sensor is excluded; its step is a few 3x3 and 2x2
products, the same in C.

**Redundancy** (:func:`redundancy`).  A fault of sensor ``j`` shows in the residuals iff
the others still observe all three axes (then ``2N - 3 >= 1``); it can be told from a
fault of sensor ``i`` iff the sensors other than ``i`` and ``j`` observe all three axes
(which needs ``N >= 4``, i.e. at least 3 redundant readings left after excluding one
sensor).  Monitoring warns (or, with ``strict``, raises :class:`InputError`) when a layout
cannot detect, or cannot isolate; without isolation it detects and flags but never excludes.

**Window noise.**  The window test sums ``W`` rows: white noise keeps its per-row variance
after the ``1/sqrt(W)`` scaling, but the rounding errors of a whole-count sensor telescope
(the sum of ``e_n - e_(n-1)`` is ``e_n - e_(n-W)``), so its variance there is
:meth:`~optosphere.Layout.window_var_count2`, white + ``1/(6 W)``: the window test has its
own weights and patterns.

**Model.**  The test trusts the layout: ``noise_mm`` and ``rounding`` must describe the
sensors' real noise and the calibration must be right.  If not, the test fails
in many rows that exclusion cannot fix, and :func:`run_monitor` warns.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.layout import Layout
from .track import FLAG_ALARM, FLAG_SLOW, FLAG_UNMONITORED, FLAG_UNRESOLVED

__all__ = [
    "MonitorConfig",
    "MonitorResult",
    "Monitor",
    "Redundancy",
    "redundancy",
    "run_monitor",
    "thresholds",
    "check_redundancy",
    "RedundancyWarning",
    "FLAG_ALARM",
    "FLAG_UNRESOLVED",
    "FLAG_UNMONITORED",
    "FLAG_SLOW",
]


# Same criterion as the estimator's: a pattern of sensors observes all three axes when the
# smallest eigenvalue of its information exceeds this fraction of the full layout's largest.
_SINGULAR = 1e-10


class RedundancyWarning(UserWarning):
    """The layout (or a log's pattern of readings) is too thin to detect or isolate faults."""


@dataclass(frozen=True)
class MonitorConfig:
    """Settings of the integrity monitor (defaults suit the paper's octant layout).

    Parameters
    ----------
    p_false_alarm : float
        Per-sample false-alarm probability of the chi-square test (and the level at which
        an excluded sensor counts as faulty again).  1e-4: one false alarm in 10000
        fault-free samples, 10x below the goal of one per 1000.
    p_consistent : float
        A sample of an excluded sensor is consistent when its 2-dof statistic is below
        ``chi2.isf(p_consistent, 2)``.
    hold_off : int
        Samples an excluded sensor stays out after it was last found faulty (50 = 1 s at
        20 ms).
    readmit_after : int
        Consecutive consistent samples needed before re-admission.
    max_excluded : int
        Most sensors excluded at once (2: two simultaneous faults).
    window : int
        Rows of the window test (the same test on the sum of the last ``window`` rows,
        which finds persistent errors too small for one row: a bias of ``b`` counts shows
        ``sqrt(window)`` times more clearly); 0 turns it off.  50 = 1 s at 20 ms.
    min_squal : float or None
        Readings with surface quality below this count as no reading (None: no gate).
    mismatch_rows : int
        Net excess of unresolved rows (after the allowed exclusions) over tested rows that
        were resolved at which exclusion is suspended (module notes, step 4); 0 never
        suspends.  50 = 1 s at 20 ms, the window: under the model a row is unresolved with
        probability far below ``p_false_alarm``, so the score never gets there.
    strict : bool
        Raise :class:`InputError` instead of warning when the layout cannot isolate.
    """

    p_false_alarm: float = 1e-4
    p_consistent: float = 1e-3
    hold_off: int = 50
    readmit_after: int = 25
    max_excluded: int = 2
    window: int = 50
    min_squal: float | None = None
    mismatch_rows: int = 50
    strict: bool = False

    def __post_init__(self):
        for name in ("p_false_alarm", "p_consistent"):
            v = getattr(self, name)
            if not (0.0 < v < 1.0):
                raise InputError(f"monitor: {name} must be in (0, 1), got {v!r}")
        for name in ("hold_off", "readmit_after", "max_excluded", "window", "mismatch_rows"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 0:
                raise InputError(f"monitor: {name} must be a whole number >= 0, got {v!r}")
        if self.min_squal is not None and not math.isfinite(self.min_squal):
            raise InputError(f"monitor: min_squal must be a finite number, got {self.min_squal!r}")


@dataclass(frozen=True)
class Redundancy:
    """What a layout's redundancy allows.

    Attributes
    ----------
    dof : int
        Redundant readings per sample with every sensor, ``2N - 3``.
    undetectable : tuple of str
        Sensors whose faults can hide in the solution (the others do not observe all axes).
    inseparable : tuple of (str, str)
        Pairs whose faults look alike (the rest does not observe all axes).
    """

    dof: int
    undetectable: tuple
    inseparable: tuple

    @property
    def can_detect(self) -> bool:
        return self.dof >= 1 and not self.undetectable

    @property
    def can_isolate(self) -> bool:
        return self.can_detect and not self.inseparable

    def describe(self) -> str:
        """One line: what the layout can and cannot do."""
        if self.dof < 1:
            return f"{self.dof} redundant readings per sample: sensor faults cannot be detected (needs 2N - 3 >= 1)"
        if self.undetectable:
            return (f"faults of {', '.join(self.undetectable)} cannot be detected: without that sensor "
                    "the others do not observe all three axes")
        if self.inseparable:
            a, b = self.inseparable[0]
            more = f" (and {len(self.inseparable) - 1} more pairs)" if len(self.inseparable) > 1 else ""
            return (f"faults can be detected but not isolated: a fault of {a} looks like one of {b}{more}; "
                    "isolation needs the sensors other than any two to observe all three axes (N >= 4)")
        return f"{self.dof} redundant readings per sample: single faults can be detected and isolated"


def _observable(B: np.ndarray, w: np.ndarray, mask: np.ndarray, scale: float) -> bool:
    info = np.einsum("i,iak,ial->kl", np.where(mask, w, 0.0), B, B)
    return bool(np.linalg.eigvalsh(info)[0] > _SINGULAR * scale)


def redundancy(layout: Layout) -> Redundancy:
    """How far ``layout`` can detect and isolate single-sensor faults (see module notes)."""
    B = layout.reading_matrix_mm() * layout.counts_per_mm[:, None, None]
    w = 1.0 / layout.reading_var_count2
    N = layout.n_sensors
    scale = np.linalg.eigvalsh(np.einsum("i,iak,ial->kl", w, B, B))[-1]
    names = layout.names
    undetectable, inseparable = [], []
    for j in range(N):
        m = np.ones(N, bool)
        m[j] = False
        if not _observable(B, w, m, scale):
            undetectable.append(names[j])
        for i in range(j + 1, N):
            m2 = m.copy()
            m2[i] = False
            if not _observable(B, w, m2, scale):
                inseparable.append((names[j], names[i]))
    return Redundancy(2 * N - 3, tuple(undetectable), tuple(inseparable))


@dataclass(frozen=True, eq=False)
class MonitorResult:
    """What the monitor decided, row by row.

    Attributes
    ----------
    used : (n, N) bool
        Sensors the row's increment is to be solved from.
    chi2 : (n,)
        Residual statistic of the used sensors (NaN if they do not observe all axes).
    dof : (n,) int
        Its degrees of freedom, ``2k - 3`` (0 where unobservable).
    excluded : (n,) int64
        Bit mask of the sensors excluded by the monitor (bit i = sensor i, layout order).
    flags : (n,) int64
        :data:`FLAG_ALARM`, :data:`FLAG_UNRESOLVED`, :data:`FLAG_UNMONITORED`.
    """

    used: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    excluded: np.ndarray
    flags: np.ndarray

    @property
    def n_alarms(self) -> int:
        return int(np.count_nonzero(self.flags & FLAG_ALARM))


class _Pattern:
    """Everything the test needs for one set of used sensors (cached per bit mask).

    ``L`` (3, 2N) gain (rad/count, zero columns for unused sensors), ``P`` (3, 3) rad^2,
    ``Cinv`` (N, 2, 2) 1/count^2 inverse of the residual covariance (used sensors) or of
    the prediction covariance (the others), ``isolable`` (N,) bool: used and excluding it
    leaves an observable set, ``dof``.
    """

    __slots__ = ("L", "P", "R", "Cinv", "isolable", "dof", "w")


class Monitor:
    """The integrity monitor of one layout (see the module notes for the method).

    Parameters
    ----------
    layout : Layout
        Geometry, calibration and noise (``noise_mm`` sets the test's scale).
    config : MonitorConfig, optional
    """

    def __init__(self, layout: Layout, config: MonitorConfig | None = None):
        self.layout = layout
        self.config = config = MonitorConfig() if config is None else config
        N = layout.n_sensors
        if N > 62:
            raise InputError("monitoring handles at most 62 sensors")  # bit masks are int64
        self.N = N
        self.B = layout.reading_matrix_mm() * layout.counts_per_mm[:, None, None]  # (N, 2, 3) counts/rad
        self.var = layout.reading_var_count2  # (N,) count^2, one reading
        self.w = 1.0 / self.var
        # The window sums' variance (module notes): its own patterns unless it is the same.
        self.var_win = layout.window_var_count2(config.window) if config.window > 0 else self.var
        self._win_differs = not np.array_equal(self.var_win, self.var)
        self._scale = np.linalg.eigvalsh(np.einsum("i,iak,ial->kl", self.w, self.B, self.B))[-1]
        self._bits = 1 << np.arange(N, dtype=np.int64)
        # Thresholds indexed by dof (a table, as the C port has it); index 0 unused.
        self.T, self.T_fault2, self.T_ok2 = thresholds(config, N)
        self.redundancy = redundancy(layout)
        self.exclusion = self.redundancy.can_isolate and config.max_excluded > 0
        self._cache: dict[tuple[int, bool], _Pattern | None] = {}

    # ------------------------------------------------------------------ per pattern

    def pattern(self, key: int, win: bool = False) -> _Pattern | None:
        """Cached gain, covariance and per-sensor statistics' weights for bit mask ``key``
        (``win``: with the window sums' variances)."""
        win = win and self._win_differs
        if (key, win) in self._cache:
            return self._cache[(key, win)]
        mask = ((key >> np.arange(self.N)) & 1).astype(bool)
        if win and self.pattern(key) is None:
            # Observability is the geometry's: decided with the row's weights.
            self._cache[(key, win)] = None
            return None
        var = self.var_win if win else self.var
        w = np.where(mask, 1.0 / var, 0.0)
        Bw = self.B * w[:, None, None]
        info = np.einsum("iak,ial->kl", Bw, self.B)
        if not win and np.linalg.eigvalsh(info)[0] <= _SINGULAR * self._scale:
            self._cache[(key, win)] = None
            return None
        p = _Pattern()
        P = np.linalg.inv(info)
        p.P = 0.5 * (P + P.T)
        p.L = p.P @ Bw.reshape(-1, 3).T
        p.R = np.eye(2 * self.N) - self.B.reshape(-1, 3) @ p.L  # residual operator, (2N, 2N)
        BPB = np.einsum("iak,kl,ibl->iab", self.B, p.P, self.B)  # (N, 2, 2) count^2
        eye = np.eye(2)[None] * var[:, None, None]
        C = np.where(mask[:, None, None], eye - BPB, eye + BPB)
        # C_j is singular for a used sensor the others cannot do without (its residual is
        # identically zero in some direction): pinv tests the remaining direction, and such
        # a sensor is not a candidate for exclusion.
        p.Cinv = np.linalg.pinv(C, rcond=1e-9, hermitian=True)
        iso = mask.copy()
        for j in np.flatnonzero(mask):
            m = mask.copy()
            m[j] = False
            iso[j] = _observable(self.B, self.w, m, self._scale) and m.sum() * 2 - 3 >= 1
        p.isolable = iso
        p.dof = int(2 * mask.sum() - 3)
        p.w = w
        self._cache[(key, win)] = p
        return p

    def _test(self, c: np.ndarray, key: int, win: bool = False) -> tuple[_Pattern | None, float, np.ndarray]:
        """One row: pattern, chi2 and per-sensor statistics t (N,) of used set ``key``
        (``win``: ``c`` are window sums, tested with their variances).

        ``c`` (N, 2) counts with zeros where there is no reading (those t are meaningless).
        """
        p = self.pattern(key, win)
        if p is None:
            return None, math.nan, np.zeros(self.N)
        mask = ((key >> np.arange(self.N)) & 1).astype(bool)
        phi = p.L @ c.reshape(-1)
        r = c - self.B @ phi
        x2 = float(np.sum(p.w[mask] * np.sum(r[mask] ** 2, axis=1)))
        t = np.einsum("ia,iab,ib->i", r, p.Cinv, r)
        return p, x2, t

    # ------------------------------------------------------------------ all rows

    def _pass1(self, c: np.ndarray, keys: np.ndarray, win: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """chi2 (n,) and dof (n,) of every row ``c`` (n, N, 2) with its set ``keys`` (n,), vectorised
        (``win``: window sums)."""
        n, N, _ = c.shape
        x2 = np.full(n, np.nan)
        dof = np.zeros(n, dtype=np.int64)
        uniq, inverse = np.unique(keys, return_inverse=True)
        for k, key in enumerate(uniq):
            p = self.pattern(int(key), win)
            if p is None:
                continue
            rows = inverse == k if len(uniq) > 1 else slice(None)
            w2 = np.repeat(p.w, 2)
            ck = c[rows].reshape(-1, 2 * N)
            # Residual = (I - B L) c: one (2N, 2N) product per row, all rows of the pattern at once.
            r = ck @ p.R.T
            x2[rows] = (r * r) @ w2
            dof[rows] = p.dof
        return x2, dof

    def run(self, counts: np.ndarray, squal: np.ndarray | None = None) -> MonitorResult:
        """Monitor every row of a log.

        Parameters
        ----------
        counts : (n, N, 2) counts, NaN where a sensor gave no reading
        squal : (n, N), optional; surface quality, NaN where not logged

        Returns
        -------
        MonitorResult
        """
        cfg = self.config
        counts = np.asarray(counts, float)
        n, N, _ = counts.shape
        if N != self.N:
            raise InputError(f"monitor: counts have {N} sensors, the layout {self.N}")
        valid = ~np.isnan(counts[:, :, 0])
        if cfg.min_squal is not None and squal is not None:
            with np.errstate(invalid="ignore"):
                valid &= ~(np.asarray(squal, float) < cfg.min_squal)  # NaN squal: not logged, no gate
        c = np.where(valid[..., None], counts, 0.0)
        keys = valid.astype(np.int64) @ self._bits

        # Window sums over the last W rows, scaled by 1/sqrt(W) so that their noise is that of
        # one row; a sensor takes part in a row's window test once it has read W rows in a row.
        W = cfg.window
        if W > 0:
            idx = np.arange(n)[:, None]
            run_len = idx - np.maximum.accumulate(np.where(valid, -1, idx), axis=0)
            win_ok = run_len >= W
            cs = np.concatenate([np.zeros((1, N, 2)), np.cumsum(c, axis=0)])
            cw = (cs[1:] - cs[np.maximum(np.arange(1, n + 1) - W, 0)]) / math.sqrt(W)
            keys_w = win_ok.astype(np.int64) @ self._bits
        else:
            win_ok = np.zeros_like(valid)
            cw = np.zeros_like(c)
            keys_w = np.zeros(n, dtype=np.int64)

        # Pass 1, vectorised per pattern: every row with all its sensors.  Fault-free logs end here.
        x2, dof = self._pass1(c, keys)
        x2w, dofw = self._pass1(cw, keys_w, win=True) if W > 0 else (np.full(n, np.nan), np.zeros(n, np.int64))
        alarm = ((dof >= 1) & (x2 > self.T[dof])) | ((dofw >= 1) & (x2w > self.T[dofw]))

        used = valid.copy()
        excluded = np.zeros(n, dtype=np.int64)
        # Unsolvable rows (x2 NaN) get no monitor flag: the estimator flags them as unsolved.
        flags = np.where((dof < 1) & ~np.isnan(x2), FLAG_UNMONITORED, 0).astype(np.int64)

        # Pass 2: the state machine, over alarm rows and rows while a sensor is excluded.
        state = _State(N)
        alarm_rows = np.flatnonzero(alarm)
        i = 0
        tested = np.cumsum(dof >= 1)  # rows with a test, for the suspension score of skipped rows
        while i < n:
            if not state.excluded and not state.suspended:
                k = int(np.searchsorted(alarm_rows, i))
                j = n if k == len(alarm_rows) else int(alarm_rows[k])
                if j > i:
                    # Rows without an alarm and nothing excluded: each tested one lowers the score.
                    state.score = max(0, state.score - int(tested[j - 1] - (tested[i - 1] if i else 0)))
                if j == n:
                    break
                i = j
                if not self.exclusion:
                    # Detect and flag only: every failure stays unresolved (window ones too).
                    flags[i] |= FLAG_ALARM | FLAG_UNRESOLVED | (0 if x2[i] > self.T[dof[i]] else FLAG_SLOW)
                    i += 1
                    continue
            u, x2[i], dof[i], excluded[i], flags[i] = self.step(state, c[i], cw[i], int(keys[i]), int(keys_w[i]))
            used[i] = u
            i += 1

        warn_unresolved(flags, cfg, self.exclusion, stacklevel=4)
        return MonitorResult(used, x2, dof, excluded, flags)

    def step(self, s: "_State", c: np.ndarray, cw: np.ndarray, key_valid: int, key_win: int):
        """One row of the state machine (the part the C port mirrors line by line).

        Parameters
        ----------
        s : the state, updated in place
        c : (N, 2) the row's counts, 0 where there is no reading
        cw : (N, 2) the sum of the last ``window`` rows' counts over ``sqrt(window)``
        key_valid : bit mask of the sensors with a reading
        key_win : bit mask of the sensors that read all of the last ``window`` rows

        Returns
        -------
        (used (N,) bool, chi2, dof, excluded bit mask, flags) of the row
        """
        cfg = self.config
        flags = 0
        newly = 0
        if s.suspended:
            return self._step_suspended(s, c, cw, key_valid, key_win)
        key = key_valid & ~s.excluded
        p, x2, t = self._test(c, key)
        pw, x2w, tw = self._test(cw, key & key_win, True) if key_win else (None, math.nan, None)
        tested = p is not None and p.dof >= 1
        if p is None:
            pass  # unsolvable: nothing to test, the estimator flags the row
        elif p.dof < 1:
            flags |= FLAG_UNMONITORED
        else:
            while True:
                fail_row = x2 > self.T[p.dof]
                fail_win = pw is not None and pw.dof >= 1 and x2w > self.T[pw.dof]
                if not (fail_row or fail_win):
                    break
                flags |= FLAG_ALARM if fail_row else FLAG_ALARM | FLAG_SLOW
                # Leave-one-out: the sensor whose exclusion lowers the failing statistic most.
                cand = np.where(p.isolable, t, -np.inf) if fail_row else np.where(pw.isolable, tw, -np.inf)
                j = int(np.argmax(cand))
                # A test (the row's or the window's) that still fails after the exclusions
                # allowed leaves the row unresolved: its attitude carries an error the monitor
                # could not remove.
                if not np.isfinite(cand[j]) or bin(s.excluded).count("1") >= cfg.max_excluded:
                    flags |= FLAG_UNRESOLVED
                    break
                key2 = key & ~(1 << j)
                p2, x2b, t2 = self._test(c, key2)
                if p2 is None or p2.dof < 1:
                    flags |= FLAG_UNRESOLVED
                    break
                s.excluded |= 1 << j
                newly |= 1 << j
                s.hold[j] = cfg.hold_off
                s.good[j] = 0
                key, p, x2, t = key2, p2, x2b, t2
                pw, x2w, tw = self._test(cw, key & key_win, True) if key_win else (None, math.nan, None)
        row_excluded = s.excluded
        # Re-admission bookkeeping for the sensors excluded before this row: judged by their
        # prediction error from the sensors in use, in this row and over the window.
        for j in range(self.N):
            bit = 1 << j
            if not (row_excluded & bit) or (newly & bit):
                continue
            if (key_valid & bit) and p is not None:
                tj = t[j]
                twj = tw[j] if (pw is not None and key_win & bit) else math.nan
                if tj > self.T_fault2 or twj > self.T_fault2:
                    s.hold[j] = cfg.hold_off
                    s.good[j] = 0
                    continue
                # The window's verdict counts where the sensor has one (NaN: it has not read
                # all of the last W rows, e.g. after a dropout); the row's always does.
                ok = tj <= self.T_ok2 and not (twj > self.T_ok2)
                s.good[j] = s.good[j] + 1 if ok else 0
            if s.hold[j] > 0:
                s.hold[j] -= 1
            if s.hold[j] == 0 and s.good[j] >= cfg.readmit_after:
                s.excluded &= ~bit
        used = ((key >> np.arange(self.N)) & 1).astype(bool)
        if tested:
            s.score = s.score + 1 if flags & FLAG_UNRESOLVED else max(0, s.score - 1)
            if cfg.mismatch_rows > 0 and s.score >= cfg.mismatch_rows:
                # Exclusion does not resolve the failures: suspend it (module notes, step 4).
                s.suspended = True
                s.excluded = 0
                s.hold = [0] * self.N
                s.good = [0] * self.N
        return used, x2, (p.dof if p is not None else 0), row_excluded, flags

    def _step_suspended(self, s: "_State", c: np.ndarray, cw: np.ndarray, key_valid: int, key_win: int):
        """A row while exclusion is suspended: every sensor with a reading, detect and flag."""
        flags = 0
        p, x2, _ = self._test(c, key_valid)
        pw, x2w, _ = self._test(cw, key_valid & key_win, True) if key_win else (None, math.nan, None)
        if p is not None and p.dof < 1:
            flags |= FLAG_UNMONITORED
        if p is not None and p.dof >= 1:
            fail_row = x2 > self.T[p.dof]
            fail_win = pw is not None and pw.dof >= 1 and x2w > self.T[pw.dof]
            if fail_row or fail_win:
                flags |= FLAG_ALARM | FLAG_UNRESOLVED | (0 if fail_row else FLAG_SLOW)
                s.score = min(s.score + 1, self.config.mismatch_rows)
            else:
                s.score -= 1
                if s.score <= 0:
                    s.score = 0
                    s.suspended = False
        used = ((key_valid >> np.arange(self.N)) & 1).astype(bool)
        return used, x2, (p.dof if p is not None else 0), 0, flags


def thresholds(config: MonitorConfig, n_sensors: int) -> tuple[np.ndarray, float, float]:
    """The test's thresholds: ``T`` (2N + 1,) indexed by dof (``T[0] = inf``), and the 2-dof
    thresholds of "faulty again" and "consistent" (what the C core takes as its table)."""
    dofs = np.arange(2 * n_sensors + 1)
    # chdtri(dof, p) is what scipy.stats.chi2.isf(p, dof) computes (the same values bit for
    # bit), without importing scipy.stats: ~0.4-0.8 s of every estimate command's start
    # (scipy.special alone is less than half of it).
    from scipy.special import chdtri

    T = np.r_[np.inf, chdtri(dofs[1:], config.p_false_alarm)]
    return T, float(chdtri(2, config.p_false_alarm)), float(chdtri(2, config.p_consistent))


def warn_unresolved(flags: np.ndarray, config: MonitorConfig, exclusion: bool, stacklevel: int = 3) -> None:
    """Warn when many rows stay unresolved: the faults outnumber what exclusion can fix, or
    the layout's noise or calibration is wrong.  (A layout that cannot isolate was warned
    about already: it flags every alarm unresolved.)"""
    # In slices: `flags & FLAG_UNRESOLVED` of a whole long log is a fresh array the size of
    # flags (16 MB for 2 M rows, its pages faulted in for one count); a slice's stays in cache.
    step = 1 << 16
    n_unresolved = sum(int(np.count_nonzero(flags[i:i + step] & FLAG_UNRESOLVED)) for i in range(0, len(flags), step))
    warn_unresolved_count(n_unresolved, len(flags), config, exclusion, stacklevel=stacklevel + 1)


def warn_unresolved_count(n_unresolved: int, n: int, config: MonitorConfig, exclusion: bool,
                          stacklevel: int = 3) -> None:
    """:func:`warn_unresolved` from the counts: ``n_unresolved`` of ``n`` rows (a log in pieces)."""
    if exclusion and n_unresolved > max(10, 0.01 * n):
        warnings.warn(
            f"the residual test failed in {n_unresolved} of {n} rows even after excluding sensors "
            f"(expected about {2 * config.p_false_alarm * n:.2g} alarms in all without faults): more sensors are "
            "faulty than can be excluded, or the layout's noise model or calibration does not fit the sensors "
            f"(exclusion was suspended where that persisted, MonitorConfig.mismatch_rows = {config.mismatch_rows})",
            RedundancyWarning, stacklevel=stacklevel)


def check_redundancy(layout: Layout, config: MonitorConfig, stacklevel: int = 3) -> Redundancy:
    """Warn (or with ``config.strict`` raise :class:`InputError`) when ``layout`` cannot
    isolate faults; returns its :class:`Redundancy`."""
    red = redundancy(layout)
    if not red.can_isolate:
        msg = f"layout {layout.name or ''}: {red.describe()}".replace("layout : ", "layout: ")
        if config.strict:
            raise InputError(msg)
        tail = "; monitoring detects and flags but does not exclude" if red.can_detect else "; monitoring is off"
        warnings.warn(msg + tail, RedundancyWarning, stacklevel=stacklevel)
    return red


class _State:
    """The monitor's state between rows: a bit mask and two small counters per sensor."""

    __slots__ = ("excluded", "hold", "good", "score", "suspended")

    def __init__(self, n: int):
        self.excluded = 0
        self.hold = [0] * n
        self.good = [0] * n
        self.score = 0  # suspension score (module notes, step 4)
        self.suspended = False


def run_monitor(counts: np.ndarray, layout: Layout, config: MonitorConfig | None = None,
                squal: np.ndarray | None = None) -> MonitorResult:
    """Check ``layout``'s redundancy (warn or raise) and monitor ``counts`` (n, N, 2)."""
    mon = Monitor(layout, config)
    red = check_redundancy(layout, mon.config, stacklevel=4)
    if not red.can_isolate:
        if not red.can_detect and red.dof < 1:
            n = len(counts)
            N = layout.n_sensors
            valid = ~np.isnan(np.asarray(counts, float)[:, :, 0])
            return MonitorResult(valid, np.full(n, np.nan), np.zeros(n, np.int64), np.zeros(n, np.int64),
                                 np.full(n, FLAG_UNMONITORED, np.int64))
    return mon.run(counts, squal)
