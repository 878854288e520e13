"""Floe-outline contact prediction and the contact impulse, against independent references.

References: pymunk's polygon inertia, shapely's centroid and distances, hand geometry, and
the ice field's rigid-body engine itself (Chipmunk resolves the contact; the test reads
the impulse it gave the hull).
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest
import shapely

from dpstation.environment.ice_field import IceField, IceFieldConfig, random_floe_shape
from dpstation.estimation.impact import (
    contact_impulse,
    floe_contact,
    polygon_centroid,
    polygon_inertia,
)
from dpstation.model.hull import HullGeometry, outline

H = HullGeometry()


def _square(side: float) -> np.ndarray:
    h = side / 2
    return np.array([[-h, -h], [h, -h], [h, h], [-h, h]])


@pytest.mark.parametrize("seed", range(5))
def test_polygon_inertia_and_centroid_match_pymunk_and_shapely(seed):
    rng = np.random.default_rng(seed)
    v = random_floe_shape(rng, 700.0, 5, 9) + rng.uniform(-50, 50, 2)
    c = polygon_centroid(v)
    ref_c = shapely.Polygon(v).centroid
    assert c == pytest.approx([ref_c.x, ref_c.y], abs=1e-9)
    # pymunk: moment of a solid polygon about its centroid
    ref_i = pymunk.moment_for_poly(3.0e5, [tuple(p) for p in v - c])
    assert polygon_inertia(v, 3.0e5) == pytest.approx(ref_i, rel=1e-9)


def test_floe_corner_on_the_beam_by_hand():
    # square rotated 45 deg (a corner pointing to port) 20 m off the starboard beam
    s = _square(10.0)
    rot = np.array([[math.cos(math.pi / 4), -math.sin(math.pi / 4)],
                    [math.sin(math.pi / 4), math.cos(math.pi / 4)]])
    c = np.array([5.0, H.half_beam + 20.0])
    f = c + s @ rot.T
    corner = 5.0 * math.sqrt(2)
    cp = floe_contact(f, np.array([0.0, -0.5]), H)
    assert cp.hit and not cp.hull_vertex
    assert cp.t_contact == pytest.approx((20.0 - corner) / 0.5)
    assert cp.point == pytest.approx([5.0, H.half_beam])
    assert cp.normal == pytest.approx([0.0, -1.0])  # the floe pushes the hull to port
    assert cp.u_normal == pytest.approx(0.5)
    assert cp.r_floe == pytest.approx([0.0, -corner])  # contact straight below the centroid


def test_bow_tip_strikes_a_floe_edge():
    # a wide floe ahead of the bow, its aft edge tilted, drifting aft: the bow's corner
    # (a hull vertex) touches the floe's edge first, so the normal is the floe edge's
    tilt = math.radians(20.0)
    rot = np.array([[math.cos(tilt), -math.sin(tilt)], [math.sin(tilt), math.cos(tilt)]])
    f = np.array([60.0, 0.0]) + _square(20.0) @ rot.T
    v = np.array([-0.4, 0.0])
    cp = floe_contact(f, v, H)
    assert cp.hit and cp.hull_vertex
    # independent reference: shapely distance along the motion, found by bisection
    hull = shapely.Polygon(outline(H))
    lo, hi = 0.0, 100.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if hull.distance(shapely.Polygon(f + mid * v)) > 0:
            lo = mid
        else:
            hi = mid
    assert cp.t_contact == pytest.approx(lo, abs=1e-6)
    q = outline(H)
    assert any(np.allclose(cp.point, p) for p in q)  # a hull corner
    # the floe edge facing the bow has outward normal R(tilt) [-1, 0]
    assert cp.normal == pytest.approx(rot @ np.array([-1.0, 0.0]))
    assert cp.u_normal == pytest.approx(v @ cp.normal)


def test_misses_and_still_floes_report_no_contact():
    f = np.array([0.0, 60.0]) + _square(10.0)
    assert not floe_contact(f, np.array([0.0, 0.5]), H).hit  # moving away
    assert not floe_contact(f, np.array([0.0, 0.0]), H).hit  # not moving
    assert not floe_contact(f, np.array([0.5, 0.0]), H).hit  # passing by


def test_central_impact_is_restitution_times_momentum():
    # contact point on the line of the normal through the centroid: no rotation
    j = contact_impulse(2.0e6, 1.0e9, np.array([0.0, -25.0]), np.array([0.0, -1.0]), 0.5, 0.1)
    assert j == pytest.approx(1.1 * 2.0e6 * 0.5)
    # a lever turns the floe away: 1/m_n = 1/m + (r x n)^2 / I
    j2 = contact_impulse(2.0e6, 1.0e9, np.array([20.0, -25.0]), np.array([0.0, -1.0]), 0.5, 0.1)
    assert j2 == pytest.approx(1.1 * 0.5 / (1 / 2.0e6 + 400.0 / 1.0e9))
    assert contact_impulse(2.0e6, 1.0e9, np.zeros(2), np.array([0.0, -1.0]), -0.5, 0.1) == 0.0


def _engine_first_impulse(seed: int):
    """A random floe thrown at the still hull in the ice field: (model J, engine J_n)."""
    rng = np.random.default_rng(seed)
    while True:
        d = rng.uniform(15.0, 60.0)
        shape = random_floe_shape(rng, math.pi / 4 * d * d, 5, 9)
        ang = rng.uniform(-np.pi, np.pi)
        direction = np.array([math.cos(ang), math.sin(ang)])
        target = np.array([rng.uniform(-40, 40), rng.uniform(-8, 8)])
        # the water moves with the floe, so it keeps its speed until the contact
        cfg = IceFieldConfig(concentration=0.0, drift_speed=0.5, drift_direction=ang)
        field = IceField(cfg, H)
        fid = field.add_floe(shape, target - direction * (d + 40.0), velocity=0.5 * direction,
                             heading=rng.uniform(-np.pi, np.pi))
        snap = field.floes()
        cp = floe_contact(snap.polygon(0), 0.5 * direction, H, centroid=snap.positions[0])
        if not cp.hit or cp.t_contact < 2.0:
            continue
        m = float(snap.masses[0])
        j_model = contact_impulse(m, polygon_inertia(snap.polygon(0), m), cp.r_floe, cp.normal,
                                  cp.u_normal, cfg.restitution)
        for _ in range(int(cp.t_contact / 0.05) + 10):
            field.step(np.zeros(3), np.zeros(3), 0.05)
        _, first, first_imp = field.contact_record()
        if fid not in first or abs(first[fid] - cp.t_contact) > 0.1:
            continue  # another part of the path touched first (rare): not this test's case
        return j_model, float(first_imp[fid] @ cp.normal), cp


@pytest.mark.parametrize("seed", range(6))
def test_contact_impulse_matches_the_ice_field_engine(seed):
    j_model, j_engine, cp = _engine_first_impulse(seed)
    # friction (0.05) and the penetration solver make up the few per cent
    assert j_engine == pytest.approx(j_model, rel=0.05)


def test_contact_record_sums_to_the_delivered_load():
    cfg = IceFieldConfig(concentration=0.0, drift_speed=0.5, drift_direction=-math.pi / 2)
    field = IceField(cfg, H)
    field.add_floe(_square(40.0), (0.0, H.half_beam + 25.0), velocity=(0.0, -0.5))
    field.add_floe(_square(20.0), (-30.0, H.half_beam + 15.0), velocity=(0.0, -0.5))
    loads = np.array([field.step(np.zeros(3), np.zeros(3), 0.05) for _ in range(400)])
    imp, first, first_imp = field.contact_record()
    assert len(imp) == 2
    total = sum(imp.values())
    # heading 0: BODY = NED; the cap only delays the impulse (spread_excess)
    assert total == pytest.approx(loads[:, :2].sum(axis=0) * 0.05, rel=1e-6, abs=1.0)
    for k in imp:
        assert abs(first_imp[k][1]) <= abs(imp[k][1]) + 1e-6
        assert first[k] > 0


def test_clear_around_moves_background_floes_only():
    field = IceField(IceFieldConfig(concentration=0.3, seed=2, domain_half_size=150.0), H)
    fid = field.add_floe(_square(50.0), (0.0, 80.0))
    before = set(field.floes().ids.tolist())
    moved = field.clear_around(fid)
    assert moved > 0
    snap = field.floes()
    mine = shapely.Polygon(snap.polygon(int(np.flatnonzero(snap.ids == fid)[0])))
    for i in range(len(snap.ids)):
        if snap.ids[i] != fid:
            assert not mine.overlaps(shapely.Polygon(snap.polygon(i)))
    assert len(before - set(snap.ids.tolist())) == moved  # respawned floes get new ids
    other = field.add_floe(_square(50.0), (10.0, 90.0))
    with pytest.raises(ValueError, match="overlap"):
        field.clear_around(other, keep=(fid, other))
