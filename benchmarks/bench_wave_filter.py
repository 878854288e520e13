"""Cost of the wave-filter chain in the batched loop (issue 3: at most +30 %).

Case 3 (PID+AFF, waves, varying ice), batch of 256, with the filter off and with the
selective adaptive notch (three trackers, the switch and nine notches per vessel).

    python benchmarks/bench_wave_filter.py
"""

from __future__ import annotations

import time
from pathlib import Path

from dpstation.sim.loop import Row, simulate
from dpstation.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def rate(mode: str, n: int = 256, repeat: int = 3) -> float:
    scn = load_scenario(ROOT / "scenarios" / "case3_varying_ice.toml",
                        [f'wave_filter.mode="{mode}"'])
    aff = next(s for s in scn.strategies if s.name == "AFF")
    rows = [Row(scn, aff, seed) for seed in range(n)]
    simulate(rows[:1])
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        simulate(rows)
        best = min(best, time.perf_counter() - t0)
    return n * scn.duration / best


def main() -> None:
    off = rate("off")
    sel = rate("selective")
    print(f"filter off      : {off:12,.0f} simulated s per wall s")
    print(f"selective notch : {sel:12,.0f} simulated s per wall s")
    print(f"overhead        : {100 * (off / sel - 1):6.1f} %")


if __name__ == "__main__":
    main()
