"""Real-time factor of the ice field with the vessel, at the loop's control step.

Prints simulated seconds per wall-clock second for ~300 floes with the hull
holding station (slow surge/yaw motion), step dt = 0.05 s, and the cost of a
radar step and a tracker scan on the same field. Run:

    python benchmarks/bench_ice_field.py [--floes-target 300] [--seconds 60]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from dpstation.environment.ice_field import IceField, IceFieldConfig
from dpstation.estimation.floe_tracker import TrackerConfig, TrackerState, tracker_update
from dpstation.model.hull import HullGeometry
from dpstation.sensors.radar import Detections, RadarConfig, RadarState, radar_step


def half_size_for(n: int, cfg: IceFieldConfig) -> float:
    """Domain half size that holds about n floes at the configured concentration."""
    mu = cfg.diameter_mean
    mean_area = math.pi / 4 * (mu**2 + cfg.diameter_std**2)
    return 0.5 * math.sqrt(n * mean_area / cfg.concentration)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--floes-target", type=int, default=300)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--concentration", type=float, default=0.35)
    ap.add_argument("--substeps", type=int, default=1)
    args = ap.parse_args()
    base = IceFieldConfig(concentration=args.concentration, substeps=args.substeps)
    L = half_size_for(args.floes_target, base)
    cfg = IceFieldConfig(concentration=args.concentration, substeps=args.substeps,
                         domain_half_size=L, seed=1)
    hull = HullGeometry()
    t0 = time.perf_counter()
    field = IceField(cfg, hull)
    t_gen = time.perf_counter() - t0
    n = len(field.floes().ids)
    dt = 0.05
    steps = int(args.seconds / dt)
    eta, nu = np.zeros(3), np.zeros(3)
    peak = np.zeros(3)
    contact_steps = 0
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * dt
        nu = np.array([0.05 * math.sin(0.1 * t), 0.0, 0.002 * math.cos(0.05 * t)])
        tau = field.step(eta, nu, dt)
        eta = eta + dt * np.array([nu[0] * math.cos(eta[2]), nu[0] * math.sin(eta[2]), nu[2]])
        peak = np.maximum(peak, np.abs(tau))
        contact_steps += bool(np.any(tau != 0))
    wall = time.perf_counter() - t0
    print(f"floes: {n}, domain half size {L:.0f} m, concentration {cfg.concentration}, "
          f"substeps {cfg.substeps}, generation {t_gen:.2f} s")
    print(f"ice field + hull: {steps} steps of {dt} s in {wall:.2f} s -> "
          f"{steps * dt / wall:.1f} x real time ({1e3 * wall / steps:.2f} ms/step)")
    print(f"steps with contact: {contact_steps}, peak |tau| {peak}")

    rcfg, tcfg = RadarConfig(), TrackerConfig()
    rng = np.random.default_rng(0)
    rs, ts, buf = RadarState(), TrackerState(), []
    snap = field.floes()
    t0 = time.perf_counter()
    nsteps = int(10 * rcfg.period / dt)
    t_track = 0.0
    for k in range(nsteps):
        scan = rs.scan
        rs, d = radar_step(rs, rcfg, eta, snap, k * dt, dt, rng)
        buf.append(d)
        if rs.scan != scan:
            t1 = time.perf_counter()
            ts = tracker_update(ts, Detections.concat(buf), (k + 1) * dt, tcfg)
            t_track += time.perf_counter() - t1
            buf = []
    wall = time.perf_counter() - t0
    print(f"radar: {1e3 * (wall - t_track) / nsteps:.3f} ms/step; tracker: "
          f"{1e3 * t_track / 10:.1f} ms/scan with {len(ts.ids)} tracks")


if __name__ == "__main__":
    main()
