"""The live attitude of a recording: the streaming C :class:`Estimator`, monitor on, as table rows.

Rows are those of the attitude file ``estimate`` writes (docs/conventions.md §3 columns, then the 1-sigma,
sensors used, flags and the monitor's columns), so a recording's ``attitude.csv`` reads like
any other.  Fed in pieces of any size, it gives the same rows (``batch`` continues from the
state, bit for bit as repeated ``update``).
"""

from __future__ import annotations

import numpy as np

from ..geometry.layout import Layout
from ..io.attitude import ATTITUDE_COLUMNS, ATTITUDE_DECIMALS
from ._engine_c import Estimator
from .track import FLAG_ALARM, FLAG_UNSOLVED

__all__ = ["LiveAttitude"]


class LiveAttitude:
    """Attitude rows for log rows, one piece at a time.

    Parameters
    ----------
    layout : Layout
    monitor : bool or MonitorConfig
        The fault monitor (on by default, as ``estimate``).
    """

    def __init__(self, layout: Layout, monitor=True):
        self.layout = layout
        self.est = Estimator(layout, uncertainty=True, monitor=monitor, _stacklevel=3)
        empty = self.est.batch(np.empty((0, layout.n_sensors, 2)), np.empty(0))
        cols, _, dec = empty.extra_columns()
        self.columns = list(ATTITUDE_COLUMNS) + cols
        self.decimals = list(ATTITUDE_DECIMALS) + dec
        self.last: np.ndarray | None = None
        self.alarms = 0

    def rows(self, rows) -> np.ndarray:
        """(k, len(columns)) attitude rows for ``rows`` (an :class:`optosphere.io.assembly.Rows`)."""
        tr = self.est.batch(rows.counts, rows.t, squal=rows.squal)
        _, extra, _ = tr.extra_columns()
        data = np.hstack([tr.t[:, None], tr.quat, tr.euler_deg, extra])
        if len(data):
            self.last = data[-1]
            self.alarms += int(np.count_nonzero(tr.flags & FLAG_ALARM))
        return data

    def status(self) -> str:
        """A short text: the last Euler angles and the monitor's state."""
        if self.last is None:
            return "no attitude yet"
        c = {name: v for name, v in zip(self.columns, self.last)}
        flags = int(c.get("flags", 0))
        if flags & FLAG_UNSOLVED:
            att = "unsolved"
        else:
            att = f"psi z/y/x {c['psi_z_deg']:+8.3f} {c['psi_y_deg']:+7.3f} {c['psi_x_deg']:+8.3f} deg"
        ex = int(c.get("excluded", 0) or 0)
        names = [n for i, n in enumerate(self.layout.names) if (ex >> i) & 1]
        mon = f"excluded {','.join(names)}" if names else "monitor ok"
        return f"{att}, {mon}, {self.alarms} alarm(s)"
