"""Shared fixtures: scenario paths, and a one-off compile of the closed-loop kernel.

The kernel is a numba function cached on disk; on a fresh checkout its first call
compiles for about half a minute. Doing that once per test process, before any test
runs, keeps compile time out of the tests that watch real-time behaviour (browser and
link tests) and lets their subprocesses load the cache instead of compiling again.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel() -> None:
    from dpstation.sim.live import LiveSim
    from dpstation.sim.scenario import load_scenario

    LiveSim(load_scenario(SCENARIOS / "station.toml"))  # compiles run_steps (and caches it)


@pytest.fixture
def scenario_dir() -> Path:
    return SCENARIOS
