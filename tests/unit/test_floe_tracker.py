"""Floe tracker: identities of crossing floes, CV velocity, initiation and deletion."""

from __future__ import annotations

import numpy as np
import pytest

from dpstation.estimation import floe_tracker as ft
from dpstation.estimation.floe_tracker import (
    TrackerConfig,
    TrackerState,
    predict,
    track_report,
    tracker_update,
)
from dpstation.sensors.radar import Detections

PERIOD = 2.5
CFG = TrackerConfig(sigma_range=0.5, sigma_bearing=np.radians(0.3), sigma_min=0.3)


def _detections(t, truth_pos, ids, rng, sigma=0.5) -> Detections:
    m = len(ids)
    p = np.asarray(truth_pos, dtype=float) + rng.normal(0.0, sigma, (m, 2))
    r = np.hypot(p[:, 0], p[:, 1])
    return Detections(t=np.full(m, t), range=r, bearing=np.arctan2(p[:, 1], p[:, 0]),
                      position=p, radar_position=np.zeros((m, 2)),
                      scan=np.zeros(m, dtype=np.int64), truth_id=np.asarray(ids))


def _run(targets, n_scans, rng, present=None):
    """targets: list of (p0, v); returns per scan {truth id: track id} and final state."""
    st = TrackerState()
    assoc = []
    for k in range(1, n_scans + 1):
        t = k * PERIOD
        ids = [i for i in range(len(targets)) if present is None or present(i, k)]
        truth = [np.asarray(targets[i][0]) + np.asarray(targets[i][1]) * t for i in ids]
        det = _detections(t, np.reshape(truth, (-1, 2)), ids, rng)
        st = tracker_update(st, det, t, CFG)
        # Which confirmed track sits on each target now.
        rep = track_report(st)
        a = {}
        for i, p in zip(ids, truth, strict=True):
            others = [q for q in truth if q is not p]
            # Only score scans where the nearest track is unambiguous.
            if len(rep.ids) and all(np.hypot(*(q - p)) > 8.0 for q in others):
                j = int(np.argmin(np.hypot(*(rep.position - p).T)))
                if np.hypot(*(rep.position[j] - p)) < 3.0:
                    a[i] = int(rep.ids[j])
        assoc.append(a)
    return assoc, st


def test_crossing_floes_keep_their_identities():
    rng = np.random.default_rng(0)
    # Floes 0 and 2 cross at 90 deg through (0, 100) at the same time t = 50 s.
    targets = [((-25.0, 100.0), (0.5, 0.0)), ((25.0, 150.0), (-0.5, 0.0)),
               ((0.0, 75.0), (0.0, 0.5))]
    assoc, st = _run(targets, 40, rng)
    for i in range(3):
        seen = {a[i] for a in assoc[5:] if i in a}
        assert len(seen) == 1, f"target {i} changed track id: {seen}"
        assert sum(i in a for a in assoc[5:]) >= 24  # all but the ~9 ambiguous scans
    assert len({next(iter({a[i] for a in assoc[5:] if i in a})) for i in range(3)}) == 3


def test_constant_velocity_estimate():
    rng = np.random.default_rng(1)
    v = np.array([-0.4, 0.3])
    _, st = _run([((200.0, -50.0), v)], 40, rng)
    rep = track_report(st)
    assert len(rep.ids) == 1
    np.testing.assert_allclose(rep.velocity[0], v, atol=0.03)
    sd = np.sqrt(np.diag(st.P[0])[2:])
    assert np.all(np.abs(rep.velocity[0] - v) < 4 * sd)  # consistent with its covariance
    assert rep.quality[0] == pytest.approx(1.0)
    assert rep.cov_trace[0] < 2 * 0.5**2 + 2 * 0.3**2


def test_confirmation_after_m_of_n_and_deletion_after_misses():
    rng = np.random.default_rng(2)
    # Target 0 vanishes after scan 10; target 1 stays.
    targets = [((100.0, 0.0), (0.0, 0.2)), ((0.0, 120.0), (0.2, 0.0))]
    st = TrackerState()
    confirmed_counts = []
    for k in range(1, 21):
        t = k * PERIOD
        ids = [0, 1] if k <= 10 else [1]
        truth = np.array([np.asarray(targets[i][0]) + np.asarray(targets[i][1]) * t for i in ids])
        st = tracker_update(st, _detections(t, truth, ids, rng), t, CFG)
        confirmed_counts.append(int(st.confirmed.sum()))
    assert confirmed_counts[0] == 0 and confirmed_counts[1] == 0  # tentative
    assert confirmed_counts[2] == 2  # 3 hits of 4 -> confirmed on the third scan
    assert confirmed_counts[10 + CFG.max_misses - 1] == 1  # deleted after max_misses
    assert len(st.ids) == 1


def test_single_clutter_detection_does_not_confirm():
    rng = np.random.default_rng(3)
    st = TrackerState()
    st = tracker_update(st, _detections(2.5, [[50.0, 50.0]], [9], rng), 2.5, CFG)
    for k in range(2, 6):
        st = tracker_update(st, Detections.empty(), k * PERIOD, CFG)
    assert len(st.ids) == 0


