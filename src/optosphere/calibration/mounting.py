"""Gross mounting mistakes found from the data, before the fine calibration (issue 14 item 9).

A sensor whose dx/dy wires are swapped, whose axis sign is flipped, that is turned by 90° or
180° about its optical axis, or mirrored, reports ``y = G E m`` with ``m`` its ideal reading,
``E`` the layout's installation (a small misalignment, scale ~1) and ``G`` one of the eight
signed permutations of two axes (the symmetries of a square).  The fine calibration cannot
represent ``G`` (a reflection has no angle; 90° and 180° are beyond its small-angle start and
its "kept near the layout's value" logic), so it would report nonsense.  Here each sensor's
2x2 reading matrix is fitted by least squares against what the other sensors (or the
reference) say its ideal readings were, and compared with ``G E`` for every ``G``: when one
``G`` other than the identity explains the readings far better, the sensor is named with the
change of its ``x_axis``/``y_axis`` that makes the layout right.  A reading matrix whose size
is far from 1 (``counts_per_mm`` wrong, e.g. 800 for 1600 CPI) is named too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation.solver import IncrementSolver
from ..geometry.layout import Layout
from ..io.log import Log

__all__ = ["MountingError", "detect_mounting_errors", "SYMMETRIES"]


def _symmetries() -> list[tuple[np.ndarray, str]]:
    """The eight signed permutations ``G`` and what each means for a sensor."""
    from ..geometry.sensor_model import installation_matrix

    g90 = np.round(installation_matrix(np.array([np.pi / 2]), np.ones((1, 2)))[0])
    return [
        (np.eye(2), "as in the layout"),
        (g90, "turned by +90 deg about its optical axis"),
        (-np.eye(2), "turned by 180 deg about its optical axis (dx and dy both have the wrong sign)"),
        (-g90, "turned by -90 deg about its optical axis"),
        (np.array([[0.0, 1.0], [1.0, 0.0]]), "mirrored: its dx and dy are swapped (wires or registers crossed)"),
        (np.array([[-1.0, 0.0], [0.0, 1.0]]), "mirrored: its dx has the wrong sign (x axis flipped)"),
        (np.array([[1.0, 0.0], [0.0, -1.0]]), "mirrored: its dy has the wrong sign (y axis flipped)"),
        (np.array([[0.0, -1.0], [-1.0, 0.0]]), "mirrored: its dx and dy are swapped and both have the wrong sign"),
    ]


SYMMETRIES = _symmetries()

#: ``|E_fit - G E| / |E_fit - E|`` below which ``G`` explains the readings decisively.
DECISIVE = 0.5
#: Largest ``|E_fit - G E|_F`` still taken as ``G`` with a small misalignment (~14 deg).
NEAR = 0.35
#: Relative size of the reading matrix beyond which counts_per_mm is named as wrong.
SCALE_OFF = 0.25
#: Excitation: the smaller eigenvalue of the ideal readings' scatter over the larger.
MIN_SPREAD = 1e-2


@dataclass(frozen=True)
class MountingError:
    """A gross mounting mistake of one sensor.

    Attributes
    ----------
    sensor : str
    kind : str
        What is wrong, in words.
    G : (2, 2)
        Reported reading = ``G`` times what the layout predicts (``eye(2)`` for a scale error).
    gain : float
        Size of the reading relative to the layout's prediction (1: counts_per_mm right).
    x_axis, y_axis : (3,)
        The axes that make the layout right (``[x'; y'] = G [x; y]``).
    message : str
        One line for the user: what is wrong and what to change in the layout.
    """

    sensor: str
    kind: str
    G: np.ndarray
    gain: float
    x_axis: np.ndarray
    y_axis: np.ndarray
    message: str


def _vec(v) -> str:
    return "[" + ", ".join(f"{0.0 if abs(e) < 5e-5 else e:.4g}" for e in v) + "]"


def _ideal_readings(log: Log, layout: Layout, reference, skip: set[int]) -> list[np.ndarray | None]:
    """Per sensor (n, 2) ideal readings, mm: from the reference, or from the other sensors."""
    H = layout.sensitivity_mm()
    N = layout.n_sensors
    if reference is not None:
        from ..calibration.reference import reference_increments

        t_ref, q_ref, src = reference[:3]
        mm = reference[3] if len(reference) > 3 else "fixed-axis"  # (t, q, source[, motion model])
        phi, ok = reference_increments(log, t_ref, q_ref, source=src, motion_model=mm)
        phi = np.where(ok[:, None], phi, np.nan)
        return [np.einsum("ak,nk->na", H[i], phi) for i in range(N)]
    out: list[np.ndarray | None] = []
    for i in range(N):
        others = [j for j in range(N) if j != i and j not in skip]
        if len(others) < 2:
            out.append(None)
            continue
        try:
            sub = layout.subset([layout.names[j] for j in others])
        except Exception:  # the others alone cannot observe every axis
            out.append(None)
            continue
        phi, pattern, _, _ = IncrementSolver(sub).solve(log.counts[:, others])
        phi = np.where((pattern >= 0)[:, None], phi, np.nan)
        out.append(np.einsum("ak,nk->na", H[i], phi))
    return out


def _classify(layout: Layout, i: int, y: np.ndarray, m: np.ndarray, w: np.ndarray):
    """The best symmetry of sensor ``i`` (index into SYMMETRIES), its residual, the fitted E, gain."""
    from ..geometry.sensor_model import installation_matrix

    ok = np.isfinite(m).all(axis=1) & np.isfinite(y).all(axis=1) & (w > 0)
    if ok.sum() < 20:
        return None
    ww = w[ok][:, None]
    Smm = (m[ok] * ww).T @ m[ok]
    ev = np.linalg.eigvalsh(Smm)
    if ev[-1] <= 0 or ev[0] < MIN_SPREAD * ev[-1]:
        return None  # the surface moved along one line only: E is not determined
    # Moved enough that noise cannot fake a symmetry: the fit's 1-sigma per entry is
    # 1/sqrt(eigenvalue) in units of the noise weight.
    if 1.0 / np.sqrt(ev[0]) > 0.05:
        return None
    E_fit = ((y[ok] * ww).T @ m[ok]) @ np.linalg.inv(Smm)
    E0 = installation_matrix(np.radians(layout.misalignment_deg[i:i + 1]), layout.scale[i:i + 1])[0]
    gain = float(np.sqrt(abs(np.linalg.det(E_fit)) / abs(np.linalg.det(E0))))
    scaled = E_fit / gain if gain > 0 else E_fit
    dist = [float(np.linalg.norm(scaled - G @ E0)) for G, _ in SYMMETRIES]
    return int(np.argmin(dist)), dist, gain


def detect_mounting_errors(log: Log, layout: Layout, reference=None, w: np.ndarray | None = None) -> list[MountingError]:
    """Sensors whose readings show a gross mounting mistake (module docstring).

    Parameters
    ----------
    log : Log
    layout : Layout
    reference : (t, quat, source), optional
        A reference attitude; without one each sensor is checked against the others (at
        least two others that together see every axis).
    w : (n, N), optional
        Weights of the readings, mm^-2 (0: not used); default ``1/noise_mm^2`` where a
        reading exists.

    Returns
    -------
    list of MountingError
        Empty when every sensor fits its layout entry (or the motion cannot tell).
    """
    N = layout.n_sensors
    y = log.counts / layout.counts_per_mm[None, :, None]
    if w is None:
        w = np.where(log.valid, 1.0 / layout.reading_sigma_mm[None, :] ** 2, 0.0)
    found: dict[int, tuple[int, float]] = {}
    skip: set[int] = set()
    for _ in range(2):  # once more without the sensors found wrong, which spoil the others' check
        ideal = _ideal_readings(log, layout, reference, skip)
        found = {}
        for i in range(N):
            if ideal[i] is None:
                continue
            c = _classify(layout, i, y[:, i], ideal[i], w[:, i])
            if c is None:
                continue
            k, dist, gain = c
            if (k != 0 and dist[k] < DECISIVE * dist[0] and dist[k] < NEAR) or (k == 0 and abs(gain - 1) > SCALE_OFF
                                                                               and dist[0] < NEAR):
                found[i] = (k, gain)
        if reference is not None or set(found) == skip:
            break
        skip = set(found)
    out = []
    for i, (k, gain) in sorted(found.items()):
        G, kind = SYMMETRIES[k]
        x, yv = layout.x_axis[i], layout.y_axis[i]
        nx, ny = G[0, 0] * x + G[0, 1] * yv, G[1, 0] * x + G[1, 1] * yv
        s = layout.names[i]
        if k == 0:
            msg = (f"sensor {s}: reads {gain:.3g} times what its counts_per_mm ({layout.counts_per_mm[i]:.6g}) "
                   f"predicts: set counts_per_mm = {layout.counts_per_mm[i] * gain:.6g} (CPI "
                   f"{layout.counts_per_mm[i] * gain * 25.4:.0f}) if that is its resolution")
        else:
            msg = (f"sensor {s}: {kind}; in the layout set x_axis = {_vec(nx)} and y_axis = {_vec(ny)} "
                   f"(now {_vec(x)} and {_vec(yv)})")
            if abs(gain - 1) > SCALE_OFF:
                msg += f", and its readings are {gain:.3g} times what counts_per_mm predicts"
        out.append(MountingError(s, kind if k else "counts_per_mm wrong", G, gain, nx, ny, msg))
    return out
