"""Sensor faults for the simulator: the ordinary ways an optical displacement sensor fails.

A :class:`Fault` hits one or more sensors for rows whose interval end ``t`` lies in
``(start_s, start_s + duration_s]`` and changes the counts those sensors report:

========== ============================================ ==========================================
kind       what the sensor reports                      ``param`` (default)
========== ============================================ ==========================================
zero       lost tracking: ``0, 0`` (surface quality low) --
nan        no reading at all (empty cells in the log)    --
stuck      the last value it reported before the fault  --
spike      the reading plus ``param`` counts on dx, dy  counts (50)
scale      the reading times ``param``                  factor (1.5)
saturate   each axis clipped at ``±max_speed·dt·cpm``   max. speed, inch/s (250, the PMW3360's)
wrap       the count wrapped into a signed register     register width, bits (16)
========== ============================================ ==========================================

``wrap`` models the delta register overflowing when it is read too rarely: a signed
``b``-bit register holds ``-2^(b-1) .. 2^(b-1)-1`` counts, so a motion of ``2^b`` counts
more reads as that much less.  At 10000 CPI a 16-bit register wraps at 83 mm per
interval and a PMW3360 at 250 ips saturates at 127 mm per 20 ms: neither happens in the
paper's motion (at most 1 mm per interval at r = 100 mm), so the tests use smaller values
(an 8-bit register, 1 ips) or longer intervals.

Faults are applied in the order given, after noise and rounding, so ``stuck`` repeats
what an earlier fault made of the reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError

__all__ = ["Fault", "FAULT_KINDS", "apply_faults", "parse_fault", "NOMINAL_SQUAL", "LOST_SQUAL"]

FAULT_KINDS = ("zero", "nan", "stuck", "spike", "scale", "saturate", "wrap")
_DEFAULT_PARAM = {"spike": 50.0, "scale": 1.5, "saturate": 250.0, "wrap": 16.0}

#: Surface quality the simulator reports for a sensor that tracks, and for one that lost
#: tracking (``zero``): a squal gate anywhere between them separates the two.
NOMINAL_SQUAL = 100.0
LOST_SQUAL = 4.0

_MM_PER_INCH = 25.4
# Row times are sums of floats; a window edge that falls on a sample time must not lose
# or gain that sample by rounding.
_T_EPS = 1e-9


@dataclass(frozen=True)
class Fault:
    """One fault: what, which sensors, when.

    Parameters
    ----------
    kind : {"zero", "nan", "stuck", "spike", "scale", "saturate", "wrap"}
        See the module's table.
    sensors : str, int or sequence of them
        Sensor names (or 0-based indices in layout order) the fault hits.
    start_s : float
        The fault starts after this time, s (rows with ``t > start_s``).
    duration_s : float
        How long it lasts, s (rows with ``t <= start_s + duration_s``); > 0.
    param : float, optional
        Kind-specific parameter (see the table); None for the default.
    """

    kind: str
    sensors: tuple
    start_s: float
    duration_s: float
    param: float | None = None

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise InputError(f"unknown fault kind {self.kind!r}; choose one of {', '.join(FAULT_KINDS)}")
        sensors = (self.sensors,) if isinstance(self.sensors, (str, int, np.integer)) else tuple(self.sensors)
        if not sensors:
            raise InputError(f"fault {self.kind}: no sensor given")
        object.__setattr__(self, "sensors", sensors)
        for what, v in (("start", self.start_s), ("duration", self.duration_s)):
            if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v)):
                raise InputError(f"fault {self.kind}: {what} must be a finite number of seconds, got {v!r}")
        if self.start_s < 0:
            raise InputError(f"fault {self.kind}: start must be >= 0 s, got {self.start_s:g}")
        if self.duration_s <= 0:
            raise InputError(f"fault {self.kind}: duration must be > 0 s, got {self.duration_s:g}")
        p = self.value
        if self.kind in ("zero", "nan", "stuck"):
            if self.param is not None:
                raise InputError(f"fault {self.kind} takes no parameter, got {self.param!r}")
        elif not math.isfinite(p):
            raise InputError(f"fault {self.kind}: parameter must be finite, got {p!r}")
        elif self.kind == "saturate" and p <= 0:
            raise InputError(f"fault saturate: the maximum speed must be > 0 inch/s, got {p:g}")
        elif self.kind == "wrap" and (p != int(p) or not 2 <= p <= 52):
            raise InputError(f"fault wrap: the register width must be a whole number of bits in 2..52, got {p:g}")

    @property
    def value(self) -> float:
        """The parameter, with the kind's default filled in (NaN for kinds without one)."""
        if self.param is not None:
            return float(self.param)
        return _DEFAULT_PARAM.get(self.kind, math.nan)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def rows(self, t: np.ndarray) -> np.ndarray:
        """(n,) bool: the rows (interval ends ``t``, s) the fault is active in."""
        t = np.asarray(t, float)
        return (t > self.start_s + _T_EPS) & (t <= self.end_s + _T_EPS)

    def sensor_indices(self, names: Sequence[str]) -> np.ndarray:
        """Indices of the fault's sensors in ``names`` (layout order)."""
        names = list(names)
        out = []
        for s in self.sensors:
            if isinstance(s, (int, np.integer)):
                if not 0 <= int(s) < len(names):
                    raise InputError(f"fault {self.kind}: sensor index {int(s)} is not in 0..{len(names) - 1}")
                out.append(int(s))
            elif s in names:
                out.append(names.index(s))
            else:
                raise InputError(f"fault {self.kind}: no sensor named {s!r} (the layout has {', '.join(names)})")
        return np.unique(np.array(out, dtype=np.int64))

    def __str__(self) -> str:
        s = f"{self.kind}:{','.join(map(str, self.sensors))}:{self.start_s:g}:{self.duration_s:g}"
        return s if self.param is None else f"{s}:{self.param:g}"


