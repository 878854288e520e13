"""Impact prediction against exact geometry from shapely, for random floe paths.

The oracle: the floe's straight path as a shapely LineString, intersected with
the hull Polygon built here from the main dimensions (not from ``outline``);
the boundary intersection nearest the start is the point of impact.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dpstation.estimation.impact import predict_impacts_body, predict_impacts_ned
from dpstation.model.hull import EDGE_REGION, HullGeometry, region_of

H = HullGeometry()
SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much]
)


def hull_polygon(h: HullGeometry) -> shapely.Polygon:
    """The hull drawn from its dimensions, independently of ``hull.outline``."""
    xs = h.length / 2 - h.bow_length
    return shapely.Polygon(
        [
            (-h.length / 2, h.beam / 2),
            (xs, h.beam / 2),
            (h.length / 2, h.bow_tip_half_width),
            (h.length / 2, -h.bow_tip_half_width),
            (xs, -h.beam / 2),
            (-h.length / 2, -h.beam / 2),
        ]
    )


POLY = hull_polygon(H)
CORNERS = np.array(POLY.exterior.coords[:-1])


def shapely_first_hit(p: np.ndarray, v: np.ndarray, reach: float = 2000.0):
    """First boundary point of the hull on the path from p along v, or None."""
    u = v / np.linalg.norm(v)
    path = shapely.LineString([p, p + reach * u])
    if not path.intersects(POLY):
        return None
    pts = shapely.get_coordinates(path.intersection(POLY.exterior))
    return pts[np.argmin(np.linalg.norm(pts - p, axis=1))]


coord = st.floats(-150.0, 150.0, allow_nan=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
speed = st.floats(0.05, 3.0, allow_nan=False)


def velocity(direction: float, u: float) -> np.ndarray:
    return u * np.array([np.cos(direction), np.sin(direction)])


@SETTINGS
@given(x=coord, y=coord, direction=angle, u=speed)
def test_random_path_matches_shapely(x, y, direction, u):
    p = np.array([x, y])
    assume(POLY.exterior.distance(shapely.Point(p)) > 1e-3 and not POLY.contains(shapely.Point(p)))
    v = velocity(direction, u)
    ref = shapely_first_hit(p, v)
    if ref is not None:
        # Grazing a corner is measure-zero and ill-conditioned: skip it.
        assume(np.min(np.linalg.norm(CORNERS - ref, axis=1)) > 1e-3)
        seg = shapely.LineString([p, p + 2000.0 * v / u]).intersection(POLY)
        assume(seg.length > 1e-3)
    r = predict_impacts_body(p[None], v[None], H)
    if ref is None:
        assert not r.hit[0]
        assert np.isnan(r.t_impact[0]) and r.region[0] == -1
        return
    assert r.hit[0]
    np.testing.assert_allclose(r.p_impact[0], ref, atol=1e-6)
    assert r.region[0] == region_of(H, ref)
    # Eqs. (5.10)-(5.11): time is distance over speed, and the path reaches p_I then.
    assert r.t_impact[0] == pytest.approx(r.d_impact[0] / r.u_ice[0])
    np.testing.assert_allclose(p + r.t_impact[0] * v, r.p_impact[0], atol=1e-6)


@pytest.mark.parametrize(
    "edge", range(6), ids=["stbd", "slope-s", "face", "slope-p", "port", "stern"]
)
@SETTINGS
@given(
    t=st.floats(0.02, 0.98),
    tilt=st.floats(-1.3, 1.3),
    back=st.floats(0.5, 200.0),
    u=speed,
)
def test_aimed_paths_hit_every_region(edge, t, tilt, back, u):
    # Aim at a point on a chosen edge from outside, so every region (both beam
    # sides, both slopes, bow face, stern) is exercised for sure.
    a = CORNERS[edge]
    b = CORNERS[(edge + 1) % 6]
    # hull_polygon runs clockwise in (x, y), so the outward normal is (-e_y, e_x).
    e = b - a
    n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
    c, s = np.cos(tilt), np.sin(tilt)
    d = -np.array([c * n[0] - s * n[1], s * n[0] + c * n[1]])  # inwards, tilted
    target = a + t * e
    p = target - back * d
    v = u * d
    ref = shapely_first_hit(p, v)
    assert ref is not None
    np.testing.assert_allclose(ref, target, atol=1e-6)

    r = predict_impacts_body(p[None], v[None], H)
    assert r.hit[0]
    np.testing.assert_allclose(r.p_impact[0], target, atol=1e-6)
    assert r.region[0] == region_of(H, target)
    expected_region = {0: 0, 1: 2, 2: 3, 3: 2, 4: 0, 5: 1}[edge]
    assert r.region[0] == expected_region
    assert EDGE_REGION[r.edge[0]] == expected_region
    assert r.t_impact[0] == pytest.approx(back / u)
    assert r.u_normal[0] == pytest.approx(u * c)

    # The same floe moving the other way never hits.
    away = predict_impacts_body(p[None], -v[None], H)
    assert not away.hit[0]
    assert np.isnan(away.t_impact[0]) and np.isnan(away.p_impact[0]).all()


@SETTINGS
@given(
    x=coord,
    y=coord,
    direction=angle,
    u=speed,
    north=st.floats(-1e4, 1e4),
    east=st.floats(-1e4, 1e4),
    psi=angle,
)
def test_ned_with_heading_equals_body(x, y, direction, u, north, east, psi):
    p_body = np.array([[x, y]])
    v_body = velocity(direction, u)[None]
    assume(POLY.exterior.distance(shapely.Point(x, y)) > 1e-3)
    c, s = np.cos(psi), np.sin(psi)
    rot = np.array([[c, -s], [s, c]])
    eta = np.array([north, east, psi])
    r_ned = predict_impacts_ned(eta, eta[:2] + p_body @ rot.T, v_body @ rot.T, H)
    r_body = predict_impacts_body(p_body, v_body, H)
    # Near-corner grazes may flip under rounding; otherwise the two must agree.
    if r_body.hit[0]:
        assume(np.min(np.linalg.norm(CORNERS - r_body.p_impact[0], axis=1)) > 1e-3)
        seg = shapely.LineString([p_body[0], p_body[0] + 2000.0 * v_body[0] / u])
        assume(seg.intersection(POLY).length > 1e-3)
    assert r_ned.hit[0] == r_body.hit[0]
    np.testing.assert_allclose(r_ned.p_impact, r_body.p_impact, atol=1e-6)
    np.testing.assert_allclose(r_ned.t_impact, r_body.t_impact, rtol=1e-9, atol=1e-6)
    np.testing.assert_array_equal(r_ned.region, r_body.region)
    np.testing.assert_allclose(r_ned.theta_aoi, r_body.theta_aoi, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_batched_equals_one_at_a_time(seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-150, 150, (40, 2))
    v = rng.normal(0, 1, (40, 2))
    batch = predict_impacts_body(p, v, H)
    for k in range(len(p)):
        one = predict_impacts_body(p[k : k + 1], v[k : k + 1], H)
        assert one.hit[0] == batch.hit[k]
        np.testing.assert_array_equal(one.p_impact[0], batch.p_impact[k])
        np.testing.assert_array_equal(one.t_impact[0], batch.t_impact[k])
        assert one.region[0] == batch.region[k]
