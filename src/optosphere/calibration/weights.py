"""Weights of the readings for the calibrators: the layout's noise model and surface quality."""

from __future__ import annotations

import numpy as np

from ..geometry.layout import Layout
from ..io.log import Log

__all__ = ["reading_weights", "SQUAL_FULL", "SQUAL_MIN"]

#: Surface quality at and above which a reading counts with the full weight of the noise model.
SQUAL_FULL = 32.0
#: Surface quality below which a reading is not used at all (too few features to track).
SQUAL_MIN = 4.0


def reading_weights(log: Log, layout: Layout, *, squal_full: float = SQUAL_FULL,
                    squal_min: float = SQUAL_MIN) -> np.ndarray:
    """Weight of every reading, ``1 / sigma_eff^2`` in mm^-2, shape (n, N); 0 = not used.

    ``sigma = reading_sigma_mm`` of the layout (per axis per sample, on the reported reading: white
    noise and, for a whole-count sensor, rounding).
    Where the log has a surface quality ``squal`` the noise is taken to grow as the
    feature count falls: ``sigma_eff^2 = sigma^2 * max(1, squal_full / squal)``, i.e. the
    weight is scaled by ``min(1, squal / squal_full)``; readings with ``squal < squal_min``
    are not used (a sensor that sees almost no features reports unreliable motion).
    Missing ``squal`` (NaN) means full weight; a missing reading means weight 0.

    Parameters
    ----------
    log : Log
    layout : Layout
    squal_full, squal_min : float
        See above (defaults :data:`SQUAL_FULL`, :data:`SQUAL_MIN`).
    """
    w = np.broadcast_to(1.0 / layout.reading_sigma_mm**2, log.valid.shape).copy()  # white + rounding
    if log.squal is not None:
        q = log.squal
        factor = np.where(np.isnan(q), 1.0, np.clip(q / squal_full, 0.0, 1.0))
        factor = np.where(np.isnan(q) | (q >= squal_min), factor, 0.0)
        w *= factor
    w[~log.valid] = 0.0
    return w
