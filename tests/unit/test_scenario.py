"""Scenario files: every shipped file loads; bad input is refused with file and key named."""

import math

import pytest

from dpstation.sim.scenario import ScenarioError, load_scenario, scenario_from_dict
from tests.conftest import SCENARIOS

BASE = {"name": "x", "strategies": [{"name": "PID"}]}


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    s = load_scenario(path)
    assert s.strategies and s.baseline in [st.name for st in s.strategies]


@pytest.mark.parametrize(
    ("patch", "fragment"),
    [
        ({"duratoin": 10.0}, "unknown key duratoin"),
        ({"duration": -5.0}, "duration: must be > 0"),
        ({"duration": "long"}, "duration: expected a number"),
        ({"dt": math.nan}, "dt: must be finite"),
        ({"waves": {"hs": math.inf}}, "waves.hs: must be finite"),
        ({"waves": {"gain": [1.0, 2.0]}}, "waves.gain: expected 3 values"),
        ({"waves": {"enabled": 1}}, "waves.enabled: expected true or false"),
        ({"reference": {"model": "fifth"}}, "reference.model: must be one of"),
        ({"seed": 1.5}, "seed: expected an integer"),
        ({"strategies": [{"name": "PID", "pid": {"wn": 0}}]}, "strategies[0].pid.wn"),
        ({"strategies": [{"name": "PID", "aff": {"delay": -0.1}}]}, "strategies[0].aff.delay"),
        ({"strategies": [{"name": "PID", "pidd": {}}]}, "unknown key strategies[0].pidd"),
        ({"strategies": []}, "at least one"),
        ({"baseline": "LQR"}, "baseline: 'LQR' is not one of the strategies"),
        ({"ice": {"varying": {"enabled": True, "t_on": 5.0, "t_off": 1.0}}},
         "ice.varying.t_off"),
    ],
)
def test_bad_input_names_the_key_and_file(patch, fragment):
    data = {**BASE, **patch}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data, "my.toml")
    msg = str(exc.value)
    assert msg.startswith("my.toml: ")
    assert fragment in msg


def test_overrides_are_validated_like_the_file(tmp_path):
    p = SCENARIOS / "case1_sideways.toml"
    s = load_scenario(p, ["waves.hs=4.0", "strategies.AFF.aff.delay=0.2", "duration=100"])
    assert s.waves.hs == 4.0 and s.duration == 100.0
    assert next(st for st in s.strategies if st.name == "AFF").aff.delay == 0.2
    with pytest.raises(ScenarioError, match="waves.hs: must be > 0"):
        load_scenario(p, ["waves.hs=-1"])
    with pytest.raises(ScenarioError, match="no strategy named 'LQR'"):
        load_scenario(p, ["strategies.LQR.aff.delay=0.2"])
    with pytest.raises(ScenarioError, match="nan"):
        load_scenario(p, ["waves.w0=nan"])


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load_scenario(bad)
