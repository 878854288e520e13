"""R(psi) of Eq. (2.7) is a rotation: orthogonal (2.1), det = 1 (2.2), composes by angle."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from dpstation.model.vessel import rotation, wrap_angle

angles = st.floats(-20.0, 20.0, allow_nan=False)


@given(angles)
def test_rotation_is_orthogonal_with_unit_determinant(psi):
    r = rotation(psi)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-14)
    assert np.isclose(np.linalg.det(r), 1.0)


@given(angles, angles)
def test_rotations_compose_and_r_e_is_the_relative_rotation(psi, psi_d):
    # R_e = R^T(psi_d) R(psi) = R(psi - psi_d), Eq. (4.7)
    np.testing.assert_allclose(rotation(psi_d).T @ rotation(psi), rotation(psi - psi_d),
                               atol=1e-12)


@given(st.lists(angles, min_size=1, max_size=20))
def test_batched_rotation_equals_single(psis):
    batch = rotation(np.array(psis))
    for i, p in enumerate(psis):
        assert np.array_equal(batch[i], rotation(p))


@given(angles)
def test_wrap_angle_range(a):
    w = wrap_angle(a)
    assert -np.pi <= w < np.pi
    assert np.isclose(np.cos(w), np.cos(a)) and np.isclose(np.sin(w), np.sin(a))
