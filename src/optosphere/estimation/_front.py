"""The front of estimation: :func:`estimate` validates its input and dispatches to an engine.

Engines (same interface: ``run(log, layout, config, uncertainty) -> (Track, exclusion)``):
:mod:`._engine_c` (the compiled core, the firmware's own code) and :mod:`._engine_numpy`
(the vectorised reference).  Both return :class:`~.track.Track`.
"""

from __future__ import annotations

from ..geometry.layout import Layout
from ..io.log import Log
from . import _engine_c, _engine_numpy
from .monitor import MonitorConfig
from .track import Track

__all__ = ["estimate"]

BACKENDS = ("auto", "c", "numpy")


def estimate(log: Log, layout: Layout, *, uncertainty: bool = True,
             monitor: bool | MonitorConfig = True, backend: str = "auto", threads: int | None = None) -> Track:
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
    threads : int or None
        Cores the C engine uses (None, the default: all this process may run on).  1 is the
        firmware library's sequential loop; with more, blocks of rows run in parallel and the
        attitude chain is a blocked product: the same increments, monitor decisions and flags,
        the attitude within 1e-12 of the sequential loop's (rounding), and the same bits for
        any number of threads > 1 and from run to run.  The NumPy engine ignores it.

    Returns
    -------
    Track
    """
    if log.n_sensors != layout.n_sensors:
        raise ValueError(f"log has {log.n_sensors} sensors, layout {layout.n_sensors}")
    if log.names is not None and tuple(log.names) != tuple(layout.names):
        raise ValueError("log and layout name the sensors differently; read the log with this layout")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'auto', 'c' or 'numpy', got {backend!r}")
    config = None if monitor is False else (monitor if isinstance(monitor, MonitorConfig) else MonitorConfig())
    threads = _engine_c.resolve_threads(threads)
    # One rule for batch and streaming: the monitor itself suspends exclusion where it does not
    # resolve the failures (MonitorConfig.mismatch_rows), row by row, as the Estimator and the
    # firmware do; there is no whole-log rule here.
    track, _ = _estimate_monitored(log, layout, config, uncertainty, backend, threads)
    return track


def _estimate_monitored(log: Log, layout: Layout, config: MonitorConfig | None, uncertainty: bool,
                        backend: str, threads: int = 1) -> tuple[Track, bool]:
    """One pass of :func:`estimate` on the engine ``backend`` selects; also returns whether
    the monitor could exclude."""
    if backend == "numpy":
        return _engine_numpy.run(log, layout, config, uncertainty)
    if backend == "auto" and not _engine_c.supports(layout):
        _engine_c.warn_fallback()
        return _engine_numpy.run(log, layout, config, uncertainty)
    if config is None or backend == "c" or _engine_c.supports_monitor(layout, config):
        return _engine_c.run(log, layout, config, uncertainty, stacklevel=5, threads=threads)
    # A window longer than the compiled monitor takes: the NumPy monitor, the C increments.
    return _engine_numpy.run(log, layout, config, uncertainty, solve=_engine_c.estimate_unmonitored)
