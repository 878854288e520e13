"""The batched closed-loop kernel: one compiled step function for one vessel or thousands.

Everything here is pure in the sense of DESIGN.md: parameters and state arrive as
named tuples of arrays with a leading batch axis, the kernel advances the state
in place for ``nsteps`` fixed steps and returns nothing else. No clocks, no I/O.
``sim.loop`` owns copying, chunking and logging.

One step at t_k = k dt (controller sampled, plant and actuator integrated exactly
over the step with the control demand and environment held):

1. environment load tau_env(t_k): waves (2.1), step ice (5.2), varying ice
   (Section 7.1.1), test sinusoid;
2. acceleration nu_dot = M^-1 (tau + tau_env - D nu) (perfect IMU), pushed into a
   delay line of the AFF inputs (delta of (4.2));
3. reference model (first order of Section 7.1.1 or third order with limits);
4. nonlinear PID (4.6) + AFF (7.1) + acceleration feedback (Chapter 3) +
   predictive pulse (5.9);
5. metrics of Section 7.1.7 (ISE, ISO of high-pass-filtered applied thrust,
   maximum position error), accumulated online;
6. [nu; tau] advanced by the exact discretisation of M nu_dot + D nu = tau + w,
   tau_dot = (tau_c - tau)/T; tau clipped to the envelope (2.2); eta by the
   trapezoid rule with the mid-step heading.

Controller variants are not chosen by ``if`` on names: each is a set of gains
(a zero gain switches a term off), so one batch can hold every strategy.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from dpstation.control.pid import pid_force
from dpstation.signal.filters import notch_tv_step
from dpstation.signal.selective import selective_reason, selective_step
from dpstation.signal.tracker import tracker_step

#: Columns of the per-sample log written by the kernel.
LOG_COLUMNS = (
    "t",
    "north", "east", "psi",
    "u", "v", "r",
    "north_d", "east_d", "psi_d",
    "tau_c_x", "tau_c_y", "tau_c_n",
    "tau_x", "tau_y", "tau_n",
    "tau_env_x", "tau_env_y", "tau_env_n",
    "tau_ff_x", "tau_ff_y", "tau_ff_n",
    "tau_p_x", "tau_p_y", "tau_p_n",
    "wf_on", "wf_reason", "omega_hat",
)
LOG_UNITS = (
    "s", "m", "m", "rad", "m/s", "m/s", "rad/s", "m", "m", "rad",
    "N", "N", "N m", "N", "N", "N m", "N", "N", "N m", "N", "N", "N m", "N", "N", "N m",
    "1", "1", "rad/s",
)
NLOG = len(LOG_COLUMNS)


class Params(NamedTuple):
    """Per-row parameters (leading axis n). Built by ``sim.loop.build_params``."""

    phi: np.ndarray  # (n, 6, 6) exact transition of [nu; tau]
    gam: np.ndarray  # (n, 6, 6) input matrix for [tau_c; tau_env]
    m_inv: np.ndarray  # (n, 3, 3)
    d: np.ndarray  # (n, 3, 3)
    tau_max: np.ndarray  # (n, 3)
    tau_min: np.ndarray  # (n, 3)
    kp: np.ndarray  # (n, 3, 3)
    kd: np.ndarray  # (n, 3, 3)
    ki: np.ndarray  # (n, 3, 3)
    kp3: np.ndarray  # (n, 3)
    kd3: np.ndarray  # (n, 3)
    aff_gain: np.ndarray  # (n,) 1 = AFF on, 0 = off
    m_bar: np.ndarray  # (n, 3, 3) IMU-masked M_bar of (7.1)
    d_bar: np.ndarray  # (n, 3, 3)
    delay: np.ndarray  # (n,) int64 AFF delay in steps
    afb_km: np.ndarray  # (n, 3, 3)
    afb_c: np.ndarray  # (n, 5) biquad of h_m(s)
    ref_order: np.ndarray  # (n,) int64: 1 or 3
    ref_t: np.ndarray  # (n, 3) first-order time constants
    ref_w: np.ndarray  # (n, 3) third-order natural frequencies
    ref_zeta: np.ndarray  # (n, 3)
    ref_vmax: np.ndarray  # (n, 3)
    ref_amax: np.ndarray  # (n, 3)
    wave_phi: np.ndarray  # (n, 3, 2, 2)
    wave_chol: np.ndarray  # (n, 3, 2, 2)
    wave_c: np.ndarray  # (n, 3, 2)
    wave_gain: np.ndarray  # (n, 3)
    ice_tau: np.ndarray  # (n, 3) step load (5.1)
    ice_t: np.ndarray  # (n,) impact time
    ice_t_end: np.ndarray  # (n,) time the step load ends (inf: never, as the thesis)
    ext_tau: np.ndarray  # (n, 3) external BODY load set by the caller (e.g. the ice field)
    m: np.ndarray  # (n, 3, 3) true inertia (for the disturbance estimate w_hat)
    icev_gain: np.ndarray  # (n, 3)
    icev_offset: np.ndarray  # (n, 3)
    icev_on: np.ndarray  # (n,)
    icev_off: np.ndarray  # (n,)
    icev_phi: np.ndarray  # (n, 2, 2)
    icev_chol: np.ndarray  # (n, 2, 2)
    icev_c: np.ndarray  # (n, 2)
    sine_amp: np.ndarray  # (n, 3)
    sine_w: np.ndarray  # (n,)
    pred_tau: np.ndarray  # (n, 3) predictive pulse (5.2)
    pred_t0: np.ndarray  # (n,) pulse start t_p
    pred_t1: np.ndarray  # (n,) pulse end t_I
    aff_c: np.ndarray  # (n, 5) filter on tau_FF (Appendix D.3.2: low-pass or notch AFF)
    wf_enabled: np.ndarray  # (n,) 1 = a wave filter is configured
    wf_adaptive: np.ndarray  # (n,) 1 = notch follows the tracker, 0 = fixed w_fixed
    wf_selective: np.ndarray  # (n,) 1 = switched by Algorithm 6.2
    wf_pre: np.ndarray  # (n,) 1 = filter the controller inputs (Section 6.2.2)
    wf_post: np.ndarray  # (n,) 1 = filter the controller output
    wf_w_fixed: np.ndarray  # (n, 3) notch frequency when not adaptive [rad/s]
    wf_zeta: np.ndarray  # (n,) notch numerator damping (6.6)
    wf_q: np.ndarray  # (n,) notch quality factor (6.6)
    wf_t_init: np.ndarray  # (n,) non-selective filters switch on at this time [s]
    wf_track_input: np.ndarray  # (n, 3) tracker input per DOF: 0 = position, 1 = w_hat
    trk_cfg: np.ndarray  # (n, TRACKER_CFG_LEN)
    sel_cfg: np.ndarray  # (n, SELECTIVE_CFG_LEN)
    iso_c: np.ndarray  # (n, 5) high-pass biquad for the ISO metric
    div_limit: np.ndarray  # (n,) position error [m] beyond which a run is flagged diverged


class State(NamedTuple):
    """Per-row state (leading axis n). Advanced in place by ``run_steps``."""

    eta: np.ndarray  # (n, 3)
    nu: np.ndarray  # (n, 3)
    tau: np.ndarray  # (n, 3) applied thrust (actuator state)
    z: np.ndarray  # (n, 3) integrator (4.5)
    eta_r: np.ndarray  # (n, 3) operator setpoint
    eta_d: np.ndarray  # (n, 3) reference-model position
    v_d: np.ndarray  # (n, 3) reference-model velocity (NED)
    a_d: np.ndarray  # (n, 3) reference-model acceleration (NED)
    wave_x: np.ndarray  # (n, 3, 2)
    icev_x: np.ndarray  # (n, 3, 2)
    rng: np.ndarray  # (n,) uint64 SplitMix64 state
    buf: np.ndarray  # (n, L, 9) delay line [a(3), nu(3), tau(3)]
    afb_z: np.ndarray  # (n, 3, 2)
    iso_z: np.ndarray  # (n, 3, 2)
    ise: np.ndarray  # (n, 3)
    iso: np.ndarray  # (n, 3)
    max_pos: np.ndarray  # (n,)
    diverged: np.ndarray  # (n,) 0/1
    tau_c: np.ndarray  # (n, 3) last demand (for display)
    tau_env: np.ndarray  # (n, 3) last environment load (for display)
    tau_ff: np.ndarray  # (n, 3) last AFF term (disturbance estimate)
    aff_z: np.ndarray  # (n, 3, 2) state of the tau_FF filter
    wf_s: np.ndarray  # (n, 9, 2) notch states: e (3), nu~ (3), tau_c (3)
    trk: np.ndarray  # (n, 3, TRACKER_STATE_LEN) one tracker per DOF
    sel: np.ndarray  # (n, SELECTIVE_STATE_LEN)
    wf_on: np.ndarray  # (n,) filter in the loop this step (0/1)
    wf_reason: np.ndarray  # (n,) int: 0 on, 1 initialising, 2 disturbance, 3 disabled
    omega_hat: np.ndarray  # (n, 3) tracked wave frequency [rad/s]
    w_hat: np.ndarray  # (n, 3) disturbance estimate M a + D nu - tau (4.2), undelayed


# ------------------------------------------------------------------ random numbers


@nb.njit(cache=True)
def _splitmix64(state, i):
    """Advance row ``i``'s SplitMix64 state and return a uint64."""
    s = state[i] + np.uint64(0x9E3779B97F4A7C15)
    state[i] = s
    z = s
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True)
def _uniform(state, i):
    """Uniform in (0, 1) from the top 53 bits."""
    return ((_splitmix64(state, i) >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True)
def normal_pair(state, i):
    """Two independent standard normals (Box-Muller) from row ``i``'s stream."""
    u1 = _uniform(state, i)
    u2 = _uniform(state, i)
    r = np.sqrt(-2.0 * np.log(u1))
    return r * np.cos(2.0 * np.pi * u2), r * np.sin(2.0 * np.pi * u2)


# ------------------------------------------------------------------ small helpers


@nb.njit(cache=True)
def biquad_step(c, z, x):
    """Transposed direct form II biquad, c = [b0, b1, b2, a1, a2]; updates z in place."""
    y = c[0] * x + z[0]
    z[0] = c[1] * x - c[3] * y + z[1]
    z[1] = c[2] * x - c[4] * y
    return y


@nb.njit(cache=True)
def wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@nb.njit(cache=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@nb.njit(cache=True)
def _reference_step(p, s, i, dt):
    """Advance the reference model of row ``i`` by one step (semi-implicit Euler)."""
    if p.ref_order[i] == 1:
        for j in range(3):
            err = s.eta_r[i, j] - s.eta_d[i, j]
            if j == 2:
                err = wrap(err)
            vel = _clip(err / p.ref_t[i, j], -p.ref_vmax[i, j], p.ref_vmax[i, j])
            s.a_d[i, j] = (vel - s.v_d[i, j]) / dt
            s.v_d[i, j] = vel
            s.eta_d[i, j] += vel * dt
    else:
        # Third-order: eta_d''' + (2 zeta + 1) w eta_d'' + (2 zeta + 1) w^2 eta_d' + w^3 eta_d
        # = w^3 r, with speed and acceleration limits (Fossen 2021, Sec. 12.1).
        for j in range(3):
            w = p.ref_w[i, j]
            k = 2.0 * p.ref_zeta[i, j] + 1.0
            err = s.eta_r[i, j] - s.eta_d[i, j]
            if j == 2:
                err = wrap(err)
            jerk = w * w * w * err - k * w * w * s.v_d[i, j] - k * w * s.a_d[i, j]
            a_new = _clip(s.a_d[i, j] + jerk * dt, -p.ref_amax[i, j], p.ref_amax[i, j])
            v_new = _clip(s.v_d[i, j] + a_new * dt, -p.ref_vmax[i, j], p.ref_vmax[i, j])
            s.a_d[i, j] = a_new
            s.v_d[i, j] = v_new
            s.eta_d[i, j] += v_new * dt
    s.eta_d[i, 2] = wrap(s.eta_d[i, 2])


@nb.njit(cache=True)
def run_steps(p, s, k0, nsteps, dt, log, log_every):
    """Advance every row of ``s`` by ``nsteps`` steps of ``dt`` starting at step ``k0``.

    ``log`` is (n, nlog, NLOG); row ``r`` of the log receives the sample at step
    k0 + r * log_every. Pass a (n, 0, NLOG) array to log nothing.
    """
    n = s.eta.shape[0]
    nbuf = s.buf.shape[1]
    nlog = log.shape[1]
    e = np.zeros(3)
    nu_t = np.zeros(3)
    tau_pid = np.zeros(3)
    nudot = np.zeros(3)
    x6 = np.zeros(6)
    u6 = np.zeros(6)
    xn = np.zeros(6)
    tau_c = np.zeros(3)
    tau_ff = np.zeros(3)
    a_f = np.zeros(3)
    tau_p = np.zeros(3)
    tau_env = np.zeros(3)
    for i in range(n):
        for kk in range(nsteps):
            if s.diverged[i] != 0:
                break
            k = k0 + kk
            t = k * dt
            # 1. environment load
            for j in range(3):
                wx = s.wave_x[i, j]
                y = p.wave_c[i, j, 0] * wx[0] + p.wave_c[i, j, 1] * wx[1]
                tau_env[j] = p.wave_gain[i, j] * y + p.sine_amp[i, j] * np.sin(p.sine_w[i] * t)
                if p.ice_t[i] <= t < p.ice_t_end[i]:
                    tau_env[j] += p.ice_tau[i, j]
                tau_env[j] += p.ext_tau[i, j]
                if p.icev_on[i] <= t < p.icev_off[i]:
                    ix = s.icev_x[i, j]
                    tau_env[j] += (
                        p.icev_gain[i, j] * (p.icev_c[i, 0] * ix[0] + p.icev_c[i, 1] * ix[1])
                        + p.icev_offset[i, j]
                    )
            # 2. acceleration (perfect IMU) and the AFF delay line
            for j in range(3):
                acc = s.tau[i, j] + tau_env[j]
                for m in range(3):
                    acc -= p.d[i, j, m] * s.nu[i, m]
                x6[j] = acc
            for j in range(3):
                acc = 0.0
                for m in range(3):
                    acc += p.m_inv[i, j, m] * x6[m]
                nudot[j] = acc
            slot = k % nbuf
            for j in range(3):
                s.buf[i, slot, j] = nudot[j]
                s.buf[i, slot, 3 + j] = s.nu[i, j]
                s.buf[i, slot, 6 + j] = s.tau[i, j]
            # 3. reference model
            _reference_step(p, s, i, dt)
            # 4. control: PID (4.6) with cubic terms
            psi = s.eta[i, 2]
            psi_d = s.eta_d[i, 2]
            cd = np.cos(psi_d)
            sd = np.sin(psi_d)
            dn = s.eta[i, 0] - s.eta_d[i, 0]
            de = s.eta[i, 1] - s.eta_d[i, 1]
            e[0] = cd * dn + sd * de
            e[1] = -sd * dn + cd * de
            e[2] = wrap(psi - psi_d)
            cp = np.cos(psi)
            sp = np.sin(psi)
            nu_t[0] = s.nu[i, 0] - (cp * s.v_d[i, 0] + sp * s.v_d[i, 1])
            nu_t[1] = s.nu[i, 1] - (-sp * s.v_d[i, 0] + cp * s.v_d[i, 1])
            nu_t[2] = s.nu[i, 2] - s.v_d[i, 2]
            # disturbance estimate w_hat = M a + D nu - tau (4.2), the tracker's preferred input
            for j in range(3):
                acc = -s.tau[i, j]
                for m in range(3):
                    acc += p.m[i, j, m] * nudot[m] + p.d[i, j, m] * s.nu[i, m]
                s.w_hat[i, j] = acc
            # wave filter (Chapter 6): tracker (Alg. 6.1), switch (Alg. 6.2), notch (6.6)
            on = 0.0
            if p.wf_enabled[i] != 0:
                for j in range(3):
                    sel_in = p.wf_track_input[i, j]
                    xin = (1.0 - sel_in) * s.eta[i, j] + sel_in * s.w_hat[i, j]
                    if j == 2 and sel_in == 0.0:
                        xin = e[2]  # heading deviation: no wrap jump
                    s.omega_hat[i, j] = tracker_step(s.trk[i, j], p.trk_cfg[i], xin, t, dt)
                sw = selective_step(s.sel[i], p.sel_cfg[i], nudot[:2], s.tau[i], t, dt)
                if p.wf_selective[i] != 0:
                    on = sw
                    s.wf_reason[i] = selective_reason(s.sel[i])
                else:
                    on = 1.0 if t >= p.wf_t_init[i] else 0.0
                    s.wf_reason[i] = 0 if on > 0.0 else 1
                for j in range(3):
                    w = (p.wf_adaptive[i] * s.omega_hat[i, j]
                         + (1.0 - p.wf_adaptive[i]) * p.wf_w_fixed[i, j])
                    ef = notch_tv_step(w, p.wf_zeta[i], p.wf_q[i], dt, s.wf_s[i, j], e[j])
                    vf = notch_tv_step(w, p.wf_zeta[i], p.wf_q[i], dt, s.wf_s[i, 3 + j],
                                       nu_t[j])
                    g = on * p.wf_pre[i]
                    e[j] = g * ef + (1.0 - g) * e[j]
                    nu_t[j] = g * vf + (1.0 - g) * nu_t[j]
            else:
                s.wf_reason[i] = 3
            s.wf_on[i] = on
            pid_force(e, nu_t, s.z[i], wrap(psi - psi_d), p.kp[i], p.kp3[i], p.kd[i], p.kd3[i],
                      p.ki[i], tau_pid)
            # AFF (4.2)/(7.1) from the delayed IMU sample
            dslot = (k - p.delay[i]) % nbuf
            for j in range(3):
                acc = -s.buf[i, dslot, 6 + j]
                for m in range(3):
                    acc += p.m_bar[i, j, m] * s.buf[i, dslot, m]
                    acc += p.d_bar[i, j, m] * s.buf[i, dslot, 3 + m]
                tau_ff[j] = biquad_step(p.aff_c[i], s.aff_z[i, j], acc)
            # acceleration feedback (Chapter 3), h_m(s) then K_m
            for j in range(3):
                a_f[j] = biquad_step(p.afb_c[i], s.afb_z[i, j], nudot[j])
            # predictive pulse (5.9)
            on_p = 1.0 if (p.pred_t0[i] <= t < p.pred_t1[i]) else 0.0
            for j in range(3):
                tau_p[j] = on_p * p.pred_tau[i, j]
                acc = tau_pid[j] - p.aff_gain[i] * tau_ff[j] + tau_p[j]
                for m in range(3):
                    acc -= p.afb_km[i, j, m] * a_f[m]
                tau_c[j] = acc
            if p.wf_enabled[i] != 0:
                g = on * p.wf_post[i]
                for j in range(3):
                    w = (p.wf_adaptive[i] * s.omega_hat[i, j]
                         + (1.0 - p.wf_adaptive[i]) * p.wf_w_fixed[i, j])
                    yf = notch_tv_step(w, p.wf_zeta[i], p.wf_q[i], dt, s.wf_s[i, 6 + j],
                                       tau_c[j])
                    tau_c[j] = g * yf + (1.0 - g) * tau_c[j]
            # 5. metrics (Section 7.1.7) on the state at t_k
            en = s.eta[i, 0] - s.eta_d[i, 0]
            ee = s.eta[i, 1] - s.eta_d[i, 1]
            ep = wrap(s.eta[i, 2] - s.eta_d[i, 2])
            s.ise[i, 0] += en * en * dt
            s.ise[i, 1] += ee * ee * dt
            s.ise[i, 2] += ep * ep * dt
            for j in range(3):
                hp = biquad_step(p.iso_c[i], s.iso_z[i, j], s.tau[i, j])
                s.iso[i, j] += hp * hp * dt
            pos = np.sqrt(en * en + ee * ee)
            if pos > s.max_pos[i]:
                s.max_pos[i] = pos
            # log before the state moves on
            if nlog > 0 and kk % log_every == 0:
                r = kk // log_every
                if r < nlog:
                    row = log[i, r]
                    row[0] = t
                    for j in range(3):
                        row[1 + j] = s.eta[i, j]
                        row[4 + j] = s.nu[i, j]
                        row[7 + j] = s.eta_d[i, j]
                        row[10 + j] = tau_c[j]
                        row[13 + j] = s.tau[i, j]
                        row[16 + j] = tau_env[j]
                        row[19 + j] = tau_ff[j]
                        row[22 + j] = tau_p[j]
                    row[25] = s.wf_on[i]
                    row[26] = s.wf_reason[i]
                    row[27] = s.omega_hat[i, 0]
            for j in range(3):
                s.tau_c[i, j] = tau_c[j]
                s.tau_env[i, j] = tau_env[j]
                s.tau_ff[i, j] = tau_ff[j]
            # integrator (4.5), forward Euler at the control rate
            for j in range(3):
                s.z[i, j] += e[j] * dt
            # 6. plant + actuator, exact over the step
            for j in range(3):
                x6[j] = s.nu[i, j]
                x6[3 + j] = s.tau[i, j]
                u6[j] = tau_c[j]
                u6[3 + j] = tau_env[j]
            for a in range(6):
                acc = 0.0
                for b in range(6):
                    acc += p.phi[i, a, b] * x6[b] + p.gam[i, a, b] * u6[b]
                xn[a] = acc
            r0 = s.nu[i, 2]
            psi_mid = psi + 0.25 * (r0 + xn[2]) * dt
            cm = np.cos(psi_mid)
            sm = np.sin(psi_mid)
            ua = 0.5 * (s.nu[i, 0] + xn[0])
            va = 0.5 * (s.nu[i, 1] + xn[1])
            ra = 0.5 * (r0 + xn[2])
            s.eta[i, 0] += (cm * ua - sm * va) * dt
            s.eta[i, 1] += (sm * ua + cm * va) * dt
            s.eta[i, 2] = wrap(s.eta[i, 2] + ra * dt)
            for j in range(3):
                s.nu[i, j] = xn[j]
                s.tau[i, j] = _clip(xn[3 + j], p.tau_min[i, j], p.tau_max[i, j])
            # 7. noise processes advance
            for j in range(3):
                n1, n2 = normal_pair(s.rng, i)
                wx = s.wave_x[i, j]
                w0 = p.wave_phi[i, j, 0, 0] * wx[0] + p.wave_phi[i, j, 0, 1] * wx[1]
                w1 = p.wave_phi[i, j, 1, 0] * wx[0] + p.wave_phi[i, j, 1, 1] * wx[1]
                wx[0] = w0 + p.wave_chol[i, j, 0, 0] * n1
                wx[1] = w1 + p.wave_chol[i, j, 1, 0] * n1 + p.wave_chol[i, j, 1, 1] * n2
            for j in range(3):
                n1, n2 = normal_pair(s.rng, i)
                ix = s.icev_x[i, j]
                x0 = p.icev_phi[i, 0, 0] * ix[0] + p.icev_phi[i, 0, 1] * ix[1]
                x1 = p.icev_phi[i, 1, 0] * ix[0] + p.icev_phi[i, 1, 1] * ix[1]
                ix[0] = x0 + p.icev_chol[i, 0, 0] * n1
                ix[1] = x1 + p.icev_chol[i, 1, 0] * n1 + p.icev_chol[i, 1, 1] * n2
            # divergence guard: flag, keep the numbers, stop this row
            if not (np.isfinite(s.eta[i, 0]) and np.isfinite(s.eta[i, 1])) or pos > p.div_limit[i]:
                s.diverged[i] = 1
