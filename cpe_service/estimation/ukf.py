"""Circular helpers for a UKF on the pose filter's state (:mod:`.model`): angles wrap.

The state's first two entries are angles (omega in [0, 2 pi), alpha in
(-pi, pi]); residuals, means and ``state_add`` wrap them, so crossing
0/360 deg never counts a turn (the tests' reference UKF, filterpy's own,
takes them as ``residual_x``, ``x_mean_fn`` and ``state_add``).  Also the
chi-square quantile of the gates.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_pi(a):
    """Angle(s) in (-pi, pi] (rad)."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), TWO_PI)


def _wrap(a: float) -> float:
    # scalar (-pi, pi]; the filter's hot path
    return math.pi - (math.pi - a) % TWO_PI


def residual_x(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """State difference a - b (one state vector) with the two angles wrapped to (-pi, pi]."""
    d = np.subtract(a, b)
    d[0] = _wrap(d[0])
    d[1] = _wrap(d[1])
    return d


def state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x + dx (one state vector) with omega wrapped to [0, 2 pi) and alpha to (-pi, pi]."""
    y = np.add(x, dx)
    y[0] = y[0] % TWO_PI
    y[1] = _wrap(y[1])
    return y


def state_mean(sigmas: np.ndarray, wm: np.ndarray) -> np.ndarray:
    """Weighted mean of sigma points: circular for the angles, linear for rates."""
    x = wm @ sigmas
    for i in (0, 1):
        x[i] = math.atan2(float(wm @ np.sin(sigmas[:, i])), float(wm @ np.cos(sigmas[:, i])))
    x[0] = x[0] % TWO_PI
    return x


def chi2_quantile(dof: int, z_sigma: float) -> float:
    """Chi-square quantile matching a one-sided normal z (Wilson-Hilferty)."""
    k = float(dof)
    return k * (1.0 - 2.0 / (9.0 * k) + z_sigma * math.sqrt(2.0 / (9.0 * k))) ** 3
