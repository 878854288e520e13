"""The command line: outputs a user relies on, and refusals that name what was wrong."""

import json

from dpstation.cli import main
from dpstation.sim.recorder import read_log_csv
from tests.conftest import SCENARIOS


def test_run_writes_logs_figures_and_json(tmp_path, capsys):
    out = tmp_path / "out"
    js = tmp_path / "m.json"
    rc = main(["run", str(SCENARIOS / "case1_sideways.toml"), "--set", "duration=260",
               "--out", str(out), "--json", str(js), "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| AFF |" in text
    pos = next(line for line in text.splitlines() if line.startswith("position ISE x + y"))
    ise = {k: v["ise"] for k, v in json.loads(js.read_text())["strategies"].items()}
    aff = (ise["AFF"][0] + ise["AFF"][1]) / (ise["PID"][0] + ise["PID"][1])
    assert f"AFF {ise['AFF'][0] + ise['AFF'][1]:.4g} ({aff:.3f})" in pos
    data = json.loads(js.read_text())
    assert data["scenario"] == "case1"
    assert set(data["strategies"]) == {"PID", "AFF", "AFF+CS", "AFF+CS+CD"}
    for m in data["strategies"].values():
        assert len(m["ise"]) == 3 and len(m["iso"]) == 3 and m["max_pos_error"] > 0
    cols, log = read_log_csv(out / "case1_aff.csv")
    assert cols[0] == "t" and "tau_y" in cols
    assert log.shape[0] == 520  # 260 s at 0.5 s
    header = (out / "case1_aff.csv").read_text().splitlines()[0]
    assert "north [m]" in header and "tau_n [N m]" in header
    assert (out / "case1_deviations.png").stat().st_size > 10_000
    assert (out / "case1_thrust.png").stat().st_size > 10_000


def test_run_refuses_bad_override(tmp_path, capsys):
    rc = main(["run", str(SCENARIOS / "case1_sideways.toml"), "--set", "waves.hs=-2",
               "--out", str(tmp_path), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "case1_sideways.toml" in err and "waves.hs" in err
    assert not any(tmp_path.iterdir())  # nothing written
