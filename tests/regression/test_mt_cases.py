"""Section 7.2 with per-thruster allocation in the loop (Table 7.2.1's qualitative result)."""

import numpy as np
import pytest

from dpstation.sim.loop import rows_for, simulate
from dpstation.sim.scenario import load_scenario
from tests.conftest import SCENARIOS


@pytest.mark.parametrize("case", ["mt_case1_sideways", "mt_case2_headon",
                                  "mt_case3_position_change"])
def test_aff_beats_pid_with_allocation_on(case):
    scn = load_scenario(SCENARIOS / f"{case}.toml")
    rows = [r for r in rows_for(scn) if r.strategy.name in ("PID", "AFF")]
    r = simulate(rows)
    pid, aff = r.names().index("PID"), r.names().index("AFF")
    assert not r.diverged.any()
    assert (r.ise[aff] < r.ise[pid]).all(), (r.ise[aff], r.ise[pid])


def test_failed_thruster_gets_no_thrust_and_position_is_kept():
    fail = 'actuator.failures=[{thruster="bow_azimuth", time=150.0}]'
    scn = load_scenario(SCENARIOS / "mt_case1_sideways.toml", ["duration=300", fail])
    rows = [r for r in rows_for(scn) if r.strategy.name == "AFF"]
    r = simulate(rows, log=True)
    s = r.final_state
    # the log marks the failure (bit 1 = bow_azimuth) from 150 s on, and its thrust is zero
    from dpstation.sim.kernel import LOG_COLUMNS

    log = r.log[0]
    t, failed = log[:, 0], log[:, LOG_COLUMNS.index("thr_failed")]
    assert (failed[t < 150.0] == 0).all() and (failed[t > 150.1] == 2).all()
    assert (log[t > 150.1, LOG_COLUMNS.index("thr_bow_azimuth")] == 0.0).all()
    assert s.thr_mask[0, 1] == 0.0 and s.thr_force[0, 1] == 0.0
    assert np.all(s.thr_mask[0, [0, 2, 3, 4]] == 1.0)
    assert r.max_pos_error[0] < 5.0
