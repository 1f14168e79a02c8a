"""label8: the 8-connected labelling of the coverage gaps is scipy.ndimage.label's (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from cpe_service.coverage.gaps import label8

EIGHT = np.ones((3, 3), dtype=bool)


def _check(mask: np.ndarray) -> None:
    want, n_want = ndimage.label(mask, structure=EIGHT)
    got, n_got = label8(mask)
    assert n_got == n_want
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int32 and got.shape == mask.shape


@pytest.mark.parametrize("density", [0.05, 0.3, 0.5, 0.6, 0.8, 0.97])
@pytest.mark.parametrize("shape", [(1, 1), (1, 40), (40, 1), (37, 53), (180, 400)])
def test_random_masks_give_ndimage_labels(density, shape):
    rng = np.random.default_rng(int(density * 100) + shape[0])
    _check(rng.random(shape) < density)


@settings(max_examples=300, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_any_small_mask_gives_ndimage_labels(mask):
    _check(mask)


def test_shapes_that_join_only_at_corners_and_spirals():
    diag = np.eye(9, dtype=bool) | np.fliplr(np.eye(9, dtype=bool))
    _check(diag)
    spiral = np.zeros((15, 15), dtype=bool)
    spiral[0, :] = spiral[:, -1] = spiral[-1, :] = spiral[2:, 0] = spiral[2, :-2] = spiral[2:-2, -3] = True
    _check(spiral)
    _check(np.zeros((5, 7), dtype=bool))
    _check(np.ones((5, 7), dtype=bool))
    # a U: two runs of the top row joined only through the bottom row
    u = np.zeros((6, 9), dtype=bool)
    u[:, 0] = u[:, 8] = u[5, :] = True
    _check(u)


def test_a_long_spiral_is_finished_by_union_find():
    from cpe_service.coverage.gaps import _components

    n = 500  # a path 0 - 1 - ... - 499 numbered from the far end: many rounds of propagation
    a = np.arange(n - 1)[::-1]
    b = a + 1
    np.testing.assert_array_equal(_components(n, a, b, rounds=3), np.zeros(n, dtype=int))
    np.testing.assert_array_equal(_components(n, a, b), np.zeros(n, dtype=int))
