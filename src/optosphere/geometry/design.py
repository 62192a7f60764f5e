"""Sensor placement: where to put N sensors on a sphere so that the attitude drifts least.

The criterion is A-optimal: the trace of the increment covariance ``Q = F^-1``,
``F = sum_i w_i H_i^T H_i`` (paper eq. 5-7), which sets the attitude random walk
(``tr P_k = k tr Q`` whatever the motion, :mod:`optosphere.estimation.predict`).  For a sensor
looking at the centre ``H_i^T H_i = R^2 I - r_i r_i^T``: its turn about its own optical axis
changes nothing, so the design chooses positions (unit vectors ``u_i``) and keeps the standard
axes (docs/conventions.md §2), turned by ``roll_deg`` if the mount wants another one.  With equal sensors
``F = w R^2 (N I - sum u_i u_i^T)`` and ``tr F^-1`` is least when ``sum u_i u_i^T = N/3 I``
(the octant is one such set; any set symmetric enough is as good).

Constraints a mechanical designer has (all optional):

* allowed zones: a ``band`` of latitude about an axis, a ``hemisphere`` about an axis,
  ``keep_out`` cones around mounts (axis and half-angle);
* ``min_spacing_deg`` between any two sensors (their footprints must not overlap);
* fault isolation: every leave-one-out subset keeps ``lambda_min(F_-i)`` at least
  ``loo_margin`` times that of ``N - 1`` ideally placed sensors, so the fault monitor can
  still see all axes without any one sensor (and can isolate it).

The optimiser is SLSQP (SciPy) on the unit vectors with these as inequality constraints,
from several seeded random feasible starts; the best feasible result wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import minimize

from ..errors import InputError
from .layout import Layout, default_axes

__all__ = ["Zone", "DesignConstraints", "DesignResult", "design_layout", "layout_figures", "parse_axis", "zones_from_text"]

_AXES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def parse_axis(text: str, what: str = "axis") -> np.ndarray:
    """``+z``, ``-x``, ``z`` or ``x,y,z`` numbers -> a unit vector (3,)."""
    s = text.strip().lower()
    sign = -1.0 if s.startswith("-") else 1.0
    key = s.lstrip("+-")
    if key in _AXES:
        return sign * np.array(_AXES[key], float)
    try:
        v = np.array([float(e) for e in text.split(",")], float)
    except ValueError:
        raise InputError(f"{what} {text!r} is not +x, -y, z, ... nor three comma-separated numbers") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise InputError(f"{what} {text!r} must be three finite numbers, not all zero")
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Zone:
    """``kind`` "band" (``lo_deg <= latitude <= hi_deg`` about ``axis``), "hemisphere"
    (latitude >= ``lo_deg``, 0 by default) or "keep_out" (angle from ``axis`` > ``hi_deg``)."""

    kind: str
    axis: tuple
    lo_deg: float = 0.0
    hi_deg: float = 90.0

    def values(self, u: np.ndarray) -> np.ndarray:
        """Constraint values (>= 0 where allowed) for unit vectors ``u`` (N, 3), shape (N, k)."""
        c = u @ np.asarray(self.axis, float)
        if self.kind == "keep_out":
            return (math.cos(math.radians(self.hi_deg)) - c)[:, None]
        if self.kind == "hemisphere":
            return (c - math.sin(math.radians(self.lo_deg)))[:, None]
        if self.kind == "band":
            return np.column_stack([c - math.sin(math.radians(self.lo_deg)), math.sin(math.radians(self.hi_deg)) - c])
        raise ValueError(f"unknown zone kind {self.kind!r}")

    def describe(self) -> str:
        a = "[" + ", ".join(f"{e:g}" for e in self.axis) + "]"
        if self.kind == "keep_out":
            return f"keep-out cone of {self.hi_deg:g} deg about {a}"
        if self.kind == "hemisphere":
            return f"hemisphere about {a}" + (f" (latitude >= {self.lo_deg:g} deg)" if self.lo_deg else "")
        return f"band {self.lo_deg:g}..{self.hi_deg:g} deg of latitude about {a}"


@dataclass(frozen=True)
class DesignConstraints:
    zones: tuple = ()
    min_spacing_deg: float = 0.0
    loo_margin: float = 0.5

    def describe(self) -> list[str]:
        out = [z.describe() for z in self.zones]
        if self.min_spacing_deg > 0:
            out.append(f"sensors at least {self.min_spacing_deg:g} deg apart")
        out.append(f"every leave-one-out subset keeps >= {self.loo_margin:g} of the ideal smallest information")
        return out


@dataclass(frozen=True, eq=False)
class DesignResult:
    """The designed layout and its figures.

    Attributes
    ----------
    layout : Layout
    trace_q_rad2 : float
        ``tr Q``, rad^2 per sample (the A-optimal criterion).
    loo_ratio : float
        Worst leave-one-out ``lambda_min(F_-i)`` over that of ``N - 1`` ideal sensors.
    min_spacing_deg : float
        Smallest angle between two sensors.
    feasible : bool
        Every constraint holds (to 1e-6).
    starts : int
        Starts tried; ``feasible_starts`` of them ended feasible.
    """

    layout: Layout
    trace_q_rad2: float
    loo_ratio: float
    min_spacing_deg: float
    feasible: bool
    starts: int
    feasible_starts: int
    constraints: DesignConstraints = field(default_factory=DesignConstraints)


def _info_unit(u: np.ndarray) -> np.ndarray:
    """``sum_i (I - u_i u_i^T)``: the information of unit sensors (R = 1, w = 1)."""
    return len(u) * np.eye(3) - u.T @ u


def layout_figures(layout: Layout) -> dict:
    """A-optimal figure and fault-isolation margin of any layout (same definitions as the design)."""
    Q = np.linalg.inv(layout.information())
    F = layout.information()
    N = layout.n_sensors
    w = 1.0 / layout.reading_sigma_mm**2  # one reading: white + rounding
    B = layout.reading_matrix_mm()
    Fi = w[:, None, None] * np.einsum("iak,ial->ikl", B, B)
    ideal = (N - 1) * 2.0 / 3.0 * np.mean(w * np.sum(layout.position_mm**2, axis=1))
    loo = min(np.linalg.eigvalsh(F - Fi[i])[0] for i in range(N)) / ideal if N > 1 else 0.0
    u = layout.position_mm / np.linalg.norm(layout.position_mm, axis=1, keepdims=True)
    cosines = u @ u.T
    np.fill_diagonal(cosines, -1.0)
    spacing = float(np.degrees(np.arccos(np.clip(cosines.max(), -1, 1)))) if N > 1 else 180.0
    return {"trace_q_rad2": float(np.trace(Q)), "loo_ratio": float(loo), "min_spacing_deg": spacing}


def _loo_ratios(u: np.ndarray, jac: bool = False):
    """Leave-one-out ``lambda_min(F_-i)`` over the ideal ``2 (N - 1) / 3``, (N,); with ``jac``
    also its derivative with respect to ``u`` (N, N, 3): ``d lambda = v^T dF v``."""
    N = len(u)
    F = _info_unit(u)
    ideal = (N - 1) * 2.0 / 3.0
    vals = np.empty(N)
    J = np.zeros((N, N, 3))
    for i, ui in enumerate(u):
        lam, V = np.linalg.eigh(F - (np.eye(3) - np.outer(ui, ui)))
        vals[i] = lam[0] / ideal
        if jac:
            v = V[:, 0]
            J[i] = -2.0 * (u @ v)[:, None] * v[None, :] / ideal
            J[i, i] = 0.0
    return (vals, J) if jac else vals


def _constraint_values(u: np.ndarray, c: DesignConstraints, jac: bool = False):
    """Inequality constraints (>= 0 where satisfied) of unit vectors ``u`` (N, 3); with
    ``jac`` also their Jacobian (k, 3N), treating ``u`` as free (the norms are held by
    separate equality constraints)."""
    N = len(u)
    parts, jacs = [], []
    for z in c.zones:
        vals = z.values(u)                      # (N, m)
        parts.append(vals.ravel())
        if jac:
            a = np.asarray(z.axis, float)
            signs = {"keep_out": [-1.0], "hemisphere": [1.0], "band": [1.0, -1.0]}[z.kind]
            Jz = np.zeros((N, len(signs), N, 3))
            for i in range(N):
                for k, sg in enumerate(signs):
                    Jz[i, k, i] = sg * a
            jacs.append(Jz.reshape(-1, 3 * N))
    if c.min_spacing_deg > 0 and N > 1:
        iu, ju = np.triu_indices(N, 1)
        parts.append(math.cos(math.radians(c.min_spacing_deg)) - np.einsum("ij,ij->i", u[iu], u[ju]))
        if jac:
            Js = np.zeros((len(iu), N, 3))
            Js[np.arange(len(iu)), iu] = -u[ju]
            Js[np.arange(len(iu)), ju] = -u[iu]
            jacs.append(Js.reshape(-1, 3 * N))
    if c.loo_margin > 0:
        vals, Jl = _loo_ratios(u, jac=True)
        parts.append(vals - c.loo_margin)
        jacs.append(Jl.reshape(N, 3 * N))
    g = np.concatenate(parts) if parts else np.zeros(0)
    if jac:
        return g, (np.vstack(jacs) if jacs else np.zeros((0, 3 * N)))
    return g


def _random_start(rng: np.random.Generator, n: int, c: DesignConstraints, tries: int = 20000) -> np.ndarray:
    """Points in the allowed zones, placed one by one respecting the spacing where possible."""
    out: list[np.ndarray] = []
    for _ in range(n):
        best, best_sep = None, -np.inf
        for _ in range(max(1, tries // n)):
            v = rng.standard_normal(3)
            v /= np.linalg.norm(v)
            if any((z.values(v[None])[0] < 0).any() for z in c.zones):
                continue
            sep = min((float(np.degrees(np.arccos(np.clip(v @ w, -1, 1)))) for w in out), default=180.0)
            if sep >= c.min_spacing_deg * 1.05:
                best = v
                break
            if sep > best_sep:
                best, best_sep = v, sep
        if best is None:
            raise InputError("the allowed zones leave no room for a sensor (check --band, --hemisphere, --keep-out)")
        out.append(best)
    return np.array(out)


def design_layout(n_sensors: int, radius_mm: float, *, cpi: float = 10000.0, noise_mm: float = 0.0009,
                  constraints: DesignConstraints | None = None, roll_deg: float = 0.0, starts: int = 12,
                  seed: int = 0, name: str | None = None) -> DesignResult:
    """Positions of ``n_sensors`` on a sphere of ``radius_mm`` minimising ``tr Q`` under ``constraints``.

    Parameters
    ----------
    n_sensors : int, >= 3
    radius_mm : float
    cpi, noise_mm : float
        Every sensor's resolution and 1-sigma noise per axis per sample (mm); they scale ``Q``
        but do not move the optimum.
    constraints : DesignConstraints, optional
    roll_deg : float
        Turn of every sensor about its optical axis from the standard axes of docs/conventions.md §2 (no effect on
        the information: ``H^T H = R^2 I - r r^T``).
    starts : int
        Random feasible starts of the optimiser (seeded by ``seed``: the same call gives the
        same layout).

    Returns
    -------
    DesignResult
    """
    if n_sensors < 3:
        raise InputError("a layout needs at least 3 sensors to see all three axes (4 to detect a fault, 5 to isolate one)")
    if not radius_mm > 0:
        raise InputError(f"the radius must be positive, got {radius_mm:g} mm")
    c = constraints or DesignConstraints()
    rng = np.random.default_rng(seed)
    N = n_sensors

    def unit(x):
        u = x.reshape(N, 3)
        return u / np.linalg.norm(u, axis=1, keepdims=True)

    def objective(x):
        u = x.reshape(N, 3)
        F = _info_unit(u)
        try:
            Finv = np.linalg.inv(F)
        except np.linalg.LinAlgError:
            return 1e6, np.zeros_like(x)
        val = float(np.trace(Finv))
        if not np.isfinite(val) or val < 0:
            return 1e6, np.zeros_like(x)
        grad = 2.0 * (u @ (Finv @ Finv))  # d tr F^-1 / du_i = 2 F^-2 u_i (F symmetric)
        return val, grad.ravel()

    cons = [
        {"type": "eq", "fun": lambda x: np.sum(x.reshape(N, 3) ** 2, axis=1) - 1.0,
         "jac": lambda x: _norm_jac(x, N)},
    ]
    if _constraint_values(np.eye(3)[:1].repeat(N, 0), c).size:
        cons.append({"type": "ineq", "fun": lambda x: _constraint_values(x.reshape(N, 3), c),
                     "jac": lambda x: _constraint_values(x.reshape(N, 3), c, jac=True)[1]})
    best = None
    n_feasible = 0
    for _ in range(max(1, starts)):
        x0 = _random_start(rng, N, c).ravel()
        res = minimize(objective, x0, jac=True, constraints=cons, method="SLSQP",
                       options={"maxiter": 500, "ftol": 1e-13})
        u = unit(res.x)
        g = _constraint_values(u, c)
        ok = bool(g.size == 0 or g.min() >= -1e-6)
        n_feasible += ok
        val = objective(u.ravel())[0]
        key = (ok, -val)
        if best is None or key > best[0]:
            best = (key, u, ok)
    _, u, ok = best
    r = radius_mm * u
    x_axis, y_axis = default_axes(r)
    if roll_deg:
        a = math.radians(roll_deg)
        x_axis, y_axis = (math.cos(a) * x_axis + math.sin(a) * y_axis, -math.sin(a) * x_axis + math.cos(a) * y_axis)
    layout = Layout([f"s{i + 1}" for i in range(N)], r, x_axis, y_axis, np.full(N, cpi / 25.4),
                    noise_mm=np.full(N, noise_mm), name=name or f"design-{N}-{radius_mm:g}mm", radius_mm=radius_mm)
    fig = layout_figures(layout)
    return DesignResult(layout, fig["trace_q_rad2"], fig["loo_ratio"], fig["min_spacing_deg"], ok,
                        max(1, starts), n_feasible, c)


def _norm_jac(x: np.ndarray, N: int) -> np.ndarray:
    J = np.zeros((N, 3 * N))
    for i in range(N):
        J[i, 3 * i:3 * i + 3] = 2.0 * x[3 * i:3 * i + 3]
    return J


def zones_from_text(band: Sequence[str] = (), hemisphere: Sequence[str] = (), keep_out: Sequence[str] = ()) -> tuple:
    """Zones from the command line: ``LO:HI[@AXIS]``, ``AXIS``, ``AXIS@HALF_ANGLE``."""
    zones = []
    for text in band:
        spec, _, ax = text.partition("@")
        try:
            lo, hi = (float(v) for v in spec.split(":"))
        except ValueError:
            raise InputError(f"--band {text!r} must be LO:HI (degrees of latitude), optionally @AXIS") from None
        if not -90 <= lo < hi <= 90:
            raise InputError(f"--band {text!r}: need -90 <= LO < HI <= 90")
        zones.append(Zone("band", tuple(parse_axis(ax or "z", "--band axis")), lo, hi))
    for text in hemisphere:
        zones.append(Zone("hemisphere", tuple(parse_axis(text, "--hemisphere"))))
    for text in keep_out:
        ax, sep, ang = text.rpartition("@")
        try:
            half = float(ang)
        except ValueError:
            raise InputError(f"--keep-out {text!r} must be AXIS@HALF_ANGLE_DEG, e.g. -z@30") from None
        if not sep or not 0 < half < 180:
            raise InputError(f"--keep-out {text!r} must be AXIS@HALF_ANGLE_DEG with 0 < HALF_ANGLE < 180")
        zones.append(Zone("keep_out", tuple(parse_axis(ax, "--keep-out axis")), 0.0, half))
    return tuple(zones)
