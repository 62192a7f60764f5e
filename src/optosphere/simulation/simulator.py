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
from ..geometry.rotation import quat_as_euler_zyx_deg, quat_chain, quat_from_rotvec
from ..io.log import Log
from .faults import Fault, apply_faults

__all__ = ["Simulation", "simulate", "motion", "motion_moment", "readings_counts", "MOTIONS"]

MOTIONS = ("paper", "smooth", "spin")


def _random_axes(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def motion(kind: str, n: int, dt_s: float, rng: np.random.Generator, *, max_step_deg: float = 0.573,
           rate_dps: float = 10.0) -> np.ndarray:
    """Increments ``phi_c`` (n, 3), radians, of a motion profile.

    Parameters
    ----------
    kind : {"paper", "smooth", "spin"}
        ``paper``: every step a random axis (uniform on the sphere) and an angle uniform
        in ``±max_step_deg`` (Section 4.1).  ``smooth``: band-limited angular velocity,
        three incommensurate sinusoids per axis, peak about ``rate_dps`` per axis.
        ``spin``: constant rate ``rate_dps`` about one random axis (spherical motors).
    n : number of intervals
    dt_s : interval, s
    rng : numpy Generator
    """
    if kind == "paper":
        angle = np.radians(rng.uniform(-max_step_deg, max_step_deg, n))
        return _random_axes(rng, n) * angle[:, None]
    if kind == "smooth":
        t0 = np.arange(n) * dt_s
        t1 = t0 + dt_s
        freq_hz = rng.uniform(0.02, 0.5, (3, 3))
        amp = np.radians(rate_dps) / 3.0 * rng.uniform(0.5, 1.0, (3, 3))
        phase = rng.uniform(0, 2 * np.pi, (3, 3))
        w = 2 * np.pi * freq_hz
        # Exact integral of the angular velocity over each interval.
        phi = np.zeros((n, 3))
        for ax in range(3):
            for k in range(3):
                phi[:, ax] += amp[ax, k] / w[ax, k] * (
                    np.sin(w[ax, k] * t1 + phase[ax, k]) - np.sin(w[ax, k] * t0 + phase[ax, k])
                )
        return phi
    if kind == "spin":
        return np.tile(_random_axes(rng, 1)[0] * np.radians(rate_dps) * dt_s, (n, 1))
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
    return np.einsum("iak,nk->nia", B, np.asarray(phi_c, float))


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
        True increments, rad, sphere frame.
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

    @property
    def t(self) -> np.ndarray:
        return self.log.t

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
    motion_kind: str = "paper",
    max_step_deg: float = 0.573,
    rate_dps: float = 10.0,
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
    motion_kind : {"paper", "smooth", "spin"}
        See :func:`motion`.
    max_step_deg, rate_dps : float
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
    phi = motion(motion_kind, n, dt_s, rng, max_step_deg=max_step_deg, rate_dps=rate_dps)
    counts = readings_counts(truth, phi)
    if noise:
        sigma_counts = truth.noise_mm * truth.counts_per_mm
        counts = counts + rng.standard_normal(counts.shape) * sigma_counts[None, :, None]
    rnd = np.array(truth.rounding) if rounding is None else np.full(layout.n_sensors, bool(rounding))
    if rnd.any():
        total = np.round(np.cumsum(counts[:, rnd], axis=0))
        counts[:, rnd] = np.diff(total, axis=0, prepend=0.0)
    quat = quat_chain(quat_from_rotvec(phi))
    faults = tuple(faults)
    squal = hit = None
    if faults:
        counts, squal, hit = apply_faults(t, counts, faults, truth.counts_per_mm, layout.names)
    log = Log(t, counts, squal, layout.names)
    if rnd.any():
        # The designed layout describes the readings' noise as they were made.
        rounded = rnd | layout.rounding
        layout = layout.with_errors(noise_mm=layout.noise_mm if noise else np.where(rounded, 0.0, layout.noise_mm),
                                    rounding=rounded)
    return Simulation(log, layout, truth, phi, quat, faults, hit)


def rounded_noise_mm(noise_mm, counts_per_mm) -> np.ndarray:
    """Per-sample 1-sigma of a whole-count reading whose sensor keeps its remainder, mm
    (what :attr:`Layout.reading_sigma_mm` gives for ``rounding`` on).

    The reported count is ``round(S_n) - round(S_(n-1))`` of the running sum ``S``: the
    difference of two independent rounding errors, variance ``2/12`` count^2, on top of
    the sensor's own noise.
    """
    return np.sqrt(np.asarray(noise_mm, float) ** 2 + 1.0 / (6.0 * np.asarray(counts_per_mm, float) ** 2))
