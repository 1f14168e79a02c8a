"""The one-pose paths of the contact model give the array paths' bits (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest

from cpe_service.contact import geometry as geo
from cpe_service.contact.geometry import Pipe, Probe, body_rotation
from cpe_service.errors import GeometryError

PROBES = [(Probe.from_mm(180.0, 120.0), Pipe.from_mm(323.9)), (Probe.from_mm(60.0, -45.0), Pipe.from_mm(114.3, 5.0)),
          (Probe.from_mm(180.0, 120.0), Pipe.from_mm(219.1, -12.0))]


@pytest.mark.parametrize("probe,pipe", PROBES)
def test_body_rotation_of_one_pose_is_the_array_path_bit_for_bit(probe, pipe):
    rng = np.random.default_rng(7)
    alpha = rng.uniform(-np.pi, np.pi, 400)
    omega = rng.uniform(-0.5, 2.5 * np.pi, 400)
    want = body_rotation(alpha, omega, probe, pipe)  # the array path
    for i in range(alpha.size):
        got = body_rotation(float(alpha[i]), float(omega[i]), probe, pipe)
        assert got.shape == (3, 3)
        np.testing.assert_array_equal(got, want[i])
        np.testing.assert_array_equal(body_rotation(alpha[i], np.float64(omega[i]), probe, pipe), want[i])


def test_one_pose_that_cannot_rest_raises_as_the_array_path():
    probe, pipe = Probe.from_mm(400.0, 120.0), Pipe.from_mm(114.3)
    with pytest.raises(GeometryError, match="wider than the pipe"):
        body_rotation(0.0, 0.0, probe, pipe)
    with pytest.raises(GeometryError, match="finite"):
        body_rotation(float("nan"), 0.0, *PROBES[0])
    assert geo._body_rotation_one(0.0, 0.0, probe, pipe) is None


@pytest.mark.parametrize("probe,pipe", PROBES)
def test_reading_is_reading_and_jacobians_reading_bit_for_bit(probe, pipe):
    rng = np.random.default_rng(11)
    for n in (1, 9, 400):
        alpha = rng.uniform(-np.pi, np.pi, n)
        omega = rng.uniform(0.0, 2 * np.pi, n)
        f_want, _, ok_want = geo.reading_and_jacobian(alpha, omega, probe, pipe, 9.81)
        f_got, ok_got = geo.reading(alpha, omega, probe, pipe, 9.81)
        np.testing.assert_array_equal(f_got, f_want)
        np.testing.assert_array_equal(ok_got, ok_want)
    f_want, _, _ = geo.reading_and_jacobian(0.3, 1.1, probe, pipe)
    np.testing.assert_array_equal(geo.reading(0.3, 1.1, probe, pipe)[0], f_want)
