"""Estimation: counts -> increments ``phi_c`` (rad) -> attitude, with 1-sigma and fault monitoring.

Takes a :class:`~optosphere.io.Log` and a :class:`~optosphere.geometry.Layout`; gives a
:class:`Track` (quaternion (n, 4), Euler (n, 3) deg, covariance (n, 3, 3) rad^2, flags).  The front
(:func:`estimate`) dispatches to the C engine (:class:`Estimator`, the firmware's code) or the
NumPy reference engine; both return the same :class:`Track`.
"""

from ._engine_c import Estimator
from ._front import estimate
from .monitor import MonitorConfig, RedundancyWarning
from .noise_fit import NoiseEstimate, measure_noise
from .predict import Prediction, predict
from .solver import IncrementSolver, attitude_covariance, euler_sigma_deg
from .track import (FLAG_AFTER_GAP, FLAG_ALARM, FLAG_SLOW, FLAG_UNMONITORED, FLAG_UNRESOLVED, FLAG_UNSOLVED,
                    Track)

__all__ = ["estimate", "predict", "Prediction", "Estimator", "Track", "IncrementSolver", "MonitorConfig", "RedundancyWarning",
           "attitude_covariance", "euler_sigma_deg", "FLAG_UNSOLVED", "FLAG_ALARM", "FLAG_UNRESOLVED",
           "FLAG_UNMONITORED", "FLAG_SLOW", "FLAG_AFTER_GAP", "measure_noise", "NoiseEstimate"]
