"""A simulated run delivered in chunks: runs of any length in bounded memory.

:func:`~optosphere.simulation.simulate` builds a whole run at once; a study of hour-long runs
at 1 kHz needs the same instrument piece by piece.  :class:`SimStream` draws the motion and
the noise chunk after chunk from its own generators, carries the true attitude and the
faults' memory across chunk boundaries, and gives each chunk's counts (as the log has them)
and the true attitude.  The result is a pure function of the generators' seeds, whatever the
chunk lengths (each generator draws in sequence), so a run is reproduced exactly wherever it
is computed and however it is cut.

The motions (:data:`STREAM_MOTIONS`):

* ``paper``, ``smooth`` and ``spin`` turn about a fixed axis within every interval
  (:data:`FIXED_AXIS_STREAM_MOTIONS`; estimate them with ``motion_model="fixed-axis"``);
  ``smooth`` draws its sinusoids once per run and integrates each axis's rate exactly over
  every interval (the simulator's ``smooth`` is a continuous motion instead, docs/motion.md).
* ``coning``, ``vibration`` and ``manoeuvre`` are the simulator's continuous motions
  (:func:`~optosphere.simulation.simulator.continuous_motion`, a product of motions for the
  manoeuvre): the sensors read the exact integral of the angular velocity over each interval
  and the truth is the attitude at each sample time (estimate them with
  ``motion_model="continuous"``).  The motion is drawn from ``motion_rng`` when the stream
  is made, then only the noise is drawn chunk by chunk; given one generator for both, the
  stream's counts and truth are those of ``simulate(seed=that generator)`` bit for bit,
  whatever the chunk lengths (``tests/test_stream.py``).  A manoeuvre's turns that are over
  before a chunk fold into one constant factor and those not yet begun drop out (the same
  products in the same order), so an hour of turns costs what a few seconds do.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..geometry.layout import Layout
from ..geometry.rotation import quat_canonical, quat_chain, quat_from_rotvec, quat_multiply
from .faults import Fault, NOMINAL_SQUAL, apply_faults
from .motion import Compose, Motion, Turn
from .simulator import continuous_motion, readings_counts

__all__ = ["SimStream", "STREAM_MOTIONS", "FIXED_AXIS_STREAM_MOTIONS", "CONTINUOUS_STREAM_MOTIONS"]

#: Motions a stream draws that turn about a fixed axis within each interval.
FIXED_AXIS_STREAM_MOTIONS = ("paper", "smooth", "spin")
#: The continuous motions (the simulator's), estimated with ``motion_model="continuous"``.
CONTINUOUS_STREAM_MOTIONS = ("coning", "vibration", "manoeuvre")
#: Every motion a stream draws.
STREAM_MOTIONS = FIXED_AXIS_STREAM_MOTIONS + CONTINUOUS_STREAM_MOTIONS
#: Rows of a continuous motion evaluated at once: its quadrature holds (rows x 16 nodes x
#: lines x 3) values (a 24-line vibration: 19 MB at 2048 rows), whatever the chunk length.
MOTION_BLOCK_ROWS = 2048


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (n, 3) scaled to unit length, in place (the simulator's random axes)."""
    v /= np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
    return v


