"""`usv sitl` flies only the vessel's real actuator: a scenario on the ideal one is refused
with one line, before anything starts or is deleted."""

from __future__ import annotations

from pathlib import Path

from daemon.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_sitl_refuses_a_scenario_on_the_ideal_actuator(tmp_path, capsys):
    path = tmp_path / "ideal.toml"
    path.write_text('actuator = "ideal"\n' + (ROOT / "scenarios" / "eccbaw.toml").read_text())
    model = tmp_path / "out" / "state" / "learned_model.json"
    model.parent.mkdir(parents=True)
    model.write_text("{}")
    assert main(["sitl", str(path), "--out", str(tmp_path / "out"), "--fresh"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("usv sitl: error:")
    assert 'actuator "ideal" cannot be flown in SITL' in err and str(path) in err
    assert model.exists()  # --fresh did not delete the learned model of a refused run
