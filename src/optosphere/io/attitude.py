"""Attitude files (docs/conventions.md §3): ``t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg`` and more columns."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._csv import EXACT, _check_finite_time
from ._tables import read_table, table_writer, write_table

__all__ = ["read_attitude", "read_attitude_columns", "write_attitude", "attitude_writer", "ATTITUDE_COLUMNS",
           "SIGMA_COLUMNS"]

ATTITUDE_COLUMNS = ("t", "qw", "qx", "qy", "qz", "psi_z_deg", "psi_y_deg", "psi_x_deg")
#: Columns of an attitude file with a value in every row (the time, and the integer columns
#: ``optosphere estimate`` writes: sensors used, flags, the monitor's degrees of freedom and
#: exclusions), required fields in Parquet: no definition levels to write or read.  Any
#: other column may lack a value (an unsolved row's attitude: NaN, a null).
REQUIRED_COLUMNS = ("t", "n_sensors", "flags", "chi2_dof", "excluded")


def required(columns) -> list[bool]:
    """Per column name: one of :data:`REQUIRED_COLUMNS` (a value in every row)."""
    return [c in REQUIRED_COLUMNS for c in columns]


#: Parquet types of the integer columns whose range the format knows, fixed before the first
#: row is written: an attitude is written in pieces, and a type taken from the first piece
#: (int32 when its values fit) fails the file when a later piece holds a larger value.
#: ``excluded`` is a bit mask of the layout's sensors (bit i: sensor i; int64 arrays, up to 63
#: sensors), 2^31 or more as soon as a sensor beyond the 31st is excluded: int64 for every
#: layout, so that the file's schema depends on neither the layout nor the pieces.
#: ``n_sensors`` (at most N), ``chi2_dof`` (at most 2N) and ``flags`` (the FLAG_* bits, below
#: 2^6) always fit 32 bits.
INTEGER_TYPES = {"n_sensors": "int32", "flags": "int32", "chi2_dof": "int32", "excluded": "int64"}


def parquet_types(columns) -> list[str | None]:
    """Per column name: its Parquet type from :data:`INTEGER_TYPES`, or None (decided by the
    values: the float columns)."""
    return [INTEGER_TYPES.get(c) for c in columns]
# Decimals per column: t reads back to the log's t exactly (so that a written attitude file,
# epoch time stamps included, can serve as a reference for the same log); quaternions to
# 1e-15 and angles to 1e-12 deg, as exact as the arithmetic.
ATTITUDE_DECIMALS = (EXACT,) + (15,) * 4 + (12,) * 3


def write_attitude(path, t, quat, euler_deg, extra_columns=(), extra_data=None, extra_decimals=(), progress=None,
                   comments=()) -> None:
    """Write an attitude file (docs/conventions.md §3): ``t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg`` + extras.

    CSV (``.gz`` compresses), or Parquet with the same columns for a ``.parquet`` path.
    ``comments``: how it was computed, ``#`` lines after the CSV header."""
    columns = list(ATTITUDE_COLUMNS) + list(extra_columns)
    write_table(path, columns, attitude_rows(t, quat, euler_deg, extra_data),
                list(ATTITUDE_DECIMALS) + list(extra_decimals), progress=progress, comments=comments,
                required=required(columns), types=parquet_types(columns))


def attitude_rows(t, quat, euler_deg, extra_data=None) -> np.ndarray:
    """The rows (n, 8 + k) of an attitude file."""
    parts = [np.asarray(t, float)[:, None], quat, euler_deg]
    if extra_data is not None:
        parts.append(np.asarray(extra_data, float).reshape(len(parts[0]), -1))
    return np.hstack(parts)


def attitude_writer(path, extra_columns=(), extra_decimals=(), comments=()):
    """An attitude file written in pieces: ``with attitude_writer(p, cols, decs) as w:
    w.write(attitude_rows(...))``; it appears (atomically) when the block ends without error."""
    columns = list(ATTITUDE_COLUMNS) + list(extra_columns)
    return table_writer(path, columns, list(ATTITUDE_DECIMALS) + list(extra_decimals), comments,
                        required=required(columns), types=parquet_types(columns))


#: The 1-sigma columns ``optosphere estimate`` writes after the eight (docs/conventions.md §3.3), degrees.
SIGMA_COLUMNS = ("psi_z_sigma_deg", "psi_y_sigma_deg", "psi_x_sigma_deg", "sigma_deg")


def read_attitude_columns(path: str | os.PathLike, optional=SIGMA_COLUMNS + ("flags",)
                          ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read an attitude file with some of its extra columns (docs/conventions.md §3.3).

    Returns ``t`` (n,), ``quat`` (n, 4) w first (NaN rows kept: unsolved), and a dict of the
    ``optional`` columns the file has, each (n,).  ``-`` reads standard input.
    """
    path = Path(path)
    need = ["t", "qw", "qx", "qy", "qz"]
    found: list[str] = []

    def pick(head):
        found.extend(c for c in optional if c in head)
        return need + found

    table = read_table(path, pick, need)
    t, q = table.data[:, 0], table.data[:, 1:5]
    _check_finite_time(path, t, table.line_of_row)
    return t, _unit_quaternions(path, q, table.line_of_row), {c: table.data[:, 5 + j] for j, c in enumerate(found)}


def read_attitude(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an attitude file (docs/conventions.md §3): returns ``t`` (n,) and ``quat`` (n, 4), w first.

    Only ``t,qw,qx,qy,qz`` are required.  Quaternions must be unit length within 1e-6
    (they are renormalised); the sign is made ``w >= 0``.  A row whose four quaternion cells
    are all empty (or ``nan``) is an unsolved row, as :meth:`Track.write` writes it
    (docs/conventions.md §3.3): its quaternion is NaN.  Used as a reference, the intervals
    next to it have no reference increment.
    """
    path = Path(path)
    need = ["t", "qw", "qx", "qy", "qz"]
    table = read_table(path, need, need)
    t, q = table.data[:, 0], table.data[:, 1:5]
    _check_finite_time(path, t, table.line_of_row)
    blank = np.isnan(q)
    part = blank.any(axis=1) & ~blank.all(axis=1)
    if part.any():
        k = int(np.argmax(part))
        raise InputError(f"quaternion has {int(blank[k].sum())} of its 4 cells empty: give all four, or none for "
                         "an unsolved row", path=path, row=table.line_of_row(k),
                         field=("qw", "qx", "qy", "qz")[int(np.argmax(blank[k]))])
    return t, _unit_quaternions(path, q, table.line_of_row)


def _unit_quaternions(path: Path, q: np.ndarray, line_of_row) -> np.ndarray:
    """``q`` (n, 4) renormalised with ``w >= 0``; a row off unit length by more than 1e-6 is
    refused naming its line.  Unsolved (NaN) rows stay NaN."""
    norm = np.linalg.norm(q, axis=1)
    bad = ~(np.abs(norm - 1.0) <= 1e-6) & ~np.isnan(norm)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"quaternion is not unit length (|q| = {norm[k]:.9g})", path=path,
                         row=line_of_row(k), field="qw")
    q = q / norm[:, None]
    return np.where(q[:, :1] < 0, -q, q)
