"""Algorithm 5.2.1 (impact prediction) and the force helpers of Sections 5.3-5.4."""

from __future__ import annotations

import numpy as np
import pytest

from dpstation.estimation.impact import (
    REGION_NONE,
    alpha_from_estimates,
    angle_of_impact,
    d_beam,
    d_r,
    d_stern,
    gamma_f,
    impact_force,
    impact_force_energy,
    impact_moment,
    predict_impacts,
    predict_impacts_body,
    predict_impacts_ned,
    predictive_force,
    radar_to_body,
    wrap_pi,
)
from dpstation.model.hull import HullGeometry

H = HullGeometry()
DEG = np.pi / 180


def sig2(x: np.ndarray) -> np.ndarray:
    """Round to two significant digits, the way the thesis prints tau."""
    x = np.asarray(x, dtype=float)
    e = np.floor(np.log10(np.abs(x)))
    return np.round(x / 10**e, 1) * 10**e


# --- Section 5.3 Eq. (5.2) and Section 5.4 Eq. (5.1): thesis' printed numbers ---------------


@pytest.mark.parametrize(
    ("F", "p", "theta_deg", "printed"),
    [
        (4e5, [40.0, 9.0], 80.0, [-6.9e4, -3.9e5, -1.5e7]),  # Section 7.1.2, Case 1
        (6e5, [40.0, 4.0], 10.0, [-5.9e5, -1.0e5, -1.8e6]),  # Section 7.1.3, Case 2
    ],
)
def test_thesis_case_forces(F, p, theta_deg, printed):
    tau = -predictive_force(F, theta_deg * DEG, np.array(p))
    np.testing.assert_allclose(sig2(tau), printed, rtol=1e-12)


