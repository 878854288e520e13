"""Live ice sensing: radar -> floe tracker -> impact prediction, stepped with the simulation.

The chain of Chapter 5 (and of ``dpstation.sim.tracked``) as a stateful object
the live simulation owns while an ice field is on: a 360-degree radar at CO
(:mod:`dpstation.sensors.radar`) sees the closest point of each floe, the
multi-target tracker (:mod:`dpstation.estimation.floe_tracker`) keeps floe
identities, positions and velocities across radar turns, and Algorithm 5.2.1
generalised to NED tracks (:mod:`dpstation.estimation.impact`) predicts where
and when each tracked floe will hit the hull and with what force.

Cost and fidelity choices (the station runs this at up to 20x real time):

- The radar is evaluated every ``radar_dt`` (default 1.25 s, half a 2.5 s turn)
  on the floe snapshot at the start of that interval: the floe snapshot and the
  closest-point search are most of the radar's cost. A detection carries the
  snapshot time, so position and time stay consistent for the tracker; only
  *when within the interval* the beam crossed the floe is lost (the floe moves
  0.6 m in 1.25 s at 0.5 m/s). For the display, each return is given the time the
  beam passes its bearing and is shown from then for one turn (:meth:`IceSensing.returns`).
- The tracker only sees detections inside ``track_range`` of CO (default
  120 m): its association is O(tracks x detections) (about 14 ms a turn for 60
  tracks), and a floe at the fastest drift the station allows (2 m/s) covers
  the pulse horizon (30 s) plus three turns to confirmation (7.5 s) in 75 m;
  with the half hull length (45 m) that is the range. Returns beyond it are
  still reported (radar picture).
- Impacts are predicted once per radar turn, right after the tracker update,
  from the tracks at that instant; between turns the absolute impact time is
  kept, so "time to impact" counts down.

Prediction (as ``tracked._plan_pulse``, vectorised): each confirmed track is
matched to the observed floe whose outline is nearest to the tracked point (the
ice observation system of Section 5.1 gives outline and mass); every vertex of
that outline moves in a straight line with the *tracked* velocity, and the
earliest vertex to enter the hull gives the time, point and angle of impact.
The force estimate is the momentum model ``F_I = (1 + C_a) m u_n / t_c``
(:func:`dpstation.estimation.impact.impact_force`) with the normal approach
speed ``u_n`` at the impact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dpstation.environment.ice_field import FloeSnapshot
from dpstation.estimation.floe_tracker import (
    TrackerConfig,
    TrackerState,
    TrackReport,
    refer_to_centroids,
    track_report,
    tracker_update,
)
from dpstation.estimation.impact import impact_force, predict_impacts_ned
from dpstation.model.hull import HullGeometry, outline
from dpstation.sensors.radar import Detections, RadarConfig, RadarState, radar_step

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class SensingConfig:
    """Settings of the live sensing chain.

    Parameters
    ----------
    radar, tracker : radar and tracker parameters.
    radar_dt : interval between radar evaluations [s] (shorter than the radar period).
    track_range : detections farther than this from CO are not tracked [m].
    horizon : impacts further ahead are not reported [s].
    contact_time : contact duration of the force estimate [s].
    centroid_fixes : refer the tracker's fixes from the floes' closest points to their
        centroids (``floe_tracker.refer_to_centroids``): unbiased track velocities, and
        the tracks ``sim.tracked``'s pulse planning expects. The displayed returns stay
        the radar's.
    """

    radar: RadarConfig = field(default_factory=RadarConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    radar_dt: float = 1.25
    track_range: float = 120.0
    horizon: float = 60.0
    contact_time: float = 1.0
    centroid_fixes: bool = False

    def __post_init__(self) -> None:
        if not 0.0 < self.radar_dt < self.radar.period:
            raise ValueError("radar_dt must be positive and shorter than the radar period")
        if self.track_range <= 0 or self.horizon <= 0 or self.contact_time <= 0:
            raise ValueError("track_range, horizon and contact_time must be positive")


@dataclass(frozen=True)
class Impacts:
    """Predicted impacts, one row per track that will hit within the horizon, soonest first.

    Attributes
    ----------
    track_id : (n,) tracker id.
    floe_id : (n,) id of the floe the track was matched to (ice observation system).
    t : (n,) absolute simulation time of the impact [s].
    p_body : (n, 2) point of impact on the hull, BODY about CO [m] (at the prediction).
    p_ned : (n, 2) the same point in NED [m] (vessel pose at the prediction).
    theta_aoi : (n,) angle of impact, clockwise from the bow, where the ice comes from [rad].
    r_cg : (n, 2) lever arm about CG [m].
    u_normal : (n,) approach speed along the hull normal [m/s].
    force : (n,) estimated impact force F_I [N].
    """

    track_id: np.ndarray
    floe_id: np.ndarray
    t: np.ndarray
    p_body: np.ndarray
    p_ned: np.ndarray
    theta_aoi: np.ndarray
    r_cg: np.ndarray
    u_normal: np.ndarray
    force: np.ndarray

    def __len__(self) -> int:
        return len(self.track_id)

    @staticmethod
    def empty() -> Impacts:
        z, z2 = np.zeros(0), np.zeros((0, 2))
        zi = np.zeros(0, dtype=np.int64)
        return Impacts(zi, zi, z, z2, z2, z, z2, z, z)


def _boundary_distance(vertices: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distance from points ``p`` (P, 2) to padded polygon boundaries ``vertices`` (P, k, 2).

    The pairwise form of :func:`dpstation.sensors.radar.closest_points` (same padding
    convention: repeated last vertices are zero-length edges).
    """
    a = vertices
    ab = np.roll(vertices, -1, axis=1) - a
    ap = p[:, None, :] - a
    den = np.sum(ab * ab, axis=-1)
    t = np.where(den > 0, np.sum(ap * ab, axis=-1) / np.where(den > 0, den, 1.0), 0.0)
    q = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    return np.sqrt(np.min(np.sum((q - p[:, None, :]) ** 2, axis=-1), axis=1))


