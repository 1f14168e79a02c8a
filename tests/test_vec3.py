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


def test_largest_eigenvalue_of_a_symmetric_3x3_is_numpys():
    """sym3_max_eig against eigvalsh: random covariances (wide spread of scales, near-degenerate
    and diagonal ones) agree to 1e-12 relative."""
    rng = np.random.default_rng(7)
    cases = [np.zeros((3, 3)), np.eye(3) * 3e-9, np.diag([1e-10, 4e-6, 2e-8])]
    for _ in range(500):
        m = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-10, 2)
        cases.append(m @ m.T)
        v = rng.normal(size=3)
        cases.append(np.outer(v, v) + np.eye(3) * 1e-9)  # near-degenerate: two equal eigenvalues
    for a in cases:
        want = np.linalg.eigvalsh(a)[-1]
        assert abs(vec3.sym3_max_eig(a) - want) <= 1e-12 * max(abs(want), 1e-300) + 1e-300, a
