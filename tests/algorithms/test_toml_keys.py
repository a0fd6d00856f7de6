"""A typo in any TOML file the project reads is an error naming the file, the key and the
nearest valid key; every file shipped with the project reads cleanly."""

from __future__ import annotations

from pathlib import Path

import pytest

from algorithms.model import ModelError, load_vessel
from algorithms.scenario import ScenarioError, load_scenario
from daemon.config import ConfigError, load_config
from daemon.errors import UserError
from tools.commands.learn import read_truth

ROOT = Path(__file__).resolve().parents[2]
VESSEL = ROOT / "algorithms" / "vessels" / "icebreaker.toml"
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
CONFIG = ROOT / "examples" / "usv.toml"


def _edited(tmp_path: Path, source: Path, *replace: tuple[str, str], name: str = "") -> Path:
    text = source.read_text()
    for old, new in replace:
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / (name or source.name)
    path.write_text(text)
    return path


def test_every_shipped_file_reads_cleanly():
    for scenario in sorted((ROOT / "scenarios").glob("*.toml")):
        load_scenario(scenario)
    load_vessel(VESSEL)
    load_config(CONFIG)


@pytest.mark.parametrize(("replace", "line"), [
    (("[[obstacles]]", "[[obstacle]]"), "unknown key 'obstacle' (did you mean obstacles?)"),
    (("trim_duration = ", "trim_durashun = "),
     "unknown key 'trim_durashun' (did you mean trim_duration?)"),
    (("polygon = ", "polygn = "), "unknown key 'obstacles[0].polygn' (did you mean polygon?)"),
    (("goal = ", "wibble = "), "unknown key 'wibble' (valid keys: actuator, goal, "),
])
def test_scenario_typos(tmp_path, replace, line):
    path = _edited(tmp_path, SCENARIO, replace)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: {line}")


@pytest.mark.parametrize(("replace", "line"), [
    (("[limits]", "[limit]"), "unknown key 'limit' (did you mean limits?)"),
    (("du2 = ", "du22 = "), "unknown key 'plant.du22' (did you mean du2?)"),
    (("a11 = ", "a1l = "), "unknown key 'parameters.a1l' (did you mean a11?)"),
    (("process_sample_rate_hz = ", "process_sample_hz = "),
     "unknown key 'noise.process_sample_hz' (did you mean process_sample_rate_hz?)"),
    (("q_velocity", "q_velocty"), "unknown key 'control.q_velocty' (did you mean q_velocity?)"),
])
def test_vessel_typos(tmp_path, replace, line):
    path = _edited(tmp_path, VESSEL, replace)
    with pytest.raises(ModelError) as info:
        load_vessel(path)
    assert str(info.value) == f"{path}: {line}"


def test_config_typos_are_each_one_line(tmp_path):
    path = _edited(tmp_path, CONFIG, ("[compass]", "[compas]"),
                   ('protocol = "sbus"', 'protocl = "sbus"'), ("b3 = 0.01", "b33 = 0.01"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert f"{path}: unknown key 'compas' (did you mean compass?)" in lines
    assert f"{path}: unknown key 'rc.protocl' (did you mean protocol?)" in lines
    assert f"{path}: unknown key 'learning.prior_std.b33' (did you mean b3?)" in lines


def test_truth_file_typos(tmp_path):
    path = tmp_path / "truth.toml"
    path.write_text("[parameter]\nb3 = -0.1\n")
    with pytest.raises(UserError, match=r"truth.toml: unknown key 'parameter' \(did you mean "
                                        r"parameters\?\)"):
        read_truth(path, load_vessel())
