"""The C core from Python: streaming :class:`Estimator`, batch estimation, recursive least squares.

The arithmetic lives in ``csrc/optosphere.c`` (the library firmware links as is), compiled
into :mod:`optosphere._core`.  This module gives it a NumPy face: it turns a
:class:`~optosphere.Layout` into the C layout, allocates output arrays and checks shapes.
The NumPy implementation in :mod:`optosphere.estimation` stays the readable reference; both
agree to 1e-12 (``tests/test_core.py``).

>>> import numpy as np, optosphere as osp
>>> est = osp.Estimator(osp.Layout.octant())
>>> est.update(np.zeros((8, 2)))          # no motion: identity
(1.0, 0.0, 0.0, 0.0)
>>> row = np.full((8, 2), np.nan)         # no sensor has a reading: data, not an error
>>> est.update(row)[0], est.flags
(nan, 1)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .layout import Layout

if TYPE_CHECKING:
    from .estimation import Track
    from .monitor import MonitorConfig

try:
    _core = importlib.import_module("._core", __package__)
except ImportError as exc:  # pragma: no cover - exercised only without a build
    _core = None
    _IMPORT_ERROR = exc
else:
    _IMPORT_ERROR = None

__all__ = ["Estimator", "available", "supports", "supports_monitor", "rls_update_batch", "MAX_SENSORS",
           "MONITOR_MAX_WINDOW"]

#: Most sensors the compiled core takes (its sensor pattern is a 32-bit mask).
MAX_SENSORS = _core.MAX_SENSORS if _core is not None else 0
#: Longest window test of the compiled monitor, rows (OSP_MONITOR_MAX_WINDOW).
MONITOR_MAX_WINDOW = _core.MONITOR_MAX_WINDOW if _core is not None else 0


def available() -> bool:
    """True if the compiled core :mod:`optosphere._core` could be imported."""
    return _core is not None


def supports(layout: Layout) -> bool:
    """True if the compiled core is available and takes ``layout`` (at most MAX_SENSORS)."""
    return _core is not None and layout.n_sensors <= MAX_SENSORS


def supports_monitor(layout: Layout, config: "MonitorConfig") -> bool:
    """True if the compiled core can monitor ``layout`` with ``config`` (window short enough)."""
    return supports(layout) and config.window <= MONITOR_MAX_WINDOW


_warned = False


def warn_fallback() -> None:
    """Warn once per process that the NumPy reference runs because the core is not built."""
    global _warned
    if _core is None and not _warned:
        _warned = True
        import warnings

        warnings.warn(
            f"optosphere._core is not built ({_IMPORT_ERROR}); using the NumPy reference, which is "
            "correct but slower. `pip install .` compiles the C core.",
            RuntimeWarning,
            stacklevel=3,
        )


def _require() -> None:
    if _core is None:
        raise ImportError(
            "optosphere._core is not built; install the package with `pip install .` "
            "(or `pip install -e .`), which compiles csrc/ with the system's C compiler"
        ) from _IMPORT_ERROR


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
        :mod:`optosphere.monitor`): every sample is tested, faulty sensors are excluded
        before the increment is solved and re-admitted later.  False (default): off;
        True: the default :class:`~optosphere.MonitorConfig`.  Warns (or raises, with
        ``strict``) when the layout has too little redundancy to isolate faults.

    Notes
    -----
    The estimator starts at the identity attitude (SPEC §1: S coincides with C before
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
                 *, _stacklevel: int = 2):
        _require()
        if layout.n_sensors > MAX_SENSORS:
            raise ValueError(f"the C core takes at most {MAX_SENSORS} sensors, the layout has {layout.n_sensors}")
        f = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        super().__init__(
            f(layout.position_mm), f(layout.x_axis), f(layout.y_axis), f(layout.counts_per_mm),
            f(layout.noise_mm), f(layout.misalignment_deg), f(layout.scale), bool(uncertainty),
        )
        self.layout = layout
        self.monitor_config = None
        self.exclusion = False
        if monitor is not False:
            from .monitor import MonitorConfig, check_redundancy, thresholds

            cfg = monitor if isinstance(monitor, MonitorConfig) else MonitorConfig()
            if cfg.window > MONITOR_MAX_WINDOW:
                raise ValueError(f"the C monitor's window takes at most {MONITOR_MAX_WINDOW} rows, got {cfg.window} "
                                 "(rebuild with a larger OSP_MONITOR_MAX_WINDOW, or use backend='numpy')")
            check_redundancy(layout, cfg, stacklevel=_stacklevel + 1)
            T, t_fault2, t_ok2 = thresholds(cfg, layout.n_sensors)
            can_isolate, undetectable, exclusion = self._set_monitor(
                f(T[1:2 * layout.n_sensors - 2]), t_fault2, t_ok2, int(cfg.hold_off), int(cfg.readmit_after),
                int(cfg.max_excluded), int(cfg.window), -np.inf if cfg.min_squal is None else float(cfg.min_squal))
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

    def batch(self, counts: ArrayLike, t: ArrayLike | None = None, *, euler: bool = True,
              squal: ArrayLike | None = None) -> "Track":
        """Process many samples, continuing from the current state.

        Parameters
        ----------
        counts : array_like, shape (n, N, 2)
            Counts per interval, NaN where a sensor gave no reading.
        t : array_like, shape (n,), optional
            Times for the returned track, s; default: the sample numbers since the
            estimator started (1, 2, ...).
        euler : bool
            Compute Euler angles (``euler_deg``; NaN-filled if False).
        squal : array_like, shape (n, N), optional
            Surface quality for the monitor's gate (NaN: not logged); ignored without
            monitoring or without ``min_squal``.

        Returns
        -------
        Track
            ``quat`` (n, 4), ``euler_deg`` (n, 3), ``phi_c`` (n, 3) rad, ``cov_c``
            (n, 3, 3) rad^2 and ``sigma_euler_deg`` (n, 3) deg (None without
            uncertainty), ``n_used`` (n,), ``flags`` (n,); with monitoring ``chi2``,
            ``chi2_dof`` and ``excluded`` (n,) too.
        """
        from .estimation import Track

        c = np.ascontiguousarray(counts, dtype=np.float64)
        N = self.n_sensors
        if c.ndim != 3 or c.shape[1:] != (N, 2):
            raise ValueError(f"counts must have shape (n, {N}, 2), got {c.shape}")
        n = len(c)
        start = self.n_samples
        quat = np.empty((n, 4))
        eul = np.empty((n, 3))
        phi = np.empty((n, 3))
        cov = np.empty((n, 3, 3)) if self.uncertainty else None
        sig = np.empty((n, 3)) if self.uncertainty else None
        n_used = np.empty(n, dtype=np.int64)
        flags = np.empty(n, dtype=np.int64)
        mon = ()
        if self.monitoring:
            sq = None
            if squal is not None and self.monitor_config.min_squal is not None:
                sq = np.ascontiguousarray(squal, dtype=np.float64)
                if sq.shape != (n, N):
                    raise ValueError(f"squal must have shape ({n}, {N}), got {sq.shape}")
            mon = (sq, np.empty(n), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64))
        self._run(c, quat, eul if (euler or self.uncertainty) else None, phi, cov, sig, n_used, flags, *mon)
        if not euler and not self.uncertainty:
            eul.fill(np.nan)
        if t is None:
            t = np.arange(start + 1, start + n + 1, dtype=np.float64)
        else:
            t = np.asarray(t, dtype=np.float64).reshape(-1)
            if len(t) != n:
                raise ValueError(f"t has {len(t)} values for {n} rows")
        if mon:
            return Track(t, quat, eul, phi, cov, sig, n_used, flags, mon[1], mon[2], mon[3])
        return Track(t, quat, eul, phi, cov, sig, n_used, flags)


def rls_update_batch(
    x: ArrayLike, P: ArrayLike, A: ArrayLike, y: ArrayLike, w: ArrayLike, lam: float = 1.0, *, history: bool = False
) -> tuple[np.ndarray, ...]:
    """Weighted recursive least squares with forgetting over many 2-row measurements.

    For every row k, with ``y_k = A_k x + e``, ``var(e) = 1/w_k`` per component::

        S = A P A^T + (lam / w) I_2
        K = P A^T S^-1
        x <- x + K (y - A x)
        P <- (P - K A P) / lam,  then P <- (P + P^T) / 2

    A row with ``w = 0`` carries no information (only ``P <- P / lam``).

    Parameters
    ----------
    x : array_like, shape (p,)
        Initial parameters, 1 <= p <= 8.
    P : array_like, shape (p, p)
        Initial covariance (symmetric positive semi-definite).
    A : array_like, shape (n, 2, p)
        Regressors.
    y : array_like, shape (n, 2)
        Measurements.
    w : array_like, shape (n,) or scalar
        Weights, >= 0 (inverse noise variance).
    lam : float
        Forgetting factor in (0, 1]; 1 = ordinary (weighted) recursive least squares.
    history : bool
        Also return x after every row.

    Returns
    -------
    x : ndarray, shape (p,)
    P : ndarray, shape (p, p)
    x_history : ndarray, shape (n, p)
        Only if ``history``.

    Raises
    ------
    ValueError
        On bad shapes, ``lam`` outside (0, 1], negative or non-finite weights,
        non-finite A or y, or a non-positive-definite ``S`` -- naming the row.
        The inputs are not modified.
    """
    _require()
    x = np.array(x, dtype=np.float64).reshape(-1)  # copies: the inputs stay as they were
    p = len(x)
    if not 1 <= p <= _core.RLS_MAX_PARAMS:
        raise ValueError(f"x must have 1 to {_core.RLS_MAX_PARAMS} parameters, got {p}")
    P = np.array(P, dtype=np.float64)
    if P.shape != (p, p):
        raise ValueError(f"P must have shape ({p}, {p}), got {P.shape}")
    A = np.ascontiguousarray(A, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (2, p):
        raise ValueError(f"A must have shape (n, 2, {p}), got {A.shape}")
    n = len(A)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if y.shape != (n, 2):
        raise ValueError(f"y must have shape ({n}, 2), got {y.shape}")
    w = np.ascontiguousarray(np.broadcast_to(np.asarray(w, dtype=np.float64), (n,)))
    hist = np.empty((n, p)) if history else None
    _core.rls_run(x, P, A, y, w, float(lam), hist)
    return (x, P, hist) if history else (x, P)
