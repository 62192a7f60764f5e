"""Attitude files (SPEC §3): ``t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg`` and more columns."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._csv import EXACT, _check_finite_time
from ._tables import read_table, table_writer, write_table

__all__ = ["read_attitude", "write_attitude", "attitude_writer", "ATTITUDE_COLUMNS"]

ATTITUDE_COLUMNS = ("t", "qw", "qx", "qy", "qz", "psi_z_deg", "psi_y_deg", "psi_x_deg")
# Decimals per column: t reads back to the log's t exactly (so that a written attitude file,
# epoch time stamps included, can serve as a reference for the same log); quaternions to
# 1e-15 and angles to 1e-12 deg, as exact as the arithmetic.
ATTITUDE_DECIMALS = (EXACT,) + (15,) * 4 + (12,) * 3


def write_attitude(path, t, quat, euler_deg, extra_columns=(), extra_data=None, extra_decimals=(), progress=None) -> None:
    """Write an attitude file (SPEC §3): ``t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg`` + extras.

    CSV (``.gz`` compresses), or Parquet with the same columns for a ``.parquet`` path."""
    write_table(path, list(ATTITUDE_COLUMNS) + list(extra_columns), attitude_rows(t, quat, euler_deg, extra_data),
                list(ATTITUDE_DECIMALS) + list(extra_decimals), progress=progress)


def attitude_rows(t, quat, euler_deg, extra_data=None) -> np.ndarray:
    """The rows (n, 8 + k) of an attitude file."""
    parts = [np.asarray(t, float)[:, None], quat, euler_deg]
    if extra_data is not None:
        parts.append(np.asarray(extra_data, float).reshape(len(parts[0]), -1))
    return np.hstack(parts)


def attitude_writer(path, extra_columns=(), extra_decimals=()):
    """An attitude file written in pieces: ``with attitude_writer(p, cols, decs) as w:
    w.write(attitude_rows(...))``; it appears (atomically) when the block ends without error."""
    return table_writer(path, list(ATTITUDE_COLUMNS) + list(extra_columns),
                        list(ATTITUDE_DECIMALS) + list(extra_decimals))


def read_attitude(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an attitude file (SPEC §3): returns ``t`` (n,) and ``quat`` (n, 4), w first.

    Only ``t,qw,qx,qy,qz`` are required.  Quaternions must be unit length within 1e-6
    (they are renormalised); the sign is made ``w >= 0``.
    """
    path = Path(path)
    need = ["t", "qw", "qx", "qy", "qz"]
    table = read_table(path, need, need)
    t, q = table.data[:, 0], table.data[:, 1:5]
    _check_finite_time(path, t, table.line_of_row)
    norm = np.linalg.norm(q, axis=1)
    bad = ~(np.abs(norm - 1.0) <= 1e-6)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"quaternion is not unit length (|q| = {norm[k]:.9g})", path=path,
                         row=table.line_of_row(k), field="qw")
    q = q / norm[:, None]
    q = np.where(q[:, :1] < 0, -q, q)
    return t, q
