"""Wall time and peak memory of the Delta = 15 predictive box (3,375 runs of 700 s).

The box of Figure 5.4.1 on scenarios/predictive_box.toml, once in one process and once
split over worker processes (every available core). Peak memory: the parent's maximum
resident set size plus, for the split run, the largest worker's times the number of
workers (an upper bound of the sum; ``ru_maxrss`` of the children is their maximum).

    python benchmarks/bench_sweep.py [--delta 15] [--workers N] [--single]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

from dpstation.reports.sweeps import _cpu_count, predictive_box
from dpstation.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _rss_mb(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--delta", type=int, default=15)
    ap.add_argument("--workers", type=int, default=_cpu_count())
    ap.add_argument("--single", action="store_true", help="also time the one-process run")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    scn = load_scenario(ROOT / "scenarios" / "predictive_box.toml")
    runs = args.delta ** 3
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    print(f"box Delta = {args.delta}: {runs} runs of {scn.duration:g} s (+1 baseline)")
    predictive_box(scn, 2, workers=1)  # compile / load the kernel cache
    results = {}
    modes = ([1] if args.single else []) + ([args.workers] if args.workers > 1 else [])
    modes = modes or [1]
    for w in modes:
        t0 = time.perf_counter()
        results[w] = predictive_box(scn, args.delta, workers=w)
        wall = time.perf_counter() - t0
        print(f"workers {w}: wall {wall:6.1f} s, "
              f"{runs * scn.duration / wall:10,.0f} simulated s per wall s")
    if len(results) == 2:
        a, b = results.values()
        same = a.ise.tobytes() == b.ise.tobytes()
        print(f"one-process and split results identical: {same}")
    parent = _rss_mb(resource.RUSAGE_SELF)
    child = _rss_mb(resource.RUSAGE_CHILDREN)
    nw = max(modes) if max(modes) > 1 else 0
    print(f"peak RSS: parent {parent:,.0f} MB, largest worker {child:,.0f} MB, "
          f"total <= {parent + nw * child:,.0f} MB")


if __name__ == "__main__":
    main()
