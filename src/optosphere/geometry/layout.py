"""Sensor layouts: where the sensors sit, how they are turned, how fine they count (docs/conventions.md §2-3).

A :class:`Layout` is the instrument's geometry in the sphere frame C plus each sensor's
resolution, noise and installation errors.  It is read from and written to the TOML of
docs/conventions.md §3 and validated on construction, so an estimator never sees a layout that cannot
measure all three rotation axes.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import sys
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import InputError

__all__ = ["Layout", "skew", "misalignment_matrix", "OCTANT_SIGNS"]

#: Octant signs (sx, sy, sz) of sensors s1..s8, in the order fixed by docs/conventions.md §2.
OCTANT_SIGNS = np.array(
    [
        (+1, +1, +1), (-1, +1, +1), (-1, -1, +1), (+1, -1, +1),
        (+1, +1, -1), (-1, +1, -1), (-1, -1, -1), (+1, -1, -1),
    ],
    dtype=float,
)

_NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
#: Worst tolerated ratio of the best to the worst observable rotation axis (in sigma).
#: Beyond it one axis is measured more than 100 times worse than another: "barely seen".
MAX_SIGMA_RATIO = 100.0


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v ×]`` (paper eq. 6), shape (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], axis=-2
    )


def misalignment_matrix(theta_rad: np.ndarray) -> np.ndarray:
    """``M'(theta) = [[cos, sin], [-sin, cos]]`` (paper eq. 17, 2-D part), (...,) -> (..., 2, 2)."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def default_axes(position_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measuring axes for sensors looking at the centre (docs/conventions.md §2).

    ``z = -r/|r|``, ``y = normalize(e_z × r)`` (``e_x`` instead of ``e_z`` within 5° of
    the z axis), ``x = y × z``.  Returns ``(x_axis, y_axis)``, each shape (N, 3).
    """
    r = np.atleast_2d(np.asarray(position_mm, dtype=float))
    u = _unit(r)
    ref = np.where(
        (np.abs(u[:, 2]) > math.cos(math.radians(5.0)))[:, None],
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
    )
    y = _unit(np.cross(ref, r))
    x = np.cross(y, -u)
    return x, y


def spin_axes(x_axis: np.ndarray, y_axis: np.ndarray, spin_deg) -> tuple[np.ndarray, np.ndarray]:
    """Turn measuring axes (N, 3) about their optical axes by ``spin_deg`` (N,) or scalar, degrees.

    ``x' = cos(s) x + sin(s) y``, ``y' = -sin(s) x + cos(s) y`` (x towards y, right-handed
    about ``z = x × y``; docs/conventions.md §2).
    """
    s = np.radians(np.broadcast_to(np.asarray(spin_deg, dtype=float), (len(x_axis),)))[:, None]
    return np.cos(s) * x_axis + np.sin(s) * y_axis, -np.sin(s) * x_axis + np.cos(s) * y_axis


#: Keys of a layout file (docs/conventions.md §3.1): the top level, and each [[sensor]] table.
TOP_KEYS = {"name", "radius_mm", "sensor", "calibration_cov"}
SENSOR_KEYS = {"name", "position_mm", "x_axis", "y_axis", "spin_deg", "counts_per_mm", "cpi", "noise_mm",
               "noise_mm_sigma",
               "rounding", "misalignment_deg", "scale", "calibration_cov"}


def _key_line(text: str, key: str, table: int | None) -> int | None:
    """1-based line of ``key = ...`` at the top level (``table`` None) or in the table-th [[sensor]]."""
    pat = re.compile(r'^\s*["\']?' + re.escape(key) + r'["\']?\s*=')
    current = 0
    for n, ln in enumerate(text.splitlines(), start=1):
        if re.match(r"^\s*\[\[\s*sensor\s*\]\]", ln):
            current += 1
        elif re.match(r"^\s*\[", ln):
            current = -1  # another table: neither the top level nor a sensor
        elif pat.match(ln) and (current == (0 if table is None else table)):
            return n
    return None


#: Radius spread tolerated between ``radius_mm`` and the sensors' ``|position_mm|`` (relative).
RADIUS_TOLERANCE = 0.02


@dataclass(frozen=True, eq=False)
class Layout:
    """N optical displacement sensors fixed to the sphere (frame C).

    Parameters
    ----------
    names : sequence of str, length N
        Unique sensor names, ``[A-Za-z0-9_-]+``; they name the log's columns.
    position_mm : array_like, shape (N, 3)
        ``r_i``, centre of the sphere to the point the sensor looks at, in C, mm.
    x_axis, y_axis : array_like, shape (N, 3)
        Designed measuring axes in C; normalised here, must be orthogonal.
    counts_per_mm : array_like, shape (N,)
        Resolution, ``CPI / 25.4``.
    noise_mm : array_like, shape (N,), optional
        1-sigma of the sensor's *white* displacement noise per axis per sample, mm: noise
        that is new in every reading, so that its effect on the attitude accumulates (a
        random walk).  >= 0; 0 only with ``rounding``.  Default: 0 (with rounding on).
    rounding : array_like of bool, shape (N,), optional
        The sensor reports whole counts and carries the sub-count remainder to the next
        reading (as mouse sensors do).  Each reading then also carries the difference of
        two rounding errors (uniform in +-1/2 count): variance 1/6 count^2 per axis
        (:attr:`rounding_var_count2`), correlated -1/12 count^2 with the next reading, so
        that its effect on the attitude telescopes (bounded, not a random walk).
        Default: True where ``noise_mm`` is not given, False where it is (a layout that
        gives only ``noise_mm`` keeps its old meaning: all of the reading's noise, white).
    misalignment_deg : array_like, shape (N,), optional
        ``theta_i``, the sensor's turn about its optical axis (paper eq. 16-18).
    scale : array_like, shape (N, 2), optional
        ``(kx_i, ky_i)``, per-axis scale factors of the reading.
    name : str, optional
    radius_mm : float, optional
        The shell's radius, mm.  Informational, but it must agree with the positions
        (their distances from the centre) within 2 %: a mismatch is a typing error in one
        of them.
    noise_mm_sigma : array_like, shape (N,), optional
        1-sigma of ``noise_mm`` where it was measured from data (``calibrate``); NaN or
        None where it was given by hand.
    calibration_cov : array_like, shape (N, 3, 3) or (3N, 3N), optional
        Covariance of the sensors' calibrated ``(misalignment_deg, kx, ky)`` (deg^2, deg,
        1), as ``calibrate`` identified them (its Cramér-Rao bound); the attitude's 1-sigma
        then includes the calibration's own uncertainty (:func:`optosphere.estimate`).
        ``(N, 3, 3)``: one block per sensor, the sensors calibrated independently (exact for a
        calibration with a reference).  ``(3N, 3N)``: all of them, in sensor order, with the
        terms between sensors (a self-calibration's parameters are correlated through the
        increments they share); kept as :attr:`calibration_cov_full`, and its diagonal blocks
        as :attr:`calibration_cov`.  None (default): the installation is taken as exact.

    Notes
    -----
    **Noise model.**  Reading ``c_i`` (counts) of sensor ``i`` in row ``n``:
    ``c = B phi + w_n + e_n - e_(n-1)``, ``w`` white with 1-sigma ``noise_mm *
    counts_per_mm``, ``e`` the rounding error of the running count (``rounding`` only).
    The weights of the least squares (paper eq. 7) and the monitor's row test use the
    per-reading variance :attr:`reading_var_count2` = white + 1/6; the monitor's window
    test over ``W`` rows uses white + 1/(6 W) (the rounding errors of a window's sum
    telescope to two); the attitude covariance adds the white part every row and the
    rounding part with its correlation between consecutive rows (bounded).

    **TOML keys** (per ``[[sensor]]``): ``noise_mm`` (number, mm, white part) and
    ``rounding`` (true/false); either may be omitted (defaults above), so a hand-written
    layout without either describes a whole-count sensor without further noise, the same
    as what ``simulate --rounding`` writes for noise-free readings.  ``calibration_cov``
    (nested 3 x 3 list, optional): see the parameter; a top-level ``calibration_cov``
    (3N lists of 3N numbers, before the sensor tables) is the whole matrix, and the sensors'
    own blocks must then agree with it.

    Construction validates everything and raises :class:`~optosphere.InputError`
    naming the sensor and field at fault; a layout whose sensors cannot observe
    all three rotation axes (or one only barely) is refused with the weak axis.
    """

    names: tuple[str, ...]
    position_mm: np.ndarray
    x_axis: np.ndarray
    y_axis: np.ndarray
    counts_per_mm: np.ndarray
    noise_mm: np.ndarray
    rounding: np.ndarray
    misalignment_deg: np.ndarray
    scale: np.ndarray
    name: str | None = None
    radius_mm: float | None = None
    source: str | None = field(default=None, repr=False)
    calibration_cov: np.ndarray | None = None
    noise_mm_sigma: np.ndarray | None = None
    #: (3N, 3N) covariance of all sensors' ``(misalignment_deg, kx, ky)`` when the calibration
    #: gave the terms between sensors (else None: :attr:`calibration_cov`'s blocks are all).
    calibration_cov_full: np.ndarray | None = None

    def __init__(
        self,
        names: Sequence[str],
        position_mm,
        x_axis,
        y_axis,
        counts_per_mm,
        noise_mm=None,
        misalignment_deg=None,
        scale=None,
        name: str | None = None,
        radius_mm: float | None = None,
        source: str | None = None,
        rounding=None,
        calibration_cov=None,
        noise_mm_sigma=None,
    ):
        path = source
        names = tuple(str(s) for s in names)
        n = len(names)
        if n == 0:
            raise InputError("a layout needs at least one [[sensor]]", path=path)
        seen = set()
        for s in names:
            if not _NAME_RE.match(s):
                raise InputError(f"sensor name {s!r} may only contain letters, digits, '_' and '-'", path=path, field="name")
            if s in seen:
                raise InputError(f"sensor name {s!r} appears twice; names must be unique", path=path, field="name")
            seen.add(s)

        def arr(value, shape, what):
            try:
                a = np.array(np.broadcast_to(np.asarray(value, dtype=float), shape))
            except ValueError:
                try:
                    a = np.asarray(value, dtype=float)
                except (ValueError, TypeError, OverflowError):
                    raise InputError(f"{what} must be numbers", path=path, field=what) from None
            except (TypeError, OverflowError):
                raise InputError(f"{what} must be finite numbers", path=path, field=what) from None
            if a.shape != shape:
                raise InputError(f"{what} must have shape {shape}, got {a.shape}", path=path, field=what)
            bad = ~np.isfinite(a)
            if bad.any():
                i = int(np.argwhere(bad)[0][0])
                raise InputError(f"sensor {names[i]}: {what} is not a finite number", path=path, field=what)
            a.setflags(write=False)
            return a

        r = arr(position_mm, (n, 3), "position_mm")
        x = arr(x_axis, (n, 3), "x_axis")
        y = arr(y_axis, (n, 3), "y_axis")
        cpm = arr(counts_per_mm, (n,), "counts_per_mm")
        if rounding is None:
            rounding = noise_mm is None
        try:
            rnd = np.array(np.broadcast_to(np.asarray(rounding), (n,)))
        except ValueError:
            raise InputError(f"rounding must have shape ({n},)", path=path, field="rounding") from None
        if rnd.dtype != bool:
            raise InputError("rounding must be true or false", path=path, field="rounding")
        rnd.setflags(write=False)
        noise = arr(0.0 if noise_mm is None else noise_mm, (n,), "noise_mm")
        mis = arr(0.0 if misalignment_deg is None else misalignment_deg, (n,), "misalignment_deg")
        sc = arr(1.0 if scale is None else scale, (n, 2), "scale")
        noise_sigma = None
        if noise_mm_sigma is not None:
            ns = np.array(np.broadcast_to(np.asarray(
                [np.nan if v is None else v for v in np.broadcast_to(np.asarray(noise_mm_sigma, dtype=object), (n,))],
                dtype=float), (n,)))
            if np.any(ns < 0):
                raise InputError(f"sensor {names[int(np.argmax(ns < 0))]}: noise_mm_sigma must not be negative",
                                 path=path, field="noise_mm_sigma")
            ns.setflags(write=False)
            noise_sigma = None if np.all(np.isnan(ns)) else ns
        ccov = ccov_full = None
        if calibration_cov is not None and np.shape(calibration_cov) == (3 * n, 3 * n):
            full = arr(calibration_cov, (3 * n, 3 * n), "calibration_cov")
            if not np.allclose(full, full.T, rtol=1e-9, atol=0) or np.linalg.eigvalsh(0.5 * (full + full.T))[0] < -1e-9 * max(
                    np.abs(full).max(), 1e-300):
                raise InputError(f"calibration_cov must be a symmetric positive semi-definite {3 * n} x {3 * n} matrix",
                                 path=path, field="calibration_cov")
            ccov_full = full
            ccov = np.array([full[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(n)])
            ccov.setflags(write=False)
        elif calibration_cov is not None:
            ccov = arr(calibration_cov, (n, 3, 3), "calibration_cov")
            for i in range(n):
                c = ccov[i]
                if not np.allclose(c, c.T, rtol=1e-9, atol=0) or np.linalg.eigvalsh(0.5 * (c + c.T))[0] < -1e-9 * max(
                        np.abs(c).max(), 1e-300):
                    raise InputError(f"sensor {names[i]}: calibration_cov must be a symmetric positive semi-definite "
                                     "3 x 3 matrix", path=path, field="calibration_cov")

        for i, s in enumerate(names):
            if np.linalg.norm(r[i]) == 0.0:
                raise InputError(f"sensor {s}: position_mm is the centre; a sensor must look at the shell", path=path, field="position_mm")
            for v, what in ((x[i], "x_axis"), (y[i], "y_axis")):
                if np.linalg.norm(v) < 1e-12:
                    raise InputError(f"sensor {s}: {what} is the zero vector", path=path, field=what)
            if cpm[i] <= 0:
                raise InputError(f"sensor {s}: counts_per_mm must be positive, got {cpm[i]:g}", path=path, field="counts_per_mm")
            if noise[i] < 0 or (noise[i] == 0 and not rnd[i]):
                raise InputError(f"sensor {s}: noise_mm must be positive (or 0 with rounding = true), got {noise[i]:g}",
                                 path=path, field="noise_mm")
            if np.any(sc[i] <= 0):
                raise InputError(f"sensor {s}: scale factors must be positive, got {list(sc[i])}", path=path, field="scale")
            for value, what, hi in ((np.linalg.norm(r[i]), "position_mm", 1e7), (cpm[i], "counts_per_mm", 1e9),
                                    (noise[i], "noise_mm", 1e3), (np.abs(mis[i]), "misalignment_deg", 180.0)):
                # Beyond these the numbers are a unit mix-up, and would overflow the arithmetic.
                if value > hi:
                    raise InputError(f"sensor {s}: {what} of {value:g} is beyond {hi:g}; check the units "
                                     "(mm, counts per mm, degrees)", path=path, field=what)
            if not rnd[i] and noise[i] * cpm[i] < 1e-9:
                raise InputError(f"sensor {s}: noise_mm of {noise[i]:g} is below 1e-9 counts; "
                                 "give the sensor's real noise (or rounding = true for a whole-count sensor)",
                                 path=path, field="noise_mm")
            if np.any(sc[i] > 10.0):
                raise InputError(f"sensor {s}: scale {list(sc[i])} is beyond 10; scale factors are near 1",
                                 path=path, field="scale")
        xu, yu = _unit(x), _unit(y)
        dots = np.abs(np.einsum("ij,ij->i", xu, yu))
        for i in np.flatnonzero(dots > 1e-6):
            raise InputError(
                f"sensor {names[i]}: x_axis and y_axis are not orthogonal (cos = {dots[i]:.3g} > 1e-6)",
                path=path, field="y_axis",
            )
        xu.setflags(write=False)
        yu.setflags(write=False)
        set_ = object.__setattr__
        set_(self, "names", names)
        set_(self, "position_mm", r)
        set_(self, "x_axis", xu)
        set_(self, "y_axis", yu)
        set_(self, "counts_per_mm", cpm)
        set_(self, "noise_mm", noise)
        set_(self, "rounding", rnd)
        set_(self, "calibration_cov", ccov)
        set_(self, "calibration_cov_full", ccov_full)
        set_(self, "misalignment_deg", mis)
        set_(self, "scale", sc)
        set_(self, "name", name)
        set_(self, "radius_mm", None if radius_mm is None else float(radius_mm))
        set_(self, "source", source)
        set_(self, "noise_mm_sigma", noise_sigma)
        _check_geometry(names, r, xu, yu, radius_mm, path)
        self._check_observable()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_positions(
        cls,
        position_mm,
        *,
        names: Sequence[str] | None = None,
        cpi: float = 10000.0,
        noise_mm: float | Sequence[float] | None = 0.0009,
        spin_deg: float | Sequence[float] | None = None,
        **kwargs,
    ) -> "Layout":
        """Sensors at ``position_mm`` (N, 3) looking at the centre, axes per docs/conventions.md §2.

        Parameters
        ----------
        position_mm : array_like, shape (N, 3)
            ``r_i`` in C, mm.
        names : sequence of str, optional
            Default ``s1``, ``s2``, ...
        cpi : float
            Resolution, counts per inch (``counts_per_mm = cpi / 25.4``).
        noise_mm : float or (N,), optional
            1-sigma per axis per sample, mm; None: one count's rounding noise.
        spin_deg : float or (N,), optional
            Designed turn of the standard axes about each optical axis, degrees
            (``x`` towards ``y``); a layout file's ``spin_deg``.
        **kwargs
            Passed to :class:`Layout` (``misalignment_deg``, ``scale``, ``name``, ``radius_mm``).
        """
        r = np.atleast_2d(np.asarray(position_mm, dtype=float))
        x, y = default_axes(r)
        if spin_deg is not None:
            x, y = spin_axes(x, y, spin_deg)
        if names is None:
            names = [f"s{i + 1}" for i in range(len(r))]
        return cls(names, r, x, y, np.full(len(r), cpi / 25.4), noise_mm=noise_mm, **kwargs)

    @classmethod
    def octant(cls, radius_mm: float = 100.0, *, cpi: float = 10000.0, noise_mm: float | None = 0.0009,
               rounding: bool | None = None) -> "Layout":
        """The paper's layout: 8 sensors at the octant centres, ``s1..s8`` (docs/conventions.md §2).

        Parameters
        ----------
        radius_mm : float
            Distance from the centre to the observed points (default 100 mm).
        cpi : float
            Resolution in counts per inch (default 10000, as in the paper).
        noise_mm : float, optional
            1-sigma white noise per axis per sample (default 0.0009 mm, the paper's); None:
            none, with ``rounding``.
        rounding : bool, optional
            Whole counts with a carried remainder (default: only if ``noise_mm`` is None).
        """
        r = OCTANT_SIGNS * (radius_mm / math.sqrt(3.0))
        return cls.from_positions(r, cpi=cpi, noise_mm=noise_mm, name=f"octant-{radius_mm:g}mm", radius_mm=radius_mm,
                                  rounding=rounding)

    def with_errors(self, *, misalignment_deg=None, scale=None, noise_mm=None, name: str | None = None,
                    rounding=None, calibration_cov=None, noise_mm_sigma=None) -> "Layout":
        """A copy with installation errors (and/or noise model) replaced; ``None`` keeps the
        noise model; the calibration's covariance is kept only if neither misalignment nor
        scale change (or is given); a new ``noise_mm`` drops the old ``noise_mm_sigma`` unless one is
        given with it."""
        if calibration_cov is None and misalignment_deg is None and scale is None:
            calibration_cov = self.calibration_cov if self.calibration_cov_full is None else self.calibration_cov_full
        return Layout(
            self.names, self.position_mm, self.x_axis, self.y_axis, self.counts_per_mm,
            noise_mm=self.noise_mm if noise_mm is None else noise_mm,
            misalignment_deg=self.misalignment_deg if misalignment_deg is None else misalignment_deg,
            scale=self.scale if scale is None else scale,
            name=self.name if name is None else name,
            radius_mm=self.radius_mm,
            rounding=self.rounding if rounding is None else rounding,
            calibration_cov=calibration_cov,
            noise_mm_sigma=noise_mm_sigma if noise_mm_sigma is not None else (
                self.noise_mm_sigma if noise_mm is None else None),
        )

    def subset(self, names: Sequence[str]) -> "Layout":
        """The layout of some of the sensors, in the order given."""
        idx = [self.index(s) for s in names]
        return Layout(
            [self.names[i] for i in idx], self.position_mm[idx], self.x_axis[idx], self.y_axis[idx],
            self.counts_per_mm[idx], self.noise_mm[idx], self.misalignment_deg[idx], self.scale[idx],
            name=self.name, radius_mm=self.radius_mm, rounding=self.rounding[idx],
            calibration_cov=None if self.calibration_cov is None else (
                self.calibration_cov[idx] if self.calibration_cov_full is None else
                self.calibration_cov_full[np.ix_(*[(3 * np.array(idx)[:, None] + np.arange(3)).ravel()] * 2)]),
            noise_mm_sigma=None if self.noise_mm_sigma is None else self.noise_mm_sigma[idx],
        )

    # ------------------------------------------------------------------ model
    @property
    def n_sensors(self) -> int:
        return len(self.names)

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no sensor named {name!r} in the layout") from None

    @property
    def rounding_var_count2(self) -> np.ndarray:
        """Per-reading variance of rounding with a carried remainder, count^2 (N,): 1/6 or 0."""
        return np.where(self.rounding, 1.0 / 6.0, 0.0)

    @property
    def reading_var_count2(self) -> np.ndarray:
        """Variance of one reading per axis, white + rounding, count^2 (N,) (weights, row test)."""
        return (self.noise_mm * self.counts_per_mm) ** 2 + self.rounding_var_count2

    @property
    def reading_sigma_mm(self) -> np.ndarray:
        """1-sigma of one reading per axis, white + rounding, mm (N,)."""
        return np.sqrt(self.reading_var_count2) / self.counts_per_mm

    def rounding_classes(self) -> tuple[np.ndarray, np.ndarray]:
        """Which readings share their rounding errors, per reading (2N,) in (N, 2) order.

        Two readings whose reading matrices (counts per rad) are equal, or opposite, count
        the same running displacement (or its negative): their rounding errors are equal
        (or opposite), not independent, as in a symmetric layout (the octant's opposite
        sensors).  Returns ``cls`` (2N,) int, the class of each rounding reading (-1 for a
        sensor without rounding), and ``sign`` (2N,) of +-1: the rounding errors are
        ``e_a = sign_a * u_cls[a]`` with the ``u`` independent, uniform in +-1/2 count.
        Rows equal to 1e-9 of the largest entry count as equal (the C core's rule).
        """
        B = (self.reading_matrix_mm() * self.counts_per_mm[:, None, None]).reshape(-1, 3)
        rnd = np.repeat(self.rounding, 2)
        tol = 1e-9 * np.abs(B).max()
        cls = np.full(len(B), -1, dtype=np.int64)
        sign = np.ones(len(B))
        for a in range(len(B)):
            if not rnd[a] or cls[a] >= 0:
                continue
            cls[a] = a
            for b in range(a + 1, len(B)):
                if not rnd[b] or cls[b] >= 0:
                    continue
                for sg in (1.0, -1.0):
                    if np.abs(B[b] - sg * B[a]).max() <= tol:
                        cls[b], sign[b] = a, sg
                        break
        return cls, sign

    def window_var_count2(self, window: int) -> np.ndarray:
        """Variance per axis of the sum of ``window`` consecutive readings over ``sqrt(window)``,
        count^2 (N,): the white part stays, the rounding errors telescope to two, 1/(6 window)."""
        return (self.noise_mm * self.counts_per_mm) ** 2 + self.rounding_var_count2 / window

    @property
    def z_axis(self) -> np.ndarray:
        """Optical axes ``z_i = x_i × y_i``, shape (N, 3)."""
        return np.cross(self.x_axis, self.y_axis)

    def sensitivity_mm(self) -> np.ndarray:
        """Ideal reading per unit rotation: ``H_i = [x_i y_i]^T [r_i ×]`` (paper eq. 5).

        Returns
        -------
        ndarray, shape (N, 2, 3)
            ``m_i = H_i phi_c`` in mm for a rotation vector ``phi_c`` in radians.
        """
        axes = np.stack([self.x_axis, self.y_axis], axis=1)  # (N, 2, 3)
        return axes @ skew(self.position_mm)

    def installation_matrix(self) -> np.ndarray:
        """``E_i = diag(kx_i, ky_i) M'(theta_i)``: ideal reading -> reported reading, (N, 2, 2)."""
        m = misalignment_matrix(np.radians(self.misalignment_deg))
        return self.scale[:, :, None] * m

    def reading_matrix_mm(self) -> np.ndarray:
        """``E_i H_i``: reported reading (mm) per unit rotation (rad), shape (N, 2, 3)."""
        return self.installation_matrix() @ self.sensitivity_mm()

    def information(self, mask=None) -> np.ndarray:
        """Fisher information of one increment, ``sum_i H_i^T W_i H_i`` (rad^-2), shape (3, 3).

        ``mask`` (N,) of bool selects the sensors that have a reading.
        """
        B = self.reading_matrix_mm()
        w = 1.0 / self.reading_sigma_mm**2
        if mask is not None:
            w = np.where(np.asarray(mask, bool), w, 0.0)
        return np.einsum("i,iak,ial->kl", w, B, B)

    def increment_sigma_rad(self) -> np.ndarray:
        """1-sigma of one sample's rotation vector along C's x, y, z, radians (3,)."""
        return np.sqrt(np.diag(np.linalg.inv(self.information())))

    def _check_observable(self) -> None:
        info = self.information()
        try:
            evals, evecs = np.linalg.eigh(info)
        except np.linalg.LinAlgError:
            raise InputError("the layout's numbers are too large or too small to compute with", path=self.source) from None
        if evals[-1] <= 0:
            raise InputError("the sensors see no rotation at all", path=self.source)
        singular = evals[0] <= 1e-12 * evals[-1]
        ratio = math.inf if singular else math.sqrt(evals[-1] / evals[0])
        if ratio > MAX_SIGMA_RATIO:
            axis = evecs[:, 0] * np.sign(evecs[np.argmax(np.abs(evecs[:, 0])), 0])
            how = "cannot see" if singular else f"barely sees ({ratio:.0f}x worse than the best axis)"
            raise InputError(
                f"layout {how} rotations about the axis [{axis[0]:.3f}, {axis[1]:.3f}, {axis[2]:.3f}] (sphere frame); "
                "add or move sensors so that their measuring axes cover that rotation",
                path=self.source,
            )

    # ------------------------------------------------------------------ files
    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> "Layout":
        """Read a layout file (docs/conventions.md §3)."""
        path = Path(path)
        try:
            raw = sys.stdin.buffer.read() if str(path) == "-" else path.read_bytes()
            text = raw.decode("utf-8-sig")
        except FileNotFoundError:
            raise InputError("no such layout file", path=path) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read the layout: {exc}", path=path) from None
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"not valid TOML: {exc}", path=path) from None
        return cls.from_dict(doc, source=str(path), text=text)

    @classmethod
    def from_dict(cls, doc: dict, *, source: str | None = None, text: str | None = None) -> "Layout":
        """Build a layout from the parsed TOML document (a dict); ``text``, the file's text, lets
        messages give line numbers.

        Keys (docs/conventions.md §3.1): per sensor ``name``, ``position_mm``, optional
        ``x_axis`` and ``y_axis`` (both or neither; without them the standard axes, turned by
        ``spin_deg``), ``counts_per_mm`` or ``cpi``, optional ``noise_mm``,
        ``misalignment_deg``, ``scale``.
        """
        def line(key, table=None):
            return None if text is None else _key_line(text, key, table)

        def unknown(k, known, where, table=None):
            near = difflib.get_close_matches(k, sorted(known), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]!r}?" if near else f" (known keys: {', '.join(sorted(known))})"
            return InputError(f"{where}unknown key {k!r}{hint}", path=source, row=line(k, table),
                              field=None if text is not None else k)

        for k in doc:
            if k not in TOP_KEYS:
                raise unknown(k, TOP_KEYS, "")
        sensors = doc.get("sensor")
        if not isinstance(sensors, list) or not sensors:
            raise InputError("no [[sensor]] tables", path=source, field="sensor")
        shapes = {"position_mm": 3, "x_axis": 3, "y_axis": 3, "scale": 2}
        cols: dict[str, list] = {k: [] for k in ("name", "position_mm", "x_axis", "y_axis", "counts_per_mm",
                                                 "noise_mm", "noise_mm_sigma", "rounding", "misalignment_deg",
                                                 "scale", "calibration_cov")}
        for j, s in enumerate(sensors, start=1):
            label = f"sensor[{j}]" + (f" ({s.get('name')})" if isinstance(s, dict) and "name" in s else "")
            if not isinstance(s, dict):
                raise InputError(f"{label} is not a table", path=source, field="sensor")
            for k in s:
                if k not in SENSOR_KEYS:
                    raise unknown(k, SENSOR_KEYS, f"{label}: ", j)
            for k in ("name", "position_mm"):
                if k not in s:
                    raise InputError(f"{label}: missing {k!r}", path=source, field=k)
            if ("x_axis" in s) != ("y_axis" in s):
                have, lack = ("x_axis", "y_axis") if "x_axis" in s else ("y_axis", "x_axis")
                raise InputError(f"{label}: {have} without {lack}: give both, or neither for the standard axes "
                                 "(docs/conventions.md §2)", path=source, field=lack)
            if "spin_deg" in s and "x_axis" in s:
                raise InputError(f"{label}: spin_deg turns the standard axes; with x_axis and y_axis given, "
                                 "turn those instead", path=source, field="spin_deg")
            if "counts_per_mm" in s and "cpi" in s:
                raise InputError(f"{label}: both counts_per_mm and cpi; give one (counts_per_mm = cpi / 25.4)",
                                 path=source, field="cpi")
            if "counts_per_mm" not in s and "cpi" not in s:
                raise InputError(f"{label}: missing the resolution: counts_per_mm, or cpi (counts per inch)",
                                 path=source, field="counts_per_mm")
            for k, v in s.items():
                if k == "name":
                    if not isinstance(v, str):
                        raise InputError(f"{label}: name must be a string", path=source, field="name")
                    continue
                if k == "rounding":
                    if not isinstance(v, bool):
                        raise InputError(f"{label}: rounding must be true or false, got {v!r}", path=source, field=k)
                    continue
                if k == "calibration_cov":
                    if not (isinstance(v, list) and len(v) == 3 and all(
                            isinstance(r, list) and len(r) == 3 and all(
                                isinstance(e, (int, float)) and not isinstance(e, bool) for e in r) for r in v)):
                        raise InputError(f"{label}: calibration_cov must be a 3 x 3 list of numbers", path=source,
                                         field=k)
                    continue
                want = shapes.get(k)
                ok = (
                    isinstance(v, list) and len(v) == want and all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in v)
                    if want else isinstance(v, (int, float)) and not isinstance(v, bool)
                )
                if not ok:
                    what = f"a list of {want} numbers" if want else "a number"
                    raise InputError(f"{label}: {k} must be {what}, got {v!r}", path=source, field=k)
            r = np.asarray(s["position_mm"], dtype=float)
            if "x_axis" in s:
                x, y = s["x_axis"], s["y_axis"]
            elif np.linalg.norm(r) > 0 and np.all(np.isfinite(r)):
                x, y = default_axes(r[None, :])
                x, y = spin_axes(x, y, s.get("spin_deg", 0.0))
                x, y = x[0].tolist(), y[0].tolist()
            else:  # the centre: Layout's own check says so
                x, y = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
            cols["name"].append(s["name"])
            cols["position_mm"].append(s["position_mm"])
            cols["x_axis"].append(x)
            cols["y_axis"].append(y)
            cols["counts_per_mm"].append(s["counts_per_mm"] if "counts_per_mm" in s else s["cpi"] / 25.4)
            for k in ("noise_mm", "noise_mm_sigma", "rounding", "misalignment_deg", "scale", "calibration_cov"):
                cols[k].append(s.get(k))

        def opt(k, default):
            vals = cols[k]
            return [default if v is None else v for v in vals]
        if "name" in doc and not isinstance(doc["name"], str):
            raise InputError("name must be a string", path=source, field="name")
        radius = doc.get("radius_mm")
        if radius is not None and (not isinstance(radius, (int, float)) or isinstance(radius, bool)):
            raise InputError("radius_mm must be a number", path=source, field="radius_mm")
        cpm = cols["counts_per_mm"]
        # A sensor without noise_mm is a whole-count sensor (rounding on) without further noise; one
        # with noise_mm only keeps the old meaning (all its noise, white).
        rounding = [v is None if r is None else r for v, r in zip(cols["noise_mm"], cols["rounding"])]
        ccov = _calibration_cov(cols["calibration_cov"], source)
        if "calibration_cov" in doc:
            ccov = _calibration_cov_full(doc["calibration_cov"], ccov, len(sensors), source)
        layout = cls(
            cols["name"], cols["position_mm"], cols["x_axis"], cols["y_axis"], cpm,
            noise_mm=opt("noise_mm", 0.0), misalignment_deg=opt("misalignment_deg", 0.0), scale=opt("scale", [1.0, 1.0]),
            name=doc.get("name"), radius_mm=radius, source=source, rounding=np.array(rounding, bool),
            calibration_cov=ccov,
            noise_mm_sigma=None if all(v is None for v in cols["noise_mm_sigma"]) else cols["noise_mm_sigma"],
        )
        _check_geometry(layout.names, layout.position_mm, layout.x_axis, layout.y_axis, layout.radius_mm, source,
                        warn=True)
        layout._check_radius()
        return layout

    def _check_radius(self) -> None:
        """``radius_mm`` is ``|position_mm|`` (docs/conventions.md §2): say so when they disagree."""
        if self.radius_mm is None:
            return
        r = np.linalg.norm(self.position_mm, axis=1)
        off = np.abs(r - self.radius_mm) > RADIUS_TOLERANCE * self.radius_mm
        if off.any():
            i = int(np.argmax(np.abs(r - self.radius_mm)))
            hint = (" (a diameter? radius_mm is half the ball's diameter)"
                    if abs(self.radius_mm - 2 * r[i]) <= RADIUS_TOLERANCE * self.radius_mm else "")
            where = f"{self.source}: " if self.source else ""
            warnings.warn(f"{where}radius_mm = {self.radius_mm:g} but sensor {self.names[i]} sits at "
                          f"|position_mm| = {r[i]:.4g} mm{hint}; radius_mm is the distance from the centre to "
                          "the observed points, and the positions are what the estimate uses", stacklevel=3)

    def to_toml(self, path: str | os.PathLike | None = None) -> str:
        """The layout as TOML (docs/conventions.md §3); written atomically to ``path`` if given."""
        def num(v: float) -> str:
            return repr(float(v))

        def vec(v) -> str:
            return "[" + ", ".join(num(e) for e in v) + "]"

        lines = []
        if self.name is not None:
            lines.append(f"name = {_toml_str(self.name)}")
        if self.radius_mm is not None:
            lines.append(f"radius_mm = {num(self.radius_mm)}")
        if self.calibration_cov_full is not None:
            # All sensors' (misalignment_deg, kx, ky) in sensor order, with the terms between
            # sensors; each sensor's block is repeated in its table.
            lines.append("calibration_cov = [\n" + "".join(f"  {vec(r)},\n" for r in self.calibration_cov_full) + "]")
        for i, s in enumerate(self.names):
            lines += [
                "",
                "[[sensor]]",
                f"name = {_toml_str(s)}",
                f"position_mm = {vec(self.position_mm[i])}",
                f"x_axis = {vec(self.x_axis[i])}",
                f"y_axis = {vec(self.y_axis[i])}",
                f"counts_per_mm = {num(self.counts_per_mm[i])}",
                f"noise_mm = {num(self.noise_mm[i])}",
            ]
            if self.noise_mm_sigma is not None and np.isfinite(self.noise_mm_sigma[i]):
                lines.append(f"noise_mm_sigma = {num(self.noise_mm_sigma[i])}")
            lines += [
                f"rounding = {'true' if self.rounding[i] else 'false'}",
                f"misalignment_deg = {num(self.misalignment_deg[i])}",
                f"scale = {vec(self.scale[i])}",
            ]
            if self.calibration_cov is not None:
                lines.append("calibration_cov = [" + ", ".join(vec(r) for r in self.calibration_cov[i]) + "]")
        text = "\n".join(lines) + "\n"
        if path is not None:
            from ..io._csv import atomic_write_text

            atomic_write_text(path, text)
        return text

    def __repr__(self) -> str:
        return f"Layout(name={self.name!r}, sensors={list(self.names)})"

    def equals(self, other: "Layout", *, atol: float = 1e-12) -> bool:
        """True if both layouts describe the same instrument to ``atol``."""
        if self.names != other.names:
            return False
        pairs = [
            (self.position_mm, other.position_mm), (self.x_axis, other.x_axis), (self.y_axis, other.y_axis),
            (self.counts_per_mm, other.counts_per_mm), (self.noise_mm, other.noise_mm),
            (self.rounding, other.rounding),
            (self.misalignment_deg, other.misalignment_deg), (self.scale, other.scale),
        ]
        if (self.calibration_cov is None) != (other.calibration_cov is None):
            return False
        if self.calibration_cov is not None:
            pairs.append((self.calibration_cov, other.calibration_cov))
        if (self.calibration_cov_full is None) != (other.calibration_cov_full is None):
            return False
        if self.calibration_cov_full is not None:
            pairs.append((self.calibration_cov_full, other.calibration_cov_full))
        return all(np.allclose(a, b, rtol=0, atol=atol) for a, b in pairs)


