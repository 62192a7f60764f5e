"""Geometry: rotations (quaternions w first, Hamilton), layouts and the sensor model.

Takes nothing but numbers and layout files; gives :class:`Layout` (positions mm, axes, counts/mm,
noise mm, installation errors) and the rotation helpers every later stage uses.
"""

from .layout import Layout, default_axes, misalignment_matrix, skew

__all__ = ["Layout", "default_axes", "misalignment_matrix", "skew"]
