"""Radar: closest-point range against shapely, bearing convention, sweep, noise."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point, Polygon
from shapely.ops import nearest_points

from dpstation.environment.ice_field import FloeSnapshot
from dpstation.sensors.radar import (
    Detections,
    RadarConfig,
    RadarState,
    closest_points,
    radar_step,
    thesis_theta,
)

NOISELESS = RadarConfig(period=2.5, max_range=500.0, sigma_range=0.0, sigma_bearing=0.0)


def _snapshot(polys: list[np.ndarray], ids=None) -> FloeSnapshot:
    kmax = max(len(p) for p in polys)
    v = np.zeros((len(polys), kmax, 2))
    for i, p in enumerate(polys):
        v[i, : len(p)] = p
        v[i, len(p):] = p[-1]
    n = len(polys)
    c = np.array([Polygon(p).centroid.coords[0] for p in polys])
    return FloeSnapshot(
        ids=np.arange(n) if ids is None else np.asarray(ids), positions=c,
        headings=np.zeros(n), velocities=np.zeros((n, 2)), angular_velocities=np.zeros(n),
        vertices=v, n_vertices=np.array([len(p) for p in polys]),
        masses=np.ones(n), areas=np.array([Polygon(p).area for p in polys]))


def _scan(snap, eta, cfg=NOISELESS, dt=0.05, turns=1.0, seed=0):
    st, t, out = RadarState(), 0.0, []
    rng = np.random.default_rng(seed)
    for _ in range(int(round(turns * cfg.period / dt))):
        st, d = radar_step(st, cfg, eta, snap, t, dt, rng)
        out.append(d)
        t += dt
    return st, Detections.concat(out)


def _random_convex(rng, center, r):
    ang = np.sort(rng.uniform(0, 2 * np.pi, 7))
    p = np.column_stack([np.cos(ang), np.sin(ang)]) * r * rng.uniform(0.7, 1.3, 7)[:, None]
    hull = Polygon(p).convex_hull
    return np.array(hull.exterior.coords)[:-1] + center


def test_closest_point_range_equals_shapely_distance():
    rng = np.random.default_rng(1)
    eta = np.array([10.0, -20.0, 0.7])
    polys = [_random_convex(rng, eta[:2] + rng.uniform(-300, 300, 2), rng.uniform(5, 30))
             for _ in range(40)]
    polys = [p for p in polys if not Polygon(p).contains(Point(eta[:2]))]
    snap = _snapshot(polys)
    _, det = _scan(snap, eta)
    radar = Point(eta[:2])
    ref = np.array([Polygon(p).distance(radar) for p in polys])
    in_range = ref <= NOISELESS.max_range
    assert sorted(det.truth_id.tolist()) == np.flatnonzero(in_range).tolist()  # once each
    np.testing.assert_allclose(det.range, ref[det.truth_id], rtol=1e-12, atol=1e-9)
    near = np.array([nearest_points(Polygon(polys[i]), radar)[0].coords[0] for i in det.truth_id])
    np.testing.assert_allclose(det.position, near, atol=1e-9)


def test_closest_points_vectorised_matches_shapely_with_padding():
    rng = np.random.default_rng(2)
    polys = [_random_convex(rng, rng.uniform(-100, 100, 2), 10.0) for _ in range(30)]
    snap = _snapshot(polys)
    p = np.array([3.0, -4.0])
    q = closest_points(snap.vertices, snap.n_vertices, p)
    for i, poly in enumerate(polys):
        ref = nearest_points(Polygon(poly), Point(p))[0].coords[0]
        np.testing.assert_allclose(q[i], ref, atol=1e-9)


@pytest.mark.parametrize(
    "psi, floe_ned, bearing",
    [
        (0.0, (100.0, 0.0), 0.0),  # dead ahead
        (0.0, (0.0, 100.0), np.pi / 2),  # starboard beam: positive (clockwise)
        (0.0, (0.0, -100.0), -np.pi / 2),  # port beam
        (np.pi / 2, (100.0, 0.0), -np.pi / 2),  # heading east, ice to the north is on port
        (0.0, (-100.0, 0.0), np.pi),  # astern: +pi, in (-pi, pi]
    ],
)
def test_bearing_is_relative_to_bow_clockwise(psi, floe_ned, bearing):
    sq = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
    c = np.asarray(floe_ned)
    u = c / np.linalg.norm(c)
    snap = _snapshot([sq + c + 5.0 * u])  # closest point exactly at 100 m along u
    _, det = _scan(snap, np.array([0.0, 0.0, psi]))
    assert len(det) == 1
    assert det.range[0] == pytest.approx(100.0)
    assert det.bearing[0] == pytest.approx(bearing, abs=1e-12)
    # Body position from range and bearing, and the thesis' Eq. (5.1) angle.
    th = thesis_theta(det.bearing[0])
    x_b, y_b = det.range[0] * np.sin(th), det.range[0] * np.cos(th)
    assert x_b == pytest.approx(det.range[0] * np.cos(det.bearing[0]))
    assert y_b == pytest.approx(det.range[0] * np.sin(det.bearing[0]))


def test_beam_sweeps_once_per_period_and_counts_scans():
    sq = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
    snap = _snapshot([sq + [50.0, 50.0]])
    st, det = _scan(snap, np.zeros(3), turns=3.0)
    assert len(det) == 3
    assert st.scan == 3 and st.beam == pytest.approx(0.0, abs=1e-9)
    # Floe at bearing 45 deg: detected an eighth of a turn after each scan start.
    np.testing.assert_allclose(det.t % 2.5, 2.5 / 8, atol=0.05 + 1e-9)
    assert det.scan.tolist() == [0, 1, 2]


def test_range_limit_and_noise_are_seeded():
    sq = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
    snap = _snapshot([sq + [200.0, 0.0], sq + [600.0, 0.0]])
    cfg = RadarConfig(sigma_range=1.0, sigma_bearing=0.01, max_range=500.0)
    _, a = _scan(snap, np.zeros(3), cfg=cfg, turns=20, seed=5)
    _, b = _scan(snap, np.zeros(3), cfg=cfg, turns=20, seed=5)
    assert a.truth_id.tolist() == [0] * 20  # the far floe is out of range
    assert a.range.tobytes() == b.range.tobytes()
    assert 0.3 < np.std(a.range - 195.0) < 2.0
