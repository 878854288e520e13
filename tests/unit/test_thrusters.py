"""Per-thruster model: Table B.0.3 (Eq. (B.5)), dynamics, and tau mapping."""

from __future__ import annotations

import numpy as np
import pytest

from dpstation.model.thrusters import (
    KIND_MAIN,
    TF,
    ThrusterState,
    supply_vessel,
    table_b03,
    tau_from_feedback,
    thruster_state_zeros,
    thruster_step,
)

TS = supply_vessel()
NT = len(TS)


def test_table_b03_reproduced_from_layout() -> None:
    """Eq. (B.5) with Tables B.0.1/B.0.2 gives the printed Table B.0.3 (5 significant digits)."""
    tmax, tmin = table_b03(TS)
    np.testing.assert_allclose(tmax, [8.6397e5, 7.3256e5, 2.6129e7], rtol=1e-4)
    np.testing.assert_allclose(tmin, [-5.7173e5, -7.3256e5, -2.6129e7], rtol=1e-4)
    # The hand sums in ton-force (docs/allocation.md).
    np.testing.assert_allclose(tmax / TF, [88.1, 74.7, 2664.45], atol=1e-9)
    np.testing.assert_allclose(tmin / TF, [-58.3, -74.7, -2664.45], atol=1e-9)


def test_table_b03_main_moment_uses_rudder() -> None:
    """For the mains the rudder moment |x|*15.5 tf beats the propeller's |y|*35.9 tf."""
    for th in TS.thrusters:
        if th.kind == KIND_MAIN:
            assert abs(th.x) * th.side_force_max > abs(th.y) * th.f_max


def _run(state, df, da, n, dt=0.1, mask=None):
    hist = []
    for _ in range(n):
        state = thruster_step(state, df, da, TS, dt, mask)
        hist.append(state)
    return state, hist


def test_first_order_lag_exact() -> None:
    s0 = thruster_state_zeros(1, NT)
    df = np.full((1, NT), 5.0 * TF)
    df[0, 1] = 5.0 * TF
    s, _ = _run(s0, df, np.zeros((1, NT)), 100, dt=0.1)  # 10 s = one time constant
    np.testing.assert_allclose(s.force[0], 5.0 * TF * (1 - np.exp(-1.0)), rtol=1e-12)


def test_demand_saturated() -> None:
    s0 = thruster_state_zeros(1, NT)
    s, _ = _run(s0, np.full((1, NT), 1e9), np.zeros((1, NT)), 2000, dt=0.1)
    np.testing.assert_allclose(s.force[0], TS.arrays.f_max, rtol=1e-6)
    s, _ = _run(s0, np.full((1, NT), -1e9), np.zeros((1, NT)), 2000, dt=0.1)
    np.testing.assert_allclose(s.force[0], TS.arrays.f_min, atol=1e-6 * TF)


def test_reversal_dwells_at_zero() -> None:
    dt = 0.05
    s = thruster_state_zeros(1, NT)
    s, _ = _run(s, np.full((1, NT), 10.0 * TF), np.zeros((1, NT)), 400, dt)
    assert np.all(s.force[0] > 0)
    s, hist = _run(s, np.full((1, NT), -10.0 * TF), np.zeros((1, NT)), 600, dt)
    f = np.array([h.force[0, 0] for h in hist])  # bow tunnel (bidirectional)
    assert np.all(np.diff(f) <= 1e-9)  # monotone towards the new demand
    at_zero = np.sum(f == 0.0) * dt
    t_rev = TS.thrusters[0].reversal_time
    assert t_rev - dt <= at_zero <= t_rev + 2 * dt
    assert f[-1] < -5.0 * TF
    # The azimuth is unidirectional: a negative demand is saturated to zero.
    assert np.all(np.array([h.force[0, 1] for h in hist]) >= 0.0)


