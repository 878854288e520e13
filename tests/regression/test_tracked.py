"""Tracked mode: the radar -> tracker -> Algorithm 5.2.1 chain predicts a floe's impact in time."""

import math

import numpy as np
import pytest

from dpstation.environment.ice_field import IceFieldConfig
from dpstation.sim.kernel import LOG_COLUMNS
from dpstation.sim.loop import rows_for
from dpstation.sim.scenario import load_scenario
from dpstation.sim.tracked import Floe, TrackedConfig, run_tracked
from tests.conftest import SCENARIOS


@pytest.fixture(scope="module")
def planned():
    scn = load_scenario(SCENARIOS / "case1_sideways.toml",
                        ["ice.step.enabled=false", "duration=200", "log_interval=0.05"])
    row = next(r for r in rows_for(scn) if r.strategy.name == "AFF")
    ice = IceFieldConfig(concentration=0.02, drift_speed=0.5, drift_direction=1.5 * math.pi,
                         seed=3)
    big = (Floe(north=15.0, east=120.0, diameter=50.0, v_north=0.0, v_east=-0.5),)
    # plan the pulses but do not apply them, so the contact happens as without prediction
    return run_tracked(row, TrackedConfig(ice=ice, floes=big, predictive=True, apply=False))


def test_impact_predicted_before_it_happens_and_on_time(planned):
    log = planned.log
    t = log[:, 0]
    env = np.abs(log[:, LOG_COLUMNS.index("tau_env_y")])
    # the big floe's contact: the first large sway load (the wave force's std is 8e4 N)
    t_contact = t[np.argmax(env > 4e5)]
    assert planned.pulses, "no impact predicted"
    t_p, t_i, tau = planned.pulses[0]
    assert t_p < t_contact  # planned before the contact
    assert abs(t_i - t_contact) < 1.5  # predicted impact time within 1.5 s of the contact
    assert tau[1] > 0  # the pulse pushes toward the floe coming from starboard
