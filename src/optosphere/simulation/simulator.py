"""Simulated instruments: motion of the shell, sensor readings, truth (paper Section 4, docs/conventions.md §2).

The default is the paper's Section 4.1 set-up: 20 ms steps for 100 s, each step a turn
about a random axis by an angle uniform in ±0.573°, Gaussian white noise of 0.0009 mm per
axis per sample on the octant layout.  Every other instrument is a :class:`Layout` away.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..geometry.layout import Layout
from ..geometry.rotation import quat_as_euler_zyx_deg, quat_canonical, quat_chain, quat_from_rotvec
from ..io.log import Log
from .faults import Fault, apply_faults
from .motion import Coning, Compose, Motion, Turn, Vibration, vibration_spectrum

__all__ = ["Simulation", "simulate", "motion", "continuous_motion", "motion_moment", "readings_counts", "MOTIONS",
           "FIXED_AXIS_MOTIONS"]

MOTIONS = ("paper", "smooth", "spin", "coning", "vibration", "manoeuvre")
#: Motions whose axis is fixed within every interval (increment = integrated rate).
FIXED_AXIS_MOTIONS = ("paper", "spin")


def _random_axes(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def motion(kind: str, n: int, dt_s: float, rng: np.random.Generator, *, max_step_deg: float = 0.573,
           rate_dps: float = 10.0) -> np.ndarray:
    """Increments ``phi_c`` (n, 3), radians, of a fixed-axis motion profile.

    Parameters
    ----------
    kind : {"paper", "spin"}
        ``paper``: every step a random axis (uniform on the sphere) and an angle uniform
        in ``±max_step_deg`` (Section 4.1).  ``spin``: constant rate ``rate_dps`` about one
        random axis (spherical motors).  The continuous motions are :func:`continuous_motion`.
    n : number of intervals
    dt_s : interval, s
    rng : numpy Generator
    """
    if kind == "paper":
        angle = np.radians(rng.uniform(-max_step_deg, max_step_deg, n))
        return _random_axes(rng, n) * angle[:, None]
    if kind == "spin":
        return np.tile(_random_axes(rng, 1)[0] * np.radians(rate_dps) * dt_s, (n, 1))
    raise ValueError(f"unknown fixed-axis motion {kind!r}; choose one of {', '.join(FIXED_AXIS_MOTIONS)}")


def continuous_motion(kind: str, duration_s: float, rng: np.random.Generator, *, rate_dps: float = 10.0,
                      cone_hz: float = 1.0, cone_deg: float = 1.0) -> Motion:
    """A continuous motion (:mod:`optosphere.simulation.motion`) by name.

    ``smooth``: band-limited rotation, three incommensurate sinusoids (0.02-0.5 Hz) per axis
    of the rotation vector, rate about ``rate_dps`` per axis.  ``coning``: a cone of
    ``cone_deg`` half-angle at ``cone_hz`` about a random axis.  ``vibration``: multi-axis
    angular vibration, flat spectrum 1-``cone_hz``·10 Hz, ``cone_deg`` RMS per axis, random
    phases (coning at every line).  ``manoeuvre``: overlapping minimum-jerk turns of 30-120°
    about random axes (one starting every 1.5 s, each 2 s long; peak rate about 100°/s),
    with a cone of ``cone_deg`` at ``cone_hz`` on top (``cone_deg`` = 0: none).
    """
    if kind == "smooth":
        freq_hz = rng.uniform(0.02, 0.5, (3, 3))
        amp = np.radians(rate_dps) / 3.0 * rng.uniform(0.5, 1.0, (3, 3))
        phase = rng.uniform(0, 2 * np.pi, (3, 3))
        w = 2 * np.pi * freq_hz
        # Line k of axis j: amplitude amp/w in the rotation vector's component j, so amp in its rate.
        lines_amp = np.zeros((9, 3))
        lines_phase = np.zeros((9, 3))
        for ax in range(3):
            lines_amp[3 * ax: 3 * ax + 3, ax] = amp[ax] / w[ax]
            lines_phase[3 * ax: 3 * ax + 3, ax] = phase[ax]
        return Vibration(freq_hz.ravel(), lines_amp, lines_phase)
    if kind == "coning":
        return Coning(cone_hz, cone_deg, axis=_random_axes(rng, 1)[0], phase_rad=rng.uniform(0, 2 * np.pi))
    if kind == "vibration":
        f, a, p = vibration_spectrum(rng, f_lo_hz=1.0, f_hi_hz=10.0 * cone_hz, rms_deg=cone_deg)
        return Vibration(f, a, p)
    if kind == "manoeuvre":
        starts = np.arange(0.0, max(duration_s, 1e-9), 1.5)
        turns = [Turn(_random_axes(rng, 1)[0], rng.uniform(30, 120) * rng.choice([-1, 1]), s, 2.0) for s in starts]
        if cone_deg > 0:
            turns.append(Coning(cone_hz, cone_deg, axis=_random_axes(rng, 1)[0], phase_rad=rng.uniform(0, 2 * np.pi)))
        return Compose(*turns)
    raise ValueError(f"unknown motion {kind!r}; choose one of {', '.join(MOTIONS)}")


def motion_moment(kind: str, dt_s: float, *, max_step_deg: float = 0.573, rate_dps: float = 10.0) -> np.ndarray:
    """Second moment ``E[phi phi^T]`` of one interval's increment of :func:`motion`, rad^2, (3, 3).

    ``paper``: axis uniform on the sphere, angle uniform in ``±a``: ``a^2/9 I``.  ``smooth``:
    per axis three sinusoids of amplitude ``rate/3 U(0.5, 1)``: ``7/72 (rate dt)^2 I`` (to
    first order in ``2 pi f dt``).  ``spin``: ``(rate dt)^2 / 3 I`` averaged over the random
    axis (one run is turned about one axis only: rank 1).
    """
    if kind == "paper":
        return np.radians(max_step_deg) ** 2 / 9.0 * np.eye(3)
    if kind == "smooth":
        return 7.0 / 72.0 * (np.radians(rate_dps) * dt_s) ** 2 * np.eye(3)
    if kind == "spin":
        return (np.radians(rate_dps) * dt_s) ** 2 / 3.0 * np.eye(3)
    raise ValueError(f"unknown motion {kind!r}; choose one of {', '.join(MOTIONS)}")


def readings_counts(layout: Layout, phi_c: np.ndarray) -> np.ndarray:
    """Noise-free counts ``c_i = counts_per_mm_i · E_i · H_i · phi`` (docs/conventions.md §2), shape (n, N, 2).

    ``H_i phi = -[x_i, y_i]·(phi × r_i)`` is the ideal reading (paper eq. 2-5); ``E_i``
    applies the sensor's misalignment and scale (eq. 16-18).
    """
    B = layout.reading_matrix_mm() * layout.counts_per_mm[:, None, None]  # (N, 2, 3)
    phi = np.asarray(phi_c, float)
    flat = phi.reshape(-1, 3)
    Bt = B.reshape(-1, 3).T
    out = np.empty((len(flat), Bt.shape[1]))
    # (n, 3) x (3, 2N) matrix products: 25x faster than the equivalent einsum (3.6 vs 86 ns
    # per row of 8 sensors, measured), the same bits whatever the rows are cut into (a run
    # simulated in chunks equals the whole run).  In blocks of _BLAS_ROWS rows: OpenBLAS
    # threads a larger product, and its threads' spinning costs more CPU than the product
    # (2.6x the CPU of a whole study task at 65 536-row chunks, measured).
    for a in range(0, len(flat), _BLAS_ROWS):
        np.matmul(flat[a:a + _BLAS_ROWS], Bt, out=out[a:a + _BLAS_ROWS])
    return out.reshape(*phi.shape[:-1], layout.n_sensors, 2)


#: Rows of one BLAS product in :func:`readings_counts`: 2048 x 3 x 16 is below OpenBLAS's
#: threshold for threading a product (65 536 x 4 multiply-adds), with room for 10 sensors.
_BLAS_ROWS = 2048


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated run: the log the sensors wrote and the truth behind it.

    Attributes
    ----------
    log : Log
    layout : Layout
        The designed layout (what an estimator is told).
    truth_layout : Layout
        The layout as built, with its true installation errors.
    phi_c : (n, 3)
        True increments (rotation vector of each interval, ``Log(R_n R_(n-1)^T)``), rad,
        sphere frame.
    quat : (n, 4)
        True attitude after each interval.
    faults : tuple of Fault
        Faults injected into ``log`` (empty for a fault-free run).
    fault_hit : (n, N) bool or None
        Where a fault changed what a sensor reported (None without faults).
    """

    log: Log
    layout: Layout
    truth_layout: Layout
    phi_c: np.ndarray
    quat: np.ndarray
    faults: tuple = ()
    fault_hit: np.ndarray | None = None
    dtheta_c: np.ndarray | None = None
    motion: Motion | None = None

    @property
    def t(self) -> np.ndarray:
        return self.log.t

    def truth_quat(self, t_s) -> np.ndarray:
        """True attitude at any instants ``t_s`` (k,), s (a continuous motion), (k, 4) w >= 0.

        A fixed-axis motion (``paper``, ``spin``) is known at the sample times only
        (``quat``)."""
        if self.motion is None:
            raise ValueError("a fixed-axis simulation knows its attitude at the sample times only (Simulation.quat)")
        return quat_canonical(self.motion.quat(np.atleast_1d(np.asarray(t_s, float))))

    @property
    def euler_deg(self) -> np.ndarray:
        """True Euler angles ``[psi_z, psi_y, psi_x]``, degrees, (n, 3)."""
        return quat_as_euler_zyx_deg(self.quat)


