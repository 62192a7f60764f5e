"""Shared helpers of the calibration tests: instruments no test was tuned to, and limits from sigma."""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

import optosphere as osp

PAPER_THETA_DEG = np.array([3.1, 3.2, 3.3, 3.4, 3.5, 3.6, 3.7, 3.8])


def z_limit(n_values: int, false_alarm: float = 1e-3) -> float:
    """|error| / sigma that n independent Gaussian errors all stay below with prob. 1 - false_alarm."""
    return float(norm.isf(false_alarm / (2 * n_values)))


def random_layout(rng: np.random.Generator, n_sensors: int) -> osp.Layout:
    """Irregular instrument: random directions and radii, axes turned by a random angle about z."""
    while True:
        u = rng.standard_normal((n_sensors, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        r = u * rng.uniform(60.0, 150.0, (n_sensors, 1))
        x, y = osp.geometry.layout.default_axes(r)
        z = np.cross(x, y)
        a = rng.uniform(-np.pi, np.pi, (n_sensors, 1))
        x2 = np.cos(a) * x + np.sin(a) * y
        y2 = np.cross(z, x2)
        noise = rng.uniform(0.0006, 0.0015, n_sensors)
        try:
            return osp.Layout([f"p{i}" for i in range(n_sensors)], r, x2, y2, np.full(n_sensors, 10000 / 25.4),
                              noise_mm=noise, name="random")
        except osp.InputError:  # refused as (nearly) unobservable: draw again
            continue


def built(layout: osp.Layout, rng: np.random.Generator, *, theta_max_deg: float = 5.0,
          scale_sigma: float = 0.0) -> osp.Layout:
    n = layout.n_sensors
    th = rng.uniform(-theta_max_deg, theta_max_deg, n)
    sc = 1.0 + scale_sigma * rng.standard_normal((n, 2)) if scale_sigma else None
    return layout.with_errors(misalignment_deg=th, scale=sc)
