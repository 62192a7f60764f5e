"""What estimation gives: the :class:`Track` (attitude per row) and the meaning of its flag bits.

Defined below every engine (:mod:`._engine_numpy`, :mod:`._engine_c`) so that each returns the
same type and none imports the front.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..io.attitude import attitude_rows, attitude_writer

__all__ = ["Track", "FLAG_UNSOLVED", "FLAG_ALARM", "FLAG_UNRESOLVED", "FLAG_UNMONITORED", "FLAG_SLOW",
           "FLAG_AFTER_GAP", "flag_after_gap"]

#: Flag bit: this row's increment could not be solved (too few sensors to see all axes);
#: its attitude is NaN and the chain carries on as if the shell had not turned.
FLAG_UNSOLVED = 1
#: Flag bit: the residual test failed on the sensors in use at the start of this row
#: (a detection; the row's ``excluded`` mask shows what was done about it).
FLAG_ALARM = 2
#: Flag bit: the sample's own test still fails after the exclusions the layout's redundancy
#: and ``max_excluded`` allow (or isolation is impossible): this row's attitude is suspect.
FLAG_UNRESOLVED = 4
#: Flag bit: too few sensors in this row for any test (``2k - 3 < 1``).
FLAG_UNMONITORED = 8
#: Flag bit (with FLAG_ALARM): the window test failed (a small, persistent error).
FLAG_SLOW = 16
#: Flag bit: an earlier row was unsolved, so this attitude lacks that interval's unknown
#: rotation and its 1-sigma covers only what was measured (set on every later row).
FLAG_AFTER_GAP = 32


def flag_after_gap(flags: np.ndarray, log_row: int, first_end: int, decimate: int) -> None:
    """Set :data:`FLAG_AFTER_GAP` in place on the output rows from the first whose last log
    row is at or after ``log_row`` on, output row ``i`` ending at log row
    ``first_end + i * decimate`` (a threshold: no index arrays of the rows' length)."""
    flags[max(0, -(-(log_row - first_end) // decimate)):] |= FLAG_AFTER_GAP


@dataclass(frozen=True, eq=False)
class Track:
    """The shell's attitude for every log row.

    Attributes
    ----------
    t : (n,) s
    quat : (n, 4)
        Attitude ``q`` (C axes -> S axes, docs/conventions.md §1), w first, ``w >= 0``; NaN in unsolved rows.
    euler_deg : (n, 3)
        ``[psi_z, psi_y, psi_x]``, Z-Y-X, degrees.
    phi_c : (n, 3)
        Increment of each interval, rotation vector in C, rad (NaN where unsolved).
    cov_c : (n, 3, 3) or None
        Attitude error covariance, rotation vector in C, rad^2.
    sigma_euler_deg : (n, 3) or None
        1-sigma of ``euler_deg`` (inf at gimbal lock).
    n_used : (n,) int
        Sensors that contributed to the row.
    flags : (n,) int
        Bit 0 (``FLAG_UNSOLVED``): the increment could not be solved; 32
        (``FLAG_AFTER_GAP``): an earlier row was unsolved, the attitude lacks its rotation
        and ``cov_c`` does not cover it; the monitor's bits
        (:mod:`optosphere.estimation.monitor`): 2 ``FLAG_ALARM`` (residual test failed, a fault was
        detected), 4 ``FLAG_UNRESOLVED`` (still failing after exclusion: attitude suspect),
        8 ``FLAG_UNMONITORED`` (too few sensors for a test).
    chi2 : (n,) or None
        Weighted residual statistic of the sensors used (chi-square with ``chi2_dof``
        degrees of freedom without faults); None without monitoring.
    chi2_dof : (n,) int or None
        Its degrees of freedom, ``2 n_used - 3``.
    excluded : (n,) int or None
        Bit mask of the sensors the monitor excluded (bit i = the layout's sensor i, so
        ``s1`` = 1, ``s2`` = 2, ``s3`` = 4, ...); see :meth:`excluded_names`.
    motion_model : str or None
        How the increments were computed (``"continuous"``: coning-corrected; ``"fixed-axis"``:
        the paper's), written in the attitude file's header comment.
    decimate : int
        Log rows folded into each row.
    """

    t: np.ndarray
    quat: np.ndarray
    euler_deg: np.ndarray
    phi_c: np.ndarray
    cov_c: np.ndarray | None
    sigma_euler_deg: np.ndarray | None
    n_used: np.ndarray
    flags: np.ndarray
    chi2: np.ndarray | None = None
    chi2_dof: np.ndarray | None = None
    excluded: np.ndarray | None = None
    motion_model: str | None = None
    decimate: int = 1

    def excluded_names(self, names) -> list[tuple[str, ...]]:
        """Per row, the names (from the layout's ``names``) of the excluded sensors."""
        if self.excluded is None:
            return [()] * len(self.t)
        bits = [(i, 1 << i) for i in range(len(names))]
        return [tuple(names[i] for i, b in bits if m & b) for m in self.excluded.tolist()]

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def concatenate(cls, tracks: "list[Track]") -> "Track":
        """The rows of ``tracks`` one after the other (all with the same optional fields)."""
        def cat(name):
            vals = [getattr(tr, name) for tr in tracks]
            return None if vals[0] is None else np.concatenate(vals)
        return cls(*(cat(f) for f in ("t", "quat", "euler_deg", "phi_c", "cov_c", "sigma_euler_deg", "n_used", "flags",
                                       "chi2", "chi2_dof", "excluded")), tracks[0].motion_model, tracks[0].decimate)

    def header_comments(self) -> list[str]:
        """How the track was computed, for the attitude file's ``#`` comment lines."""
        out = []
        if self.motion_model == "continuous":
            out.append("motion_model: continuous (increments corrected for coning from the integrated rates, "
                       "docs/motion.md)")
        elif self.motion_model == "fixed-axis":
            out.append("motion_model: fixed-axis (increment = integrated rate, the paper's model, docs/motion.md)")
        if self.decimate != 1:
            out.append(f"decimate: {self.decimate} (log rows folded into each row)")
        return out

    @property
    def sigma_deg(self) -> np.ndarray | None:
        """1-sigma of the total attitude error angle, ``sqrt(trace P_C)``, degrees (n,)."""
        if self.cov_c is None:
            return None
        c = self.cov_c
        # The trace's sum in its order, in place (np.trace of (n, 3, 3) costs ~3x: ~60 ms of
        # a 1-hour attitude file's writing).
        s = c[:, 0, 0] + c[:, 1, 1]
        s += c[:, 2, 2]
        return np.degrees(np.sqrt(s, out=s), out=s)

    @property
    def gaps(self) -> np.ndarray:
        """(n,) int: unsolved rows up to and including this one."""
        return np.cumsum((self.flags & FLAG_UNSOLVED) != 0)

    def extra_columns(self) -> tuple[list[str], np.ndarray, list[int]]:
        """Columns after the eight of docs/conventions.md §3.3: names, data (n, k) and decimals of each.

        1-sigma in degrees (if computed), sensors used, flags, and with monitoring
        ``chi2``, ``chi2_dof`` and the ``excluded`` bit mask."""
        cols, parts, decimals = [], [], []
        if self.sigma_euler_deg is not None:
            cols += ["psi_z_sigma_deg", "psi_y_sigma_deg", "psi_x_sigma_deg", "sigma_deg"]
            parts += [self.sigma_euler_deg, self.sigma_deg[:, None]]
            decimals += [12] * 4
        cols += ["n_sensors", "flags"]
        parts += [self.n_used[:, None], self.flags[:, None]]
        decimals += [0, 0]
        if self.chi2 is not None:
            cols += ["chi2", "chi2_dof", "excluded"]
            parts += [self.chi2[:, None], self.chi2_dof[:, None], self.excluded[:, None]]
            decimals += [6, 0, 0]
        return cols, np.hstack(parts).astype(float), decimals

    def write(self, path: str | os.PathLike, progress=None) -> None:
        """Write the attitude file of docs/conventions.md §3 (extra columns: 1-sigma, sensors used, flags):
        CSV (``.gz`` compresses), or Parquet for a ``.parquet`` path."""
        cols, parts, decimals = self.column_parts()
        n = len(self.t)
        with attitude_writer(path, cols, decimals, comments=self.header_comments()) as w:
            step = 262_144  # bounded temporaries (and progress) for a long track
            for start in range(0, n, step):
                w.write_parts([p[start:start + step] for p in parts])
                if progress is not None:
                    progress(min(n, start + step), n)

    def column_parts(self) -> tuple[list[str], list[np.ndarray], list[int]]:
        """The attitude file's rows as column blocks, as the table writers' ``write_parts``
        takes them (no (n, k) table assembled): (extra column names, parts, extra decimals);
        the parts give the eight columns of docs/conventions.md §3.3, then the extras."""
        cols, parts, decimals = [], [self.t, self.quat, self.euler_deg], []
        if self.sigma_euler_deg is not None:
            cols += ["psi_z_sigma_deg", "psi_y_sigma_deg", "psi_x_sigma_deg", "sigma_deg"]
            parts += [self.sigma_euler_deg, self.sigma_deg]
            decimals += [12] * 4
        cols += ["n_sensors", "flags"]
        parts += [self.n_used, self.flags]
        decimals += [0, 0]
        if self.chi2 is not None:
            cols += ["chi2", "chi2_dof", "excluded"]
            parts += [self.chi2, self.chi2_dof, self.excluded]
            decimals += [6, 0, 0]
        return cols, parts, decimals

    write_csv = write  # the name the contract gives it (the suffix picks the format)

    def rows(self) -> tuple[list[str], np.ndarray, list[int]]:
        """The attitude file's extra columns and all rows: (extra names, rows (n, 8 + k), extra decimals)."""
        cols, data, decimals = self.extra_columns()
        return cols, attitude_rows(self.t, self.quat, self.euler_deg, data), decimals
