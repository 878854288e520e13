"""The pulse laws of ``control.predictive`` against scipy's simulation of the idealised loop.

A free mass M, a first-order actuator (2.1) with time constant T, and an ideal AFF that
returns the ice load delayed by delta: ``M x'' = f + w``, ``T f' = u - f``,
``u = -w(t - delta) + tau_p(t)``. ``scipy.signal.lsim`` integrates it (the reference); the
laws must leave the vessel with no velocity (net impulse zero) and, for the pair, where it
started (first moment zero).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from dpstation.control.predictive import (
    pair_amplitude,
    push_direction,
    step_pulse_force,
)

M, T, DELTA, DT = 8.2831e6, 10.0, 0.1, 0.01
SYS = signal.StateSpace(
    np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / M], [0.0, 0.0, -1.0 / T]]),
    np.array([[0.0, 0.0], [0.0, 1.0 / M], [1.0 / T, 0.0]]),
    np.eye(3), np.zeros((3, 2)),
)


def _run(w: np.ndarray, tau_p: np.ndarray, t: np.ndarray) -> np.ndarray:
    lag = int(round(DELTA / DT))
    w_delayed = np.concatenate([np.zeros(lag), w[:-lag]])
    u = -w_delayed + tau_p
    _, _, x = signal.lsim(SYS, np.column_stack([u, w]), t, interp=False)
    return x  # columns: position, velocity, thrust


def test_pair_cancels_the_aff_lag_for_an_impulse():
    t = np.arange(0.0, 400.0, DT)
    t_i, j, gamma = 100.0, 1.2e6, 10.0
    w = np.where((t >= t_i) & (t < t_i + 0.8), -j / 0.8, 0.0)  # floe pushes to -y
    tau_1 = pair_amplitude(j, np.array([0.0, -1.0]), np.array([0.0, 9.6]),
                           np.array([T, T, T]), DELTA, gamma)
    assert tau_1[1] > 0  # the lead pushes toward the floe
    y1 = tau_1[1]
    pair = np.where((t >= t_i - gamma) & (t < t_i), y1, 0.0) - np.where(
        (t >= t_i) & (t < t_i + gamma), y1, 0.0)
    x0 = _run(w, np.zeros_like(t), t)
    x1 = _run(w, pair, t)
    # without the pair: the vessel stops J (T + delta) / M away (the AFF's lagged answer)
    drift = -j * (T + DELTA) / M
    assert x0[-1, 0] == pytest.approx(drift, rel=1e-3)
    assert abs(x0[-1, 1]) < 1e-6
    # with the pair (zero net impulse, first moment -J (T + delta)) it returns to the start;
    # the final position does not depend on where the contact lies relative to the pair
    assert abs(x1[-1, 1]) < 1e-6
    assert abs(x1[-1, 0]) < 1e-3 * abs(drift)
    ise0 = np.sum(x0[:, 0] ** 2) * DT
    ise1 = np.sum(x1[:, 0] ** 2) * DT
    assert ise1 < 0.05 * ise0


def test_single_pulse_supplies_the_impulse_a_step_load_misses():
    t = np.arange(0.0, 400.0, DT)
    t_i, f_i, gamma = 100.0, 4.0e4, 2.5
    w = np.where(t >= t_i, -f_i, 0.0)
    f_p = step_pulse_force(f_i, T, DELTA, gamma)
    assert f_p == pytest.approx(4.04 * f_i)
    pulse = np.where((t >= t_i - gamma) & (t < t_i), f_p, 0.0)
    x0 = _run(w, np.zeros_like(t), t)
    x1 = _run(w, pulse, t)
    assert x0[-1, 1] == pytest.approx(-f_i * (T + DELTA) / M, rel=1e-3)  # missed impulse
    assert abs(x1[-1, 1]) < 1e-3 * abs(x0[-1, 1])  # the pulse supplied it


def test_pair_amplitude_scales_per_dof_and_points_against_the_push():
    n = np.array([0.6, -0.8])
    r = np.array([30.0, 9.6])
    d = push_direction(n, r)
    assert d == pytest.approx([0.6, -0.8, 30.0 * -0.8 - 9.6 * 0.6])
    tau = pair_amplitude(1e6, n, r, np.array([10.0, 12.0, 8.0]), 0.1, 5.0)
    assert tau == pytest.approx(-1e6 / 25.0 * np.array([10.1, 12.1, 8.1]) * d)
    with pytest.raises(ValueError):
        pair_amplitude(1e6, n, r, np.ones(3), 0.1, 0.0)