def nearest_centroids(points: np.ndarray, snap: FloeSnapshot) -> np.ndarray:
    """(n,) index of the floe whose centroid is nearest to each of ``points`` (n, 2)."""
    d = snap.positions[None, :, :] - np.asarray(points, dtype=float).reshape(-1, 2)[:, None, :]
    return np.argmin(d[..., 0] ** 2 + d[..., 1] ** 2, axis=1)


def match_floes(points: np.ndarray, snap: FloeSnapshot, margin: float = 5.0) -> np.ndarray:
    """Index of the floe whose outline is nearest to each point (the tracked closest point).

    Only floes whose circumcircle comes within ``margin`` of a point are measured
    exactly (distance to the outline, all candidate pairs in one batch); a point far
    from every floe gets the floe with the nearest centroid.

    Parameters
    ----------
    points : (n, 2) NED points [m].
    snap : floe snapshot.
    margin : search margin beyond a floe's circumradius [m].

    Returns
    -------
    (n,) int indices into the snapshot.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    rel = snap.vertices - snap.positions[:, None, :]
    radius = np.max(np.hypot(rel[..., 0], rel[..., 1]), axis=1)  # (m,)
    d = np.hypot(points[:, None, 0] - snap.positions[None, :, 0],
                 points[:, None, 1] - snap.positions[None, :, 1])  # (n, m)
    j = np.argmin(d, axis=1)
    ii, jj = np.nonzero(d <= radius[None, :] + margin)
    if len(ii):
        dist = _boundary_distance(snap.vertices[jj], points[ii])
        # per point, the candidate with the smallest distance (ii is sorted by point)
        order = np.lexsort((dist, ii))
        first = order[np.r_[True, ii[order][1:] != ii[order][:-1]]]
        j[ii[first]] = jj[first]
    return j


def predict_track_impacts(rep: TrackReport, snap: FloeSnapshot, eta: np.ndarray, t: float,
                          hull: HullGeometry, horizon: float,
                          contact_time: float = 1.0, centroid_tracks: bool = False) -> Impacts:
    """Impacts of the tracks in ``rep`` (all at time ``t``) on the hull at pose ``eta``.

    Parameters
    ----------
    rep : track report at ``t`` (confirmed tracks).
    snap : floe snapshot at ``t`` (outlines and masses, Section 5.1).
    eta : (3,) vessel pose at ``t``.
    t : time of the tracks and the snapshot [s].
    hull : hull geometry.
    horizon : impacts later than ``t + horizon`` are dropped [s].
    contact_time : contact duration of the force estimate [s].
    centroid_tracks : the tracks follow the floes' centroids (else their closest points):
        each is matched to the floe with the nearest centroid.

    Returns
    -------
    Impacts, soonest first.
    """
    if len(rep.ids) == 0 or len(snap.ids) == 0:
        return Impacts.empty()
    # A floe's points are all at least as far from CO as its closest point (the tracked
    # one; a centroid track is a floe radius further in), so a track farther than its
    # speed times the horizon plus the hull's reach (and a margin for the tracking error)
    # cannot hit in time.
    reach = float(np.max(np.hypot(*outline(hull).T))) + 10.0
    if centroid_tracks:
        rel = snap.vertices - snap.positions[:, None, :]
        reach += float(np.max(np.hypot(rel[..., 0], rel[..., 1])))
    dist = np.hypot(*(rep.position - np.asarray(eta[:2])).T)
    speed = np.hypot(*(rep.velocity).T)
    cand = np.flatnonzero(dist - reach <= speed * horizon)
    if not len(cand):
        return Impacts.empty()
    rep = TrackReport(*(getattr(rep, f)[cand] for f in (
        "ids", "position", "velocity", "age", "quality", "cov_trace", "confirmed")))
    n = len(cand)
    j = nearest_centroids(rep.position, snap) if centroid_tracks else match_floes(
        rep.position, snap)
    verts = snap.vertices[j]  # (n, kmax, 2), padding repeats the last vertex
    kmax = verts.shape[1]
    vel = np.repeat(rep.velocity, kmax, axis=0)
    pred = predict_impacts_ned(eta, verts.reshape(-1, 2), vel, hull)
    t_hit = np.where(pred.hit & (pred.t_impact < horizon), pred.t_impact, np.inf)
    t_hit = t_hit.reshape(n, kmax)
    v = np.argmin(t_hit, axis=1)
    best = t_hit[np.arange(n), v]
    keep = np.flatnonzero(np.isfinite(best))
    if not len(keep):
        return Impacts.empty()
    keep = keep[np.argsort(best[keep], kind="stable")]
    flat = keep * kmax + v[keep]
    p_body = pred.p_impact[flat]
    c, s = math.cos(eta[2]), math.sin(eta[2])
    p_ned = np.asarray(eta[:2]) + p_body @ np.array([[c, s], [-s, c]])
    u_n = pred.u_normal[flat]
    force = impact_force(snap.masses[j[keep]], np.abs(u_n), contact_time=contact_time)
    return Impacts(
        track_id=rep.ids[keep].astype(np.int64), floe_id=snap.ids[j[keep]].astype(np.int64),
        t=t + best[keep], p_body=p_body, p_ned=p_ned, theta_aoi=pred.theta_aoi[flat],
        r_cg=pred.r_cg[flat], u_normal=u_n, force=np.asarray(force, dtype=float),
    )


def psi_free(beam: float) -> float:
    """A beam angle in ``[0, 2 pi)`` as a bearing in ``(-pi, pi]`` (detections' convention)."""
    return beam - TWO_PI if beam > math.pi else beam


class IceSensing:
    """Radar, tracker and impact prediction of one vessel, stepped by its owner.

    Call :meth:`observe` every ``cfg.radar_dt`` of simulated time with the floe
    snapshot and vessel pose at the start of the interval. It is deterministic
    for a given seed and call sequence.

    Parameters
    ----------
    cfg : settings.
    hull : hull geometry (the one the ice field uses).
    seed : seed of the radar noise.
    t0 : simulation time of the first observation [s] (the beam starts at the bow).
    """

    def __init__(self, cfg: SensingConfig | None = None, hull: HullGeometry | None = None,
                 seed: int = 0, t0: float = 0.0) -> None:
        self.cfg = cfg or SensingConfig()
        self.hull = hull or HullGeometry()
        self.rng = np.random.default_rng(seed)
        self.radar = RadarState()
        self.tracks = TrackerState(t=float(t0))
        self.impacts = Impacts.empty()
        self.turns = 0  # completed radar turns
        self._t_beam = float(t0)  # time at which the beam had angle ``radar.beam``
        self._turn: list[Detections] = []  # detections of the current turn (tracker input)
        # (sweep times, NED points) of the returns of about the last turn
        self._recent: list[tuple[np.ndarray, np.ndarray]] = []

    @property
    def period(self) -> float:
        return self.cfg.radar.period

    def observe(self, t: float, eta: np.ndarray, snap: FloeSnapshot) -> bool:
        """Sweep the beam over ``[t, t + radar_dt)``; returns True when a turn completed.

        On a completed turn the tracker is updated with the turn's detections (at
        ``t``, the time they carry) and the impacts are predicted again.
        """
        cfg = self.cfg
        eta = np.asarray(eta, dtype=float)
        scan, b0 = self.radar.scan, self.radar.beam
        self.radar, det = radar_step(self.radar, cfg.radar, eta, snap, t, cfg.radar_dt,
                                     self.rng)
        self._t_beam = t + cfg.radar_dt
        self._recent = [(ts, p) for ts, p in self._recent if ts.max() > t - self.period]
        if len(det):
            # When within the interval the beam passed each return (for the display; the
            # tracker uses the snapshot time the detection carries).
            sweep = TWO_PI * cfg.radar_dt / self.period
            off = np.mod(det.bearing - psi_free(b0), TWO_PI)
            off = np.where(off > 0.5 * (sweep + TWO_PI), 0.0, np.minimum(off, sweep))  # noise
            self._recent.append((t + off * self.period / TWO_PI, det.position))
            near = det.range <= cfg.track_range
            if np.any(near):
                idx = np.flatnonzero(near)
                det = Detections(*(getattr(det, f)[idx] for f in (
                    "t", "range", "bearing", "position", "radar_position", "scan",
                    "truth_id")))
                self._turn.append(refer_to_centroids(det, snap) if cfg.centroid_fixes
                                  else det)
        if self.radar.scan == scan:
            return False
        self.tracks = tracker_update(self.tracks, Detections.concat(self._turn), t,
                                     cfg.tracker)
        self._turn = []
        self.turns += 1
        rep = track_report(self.tracks, t)
        self.impacts = predict_track_impacts(rep, snap, eta, t, self.hull, cfg.horizon,
                                             cfg.contact_time, cfg.centroid_fixes)
        return True

    def bearing(self, t: float | None = None) -> float:
        """Beam bearing from the bow [rad] in ``[0, 2 pi)`` at time ``t`` (default: last known)."""
        b = self.radar.beam
        if t is not None:
            b += TWO_PI * (t - self._t_beam) / self.period
        return b % TWO_PI

    def returns(self, t: float) -> np.ndarray:
        """(m, 2) NED points the beam swept over in the turn up to time ``t``.

        A return shows from the moment the beam passes it until the beam passes that
        bearing again, as on a radar display (not before: the interval's detections are
        made at its start).
        """
        if not self._recent:
            return np.zeros((0, 2))
        ts = np.concatenate([a for a, _ in self._recent])
        p = np.concatenate([b for _, b in self._recent])
        return p[(ts <= t + 1e-9) & (ts > t - self.period + 1e-9)]

    def report(self, t: float) -> TrackReport:
        """Confirmed tracks predicted to time ``t``."""
        return track_report(self.tracks, t)

    def upcoming(self, t: float) -> Impacts:
        """Predicted impacts still ahead of time ``t``."""
        im = self.impacts
        sel = np.flatnonzero(im.t > t)
        if len(sel) == len(im):
            return im
        return Impacts(*(getattr(im, f)[sel] for f in (
            "track_id", "floe_id", "t", "p_body", "p_ned", "theta_aoi", "r_cg", "u_normal",
            "force")))
