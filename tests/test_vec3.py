"""vec3: the bits of the numpy expressions they replace (issue 14)."""

from __future__ import annotations

import numpy as np

from cpe_service.estimation import vec3


def test_norm_cross_and_cross_norm_are_numpys_bit_for_bit():
    rng = np.random.default_rng(5)
    for scale in (1e-9, 1e-3, 1.0, 9.81, 1e4):
        for _ in range(300):
            a, b = rng.normal(size=3) * scale, rng.normal(size=3)
            assert vec3.norm(a) == float(np.linalg.norm(a))
            np.testing.assert_array_equal(vec3.cross(a, b), np.cross(a, b))
            assert vec3.cross_norm(a, b) == float(np.linalg.norm(np.cross(a, b)))
    assert vec3.norm(np.zeros(3)) == 0.0 and vec3.norm([3.0, 4.0]) == 5.0
