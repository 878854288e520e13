"""Predictive feedforward for impulsive floe impacts: the lead of the AFF's response.

The thesis' pulse (5.9) applies ``tau_p(F_p, theta_p)`` on ``[t_I - gamma_t, t_I)``
against a *step* load that stays on after ``t_I``. A free floe that strikes the hull
and bounces delivers an *impulse* instead, ``J = int tau_ice dt`` over a contact far
shorter than the thrust lag. What the predictive command should add follows from
what the AFF (4.2)/(7.1) already does:

- The AFF returns the measured disturbance, ``tau_c = ... - w_hat(t - delta)``, and the
  actuator (2.1) lags it by ``T``. After an impulse ``J`` at ``t_I`` its thrust is
  ``(J / T) exp(-(t - t_I - delta) / T)``: the *whole* impulse comes back, only late,
  its centroid ``T + delta`` after ``t_I``. The vessel meanwhile drifts; for a free
  mass ``M`` the net displacement is ``-J (T + delta) / M`` (zero net impulse, first
  moment ``J (T + delta)`` about ``t_I``: ``x(inf) = -(1/M) int t f(t) dt``).
- A single pulse (5.9) before an impulse adds its own impulse ``F_p gamma_t``, which the
  AFF does not see (the pulse is a known input) and nothing but the slow PID removes.
  For a step load the same argument gives the thesis' result: there the AFF's lagged
  response *misses* the impulse ``F_I (T + delta)``, and a single pulse that supplies
  it, ``F_p gamma_t = F_I (T + delta)``, is what helps (:func:`step_pulse_force`).
- For an impulse the predictive command must therefore carry **no net impulse** and
  cancel the first moment ``J (T + delta)``: the pulse pair

  ``tau_p(t) = +tau_1`` on ``[t_I - gamma_t, t_I)``, ``-tau_1`` on ``[t_I, t_I + gamma_t)``

  has zero impulse and first moment ``-tau_1 gamma_t^2`` about ``t_I``; a first-order
  lag keeps both (it shifts the centroid of each half by ``T``), so

  ``tau_1 = J (T + delta) / gamma_t^2 [n_x, n_y, (r_I,CG x n)_z]``  (per DOF with its
  ``T_j``)

  opposite to the ice's push ``J [n, r x n]`` moves the counter-thrust's centroid back to
  ``t_I``: the vessel ends where it started and its excursion is bounded
  (:func:`pair_amplitude`). The first half is the thesis' pulse (5.9), directed by the
  predicted contact normal and point; the second half hands back the impulse of the
  first, once the AFF has begun to answer the floe.

No constant here is fitted: ``T`` is the actuator time constant of (2.1), ``delta`` the
AFF's measurement delay, ``J`` comes from the contact model of
:func:`dpstation.estimation.impact.contact_impulse` (the ice field's own impulse law),
and ``gamma_t`` is a free choice (``gamma_t = T`` by default: the half length over which
the thrust can build up).
"""

from __future__ import annotations

import numpy as np


def push_direction(normal: np.ndarray, r_cg: np.ndarray) -> np.ndarray:
    """Generalised direction ``[n_x, n_y, (r x n)_z]`` of a unit force ``n`` at ``r``.

    The moment is ``N = x Y - y X`` about CG, Eqs. (5.6)-(5.7).

    Parameters
    ----------
    normal : (2,) unit BODY direction of the force [-].
    r_cg : (2,) BODY point of application relative to CG [m].

    Returns
    -------
    (3,) ``[n_x, n_y, r_x n_y - r_y n_x]`` [-, -, m].
    """
    n = np.asarray(normal, dtype=float)
    r = np.asarray(r_cg, dtype=float)
    return np.array([n[0], n[1], r[0] * n[1] - r[1] * n[0]])


def pair_amplitude(
    impulse: float, normal: np.ndarray, r_cg: np.ndarray, lag: np.ndarray, delay: float,
    gamma_t: float,
) -> np.ndarray:
    """Amplitude ``tau_1`` of the lead half of the impulse-neutral pulse pair.

    ``tau_1 = -J (T_j + delta) / gamma_t^2 [n_x, n_y, (r x n)_z]_j`` (see the module
    docstring): the ice pushes the hull with ``J`` along ``n`` at ``r_I,CG``, and the pair
    ``+tau_1`` on ``[t_I - gamma_t, t_I)``, ``-tau_1`` on ``[t_I, t_I + gamma_t)`` cancels
    the first moment ``J (T + delta)`` of the AFF's lagged answer.

    Parameters
    ----------
    impulse : predicted contact impulse J >= 0 [N s].
    normal : (2,) unit BODY direction in which the floe pushes the hull [-].
    r_cg : (2,) BODY contact point relative to CG [m].
    lag : (3,) actuator time constants T of Eq. (2.1) [s].
    delay : AFF measurement delay delta [s].
    gamma_t : half length of the pair [s] (> 0).

    Returns
    -------
    (3,) ``[X, Y, N]`` of the lead half [N, N, N m].
    """
    if gamma_t <= 0:
        raise ValueError("gamma_t must be positive")
    lag = np.asarray(lag, dtype=float)
    return -impulse * (lag + delay) / gamma_t**2 * push_direction(normal, r_cg)


def step_pulse_force(force: float, lag: float, delay: float, gamma_t: float) -> float:
    """Single-pulse magnitude ``F_p = F_I (T + delta) / gamma_t`` for a *step* load (5.9).

    The AFF's lagged answer to a step ``F_I`` at ``t_I`` misses the impulse
    ``F_I (T + delta)``; a pulse on ``[t_I - gamma_t, t_I)`` that supplies it has this
    magnitude (``4.04 F_I`` for the thesis' ``gamma_t = 2.5 s``, T = 10 s, delta = 0.1 s).
    """
    if gamma_t <= 0:
        raise ValueError("gamma_t must be positive")
    return force * (lag + delay) / gamma_t
