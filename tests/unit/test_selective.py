"""Selective wave-filter switch, Algorithm 6.2 and the Section 8.2 thrust trigger."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete, dlsim

from dpstation.environment.waves import discrete_wave_model, wave_spectrum_params
from dpstation.signal import selective as sel

DT = 0.05
M = (5.3122e6, 8.2831e6)  # surge, sway mass, Eq. (B.3)
D = (5.0242e4, 2.7229e5)  # Eq. (B.4)
K_WAVE = 3.0e5


def _run(cfg, accel, thrust, dt=DT):
    state = sel.selective_init(cfg)
    n = accel.shape[0]
    on = np.empty(n)
    reason = np.empty(n, dtype=int)
    for k in range(n):
        on[k] = sel.selective_step(state, cfg, accel[k], thrust[k], k * dt, dt)
        reason[k] = sel.selective_reason(state)
    return on, reason


def test_jerk_trigger_timing():
    """Off within one step of a jerk crossing; on exactly t_settle after the last one."""
    t_init, t_settle = 10.0, 100.0
    cfg = sel.make_selective_cfg(t_init=t_init, t_settle=t_settle)
    t = np.arange(int(400.0 / DT)) * DT
    accel = np.zeros((t.size, 2))
    # Two acceleration steps (jerk = 0.1 / dt = 2 m/s^3 > 0.8) in sway at 50 s and 80 s.
    k1, k2 = int(50.0 / DT), int(80.0 / DT)
    accel[k1:, 1] += 0.1
    accel[k2:, 1] -= 0.1
    on, reason = _run(cfg, accel, np.zeros((t.size, 3)))
    assert np.all(on[t < t_init] == 0.0) and np.all(reason[t < t_init] == sel.REASON_BEFORE_INIT)
    assert on[int(t_init / DT)] == 1.0
    assert on[k1 - 1] == 1.0 and on[k1] == 0.0 and reason[k1] == sel.REASON_DISTURBANCE
    k_on = np.argmax((on == 1.0) & (t > t[k1]))
    assert abs(t[k_on] - (t[k2] + t_settle)) <= DT
    assert np.all(on[k1:k_on] == 0.0) and np.all(on[k_on:] == 1.0)
    assert np.all(reason[k_on:] == sel.REASON_ON)


def test_disabled_and_bad_config():
    cfg = sel.make_selective_cfg(enabled=False)
    on, reason = _run(cfg, np.zeros((400, 2)), np.zeros((400, 3)))
    assert np.all(on == 0.0) and np.all(reason == sel.REASON_DISABLED)
    with pytest.raises(ValueError):
        sel.make_selective_cfg(trigger="magic")
    with pytest.raises(ValueError):
        sel.make_selective_cfg(trigger="thrust")


def _wave_accel(hs, w0, m, d, n, rng):
    """Acceleration of m x'' + d x' = F_wave - Kp x - Kd x' (PD station keeping)."""
    lam, sigma = wave_spectrum_params(hs, w0, 3.3)
    phi, chol, c = discrete_wave_model(lam, w0, sigma, DT)
    _, y, _ = dlsim((phi, chol, c[None, :], np.zeros((1, 2)), DT), rng.standard_normal((n, 2)))
    force = K_WAVE * y[:, 0]
    kp, kd = 0.01 * m, 0.3 * m
    a = np.array([[0.0, 1.0], [-kp / m, -(d + kd) / m]])
    b = np.array([[0.0], [1.0 / m]])
    sysd = cont2discrete((a, b, np.eye(2), np.zeros((2, 1))), DT, method="zoh")
    _, xs = dlsim(sysd[:4] + (DT,), force)[:2]
    x, v = xs[:, 0], xs[:, 1]
    return (force - kp * x - (d + kd) * v) / m


@pytest.mark.parametrize("w0", [0.4, 0.8, 1.2])
def test_no_trigger_under_waves_alone_at_hs_7_8(w0):
    """Section 6.3.1: the 0.8 m/s^3 limits were chosen so Hs 7.8 m does not switch off."""
    n = int(600.0 / DT)
    rng = np.random.default_rng(int(w0 * 100))
    accel = np.column_stack([_wave_accel(7.8, w0, M[i], D[i], n, rng) for i in range(2)])
    on, reason = _run(sel.make_selective_cfg(), accel, np.zeros((n, 3)))
    t = np.arange(n) * DT
    assert np.all(on[t >= 10.0] == 1.0)
    assert not np.any(reason == sel.REASON_DISTURBANCE)


def test_thrust_trigger_on_a_step():
    cap = np.array([1.0e6, 1.0e6, 5.0e7])
    cfg = sel.make_selective_cfg(trigger="thrust", thrust_capacity=cap, thrust_fraction=0.2,
                                 t_settle=50.0)
    np.testing.assert_allclose(cfg[sel.C_THRUST_LIM:sel.C_THRUST_LIM + 3], 0.2 * cap)
    t = np.arange(int(300.0 / DT)) * DT
    rng = np.random.default_rng(5)
    # Wave-like oscillation below the limit, a slow ramp (integral action), and a
    # sudden 0.5-capacity surge step at 100 s lasting 40 s.
    thrust = np.zeros((t.size, 3))
    thrust[:, 0] = 0.1 * cap[0] * np.sin(0.8 * t) + 2e2 * t
    thrust[:, 2] = 0.02 * cap[2] * rng.standard_normal(t.size)
    k_on, k_off = int(100.0 / DT), int(140.0 / DT)
    thrust[k_on:k_off, 0] += 0.5 * cap[0]
    on, reason = _run(cfg, np.zeros((t.size, 2)), thrust)
    assert np.all(on[(t >= 10.0) & (t < 100.0)] == 1.0)
    assert on[k_on] == 0.0 and reason[k_on] == sel.REASON_DISTURBANCE
    # Detections end when the step has been absorbed by the slow low-pass or
    # removed; the filter is back on t_settle after the last one.
    last = np.nonzero(
        np.abs(thrust[:, 0] - _lp(thrust[:, 0], cfg[sel.C_W_THRUST_LP])) > 0.2 * cap[0]
    )[0][-1]
    k_back = np.argmax((on == 1.0) & (t > 100.0))
    assert abs(t[k_back] - (t[last] + 50.0)) <= DT


def _lp(x, w):
    """Reference first-order low-pass y[k] = y[k-1] + a (x[k] - y[k-1]), y[0] = x[0]."""
    a = 1.0 - np.exp(-w * DT)
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, x.size):
        y[k] = y[k - 1] + a * (x[k] - y[k - 1])
    return y