def parse_fault(text: str) -> Fault:
    """A fault from ``KIND:SENSOR[,SENSOR..]:START:DURATION[:PARAM]`` (times in s).

    >>> parse_fault("stuck:s3:10:5")
    Fault(kind='stuck', sensors=('s3',), start_s=10.0, duration_s=5.0, param=None)
    """
    parts = text.strip().split(":")
    if len(parts) not in (4, 5):
        raise InputError(f"fault {text!r}: expected KIND:SENSOR:START:DURATION[:PARAM], e.g. stuck:s3:10:5")
    kind, sensors = parts[0].strip().lower(), [s.strip() for s in parts[1].split(",") if s.strip()]
    try:
        nums = [float(v) for v in parts[2:]]
    except ValueError:
        raise InputError(f"fault {text!r}: START, DURATION and PARAM must be numbers") from None
    return Fault(kind, tuple(sensors), nums[0], nums[1], nums[2] if len(nums) == 3 else None)


def apply_faults(
    t: np.ndarray,
    counts: np.ndarray,
    faults: Sequence[Fault],
    counts_per_mm: np.ndarray,
    names: Sequence[str],
    squal: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The counts the sensors report with ``faults``.

    Parameters
    ----------
    t : (n,) s, interval ends; the first interval starts at 0
    counts : (n, N, 2) counts, the fault-free reports
    faults : sequence of Fault, applied in order
    counts_per_mm : (N,) counts per mm of each sensor (for ``saturate``)
    names : N sensor names, for the faults' sensor lists
    squal : (n, N), optional
        Fault-free surface quality; :data:`NOMINAL_SQUAL` everywhere by default.

    Returns
    -------
    counts : (n, N, 2) counts with faults, NaN where a sensor gave no reading
    squal : (n, N) surface quality: :data:`LOST_SQUAL` where tracking was lost (``zero``),
        NaN where there was no reading (``nan``)
    hit : (n, N) bool, the sensor was under a fault that changes its output kind-wise
        (a ``saturate`` or ``wrap`` fault counts only where it changed the reading)
    """
    t = np.asarray(t, float)
    c = np.array(counts, dtype=float)
    n, N, _ = c.shape
    q = np.full((n, N), NOMINAL_SQUAL) if squal is None else np.array(squal, dtype=float)
    hit = np.zeros((n, N), bool)
    cpm = np.asarray(counts_per_mm, float)
    dt = np.diff(t, prepend=0.0)
    for f in faults:
        rows = f.rows(t)
        if not rows.any():
            continue
        cols = f.sensor_indices(names)
        r = np.flatnonzero(rows)
        sub = c[np.ix_(r, cols)]  # (k, m, 2), a copy
        changed = np.ones(sub.shape[:2], bool)
        if f.kind == "zero":
            sub[:] = 0.0
            q[np.ix_(r, cols)] = LOST_SQUAL
        elif f.kind == "nan":
            sub[:] = np.nan
            q[np.ix_(r, cols)] = np.nan
        elif f.kind == "stuck":
            # Each contiguous run of faulty rows repeats the row before it (zeros at the start).
            starts = r[np.r_[True, np.diff(r) > 1]]
            run_start = starts[np.searchsorted(starts, r, side="right") - 1]
            prev = run_start - 1
            last = np.where(prev[:, None, None] >= 0, c[np.ix_(np.maximum(prev, 0), cols)], 0.0)
            sub[:] = last
        elif f.kind == "spike":
            sub += f.value
        elif f.kind == "scale":
            sub *= f.value
        elif f.kind == "saturate":
            lim = (f.value * _MM_PER_INCH) * dt[r][:, None, None] * cpm[cols][None, :, None]
            clipped = np.clip(sub, -lim, lim)
            changed = np.any(clipped != sub, axis=2)
            sub = clipped
        elif f.kind == "wrap":
            span = 2.0 ** int(f.value)
            wrapped = sub - span * np.floor((sub + span / 2) / span)
            changed = np.any(wrapped != sub, axis=2)
            sub = wrapped
        c[np.ix_(r, cols)] = sub
        hit[np.ix_(r, cols)] |= changed
    return c, q, hit