def _calibration_cov(values: list, source) -> np.ndarray | None:
    """Per-sensor calibration_cov of a TOML document: all or none of the sensors."""
    if all(v is None for v in values):
        return None
    if any(v is None for v in values):
        raise InputError("calibration_cov is given for some sensors only; give it for all or none",
                         path=source, field="calibration_cov")
    return np.array(values, float)


def _calibration_cov_full(value, blocks, n: int, source) -> np.ndarray:
    """The top-level calibration_cov (3N x 3N) of a TOML document; the sensors' own blocks,
    where given, must be its diagonal blocks."""
    try:
        full = np.array(value, float)
    except (ValueError, TypeError):
        full = None
    if full is None or full.shape != (3 * n, 3 * n):
        raise InputError(f"the top-level calibration_cov must be {3 * n} lists of {3 * n} numbers (all sensors' "
                         "misalignment_deg, kx, ky in sensor order)", path=source, field="calibration_cov")
    if blocks is not None:
        for i in range(n):
            b = full[3 * i:3 * i + 3, 3 * i:3 * i + 3]
            if not np.allclose(blocks[i], b, rtol=1e-9, atol=1e-300):
                raise InputError(f"sensor[{i + 1}]: its calibration_cov differs from its block of the top-level "
                                 "calibration_cov", path=source, field="calibration_cov")
    return full


