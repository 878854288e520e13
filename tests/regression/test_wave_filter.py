"""Chapter 6 in the closed loop: what the thesis concludes about (selective) wave filtering."""

import numpy as np
import pytest

from dpstation.reports.thesis_values import CHAPTER6_TABLES
from dpstation.sim.loop import rows_for, simulate
from dpstation.sim.scenario import load_scenario
from tests.conftest import SCENARIOS


def _ratios(name: str, overrides=()):
    scn = load_scenario(SCENARIOS / name, list(overrides))
    r = simulate(rows_for(scn), log=True)
    base = r.names().index(scn.baseline)
    out = {n: (r.ise[i] / r.ise[base], r.iso[i] / r.iso[base], bool(r.diverged[i]), r.log[i])
           for i, n in enumerate(r.names())}
    return out


@pytest.fixture(scope="module")
def waves_only():
    return _ratios("ch6_waves_only.toml")


@pytest.mark.parametrize("name", ["selective pre", "selective post", "pre-controller",
                                  "post-controller"])
def test_waves_only_filter_cuts_thrust_and_costs_less_ise_than_the_thesis(waves_only, name):
    ise, iso, diverged, _ = waves_only[name]
    assert not diverged
    assert (iso[:2] < 0.5).all()  # surge and sway thrust ISO at least halved
    thesis_ise = np.array(CHAPTER6_TABLES["ch6_waves"]["pre-controller"][:3])
    assert (ise > 1.0).all()  # the phase lag costs some position (Section 6.2.2.1)
    assert (ise < thesis_ise).all()


def test_waves_only_selective_filter_never_switches_off(waves_only):
    log = waves_only["selective pre"][3]
    on = log[:, 25]
    t = log[:, 0]
    assert (on[t < 10.0] == 0).all() and (on[t >= 10.5] == 1).all()


def test_non_selective_filter_raises_thrust_under_ice_and_selective_does_not():
    non = _ratios("ch6_moderate_ice.toml")
    sel = _ratios("ch6_moderate_ice_selective.toml")
    for name in ("pre-controller", "post-controller"):
        assert (non[name][1][:2] > 1.0).all()  # Table 6.3.1: ISO up with ice
        assert (sel[name][1][:2] < 1.0).all()  # Table 6.3.2: ISO down
        assert (sel[name][0] < non[name][0]).all()  # and the posture suffers less


def test_selective_switch_follows_algorithm_6_2_under_ice():
    log = _ratios("ch6_moderate_ice_selective.toml")["pre-controller"][3]
    t, on, reason = log[:, 0], log[:, 25], log[:, 26]
    # off within one log sample of the ice arriving (the offset is a jerk spike) ...
    i_on = np.searchsorted(t, 150.0)
    assert on[i_on + 1] == 0 and reason[i_on + 1] == 2
    # ... and back on t_settle = 100 s after the last crossing, not before
    back = t[(t > 150.0) & (on == 1)][0]
    assert back >= 250.0


def test_extreme_ice_selective_stays_bounded_non_selective_is_worse():
    r = _ratios("ch6_extreme_ice.toml")
    for sel, non in (("pre-controller", "non-selective pre"),
                     ("post-controller", "non-selective post")):
        assert not r[sel][2]
        assert (r[sel][0] < 1.05).all()
        assert (r[non][0] > r[sel][0]).all()
