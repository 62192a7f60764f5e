"""An attitude against a reference: errors over time, their size, and whether the σ is honest.

``compare(attitude, reference)`` aligns the two by time, then per row (docs/conventions.md §1):

- the error angle ``|Log(R_est R_ref^T)|`` (deg), the size of the rotation between them;
- the Euler errors ``psi_est - psi_ref`` (deg), each wrapped into (-180, 180];
- where the attitude reports its 1σ, the NEES ``sum_k (err_k / sigma_k)²`` over the three
  Euler angles, whose mean is 3 when the σ is honest (for any correlation between the
  angles: each term has mean 1), larger when the σ is too small.

>>> import optosphere as osp
>>> layout = osp.Layout.octant()
>>> sim = osp.simulate(layout, duration_s=2.0, seed=1)
>>> cmp = osp.compare(osp.estimate(sim.log, layout), sim)
>>> bool(cmp.max_angle_deg < 0.01), len(cmp)
(True, 100)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.rotation import (quat_as_euler_zyx_deg, quat_as_rotvec, quat_conjugate, quat_from_rotvec,
                                 quat_multiply)
from ..io.attitude import SIGMA_COLUMNS, read_attitude_columns
from ..io._csv import write_csv

__all__ = ["Comparison", "compare", "align"]

#: Flag bits whose rows are left out of the NEES: unsolved (1) and after a gap (32), where the
#: reported σ does not cover the lost rotation by definition (docs/conventions.md §3.6).
NEES_SKIP_FLAGS = 1 | 32


@dataclass(frozen=True, eq=False)
class Comparison:
    """Errors of an attitude against a reference, per aligned row.

    Attributes
    ----------
    t : (m,) s
        Times of the aligned rows (the attitude's).
    angle_deg : (m,)
        Error angle, deg (NaN where the attitude is unsolved).
    euler_err_deg : (m, 3)
        ``[psi_z, psi_y, psi_x]`` errors, deg.
    sigma_deg, sigma_euler_deg : (m,), (m, 3) or None
        The attitude's reported 1σ (error angle, Euler angles), deg.
    nees : (m,) or None
        ``sum_k (err_k / sigma_k)²``; NaN in rows left out (unsolved, after a gap, σ not finite).
    dropped : int
        Attitude rows without a reference (outside its time span).
    interpolated : bool
        True if the reference was interpolated (slerp) to the attitude's times.
    """

    t: np.ndarray
    angle_deg: np.ndarray
    euler_err_deg: np.ndarray
    sigma_deg: np.ndarray | None = None
    sigma_euler_deg: np.ndarray | None = None
    nees: np.ndarray | None = None
    dropped: int = 0
    interpolated: bool = False

    def __len__(self) -> int:
        return len(self.t)

    @property
    def solved(self) -> np.ndarray:
        return np.isfinite(self.angle_deg)

    @property
    def max_angle_deg(self) -> float:
        return float(np.nanmax(self.angle_deg)) if self.solved.any() else float("nan")

    @property
    def rms_angle_deg(self) -> float:
        return float(np.sqrt(np.nanmean(self.angle_deg**2))) if self.solved.any() else float("nan")

    @property
    def max_euler_deg(self) -> np.ndarray:
        """(3,) largest |error| of each Euler angle, deg."""
        return np.nanmax(np.abs(self.euler_err_deg), axis=0)

    @property
    def rms_euler_deg(self) -> np.ndarray:
        """(3,) RMS error of each Euler angle, deg."""
        return np.sqrt(np.nanmean(self.euler_err_deg**2, axis=0))

    @property
    def nees_mean(self) -> float | None:
        """Mean NEES over the rows it covers (3 if the σ is honest), None without σ."""
        if self.nees is None or not np.isfinite(self.nees).any():
            return None
        return float(np.nanmean(self.nees))

    @property
    def within_3sigma(self) -> np.ndarray | None:
        """(3,) fraction of rows whose Euler error is within ±3σ (0.997 for an honest Gaussian σ)."""
        if self.sigma_euler_deg is None:
            return None
        ok = np.isfinite(self.nees)
        if not ok.any():
            return None
        return np.mean(np.abs(self.euler_err_deg[ok]) <= 3 * self.sigma_euler_deg[ok], axis=0)

    def table(self) -> str:
        """The summary as a small text table (what ``optosphere compare`` prints)."""
        lines = [f"{'':14s}{'max [deg]':>12s}{'RMS [deg]':>12s}"
                 + (f"{'within 3σ':>11s}" if self.within_3sigma is not None else "")]
        lines.append(f"{'error angle':14s}{self.max_angle_deg:12.6g}{self.rms_angle_deg:12.6g}")
        w3 = self.within_3sigma
        for k, name in enumerate(("psi_z", "psi_y", "psi_x")):
            row = f"{name:14s}{self.max_euler_deg[k]:12.6g}{self.rms_euler_deg[k]:12.6g}"
            if w3 is not None:
                row += f"{100 * w3[k]:10.1f}%"
            lines.append(row)
        n_ok = int(self.solved.sum())
        lines.append(f"{n_ok} rows compared" + (f", {len(self) - n_ok} unsolved" if n_ok < len(self) else "")
                     + (f", {self.dropped} outside the reference's time span" if self.dropped else "")
                     + (" (reference interpolated to the attitude's times)" if self.interpolated else ""))
        m = self.nees_mean
        if m is not None:
            # A run's errors are one random walk, so one run's mean NEES scatters widely about 3
            # (0.6-15 holds for most honest runs): only a factor of 5 either way is a finding.
            verdict = ("consistent with an honest σ (one run scatters widely about 3)" if 0.6 <= m <= 15.0
                       else "the reported σ is too small: the errors are larger than it says" if m > 15.0
                       else "the reported σ is much larger than the errors")
            lines.append(f"NEES mean {m:.3g} over {int(np.isfinite(self.nees).sum())} rows "
                         f"(3 if the σ is honest): {verdict}")
        return "\n".join(lines)

    def write_csv(self, path: str | os.PathLike) -> None:
        """Per row: ``t, angle_deg, psi_*_err_deg`` and, with σ, ``sigma_deg, psi_*_sigma_deg, nees``
        (docs/conventions.md §3.5)."""
        cols = ["t", "angle_deg", "psi_z_err_deg", "psi_y_err_deg", "psi_x_err_deg"]
        parts = [self.t[:, None], self.angle_deg[:, None], self.euler_err_deg]
        if self.sigma_euler_deg is not None:
            cols += ["sigma_deg", "psi_z_sigma_deg", "psi_y_sigma_deg", "psi_x_sigma_deg", "nees"]
            sd = self.sigma_deg if self.sigma_deg is not None else np.full(len(self), np.nan)
            parts += [sd[:, None], self.sigma_euler_deg, self.nees[:, None]]
        write_csv(path, cols, np.hstack(parts), [9] + [12] * (len(cols) - 1))


def _as_attitude(x, what: str):
    """(t, quat, extras) from a Track, a Simulation, a (t, quat) pair or an attitude file."""
    if isinstance(x, (str, os.PathLike)):
        return read_attitude_columns(x)
    if hasattr(x, "quat") and hasattr(x, "t"):
        extras = {}
        if getattr(x, "sigma_euler_deg", None) is not None:
            for k, c in enumerate(SIGMA_COLUMNS[:3]):
                extras[c] = x.sigma_euler_deg[:, k]
            extras["sigma_deg"] = x.sigma_deg
        if getattr(x, "flags", None) is not None:
            extras["flags"] = x.flags
        return np.asarray(x.t, float), np.asarray(x.quat, float), extras
    try:
        t, q = x
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a Track, a Simulation, (t, quat) or an attitude file name") from None
    t, q = np.asarray(t, float).reshape(-1), np.asarray(q, float)
    if q.shape != (len(t), 4):
        raise ValueError(f"{what}: quat must have shape ({len(t)}, 4), got {q.shape}")
    return t, q, {}


def align(t: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """The reference at times ``t``: ``(rows of t covered, q_ref at them (k, 4), interpolated?)``.

    Rows with the same time (within 1 ns) are taken as they are; otherwise the reference is
    interpolated along the shortest rotation between its neighbouring rows (slerp).  Rows of
    ``t`` outside the reference's span are not covered.
    """
    tol = 1e-9 * max(1.0, float(np.max(np.abs(t_ref))) if len(t_ref) else 1.0)
    j = np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)
    jl = np.clip(j - 1, 0, len(t_ref) - 1)
    exact = np.minimum(np.abs(t_ref[j] - t), np.abs(t_ref[jl] - t)) <= tol
    if exact.all():
        k = np.where(np.abs(t_ref[j] - t) <= tol, j, jl)
        return np.ones(len(t), bool), q_ref[k], False
    inside = (t >= t_ref[0] - tol) & (t <= t_ref[-1] + tol)
    ti = t[inside]
    hi = np.clip(np.searchsorted(t_ref, ti), 1, len(t_ref) - 1)
    lo = hi - 1
    u = np.clip((ti - t_ref[lo]) / (t_ref[hi] - t_ref[lo]), 0.0, 1.0)
    # q(u) = Exp(u Log(q_hi q_lo*)) q_lo: the left-multiplied increment of docs/conventions.md §1.
    d = quat_as_rotvec(quat_multiply(q_ref[hi], quat_conjugate(q_ref[lo])))
    return inside, quat_multiply(quat_from_rotvec(u[:, None] * d), q_ref[lo]), True


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return -((-a + 180.0) % 360.0 - 180.0)  # into (-180, 180]


def compare(attitude, reference) -> Comparison:
    """Errors of ``attitude`` against ``reference``, aligned by time.

    Parameters
    ----------
    attitude : Track, (t, quat) or path of an attitude file (docs/conventions.md §3.3)
        The estimate; its 1σ (``sigma_euler_deg``, or the file's ``psi_*_sigma_deg``
        columns) gives the NEES, its ``flags`` which rows the NEES leaves out.
    reference : Simulation, Track, (t, quat) or path
        The reference attitude (a simulation's truth, a better instrument), w first.

    Returns
    -------
    Comparison

    Raises
    ------
    InputError
        When no row of the attitude lies within the reference's time span.
    """
    t, q, extra = _as_attitude(attitude, "attitude")
    t_ref, q_ref, _ = _as_attitude(reference, "reference")
    if len(t_ref) == 0 or not np.all(np.diff(t_ref) > 0):
        raise InputError("the reference's times must increase strictly")
    covered, q_r, interpolated = align(t, t_ref, q_ref)
    src = attitude if isinstance(attitude, (str, os.PathLike)) else None
    if not covered.any():
        raise InputError(f"no row of the attitude ({t[0]:.6g}-{t[-1]:.6g} s) lies within the reference's time "
                         f"span ({t_ref[0]:.6g}-{t_ref[-1]:.6g} s): are they of the same run?", path=src)
    tc, qc = t[covered], q[covered]
    err = quat_multiply(qc, quat_conjugate(q_r))  # R_est R_ref^T, a rotation in C
    angle = np.degrees(np.linalg.norm(quat_as_rotvec(err), axis=1))
    e_est, e_ref = quat_as_euler_zyx_deg(qc), quat_as_euler_zyx_deg(q_r)
    eul = _wrap_deg(e_est - e_ref)
    sigma = sig_e = nees = None
    if all(c in extra for c in SIGMA_COLUMNS[:3]):
        sig_e = np.stack([extra[c][covered] for c in SIGMA_COLUMNS[:3]], axis=1)
        sigma = extra["sigma_deg"][covered] if "sigma_deg" in extra else None
        with np.errstate(divide="ignore", invalid="ignore"):
            nees = np.sum((eul / sig_e) ** 2, axis=1)
        ok = np.all(np.isfinite(sig_e) & (sig_e > 0), axis=1) & np.isfinite(nees)
        if "flags" in extra:
            ok &= (extra["flags"][covered].astype(np.int64) & NEES_SKIP_FLAGS) == 0
        nees = np.where(ok, nees, np.nan)
    return Comparison(tc, angle, eul, sigma, sig_e, nees, int((~covered).sum()), interpolated)