#: Largest angle of a measuring axis out of the sensor's tangent plane: beyond it the file
#: is wrong (an optical sensor measures the surface's motion across its view, and the
#: surface moves in the tangent plane; an axis along the radius reads nothing).
MAX_AXIS_TILT_DEG = 45.0
#: Tilt of a measuring axis beyond which a warning asks whether it is meant.
WARN_AXIS_TILT_DEG = 10.0
#: Relative disagreement of radius_mm with the sensors' distances from the centre refused.
RADIUS_TOL = 0.02


def _check_geometry(names, r, x, y, radius_mm, path, warn: bool = False) -> None:
    """Mounting mistakes a layout file can show by itself (issue 14 item 9).

    Errors (the file is wrong): a measuring axis within 45° of the radius; ``radius_mm``
    more than 2 % from a sensor's distance.  Warnings: an axis tilted beyond 10° out of the
    tangent plane; a sensor whose ``z = x × y`` points away from the centre while the
    others' point at it (or all of them do: sensors inside the shell?), i.e. a mirrored
    sensor: its readings would be mirrored (docs/conventions.md §2: ``z = -r/|r|``, towards the centre).
    Warnings only with ``warn`` (a layout read from a file, not every internal copy).
    """
    u = r / np.linalg.norm(r, axis=1, keepdims=True)
    for v, what in ((x, "x_axis"), (y, "y_axis")):
        tilt = np.degrees(np.arcsin(np.clip(np.abs(np.einsum("ij,ij->i", v, u)), 0.0, 1.0)))
        for i in np.flatnonzero(tilt > MAX_AXIS_TILT_DEG):
            raise InputError(
                f"sensor {names[i]}: {what} {_fmt_vec(v[i])} is {90 - tilt[i]:.1f} deg from the radius "
                f"{_fmt_vec(u[i])} (its optical axis): a sensor measures the surface's motion across its view, "
                f"so {what} must lie in the plane tangent to the shell at position_mm", path=path, field=what)
    if not warn:
        return
    for v, what in ((x, "x_axis"), (y, "y_axis")):
        tilt = np.degrees(np.arcsin(np.clip(np.abs(np.einsum("ij,ij->i", v, u)), 0.0, 1.0)))
        for i in np.flatnonzero(tilt > WARN_AXIS_TILT_DEG):
            warnings.warn(f"{path + ': ' if path else ''}sensor {names[i]}: {what} is tilted {tilt[i]:.1f} deg out of "
                          "the plane tangent to the shell; it reads the motion times cos(tilt) -- is that meant?",
                          stacklevel=4)
    outward = np.einsum("ij,ij->i", np.cross(x, y), u) > 0
    if outward.any():
        where = f"{path + ': ' if path else ''}"
        if outward.all() and len(names) > 1:
            warnings.warn(f"{where}every sensor's z = x_axis × y_axis points away from the centre; the conventions' sensors "
                          "look at the centre (z = -position/|position|). For sensors inside the shell looking "
                          "out this is right; otherwise every reading is mirrored: swap x_axis and y_axis",
                          stacklevel=4)
        else:
            for i in np.flatnonzero(outward):
                warnings.warn(f"{where}sensor {names[i]}: z = x_axis × y_axis points away from the centre while "
                              "the other sensors' point at it: its readings are those of a mirrored sensor (dx "
                              "and dy swapped, or one sign flipped); right if its wiring does that, otherwise swap "
                              "its x_axis and y_axis", stacklevel=4)
def _fmt_vec(v) -> str:
    return "[" + ", ".join(f"{e:.4g}" for e in v) + "]"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'