def test_predictive_force_moment_is_cross_product_and_broadcasts():
    rng = np.random.default_rng(3)
    F = rng.uniform(1e4, 1e6, 50)
    th = rng.uniform(-np.pi, np.pi, 50)
    p = rng.normal(0, 30, (50, 2))
    tau = predictive_force(F, th, p)
    assert tau.shape == (50, 3)
    np.testing.assert_allclose(np.hypot(tau[:, 0], tau[:, 1]), F)
    zero = np.zeros((len(p), 1))
    cross = np.cross(np.hstack([p, zero]), np.hstack([tau[:, :2], zero]))[:, 2]  # (5.3)
    np.testing.assert_allclose(tau[:, 2], cross, rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(tau[:, 2], impact_moment(p, tau[:, :2]), rtol=1e-12, atol=1e-6)
    # Eq. (5.9) gives |T_z| from the dot product.
    dot = np.sum(p * tau[:, :2], axis=1)
    tz = np.sqrt(np.maximum((F * np.linalg.norm(p, axis=1)) ** 2 - dot**2, 0.0))
    np.testing.assert_allclose(np.abs(tau[:, 2]), tz, rtol=1e-6, atol=1.0)
    # One point, many angles.
    assert predictive_force(1.0, th, np.array([1.0, 2.0])).shape == (50, 3)


# --- Eqs. (5.1)-(5.3) ------------------------------------------------------------------------


def test_radar_conventions():
    # Bow convention: 0 dead ahead, +90 deg starboard.
    np.testing.assert_allclose(radar_to_body(10.0, 0.0), [10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(radar_to_body(10.0, np.pi / 2), [0.0, 10.0], atol=1e-12)
    # Thesis Eq. (5.1): x = d sin(theta), y = d cos(theta), so theta_thesis = pi/2 - theta_bow.
    th = np.linspace(-np.pi, np.pi, 13)
    np.testing.assert_allclose(
        radar_to_body(5.0, np.pi / 2 - th, convention="thesis"), radar_to_body(5.0, th), atol=1e-12
    )
    np.testing.assert_allclose(
        radar_to_body(1.0, 0.0, radar_offset=np.array([20.0, 1.0])), [21.0, 1.0]
    )
    with pytest.raises(ValueError):
        radar_to_body(1.0, 0.0, convention="north")  # type: ignore[arg-type]


def test_angle_of_impact_direction_and_wrap():
    b = np.zeros(2)
    # Ice from starboard moving to port: a is to starboard of b.
    assert angle_of_impact(np.array([0.0, 10.0]), b) == pytest.approx(np.pi / 2)
    assert angle_of_impact(np.array([10.0, 0.0]), b) == pytest.approx(0.0)
    assert angle_of_impact(np.array([-10.0, 0.0]), b) == pytest.approx(np.pi)
    # From the port quarter: as printed (5.2) gives 225 deg; wrapped it is -135 deg.
    assert angle_of_impact(np.array([-10.0, -10.0]), b) == pytest.approx(-135 * DEG)
    assert np.isnan(angle_of_impact(b, b))
    assert wrap_pi(np.pi) == np.pi and wrap_pi(-np.pi) == np.pi
    assert wrap_pi(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def test_d_r_is_centre_line_crossing():
    p_a = np.array([30.0, 20.0])
    p_b = np.array([25.0, 10.0])  # moving (-5, -10): crosses y = 0 at x = 20
    assert d_r(p_a, angle_of_impact(p_a, p_b)) == pytest.approx(20.0)


# --- exact hits on each region ---------------------------------------------------------------


def test_hits_on_every_region_by_hand():
    p = np.array([[0, 50], [0, -50], [-100, 0], [100, 0], [100, 20], [-20, -40]], dtype=float)
    v = np.array([[0, -1], [0, 2], [0.5, 0], [-1, 0], [-1, -0.3], [1, 1]], dtype=float)
    r = predict_impacts_body(p, v, H)
    assert r.hit.all()
    np.testing.assert_array_equal(r.region, [0, 0, 1, 3, 2, 0])
    # Sloped bow at x: half width 9.6 - (x - 27.6) * 7.2 / 15; path y = 20 + 0.3 (x - 100).
    x = (9.6 + 27.6 * 0.48 - 20 + 30) / (0.3 + 0.48)
    expected = [[0, 9.6], [0, -9.6], [-42.6, 0], [42.6, 0], [x, 20 + 0.3 * (x - 100)], [10.4, -9.6]]
    np.testing.assert_allclose(r.p_impact, expected, atol=1e-9)
    np.testing.assert_allclose(r.t_impact, [40.4, 20.2, 114.8, 57.4, (100 - x), 30.4])
    np.testing.assert_allclose(r.d_impact, r.t_impact * r.u_ice)
    np.testing.assert_allclose(np.degrees(r.theta_aoi[:4]), [90, -90, 180, 0], atol=1e-12)
    np.testing.assert_allclose(r.normal[:4], [[0, 1], [0, -1], [-1, 0], [1, 0]], atol=1e-12)
    np.testing.assert_allclose(r.u_normal[:4], [1, 2, 0.5, 1])
    np.testing.assert_allclose(r.nu_ice[:, :2], v)
    assert np.all(r.nu_ice[:, 2] == 0)


def test_misses_report_no_impact():
    p = np.array([[0, 50], [0, 50], [0, -50], [0, 0], [60, 0], [0, 30]], dtype=float)
    # away, parallel past, stationary, inside, away from the bow, sideways miss past the bow
    v = np.array([[0, 1], [1, 0], [0, 0], [0, 1], [1, 0.1], [1, -0.2]], dtype=float)
    r = predict_impacts_body(p, v, H)
    assert not r.hit.any()
    np.testing.assert_array_equal(r.region, REGION_NONE)
    np.testing.assert_array_equal(r.edge, -1)
    for field in (r.p_impact, r.r_cg, r.normal, r.d_impact, r.t_impact, r.u_normal):
        assert np.isnan(field).all()
    assert np.all(r.tau_ice(1e5) == 0)


def test_lever_arm_uses_x_cg_and_tau_matches_thesis_form():
    h = HullGeometry(x_cg=-2.0)
    r = predict_impacts_body(np.array([[10.0, 40.0]]), np.array([[0.0, -1.0]]), h)
    np.testing.assert_allclose(r.r_cg, [[12.0, 9.6]])
    tau = r.tau_ice(2e5)
    # Ice from starboard pushes to port; hit forward of CG turns the bow to port (N < 0).
    np.testing.assert_allclose(tau, [[0.0, -2e5, -2e5 * 12.0]], atol=1e-6)
    np.testing.assert_allclose(r.moment(2e5), tau[:, 2])


# --- Eqs. (5.4)/(5.5): printed forms vs geometry ---------------------------------------------


def test_d_beam_matches_geometry_on_both_sides():
    p_b = np.array([[0.0, 40.0], [-10.0, -40.0]])
    v = np.array([[-0.4, -1.0], [0.3, 1.0]])
    r = predict_impacts_body(p_b, v, H)
    assert (r.region == 0).all()
    th = r.theta_aoi
    assert th[0] > 0 > th[1]
    p_a = p_b - 7.0 * v
    np.testing.assert_allclose(d_beam(p_a, th, H.half_beam), r.p_impact[:, 0])
    # y_I = sgn(theta_aoi) y_R,beam (the thesis prints +y_R,beam for both sides).
    np.testing.assert_allclose(r.p_impact[:, 1], np.sign(th) * H.half_beam)


def test_d_stern_corrected_matches_geometry_and_printed_form_does_not():
    p_b = np.array([[-80.0, 10.0], [-80.0, -10.0]])
    v = np.array([[1.0, -0.2], [1.0, 0.25]])
    r = predict_impacts_body(p_b, v, H)
    assert (r.region == 1).all()
    th = r.theta_aoi
    assert th[0] > 0 > th[1]
    p_a = p_b - 3.0 * v
    x_r_stern = H.length / 2
    np.testing.assert_allclose(d_stern(p_a, th, x_r_stern), r.p_impact[:, 1])
    np.testing.assert_allclose(r.p_impact[:, 0], -x_r_stern)  # printed: +x_R,stern
    printed = p_a[:, 1] + np.sign(th) * (p_a[:, 0] + x_r_stern) / np.tan(th - np.pi / 2)
    assert printed[0] == pytest.approx(r.p_impact[0, 1])  # right for ice from starboard
    assert abs(printed[1] - r.p_impact[1, 1]) > 1.0  # wrong for ice from port


# --- radar fixes and NED input ---------------------------------------------------------------


def test_predict_impacts_from_radar_fixes():
    p_a = np.array([[60.0, 60.0], [-90.0, -5.0], [0.0, -60.0]])
    p_b = np.array([[50.0, 50.0], [-85.0, -5.5], [2.0, -55.0]])
    t_a = np.array([0.0, 1.0, 2.0])
    t_b = np.array([2.0, 3.0, 4.0])
    d_a, th_a = np.hypot(*p_a.T), np.arctan2(p_a[:, 1], p_a[:, 0])
    d_b, th_b = np.hypot(*p_b.T), np.arctan2(p_b[:, 1], p_b[:, 0])
    r = predict_impacts(d_a, th_a, t_a, d_b, th_b, t_b, H)
    ref = predict_impacts_body(p_b, (p_b - p_a) / (t_b - t_a)[:, None], H)
    np.testing.assert_allclose(r.p_impact, ref.p_impact)
    np.testing.assert_allclose(r.t_impact, ref.t_impact)
    np.testing.assert_array_equal(r.region, ref.region)
    # Same fixes in the thesis' bearing convention.
    r2 = predict_impacts(d_a, np.pi / 2 - th_a, t_a, d_b, np.pi / 2 - th_b, t_b, H, "thesis")
    np.testing.assert_allclose(r2.p_impact, r.p_impact)
    with pytest.raises(ValueError):
        predict_impacts(d_a, th_a, t_b, d_b, th_b, t_b, H)


def test_radar_offset_shifts_the_fixes():
    off = np.array([20.0, 0.0])
    r = predict_impacts([20.0], [np.pi / 2], [0.0], [19.0], [np.pi / 2], [1.0], H, radar_offset=off)
    np.testing.assert_allclose(r.p_impact, [[20.0, 9.6]])
    assert r.t_impact[0] == pytest.approx(19.0 - 9.6)


def test_ned_heading_north_at_origin_is_body():
    p = np.array([[0.0, 50.0], [-100.0, 3.0]])
    v = np.array([[0.0, -1.0], [1.0, 0.0]])
    a = predict_impacts_ned(np.zeros(3), p, v, H)
    b = predict_impacts_body(p, v, H)
    np.testing.assert_allclose(a.p_impact, b.p_impact)


def test_ned_heading_east():
    # Vessel at (100, 200) heading east: a floe north of it, drifting south, hits port side.
    eta = np.array([100.0, 200.0, np.pi / 2])
    r = predict_impacts_ned(eta, np.array([[150.0, 210.0]]), np.array([[-0.5, 0.0]]), H)
    np.testing.assert_allclose(r.p_impact, [[10.0, -9.6]], atol=1e-9)
    assert r.region[0] == 0
    assert r.theta_aoi[0] == pytest.approx(-np.pi / 2)
    assert r.t_impact[0] == pytest.approx((50.0 - 9.6) / 0.5)
    # The vessel moving north at the floe's speed cancels the relative motion.
    r2 = predict_impacts_ned(
        eta, np.array([[150.0, 210.0]]), np.array([[-0.5, 0.0]]), H, np.array([-0.5, 0.0])
    )
    assert not r2.hit[0]


# --- force model and Eq. (5.10) of Section 5.4 -----------------------------------------------


def test_impact_force_momentum_model():
    m = 900.0 * 20 * 20 * 1.0  # 20 m x 20 m x 1 m floe
    assert impact_force(m, 0.5, added_mass=0.0) == pytest.approx(m * 0.5)
    assert impact_force(m, 0.5, contact_time=2.0, added_mass=0.0) == pytest.approx(m * 0.25)
    assert impact_force(m, 0.5, restitution=1.0, added_mass=0.0) == pytest.approx(m)
    assert impact_force(m, -0.5, added_mass=0.1) == pytest.approx(1.1 * m * 0.5)
    reduced = impact_force(m, 0.5, added_mass=0.0, vessel_mass=m)
    assert reduced == pytest.approx(m * 0.25)
    assert impact_force(np.array([m, 2 * m]), np.array([0.5, 0.5])).shape == (2,)
    with pytest.raises(ValueError):
        impact_force(m, 0.5, contact_time=0.0)
    with pytest.raises(ValueError):
        impact_force(m, 0.5, restitution=1.5)


def test_energy_form_is_half_sine_of_momentum_form():
    m, u, k = 3.6e5, 0.7, 2e7
    peak = impact_force_energy(m, u, k)
    t_c = np.pi * np.sqrt(1.1 * m / k)
    mean = impact_force(m, u, contact_time=t_c, restitution=1.0)
    assert peak == pytest.approx(np.pi / 2 * mean)
    # Energy balance: 1/2 m U^2 = 1/2 F^2 / k.
    assert 0.5 * peak**2 / k == pytest.approx(0.5 * 1.1 * m * u**2)


def test_gamma_f():
    # Section 5.4.1: gamma_2 = 3.5 and +-55 % give the thesis' gamma_f ~ 2.25.
    assert gamma_f(3.5, 0.55) == pytest.approx(2.258, abs=1e-3)
    assert gamma_f() == gamma_f(3.5, 0.55)
    assert gamma_f(3.5, 2.5) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        gamma_f(3.5, -1.0)
    rng = np.random.default_rng(0)
    actual = rng.uniform(1e4, 1e5, 20000)
    est = actual * (1 + rng.normal(0, 0.2, actual.size))
    assert alpha_from_estimates(est, actual) == pytest.approx(0.4, abs=0.01)
