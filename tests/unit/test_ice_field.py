"""Ice field: determinism, mass, concentration, steady field, drift, contact load, cap."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from dpstation.environment.ice_field import (
    IceField,
    IceFieldConfig,
    lognormal_params,
    random_floe_shape,
)
from dpstation.model.hull import HullGeometry, outline

HULL = HullGeometry()
SQUARE = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])


def _small_cfg(**kw) -> IceFieldConfig:
    base = dict(concentration=0.35, domain_half_size=120.0, diameter_mean=15.0,
                diameter_std=6.0, drift_speed=0.5, seed=3)
    base.update(kw)
    return IceFieldConfig(**base)


def _run_loads(cfg: IceFieldConfig, n: int) -> np.ndarray:
    f = IceField(cfg, HULL)
    eta, nu = np.array([0.0, 0.0, 0.1]), np.array([0.2, 0.0, 0.0])
    return np.array([f.step(eta, nu, 0.05) for _ in range(n)])


def test_same_seed_same_loads_bit_for_bit():
    cfg = _small_cfg(concentration=0.45)
    a, b = _run_loads(cfg, 300), _run_loads(cfg, 300)
    assert np.abs(a).max() > 0  # there was contact, so the test means something
    assert a.tobytes() == b.tobytes()


class _AlwaysReads(IceField):
    """The field with its memoised body read switched off (reads pymunk every time)."""

    def _read(self):
        self._changed()
        return super()._read()


def test_memoised_body_read_changes_nothing():
    """Loads, snapshots and recycling with the memoised read equal those of a field that
    reads the bodies every time, bit for bit, with the hull moving through a dense field
    long enough for floes to leave the domain and respawn."""
    cfg = _small_cfg(concentration=0.45, drift_speed=1.5, domain_half_size=80.0)
    a, b = IceField(cfg, HULL), _AlwaysReads(cfg, HULL)
    ids0 = set(a.floes().ids.tolist())
    for k in range(1200):
        eta = np.array([0.3 * k * 0.05, 0.0, 0.1 + 1e-3 * k])
        nu = np.array([0.3, 0.05, 1e-3])
        assert a.step(eta, nu, 0.05).tobytes() == b.step(eta, nu, 0.05).tobytes()
        if k % 50 == 0:
            sa, sb = a.floes(), b.floes()
            assert sa.ids.tobytes() == sb.ids.tobytes()
            assert sa.vertices.tobytes() == sb.vertices.tobytes()
            assert sa.velocities.tobytes() == sb.velocities.tobytes()
    assert set(a.floes().ids.tolist()) != ids0  # floes were recycled on the way


def test_same_seed_same_loads_across_processes():
    # Separate processes have different memory layouts (pymunk body ids are pointers).
    code = (
        "import numpy as np, hashlib;"
        "from dpstation.environment.ice_field import IceField, IceFieldConfig;"
        "from dpstation.model.hull import HullGeometry;"
        "f = IceField(IceFieldConfig(concentration=0.45, domain_half_size=120.0,"
        " diameter_mean=15.0, diameter_std=6.0, seed=3), HullGeometry());"
        "a = np.array([f.step(np.zeros(3), np.zeros(3), 0.05) for _ in range(200)]);"
        "print(hashlib.sha256(a.tobytes()).hexdigest())"
    )
    out = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout for _ in range(2)]
    assert out[0] == out[1]


def test_different_seed_different_field():
    a = IceField(_small_cfg(seed=1), HULL).floes()
    b = IceField(_small_cfg(seed=2), HULL).floes()
    assert len(a.ids) != len(b.ids) or not np.allclose(a.positions, b.positions)


def test_mass_is_area_times_thickness_times_density():
    cfg = _small_cfg(thickness=1.2, density=900.0)
    snap = IceField(cfg, HULL).floes()
    for i in range(len(snap.ids)):
        area = Polygon(snap.polygon(i)).area  # shapely as the independent area
        assert snap.masses[i] == pytest.approx(area * 1.2 * 900.0, rel=1e-9)


def test_floe_shapes_are_convex_with_requested_area():
    rng = np.random.default_rng(0)
    for _ in range(50):
        v = random_floe_shape(rng, 123.0, 5, 9)
        p = Polygon(v)
        assert p.is_valid and p.area == pytest.approx(123.0)
        assert p.convex_hull.area == pytest.approx(p.area)
        assert np.allclose([p.centroid.x, p.centroid.y], 0.0, atol=1e-9)


def test_lognormal_params_reproduce_mean_and_std():
    mu, s = lognormal_params(20.0, 10.0)
    x = np.random.default_rng(0).lognormal(mu, s, 400_000)
    assert x.mean() == pytest.approx(20.0, rel=0.01)
    assert x.std() == pytest.approx(10.0, rel=0.02)


def _concentration(snap, center, half) -> float:
    dom = box(center[0] - half, center[1] - half, center[0] + half, center[1] + half)
    ice = unary_union([Polygon(snap.polygon(i)) for i in range(len(snap.ids))])
    # Open water around the hull (at the domain centre, psi = 0 in these tests).
    hull = Polygon(outline(HULL) + np.asarray(center))
    return ice.intersection(dom).area / (dom.area - hull.area)


@pytest.mark.parametrize("conc", [0.2, 0.35, 0.5])
def test_initial_concentration_matches_setting(conc):
    cfg = _small_cfg(concentration=conc, drift_direction=0.0)
    f = IceField(cfg, HULL)
    c = _concentration(f.floes(), (0.0, 0.0), cfg.domain_half_size)
    assert c == pytest.approx(conc, abs=0.03)


def test_no_initial_overlaps():
    snap = IceField(_small_cfg(concentration=0.5), HULL).floes()
    polys = [Polygon(snap.polygon(i)) for i in range(len(snap.ids))]
    total = sum(p.area for p in polys)
    assert unary_union(polys).area == pytest.approx(total, rel=1e-6)


def test_steady_field_over_long_run():
    # Field of 120 m half size drifting at 1 m/s: 600 s is 2.5 domain lengths.
    cfg = _small_cfg(concentration=0.3, drift_speed=1.0, drift_direction=np.pi,
                     domain_half_size=120.0)
    f = IceField(cfg, HULL)
    n0 = len(f.floes().ids)
    id0 = set(f.floes().ids.tolist())
    counts, concs = [], []
    for k in range(3000):  # 600 s at 0.2 s
        f.step(np.zeros(3), np.zeros(3), 0.2)
        if k % 250 == 249:
            s = f.floes()
            counts.append(len(s.ids))
            concs.append(_concentration(s, (0.0, 0.0), cfg.domain_half_size))
    assert min(counts) >= 0.9 * n0 and max(counts) <= n0
    assert np.all(np.abs(np.array(concs) - 0.3) < 0.06)
    # Floes really left and re-entered (new ids).
    assert len(set(f.floes().ids.tolist()) - id0) > n0 // 2


def test_free_floes_move_with_the_drift():
    cfg = _small_cfg(concentration=0.2, drift_speed=0.4, drift_direction=np.deg2rad(30))
    f = IceField(cfg, HULL, eta0=np.array([0.0, 0.0, 0.0]))
    for _ in range(100):
        f.step(np.zeros(3), np.zeros(3), 0.05)
    s = f.floes()
    far = np.hypot(*s.positions.T) > 80.0
    v_mean = s.velocities[far].mean(axis=0)
    assert np.allclose(v_mean, cfg.drift_velocity, atol=0.01)


def test_drag_relaxation_matches_closed_form():
    # One floe at rest in a 0.5 m/s drift, far from the hull: quadratic drag gives
    # w(t) = w0 / (1 + k w0 t), k = rho_w C_d h_sub D / (2 m) with D the equivalent diameter.
    cfg = IceFieldConfig(concentration=0.0, drift_speed=0.5, drift_direction=0.0,
                         domain_half_size=2000.0)
    f = IceField(cfg, HULL)
    f.add_floe(SQUARE, (-500.0, 0.0), velocity=(0.0, 0.0))
    area, dt, n = 100.0, 0.1, 600
    k = cfg.water_density * cfg.drag_coefficient * cfg.submerged_depth * np.sqrt(
        4 * area / np.pi) / (2 * area * cfg.thickness * cfg.density)
    for _ in range(n):
        f.step(np.zeros(3), np.zeros(3), dt)
    w = 0.5 - f.floes().velocities[0, 0]
    assert w == pytest.approx(0.5 / (1 + k * 0.5 * n * dt), rel=1e-9)
    assert abs(f.floes().velocities[0, 1]) < 1e-12


def _push(x_floe: float, speed: float, x_cg: float = 0.0):
    """Square floe on the starboard beam at BODY x, moving to port onto a still hull."""
    h = HullGeometry(x_cg=x_cg)
    f = IceField(IceFieldConfig(concentration=0.0, drift_speed=0.0), h)
    f.add_floe(SQUARE, (x_floe, h.half_beam + 5.0 + 0.3), velocity=(0.0, -speed))
    loads, arb = [], []
    for _ in range(40):
        loads.append(f.step(np.zeros(3), np.zeros(3), 0.05))
        # Independent reference for the moment: N = x Fy - y Fx about CG at the contacts.
        pts, imp = f.contact_points(), f._contact_impulses / 0.05
        arb.append([imp[:, 0].sum(), imp[:, 1].sum(),
                    np.sum((pts[:, 0] - x_cg) * imp[:, 1] - pts[:, 1] * imp[:, 0])])
    return np.array(loads), np.array(arb), f


@pytest.mark.parametrize("x_floe", [-20.0, 0.0, 15.0])
def test_pushed_floe_force_opposes_motion_and_moment_follows_lever_arm(x_floe):
    loads, arb, f = _push(x_floe, speed=0.2)
    tot = loads.sum(axis=0) * 0.05
    assert tot[1] < 0  # the floe moves to port (-y) and pushes the hull to port
    assert abs(tot[0]) < 0.1 * abs(tot[1])
    assert f.floes().velocities[0, 1] > 0  # the floe bounced back
    # Moment about CG: N = x Fy (y Fx small), sign from the lever arm.
    assert tot[2] / tot[1] == pytest.approx(x_floe, abs=1.0)
    if x_floe != 0.0:
        assert np.sign(tot[2]) == -np.sign(x_floe)
    # Momentum-based load equals the arbiter impulses (two independent computations).
    np.testing.assert_allclose(loads[:, :2], arb[:, :2], rtol=1e-5, atol=1.0)
    # The arbiter moment splits an impulse equally over its contact points, so
    # agree to a lever-arm error well below a metre.
    assert abs(loads[:, 2].sum() - arb[:, 2].sum()) < 0.3 * abs(loads[:, 1].sum())


def test_moment_about_cg_shifts_with_x_cg():
    l0, _, _ = _push(15.0, 0.2, x_cg=0.0)
    l1, _, _ = _push(15.0, 0.2, x_cg=-3.0)
    t0, t1 = l0.sum(axis=0), l1.sum(axis=0)
    assert t1[1] == pytest.approx(t0[1], rel=1e-6)
    assert t1[2] == pytest.approx(t0[2] + 3.0 * t0[1], rel=1e-3)


def test_load_cap_respected():
    loads, _, f = _push(0.0, speed=3.0)
    cap = np.array(f.cfg.load_cap)
    assert np.all(np.abs(loads) <= cap)
    assert np.isclose(np.abs(loads[:, 1]).max(), cap[1])  # the cap was active
    # ... and the impulse above it was not dropped: the capped load lasts longer than one
    # step, carrying on the momentum the rigid contact delivered at once
    assert np.sum(np.isclose(np.abs(loads[:, 1]), cap[1])) >= 2
