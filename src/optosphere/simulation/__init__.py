"""Simulation: an instrument's motion, its sensors' counts, their installation errors and faults.

Takes a :class:`~optosphere.geometry.Layout` (designed and as built) and a motion; gives a
:class:`Simulation`: the :class:`~optosphere.io.Log` it would write and the true attitude.
"""

from .faults import Fault, parse_fault
from .simulator import MOTIONS, Simulation, motion_moment, readings_counts, simulate

__all__ = ["simulate", "Simulation", "Fault", "parse_fault", "readings_counts", "motion_moment", "MOTIONS"]