def simulate(
    layout: Layout | None = None,
    *,
    truth_layout: Layout | None = None,
    duration_s: float = 100.0,
    dt_s: float = 0.02,
    seed: int | None = 0,
    motion_kind: "str | Motion" = "paper",
    max_step_deg: float = 0.573,
    rate_dps: float = 10.0,
    cone_hz: float = 1.0,
    cone_deg: float = 1.0,
    noise: bool = True,
    rounding: bool | None = None,
    faults: Sequence[Fault] = (),
) -> Simulation:
    """Simulate a run of an instrument.

    Parameters
    ----------
    layout : Layout, optional
        The designed layout; the paper's octant layout by default.
    truth_layout : Layout, optional
        The instrument as built (installation errors, true noise); ``layout`` by default.
    duration_s, dt_s : float
        Length of the run and of each interval, s (paper: 100 s, 20 ms).
    seed : int or None
        Seed of the random generator; the same seed gives the same run.
    motion_kind : {"paper", "spin", "smooth", "coning", "vibration", "manoeuvre"} or Motion
        ``paper`` and ``spin`` turn about a fixed axis within each interval (:func:`motion`;
        the log then says ``motion_model = "fixed-axis"`` for ``paper``, whose steps no
        physical motion makes).  The others are continuous motions
        (:func:`continuous_motion`, or any :class:`~optosphere.simulation.motion.Motion`):
        the sensors read the exact integral of the angular velocity over each interval,
        the truth is the attitude at each sample time (``truth_quat`` at any instant).
    max_step_deg, rate_dps, cone_hz, cone_deg : float
        Parameters of the motion profile.
    noise : bool
        Add Gaussian white noise of ``truth_layout.noise_mm`` per axis per sample.
    rounding : bool, optional
        Report whole counts; the sensor keeps the sub-count remainder for the next
        interval, as real sensors do, so rounding errors do not accumulate.  Each
        reading then carries the difference of two rounding errors (variance 1/6
        count^2, correlated with the next reading's), and the returned designed
        ``layout`` says so: ``rounding`` on, ``noise_mm`` the white part (0 without
        ``noise``), the noise model :class:`~optosphere.Layout` documents.  None
        (default): the sensors whose ``truth_layout.rounding`` is on.
    faults : sequence of Fault
        Sensor faults injected after noise and rounding (:mod:`optosphere.simulation.faults`).  With
        faults the log also has a surface-quality column (``squal``): nominal where the
        sensor tracks, low where it lost tracking, empty where it gave no reading.  The
        random motion and noise do not depend on the faults: the same seed with and
        without faults gives the same truth.

    Returns
    -------
    Simulation
    """
    layout = Layout.octant() if layout is None else layout
    truth = layout if truth_layout is None else truth_layout
    if truth.names != layout.names:
        raise ValueError("truth_layout must have the same sensors as layout")
    n = int(round(duration_s / dt_s))
    if n < 1:
        raise ValueError("duration_s must cover at least one interval dt_s")
    rng = np.random.default_rng(seed)
    t = dt_s * np.arange(1, n + 1)
    mot = None
    if isinstance(motion_kind, Motion) or motion_kind not in FIXED_AXIS_MOTIONS:
        mot = motion_kind if isinstance(motion_kind, Motion) else continuous_motion(
            motion_kind, duration_s, rng, rate_dps=rate_dps, cone_hz=cone_hz, cone_deg=cone_deg)
        edges = dt_s * np.arange(n + 1)
        dtheta = mot.dtheta_c(edges[:-1], edges[1:])
        phi = mot.phi_c(edges[:-1], edges[1:])
    else:
        dtheta = phi = motion(motion_kind, n, dt_s, rng, max_step_deg=max_step_deg, rate_dps=rate_dps)
    counts = readings_counts(truth, dtheta)
    if noise:
        sigma_counts = truth.noise_mm * truth.counts_per_mm
        counts = counts + rng.standard_normal(counts.shape) * sigma_counts[None, :, None]
    rnd = np.array(truth.rounding) if rounding is None else np.full(layout.n_sensors, bool(rounding))
    if rnd.any():
        total = np.round(np.cumsum(counts[:, rnd], axis=0))
        counts[:, rnd] = np.diff(total, axis=0, prepend=0.0)
    quat = quat_chain(quat_from_rotvec(phi)) if mot is None else quat_canonical(mot.quat(t))
    faults = tuple(faults)
    squal = hit = None
    if faults:
        counts, squal, hit = apply_faults(t, counts, faults, truth.counts_per_mm, layout.names)
    log = Log(t, counts, squal, layout.names, motion_model="fixed-axis" if motion_kind == "paper" else None)
    if rnd.any():
        # The designed layout describes the readings' noise as they were made.
        rounded = rnd | layout.rounding
        layout = layout.with_errors(noise_mm=layout.noise_mm if noise else np.where(rounded, 0.0, layout.noise_mm),
                                    rounding=rounded)
    return Simulation(log, layout, truth, phi, quat, faults, hit, dtheta, mot)


def rounded_noise_mm(noise_mm, counts_per_mm) -> np.ndarray:
    """Per-sample 1-sigma of a whole-count reading whose sensor keeps its remainder, mm
    (what :attr:`Layout.reading_sigma_mm` gives for ``rounding`` on).

    The reported count is ``round(S_n) - round(S_(n-1))`` of the running sum ``S``: the
    difference of two independent rounding errors, variance ``2/12`` count^2, on top of
    the sensor's own noise.
    """
    return np.sqrt(np.asarray(noise_mm, float) ** 2 + 1.0 / (6.0 * np.asarray(counts_per_mm, float) ** 2))
