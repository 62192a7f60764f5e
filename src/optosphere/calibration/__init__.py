"""Calibration: the sensors' installation errors (misalignment, per-axis scale) with their 1-sigma.

Takes a :class:`~optosphere.io.Log`, the designed :class:`~optosphere.geometry.Layout` and optionally
a reference attitude; gives the calibrated layout (:func:`calibrate`) or a full
:class:`CalibrationResult` (:func:`calibrate_report`): the paper's weighted RLS, or self-calibration.
"""

from .calibrate import CalibrationHistory, CalibrationResult, calibrate, calibrate_report
from .rls import rls_update_batch

__all__ = ["calibrate", "calibrate_report", "CalibrationResult", "CalibrationHistory", "rls_update_batch"]
