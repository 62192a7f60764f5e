"""A simulated run delivered in chunks: runs of any length in bounded memory.

:func:`~optosphere.simulation.simulate` builds a whole run at once; a study of hour-long runs
at 1 kHz needs the same instrument piece by piece.  :class:`SimStream` draws the motion and
the noise chunk after chunk from its own generators, carries the true attitude and the
faults' memory across chunk boundaries, and gives each chunk's counts (as the log has them)
and the true attitude.  For a given chunk length the result is a pure function of the
generators' seeds, so a run is reproduced exactly wherever it is computed.

The motions are :data:`~optosphere.simulation.simulator.MOTIONS`; ``smooth`` draws its
sinusoids once per run and integrates them exactly over every interval, as
:func:`~optosphere.simulation.simulator.motion` does.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..geometry.layout import Layout
from ..geometry.rotation import quat_chain, quat_from_rotvec
from .faults import Fault, NOMINAL_SQUAL, apply_faults
from .simulator import MOTIONS, _random_axes, readings_counts

__all__ = ["SimStream"]


class SimStream:
    """A run of ``n_rows`` intervals of ``dt_s``, simulated ``next(k)`` rows at a time.

    Parameters
    ----------
    truth : Layout
        The instrument as built (installation errors, true noise).
    n_rows : int
    dt_s : float
    motion_rng, noise_rng : numpy Generator
        Separate generators, so that a design change that alters the noise draws (another
        number of sensors) leaves the motion alone.
    motion_kind, max_step_deg, rate_dps
        As :func:`~optosphere.simulation.simulator.motion`.
    noise : bool
        Add ``truth.noise_mm`` Gaussian noise per axis per sample.
    faults : sequence of Fault
        Injected after the noise (``stuck`` repeats the last fault-free row before the fault,
        also across chunks).
    """

    def __init__(self, truth: Layout, n_rows: int, dt_s: float, motion_rng: np.random.Generator,
                 noise_rng: np.random.Generator, *, motion_kind: str = "paper", max_step_deg: float = 0.573,
                 rate_dps: float = 10.0, noise: bool = True, faults: Sequence[Fault] = ()):
        if motion_kind not in MOTIONS:
            raise ValueError(f"unknown motion {motion_kind!r}; choose one of {', '.join(MOTIONS)}")
        self.truth = truth
        self.n_rows = int(n_rows)
        self.dt_s = float(dt_s)
        self.kind = motion_kind
        self.max_step_rad = np.radians(max_step_deg)
        self.rate_rad = np.radians(rate_dps)
        self._mrng, self._nrng = motion_rng, noise_rng
        self.noise = noise
        self.faults = tuple(faults)
        self.done = 0
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._sigma_counts = truth.noise_mm * truth.counts_per_mm
        self._prev_row = None           # last fault-free counts row, for faults across the boundary
        self._stuck_value: dict[int, np.ndarray] = {}
        if motion_kind == "smooth":
            r = self._mrng
            self._freq = r.uniform(0.02, 0.5, (3, 3))
            self._amp = self.rate_rad / 3.0 * r.uniform(0.5, 1.0, (3, 3))
            self._phase = r.uniform(0, 2 * np.pi, (3, 3))
        elif motion_kind == "spin":
            self._spin = _random_axes(self._mrng, 1)[0] * self.rate_rad * self.dt_s

    @property
    def remaining(self) -> int:
        return self.n_rows - self.done

    def _motion(self, k: int) -> np.ndarray:
        if self.kind == "paper":
            angle = self._mrng.uniform(-self.max_step_rad, self.max_step_rad, k)
            return _random_axes(self._mrng, k) * angle[:, None]
        if self.kind == "spin":
            return np.tile(self._spin, (k, 1))
        i = np.arange(self.done, self.done + k)
        t0, t1 = i * self.dt_s, (i + 1) * self.dt_s
        w = 2 * np.pi * self._freq
        phi = np.zeros((k, 3))
        for ax in range(3):
            for j in range(3):
                phi[:, ax] += self._amp[ax, j] / w[ax, j] * (
                    np.sin(w[ax, j] * t1 + self._phase[ax, j]) - np.sin(w[ax, j] * t0 + self._phase[ax, j]))
        return phi

    def next(self, k: int, *, chain: bool = True):
        """The next ``min(k, remaining)`` rows.

        Parameters
        ----------
        k : int
        chain : bool
            Chain the true attitude (``quat``); False leaves it to the caller (None is
            returned), who can chain ``clean`` faster, e.g. on the C core.

        Returns
        -------
        t : (k,) s, interval ends
        counts : (k, N, 2) counts as logged (NaN = no reading)
        squal : (k, N) or None (surface quality, with faults only)
        hit : (k, N) bool or None (where a fault changed the report)
        quat : (k, 4) true attitude after each interval, or None
        clean : (k, N, 2) the noise-free, fault-free counts of the true motion
        """
        k = min(int(k), self.remaining)
        t = self.dt_s * np.arange(self.done + 1, self.done + k + 1)
        phi = self._motion(k)
        clean = readings_counts(self.truth, phi)
        counts = clean + self._nrng.standard_normal(clean.shape) * self._sigma_counts[None, :, None] if self.noise \
            else clean.copy()
        quat = None
        if chain:
            quat = quat_chain(quat_from_rotvec(phi), self.quat)
            self.quat = quat[-1].copy()
        squal = hit = None
        if self.faults:
            counts, squal, hit = self._apply_faults(t, counts)
        self.done += k
        return t, counts, squal, hit, quat, clean

    def _apply_faults(self, t, clean):
        names = self.truth.names
        # One row before the chunk (the last fault-free one) so that every fault sees the
        # right interval length and a ``stuck`` fault that starts here repeats the row before.
        if self._prev_row is None:
            t_ext = t
            c_ext = clean
        else:
            t_ext = np.r_[t[0] - self.dt_s, t]
            c_ext = np.concatenate([self._prev_row[None], clean])
        counts, squal, hit = apply_faults(t_ext, c_ext, self.faults, self.truth.counts_per_mm, names)
        off = len(t_ext) - len(t)
        counts, squal, hit = counts[off:], squal[off:], hit[off:]
        for j, f in enumerate(self.faults):
            if f.kind != "stuck":
                continue
            rows = f.rows(t)
            cols = f.sensor_indices(names)
            if j in self._stuck_value and rows.any():
                # The fault began in an earlier chunk: it repeats the row before it began.
                first = np.flatnonzero(rows)
                run0 = first[first == np.arange(len(first))]  # rows continuing from the boundary
                if len(run0):
                    counts[np.ix_(run0, cols)] = self._stuck_value[j][None]
            before = np.flatnonzero(f.rows(t_ext))
            if len(before) and j not in self._stuck_value:
                r0 = before[0]
                self._stuck_value[j] = (c_ext[r0 - 1][cols] if r0 > 0 else np.zeros((len(cols), 2)))
        self._prev_row = clean[-1].copy()
        if squal is None:
            squal = np.full(counts.shape[:2], NOMINAL_SQUAL)
        return counts, squal, hit