def test_azimuth_slew_shortest_arc() -> None:
    dt = 0.1
    s = thruster_state_zeros(1, NT)
    ang = s.angle.copy()
    ang[0, 1] = np.deg2rad(170.0)
    s = ThrusterState(s.force, ang, s.last_sign, s.dwell)
    da = np.zeros((1, NT))
    da[0, 1] = np.deg2rad(-170.0)
    rate = TS.thrusters[1].angle_rate
    s1 = thruster_step(s, np.zeros((1, NT)), da, TS, dt)
    # Goes through 180 deg (20 deg away), not back through 0 (340 deg away).
    assert np.isclose(s1.angle[0, 1], np.deg2rad(170.0) + rate * dt)
    s2, _ = _run(s, np.zeros((1, NT)), da, 100, dt)
    assert np.isclose(s2.angle[0, 1], np.deg2rad(-170.0))


def test_rudder_rate_and_limit() -> None:
    dt = 0.1
    s = thruster_state_zeros(1, NT)
    da = np.full((1, NT), np.deg2rad(80.0))
    s1, hist = _run(s, np.zeros((1, NT)), da, 200, dt)
    rate = TS.thrusters[3].angle_rate
    a = np.array([h.angle[0, 3] for h in hist])
    assert np.all(np.diff(np.r_[0.0, a]) <= rate * dt + 1e-12)
    assert np.isclose(a[-1], TS.thrusters[3].angle_max)
    assert s1.angle[0, 0] == 0.0  # tunnels have no angle


def test_failed_thruster_trips_at_once() -> None:
    s = thruster_state_zeros(1, NT)
    s, _ = _run(s, np.full((1, NT), 10.0 * TF), np.zeros((1, NT)), 100)
    mask = np.ones(NT)
    mask[3] = 0.0
    s1 = thruster_step(s, np.full((1, NT), 10.0 * TF), np.zeros((1, NT)), TS, 0.1, mask)
    assert s1.force[0, 3] == 0.0
    assert np.all(s1.force[0, [0, 1, 2, 4]] > 0)


def test_batched_equals_single_and_input_untouched() -> None:
    rng = np.random.default_rng(1)
    n = 4
    s = ThrusterState(rng.uniform(-10, 10, (n, NT)) * TF, rng.uniform(-0.5, 0.5, (n, NT)),
                      np.sign(rng.uniform(-1, 1, (n, NT))), np.zeros((n, NT)))
    s_copy = ThrusterState(*(a.copy() for a in s))
    df = rng.uniform(-20, 20, (n, NT)) * TF
    da = rng.uniform(-1, 1, (n, NT))
    out = thruster_step(s, df, da, TS, 0.2)
    for a, b in zip(s, s_copy, strict=True):
        np.testing.assert_array_equal(a, b)
    for b in range(n):
        sb = ThrusterState(*(a[b : b + 1] for a in s))
        ob = thruster_step(sb, df[b : b + 1], da[b : b + 1], TS, 0.2)
        for x, y in zip(out, ob, strict=True):
            np.testing.assert_array_equal(x[b : b + 1], y)


def test_tau_from_feedback_hand_computed() -> None:
    force = np.array([[1.0, 2.0, 3.0, 35.9, -21.0]]) * TF
    angle = np.array([[0.0, np.pi / 2, 0.0, np.deg2rad(35.0), np.deg2rad(35.0)]])
    tau = tau_from_feedback(force, angle, TS)[0]
    # Port main full ahead, full rudder: 15.5 tf to starboard; stbd astern: no lift.
    fx = np.array([0.0, 0.0, 0.0, 35.9, -21.0]) * TF
    fy = np.array([1.0, 2.0, 3.0, 15.5, 0.0]) * TF
    x = TS.arrays.x
    y = TS.arrays.y
    np.testing.assert_allclose(tau, [fx.sum(), fy.sum(), np.sum(x * fy - y * fx)], rtol=1e-12)


@pytest.mark.parametrize("frac", [0.0, 0.5, 1.0])
def test_rudder_lift_proportional_to_forward_thrust(frac: float) -> None:
    force = np.zeros((1, NT))
    force[0, 3] = frac * 35.9 * TF
    angle = np.zeros((1, NT))
    angle[0, 3] = -np.deg2rad(35.0)
    tau = tau_from_feedback(force, angle, TS)[0]
    assert np.isclose(tau[1], -frac * 15.5 * TF)