def test_predict_matches_constant_velocity():
    x = np.array([1.0, 2.0, 0.5, -0.25])
    xp, Pp = predict(x, np.eye(4), np.array(4.0), 0.0)
    np.testing.assert_allclose(xp, [3.0, 1.0, 0.5, -0.25])
    assert np.allclose(Pp, Pp.T)


def test_radar_and_tracker_on_drifting_field():
    from dpstation.environment.ice_field import IceField, IceFieldConfig
    from dpstation.model.hull import HullGeometry
    from dpstation.sensors.radar import RadarConfig, RadarState, radar_step

    cfg = IceFieldConfig(concentration=0.25, domain_half_size=120.0, diameter_mean=15.0,
                         diameter_std=5.0, drift_speed=0.5, drift_direction=np.pi, seed=4)
    field = IceField(cfg, HullGeometry())
    rcfg = RadarConfig()
    rng = np.random.default_rng(0)
    rs, ts, buf, eta, dt = RadarState(), TrackerState(), [], np.zeros(3), 0.05
    tcfg = TrackerConfig(v0=tuple(cfg.drift_velocity), sigma_v0=0.5)
    for k in range(int(12 * rcfg.period / dt)):
        snap = field.floes()
        scan = rs.scan
        rs, d = radar_step(rs, rcfg, eta, snap, k * dt, dt, rng)
        buf.append(d)
        field.step(eta, np.zeros(3), dt)
        if rs.scan != scan:
            ts = tracker_update(ts, Detections.concat(buf), (k + 1) * dt, tcfg)
            buf = []
    rep = track_report(ts)
    n_floes = len(field.floes().ids)
    assert len(rep.ids) >= 0.8 * n_floes
    err = np.hypot(*(rep.velocity - cfg.drift_velocity).T)
    assert np.median(err) < 0.05


def _all_pairs_assignment(state, det, cfg):
    """Reference: gate and assign on every (track, detection) pair, no pre-gate."""
    from scipy.optimize import linear_sum_assignment

    from dpstation.estimation.floe_tracker import measurement_cov

    dt = det.t[None, :] - state.t
    xp, Pp = predict(state.x[:, None, :], state.P[:, None, :, :], dt, cfg.q)
    nu = det.position[None, :, :] - xp[..., :2]
    S = Pp[..., :2, :2] + measurement_cov(det, cfg)[None]
    d2 = np.einsum("...i,...ij,...j->...", nu, np.linalg.inv(S), nu)
    cost = np.where(d2 <= cfg.gate_chi2, d2, 1e9)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < 1e9
    return sorted(zip(state.ids[rows[ok]].tolist(), cols[ok].tolist(), strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_pre_gated_association_equals_all_pairs(seed, monkeypatch):
    # A dense, jittery scene (tracks a few metres apart, clutter, misses, detections spread
    # over the scan): the pre-gate must never drop a pair the Mahalanobis gate keeps.
    rng = np.random.default_rng(seed)
    n = 120
    truth = rng.uniform(-150.0, 150.0, (n, 2))
    vel = rng.normal(0.0, 0.5, (n, 2))
    cfg = TrackerConfig(sigma_range=0.5, sigma_bearing=np.radians(0.3), sigma_min=0.3,
                        gate_chi2=25.0)
    st = TrackerState()
    for k in range(6):
        t0 = k * PERIOD
        seen = rng.random(n) < 0.85
        ids = np.flatnonzero(seen)
        td = t0 + rng.uniform(0.0, PERIOD, len(ids))
        pos = truth[ids] + vel[ids] * (td - t0)[:, None] + rng.normal(0.0, 0.7, (len(ids), 2))
        clutter = rng.uniform(-150.0, 150.0, (10, 2))
        p = np.concatenate([pos, clutter])
        t = np.concatenate([td, t0 + rng.uniform(0.0, PERIOD, 10)])
        det = Detections(t=t, range=np.hypot(*p.T), bearing=np.arctan2(p[:, 1], p[:, 0]),
                         position=p, radar_position=np.zeros((len(p), 2)),
                         scan=np.zeros(len(p), dtype=np.int64),
                         truth_id=np.concatenate([ids, np.full(10, -1)]))
        if len(st.ids):
            want = _all_pairs_assignment(st, det, cfg)
            new = tracker_update(st, det, t0 + PERIOD, cfg)
            # every track that got a hit is the one the reference assigned
            got_hit = set(new.ids[new.misses == 0].tolist()) & set(st.ids.tolist())
            assert got_hit == {i for i, _ in want}
            assert len(want) > 0.5 * n  # the scene does exercise the association
            # and the whole update equals one with the pre-gate keeping every pair
            with monkeypatch.context() as mp:
                mp.setattr(ft, "_coarse_gate",
                           lambda x, P, z, R, dt, c: np.nonzero(np.ones((len(x), len(z)))))
                ref = tracker_update(st, det, t0 + PERIOD, cfg)
            np.testing.assert_array_equal(new.ids, ref.ids)
            np.testing.assert_allclose(new.x, ref.x, rtol=0, atol=1e-9)
            st = new
        else:
            st = tracker_update(st, det, t0 + PERIOD, cfg)
        truth = truth + vel * PERIOD