class _Fixed(Motion):
    """A constant attitude (a factor of a product that does not move within a chunk)."""

    def __init__(self, quat: np.ndarray):
        self._q = np.asarray(quat, float)

    def quat(self, t_s):
        return np.broadcast_to(self._q, (len(np.atleast_1d(t_s)), 4)).copy()

    def rate_c(self, t_s):
        return np.zeros((len(np.atleast_1d(t_s)), 3))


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
        number of sensors) leaves the motion alone (the same one for both: ``simulate``'s
        draws, for a continuous motion).
    motion_kind : str or Motion
        One of :data:`STREAM_MOTIONS`, or any continuous
        :class:`~optosphere.simulation.motion.Motion`.
    max_step_deg, rate_dps, cone_hz, cone_deg
        As :func:`~optosphere.simulation.simulator.simulate`.
    duration_s : float, optional
        Length of the run the motion is drawn for (the manoeuvre's turns start every 1.5 s
        of it, as ``simulate``'s); default ``n_rows * dt_s``.
    noise : bool
        Add ``truth.noise_mm`` Gaussian noise per axis per sample.
    faults : sequence of Fault
        Injected after the noise (``stuck`` repeats the last fault-free row before the fault,
        also across chunks).

    Attributes
    ----------
    motion : Motion or None
        The continuous motion (None for a fixed-axis one).
    motion_model : str
        The estimator's model that matches: ``"continuous"`` or ``"fixed-axis"``.
    """

    def __init__(self, truth: Layout, n_rows: int, dt_s: float, motion_rng: np.random.Generator,
                 noise_rng: np.random.Generator, *, motion_kind: "str | Motion" = "paper",
                 max_step_deg: float = 0.573, rate_dps: float = 10.0, cone_hz: float = 1.0, cone_deg: float = 1.0,
                 duration_s: float | None = None, noise: bool = True, faults: Sequence[Fault] = ()):
        if not isinstance(motion_kind, Motion) and motion_kind not in STREAM_MOTIONS:
            raise ValueError(f"unknown motion {motion_kind!r}; choose one of {', '.join(STREAM_MOTIONS)}")
        self.truth = truth
        self.n_rows = int(n_rows)
        self.dt_s = float(dt_s)
        self.kind = motion_kind if isinstance(motion_kind, str) else type(motion_kind).__name__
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
        self.motion: Motion | None = None
        if isinstance(motion_kind, Motion):
            self.motion = motion_kind
        elif motion_kind in CONTINUOUS_STREAM_MOTIONS:
            self.motion = continuous_motion(motion_kind, self.n_rows * self.dt_s if duration_s is None
                                            else float(duration_s), self._mrng, rate_dps=rate_dps,
                                            cone_hz=cone_hz, cone_deg=cone_deg)
        elif motion_kind == "paper":
            # Angles and axes from two generators of their own: each draws in sequence, so the
            # run does not depend on how it is cut into chunks.
            self._angle_rng, self._axis_rng = self._mrng.spawn(2)
        elif motion_kind == "smooth":
            r = self._mrng
            self._freq = r.uniform(0.02, 0.5, (3, 3))
            self._amp = self.rate_rad / 3.0 * r.uniform(0.5, 1.0, (3, 3))
            self._phase = r.uniform(0, 2 * np.pi, (3, 3))
        elif motion_kind == "spin":
            self._spin = _unit_rows(self._mrng.standard_normal((1, 3)))[0] * self.rate_rad * self.dt_s
        self.motion_model = "fixed-axis" if self.motion is None else "continuous"

    @property
    def remaining(self) -> int:
        return self.n_rows - self.done

    def _motion(self, k: int) -> np.ndarray:
        if self.kind == "paper":
            angle = self._angle_rng.uniform(-self.max_step_rad, self.max_step_rad, k)
            axes = _unit_rows(self._axis_rng.standard_normal((k, 3)))
            axes *= angle[:, None]
            return axes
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

    def _window(self, t_a: float, t_b: float) -> Motion:
        """The motion over ``[t_a, t_b]``: a product's turns over by ``t_a`` folded into one
        constant factor, those beginning at or after ``t_b`` left out (exactly the identity)."""
        m = self.motion
        if not isinstance(m, Compose):
            return m
        parts: list = []
        const = None
        for f in m.motions:
            if isinstance(f, Turn) and f.start_s + f.duration_s <= t_a:
                q = f.quat(np.array([f.start_s + f.duration_s]))
                const = q if const is None else quat_multiply(const, q)
                continue
            if isinstance(f, Turn) and f.start_s >= t_b:
                continue
            if const is not None:
                parts.append(_Fixed(const[0]))
                const = None
            parts.append(f)
        if const is not None:
            parts.append(_Fixed(const[0]))
        return Compose(*parts)

    def _continuous(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Integrated rates (k, 3) rad and the true attitude (k, 4) of the next k intervals."""
        edges = self.dt_s * np.arange(self.done, self.done + k + 1)   # simulate's sample times, bit for bit
        dtheta = np.empty((k, 3))
        quat = np.empty((k, 4))
        for a in range(0, k, MOTION_BLOCK_ROWS):
            b = min(k, a + MOTION_BLOCK_ROWS)
            m = self._window(edges[a], edges[b])
            dtheta[a:b] = m.dtheta_c(edges[a:b], edges[a + 1:b + 1])
            quat[a:b] = quat_canonical(m.quat(edges[a + 1:b + 1]))
        return dtheta, quat

    def next(self, k: int, *, chain: bool = True):
        """The next ``min(k, remaining)`` rows.

        Parameters
        ----------
        k : int
        chain : bool
            Chain the true attitude of a fixed-axis motion (``quat``); False leaves it to the
            caller (None is returned), who can chain ``clean`` faster, e.g. on the C core.
            A continuous motion's attitude is always returned (it is known in closed form).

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
        quat = None
        if self.motion is not None:
            dtheta, quat = self._continuous(k)
        else:
            dtheta = self._motion(k)
        clean = readings_counts(self.truth, dtheta)
        if self.noise:
            # In place: the same values as clean + z * sigma (simulate's expression), two
            # passes over the chunk fewer.
            counts = self._nrng.standard_normal(clean.shape)
            counts *= self._sigma_counts[None, :, None]
            counts += clean
        else:
            counts = clean.copy()
        if chain and self.motion is None:
            quat = quat_chain(quat_from_rotvec(dtheta), self.quat)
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
