"""Property of Section 4.1.2: with w = 0 and Ki = 0, V of (4.14) never increases.

The closed loop of each DOF, M nu_dot + D nu = tau_PD with e_dot = nu (psi = psi_d = 0),
is integrated with a tight-tolerance ODE solver; tau_PD is our compiled control law,
so the property checks the implementation of (4.31) against the theory of (4.36).
"""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from dpstation.control.pid import chapter7_gains, pid_force
from dpstation.model.vessel import D_THESIS, M_THESIS

GAINS = chapter7_gains(M_THESIS, D_THESIS, wn=0.1, zeta=1.5, ki_wn=0.0, gamma_p=0.2,
                       gamma_d=5.0)


def _closed_loop(dof: int, cubic_damping: bool):
    m, d = M_THESIS[dof, dof], D_THESIS[dof, dof]
    kp = np.zeros((3, 3))
    kd = np.zeros((3, 3))
    kp[dof, dof], kd[dof, dof] = GAINS.kp[dof, dof], GAINS.kd[dof, dof]
    kp3 = np.zeros(3)
    kd3 = np.zeros(3)
    kp3[dof] = GAINS.kp3[dof]
    kd3[dof] = GAINS.kd3[dof] if cubic_damping else 0.0
    ki = np.zeros((3, 3))
    e3, nu3, z3, out = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)

    def rhs(_t, x):
        e3[dof], nu3[dof] = x[0], x[1]
        pid_force(e3, nu3, z3, 0.0, kp, kp3, kd, kd3, ki, out)
        return [x[1], (out[dof] - d * x[1]) / m]

    return rhs, m, kp[dof, dof], kp3[dof]


@settings(max_examples=30, deadline=None)
@given(
    dof=st.sampled_from([0, 1, 2]),
    e0=st.floats(-30.0, 30.0),
    nu0=st.floats(-2.0, 2.0),
    cubic_damping=st.booleans(),
)
def test_lyapunov_never_increases_and_state_converges(dof, e0, nu0, cubic_damping):
    assume(abs(e0) + abs(nu0) > 1e-2)  # below that, V sits at the solver's absolute tolerance
    if dof == 2:  # heading: radians
        e0, nu0 = e0 / 30.0, nu0 / 30.0
    rhs, m, kp, kp3 = _closed_loop(dof, cubic_damping)
    t = np.linspace(0.0, 600.0, 3001)
    sol = solve_ivp(rhs, (0.0, 600.0), [e0, nu0], t_eval=t, method="LSODA", rtol=1e-10,
                    atol=1e-12)
    assert sol.success
    e, nu = sol.y[0], sol.y[1]
    v = 0.5 * m * nu**2 + 0.5 * kp * e**2 + 0.25 * kp3 * e**4  # (4.14), expanded here
    dv = np.diff(v)
    # never increasing, to the integrator's tolerance relative to the initial energy
    assert np.all(dv <= 1e-8 * max(v[0], 1e-12)), dv.max()
    # and the origin attracts (GAS, Krasovskii-LaSalle): V(600 s) is a tiny part of V(0)
    assert v[-1] <= 1e-6 * v[0] + 1e-12
