"""Small-vector operations of the filters' per-update bookkeeping, without numpy's
per-call machinery (issue 14): each gives the bits of the numpy expression it names
(tests/test_vec3.py), at a fraction of its cost on 3-vectors."""

from __future__ import annotations

import math

import numpy as np


def norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` of a vector: ``sqrt(v . v)``, as numpy computes it."""
    v = np.asarray(v, dtype=float).ravel()
    return math.sqrt(float(v.dot(v)))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of two 3-vectors (the same products and differences)."""
    a0, a1, a2 = (float(x) for x in a)
    b0, b1, b2 = (float(x) for x in b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def cross_norm(a: np.ndarray, b: np.ndarray) -> float:
    """``np.linalg.norm(np.cross(a, b))`` of two 3-vectors."""
    c = cross(a, b)
    return math.sqrt(float(c.dot(c)))
