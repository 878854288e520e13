"""The step ice load (5.1) against the vectors the thesis prints (Sections 7.1.2, 7.1.3, 7.2)."""

import numpy as np
import pytest

from dpstation.environment.ice import discrete_ice_noise, impact_force


@pytest.mark.parametrize(
    ("f_i", "point", "theta_deg", "printed"),
    [
        (4e5, (40, 9), 80, (-6.9e4, -3.9e5, -1.5e7)),  # Case 1, Section 7.1.2
        (6e5, (40, 4), 10, (-5.9e5, -1.0e5, -1.8e6)),  # Case 2, Section 7.1.3
        (1e5, (40, 9), 80, (-1.7e4, -9.9e4, -3.8e6)),  # MT Case 1, Section 7.2.2
        (4e5, (40, 4), 10, (-3.9e5, -7.0e4, -1.2e6)),  # MT Case 2, Section 7.2.3
    ],
)
def test_impact_force_matches_printed_vectors(f_i, point, theta_deg, printed):
    # The thesis prints two significant digits (and rounds 9.85e4 up to 9.9e4 and 6.95e4 up
    # to 7.0e4 in Section 7.2), so agreement is to one unit of the last printed digit.
    tau = impact_force(f_i, np.radians(theta_deg), point)
    for ours, theirs in zip(tau, printed, strict=True):
        unit = 10.0 ** (np.floor(np.log10(abs(theirs))) - 1)
        assert abs(ours - theirs) <= unit, (ours, theirs)


def test_impact_moment_is_cross_product():
    # N = (r x F)_z with F = -[F cos, F sin] acting at r = p (Eq. (5.6)).
    rng = np.random.default_rng(3)
    for _ in range(20):
        f, th = rng.uniform(1e4, 1e6), rng.uniform(-np.pi, np.pi)
        p = rng.uniform(-40, 40, size=2)
        tau = impact_force(f, th, p)
        fx, fy = tau[0], tau[1]
        assert np.isclose(tau[2], p[0] * fy - p[1] * fx)
        assert np.isclose(np.hypot(fx, fy), f)


def test_ice_noise_has_unit_variance():
    phi, chol, c = discrete_ice_noise(1.0, 0.05)
    # stationary discrete covariance P = phi P phi^T + Q solved by iteration
    q = chol @ chol.T
    p = np.zeros((2, 2))
    for _ in range(20000):
        p = phi @ p @ phi.T + q
    assert np.isclose(c @ p @ c, 1.0, rtol=1e-6)
