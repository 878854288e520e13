"""Tracked mode of the predictive feedforward: ice field -> radar -> tracker -> prediction -> pulse.

The thesis tested its predictive pulse (5.9) with the impact known in advance
("oracle" mode, ``sim.loop`` / ``reports.sweeps``). Here the impact is predicted
the way Chapter 5 and its future work describe: floes drift in NED in a pymunk
ice field (``environment.ice_field``), a 360-degree radar at CO sees the closest
point of each floe (``sensors.radar``), a multi-target tracker estimates their
positions and velocities (``estimation.floe_tracker``), and Algorithm 5.2.1
generalised to NED tracks (``estimation.impact``) predicts where and when each
will hit. The earliest predicted impact within ``horizon`` sets the pulse:
F_p = gamma_f F_I at the predicted angle and point of impact, on
[t_I - gamma_t, t_I). F_I comes from the floe's mass (an ice observation system
identifies floes, Section 5.1; we take the mass of the floe nearest the track,
times a configurable estimate error) and its speed along the hull normal, by the
momentum model of ``estimation.impact.impact_force``.

The ice field is stateful and single-vessel, so each run is stepped here one
control step at a time with the field's load as the kernel's external force.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dpstation.environment.ice_field import IceField, IceFieldConfig
from dpstation.estimation.floe_tracker import (
    TrackerConfig,
    TrackerState,
    track_report,
    tracker_update,
)
from dpstation.estimation.impact import impact_force, predict_impacts_ned, predictive_force
from dpstation.model.hull import HullGeometry
from dpstation.sensors.radar import Detections, RadarConfig, RadarState, radar_step
from dpstation.sim import kernel
from dpstation.sim.loop import Row, build_params, initial_state, thruster_model


@dataclass(frozen=True)
class Floe:
    """A floe placed on purpose (e.g. on collision course): regular polygon."""

    north: float
    east: float
    diameter: float
    v_north: float
    v_east: float
    sides: int = 8


@dataclass(frozen=True)
class TrackedConfig:
    """Ice, sensing and prediction settings of a tracked-mode run."""

    ice: IceFieldConfig = field(default_factory=IceFieldConfig)
    floes: tuple[Floe, ...] = ()
    radar: RadarConfig = field(default_factory=RadarConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    predictive: bool = True
    apply: bool = True  # False: plan and record pulses but do not apply them (evaluation)
    gamma_t: float = 2.5  # s, Section 5.4
    gamma_f: float = 2.25  # Section 5.4
    horizon: float = 30.0  # s: impacts further ahead are not acted on
    contact_time: float = 1.0  # s, momentum model of the force estimate
    mass_error: float = 0.0  # relative error of the observed floe mass
    seed: int = 0


@dataclass
class TrackedResult:
    ise: np.ndarray  # (3,)
    max_pos_error: float
    log: np.ndarray  # (nlog, NLOG)
    pulses: list[tuple[float, float, np.ndarray]]  # (t_p, t_I, tau_p) as last set per impact
    predictions: int  # radar turns that produced an impact prediction


def _polygon(d: float, sides: int) -> np.ndarray:
    ang = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    r = d / 2.0 / np.sqrt(0.5 * sides * np.sin(2 * np.pi / sides) / np.pi)  # equal area
    return np.column_stack([r * np.cos(ang), r * np.sin(ang)])


def run_tracked(row: Row, cfg: TrackedConfig) -> TrackedResult:
    """Run one (scenario, strategy) with the ice field and, if enabled, the tracked pulse."""
    scn = row.scenario
    dt = scn.dt
    nsteps = int(round(scn.duration / dt))
    every = max(1, int(round(scn.log_interval / dt)))
    p = build_params([row])
    s = initial_state([row], p)
    tp, ap = thruster_model()
    hull = HullGeometry()
    ice = IceField(cfg.ice, hull, eta0=s.eta[0].copy())
    for f in cfg.floes:
        ice.add_floe(_polygon(f.diameter, f.sides), np.array([f.north, f.east]),
                     velocity=np.array([f.v_north, f.v_east]))
    radar_state, tracks, scan_buf = RadarState(), TrackerState(), []
    rng = np.random.default_rng(cfg.seed)
    log = np.zeros((1, (nsteps + every - 1) // every, kernel.NLOG))
    one = np.zeros((1, 1, kernel.NLOG))
    none = np.zeros((1, 0, kernel.NLOG))
    pulses: list[tuple[float, float, np.ndarray]] = []
    predictions = 0
    for k in range(nsteps):
        t = k * dt
        eta, nu = s.eta[0].copy(), s.nu[0].copy()
        snap = ice.floes()
        scan = radar_state.scan
        radar_state, det = radar_step(radar_state, cfg.radar, eta, snap, t, dt, rng)
        scan_buf.append(det)
        if radar_state.scan != scan:  # a turn completed: track, predict, set the pulse
            tracks = tracker_update(tracks, Detections.concat(scan_buf), t + dt, cfg.tracker)
            scan_buf = []
            # re-plan every turn until the pulse has started: predictions sharpen as the
            # floe closes in; a running pulse is never changed
            running = p.pred_t0[0] <= t + dt < p.pred_t1[0]
            if cfg.predictive and not running:
                pulse = _plan_pulse(tracks, snap, eta, t + dt, hull, cfg)
                if pulse is not None:
                    predictions += 1
                    t0, t1, tau = pulse
                    if t0 > t + dt:  # still in time to act
                        p.pred_tau[0] = tau if cfg.apply else 0.0
                        p.pred_t0[0], p.pred_t1[0] = t0, t1
                        if pulses and pulses[-1][0] > t:  # replaces a plan not yet started
                            pulses[-1] = pulse
                        else:
                            pulses.append(pulse)
                elif p.pred_t0[0] > t + dt:  # the predicted impact went away: cancel
                    p.pred_t0[0] = p.pred_t1[0] = np.inf
                    if pulses and pulses[-1][0] > t:
                        pulses.pop()
        p.ext_tau[0] = ice.step(eta, nu, dt)
        if k % every == 0:
            kernel.run_steps(p, s, k, 1, dt, one, 1, ap, tp)
            log[0, k // every] = one[0, 0]
        else:
            kernel.run_steps(p, s, k, 1, dt, none, 1, ap, tp)
    return TrackedResult(ise=s.ise[0].copy(), max_pos_error=float(s.max_pos[0]), log=log[0],
                         pulses=pulses, predictions=predictions)


def _plan_pulse(tracks: TrackerState, snap, eta: np.ndarray, t: float, hull: HullGeometry,
                cfg: TrackedConfig):
    """The pulse for the earliest predicted impact within the horizon, or None.

    Each confirmed track is matched to the observed floe nearest to it (position, outline
    and mass from the ice observation system, Section 5.1); every vertex of that outline
    is moved with the track's velocity through Algorithm 5.2.1 (generalised, NED), and the
    earliest vertex to reach the hull gives t_I, the point and the angle of impact.
    """
    rep = track_report(tracks, t)
    best = None
    for i in range(len(rep.ids)):
        j = int(np.argmin(np.hypot(*(snap.positions - rep.position[i]).T)))
        verts = snap.vertices[j, : int(snap.n_vertices[j])]
        vel = np.broadcast_to(rep.velocity[i], verts.shape)
        pred = predict_impacts_ned(eta, verts, vel, hull)
        hit = pred.hit & (pred.t_impact < cfg.horizon)
        if not np.any(hit):
            continue
        v = int(np.argmin(np.where(hit, pred.t_impact, np.inf)))
        if best is None or pred.t_impact[v] < best[0]:
            best = (float(pred.t_impact[v]), j, pred, v)
    if best is None or best[0] <= cfg.gamma_t:
        return None
    t_hit, j, pred, v = best
    mass = snap.masses[j] * (1.0 + cfg.mass_error)
    f_i = float(impact_force(np.array(mass), np.array(abs(pred.u_normal[v])),
                             contact_time=cfg.contact_time))
    tau = predictive_force(np.array(cfg.gamma_f * f_i), np.array(pred.theta_aoi[v]),
                           np.asarray(pred.r_cg[v]))
    t_i = t + t_hit
    return t_i - cfg.gamma_t, t_i, np.asarray(tau, dtype=float).reshape(3)
