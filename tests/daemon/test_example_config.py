"""The boat's example configuration is valid and says what the daemon will do."""

from __future__ import annotations

import tomllib
from pathlib import Path

import msgspec
import pytest

from algorithms.toml_file import struct_of
from daemon.config import ConfigError, DaemonFile, load_config

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"


def test_example_config_validates_with_its_documented_values():
    cfg = load_config(EXAMPLE)
    assert cfg.compass.port == "/dev/ttyS0" and cfg.rc.protocol == "sbus"
    assert cfg.control_rate_hz == 10.0 and cfg.learning_rate_hz == 1.0
    assert cfg.actuators.backend == "sysfs" and cfg.failsafe.actions["rc_lost"] == "hold"
    assert cfg.prior_std == {"b3": 0.01}
    assert cfg.state_dir == Path("/var/lib/usv")
    assert (cfg.log_file_mb, cfg.log_budget_mb) == (32.0, 1024.0)


def test_every_problem_is_reported_at_once(tmp_path):
    text = EXAMPLE.read_text().replace('rate_hz = 10.0', 'rate_hz = 500.0').replace(
        'protocol = "sbus"', 'protocol = "pwm"').replace('stale_s = 1.0', 'stale_s = -1').replace(
        'log_budget_mb = 1024', 'log_budget_mb = 16')
    path = tmp_path / "usv.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 4
    assert any("paths.log_budget_mb = 16 (expected at least paths.log_file_mb = 32)" in line
               for line in lines)
    assert any("control.rate_hz = 500" in line for line in lines)
    assert any("rc.protocol" in line and "pwm" in line for line in lines)
    assert any("compass.stale_s" in line for line in lines)


def _enabled(tmp_path, *replacements: tuple[str, str]) -> Path:
    text = EXAMPLE.read_text().replace("enabled = false", "enabled = true")
    for old, new in replacements:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "usv.toml"
    path.write_text(text)
    return path


def test_telemetry_is_off_by_default_and_enabled_links_get_their_documented_settings(tmp_path):
    cfg = load_config(EXAMPLE)
    assert cfg.mavlink is None and cfg.zenoh is None and cfg.foxglove is None
    cfg = load_config(_enabled(tmp_path))
    assert cfg.mavlink.url == "udpout:127.0.0.1:14550" and cfg.mavlink.system_id == 1
    assert cfg.mavlink.rates_hz["ATTITUDE"] == 10.0 and cfg.mavlink.origin is None
    assert cfg.mavlink.signing_key_file is None
    assert cfg.zenoh.vehicle_id == "usv1" and cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert cfg.zenoh.connect == () and cfg.zenoh.multicast_scouting is False
    assert (cfg.foxglove.host, cfg.foxglove.port) == ("127.0.0.1", 8765)


def test_telemetry_problems_are_one_line_each(tmp_path):
    key = tmp_path / "mavlink.key"
    key.write_bytes(bytes(32))
    key.chmod(0o644)
    path = _enabled(
        tmp_path, ("# signing_key_file = \"/etc/usv/mavlink.key\"", f'signing_key_file = "{key}"'),
        ("system_id = 1 ", "system_id = 300 "), ('vehicle_id = "usv1"', 'vehicle_id = "usv/1"'),
        ('url = "udpout:127.0.0.1:14550"', 'url = "udp:14550"'),
        ('listen = ["tcp/127.0.0.1:7447"]', 'listen = ["7447"]'),
        ("ATTITUDE = 10.0", "ATTITUDE = 500.0"), ("port = 8765", "port = 87650"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 7, lines
    assert any("foxglove.port = 87650" in line for line in lines)
    assert any("mavlink.url = 'udp:14550'" in line for line in lines)
    assert any("mavlink.system_id = 300" in line for line in lines)
    assert any("mavlink.rates_hz.ATTITUDE = 500" in line for line in lines)
    assert any("mavlink.signing_key_file" in line and "chmod 600" in line for line in lines)
    assert any("zenoh.vehicle_id = 'usv/1'" in line for line in lines)
    assert any("zenoh.listen = '7447'" in line for line in lines)


EXAMPLE_ONLY = {"learning.prior_std.b3": 0.01}
"""Keys the example sets to other than their default: it shows how to free a parameter."""


def _leaves(cls: type, path: str = ""):
    """(dotted key, declared default or NODEFAULT, optional table) of every key of ``cls``."""
    for f in msgspec.structs.fields(cls):
        key = f"{path}.{f.encode_name}" if path else f.encode_name
        table = struct_of(f.type)
        if table is not None and f.default is not None:
            yield from _leaves(table, key)
        else:
            yield key, f.default, table is not None


def test_the_example_shows_every_declared_default():
    """Every key of examples/usv.toml is its declared default (the device ports, which have
    none, aside); each optional key appears commented out."""
    text, example = EXAMPLE.read_text(), tomllib.loads(EXAMPLE.read_text())
    leaves = list(_leaves(DaemonFile))
    assert len(leaves) > 80
    for key, default, table in leaves:
        *parents, leaf = key.split(".")
        section = example
        for name in parents:
            section = section.get(name, {})
        if default is msgspec.NODEFAULT:
            assert leaf in section, key
        elif key in EXAMPLE_ONLY:
            assert section[leaf] == EXAMPLE_ONLY[key]
        elif default is None:
            assert leaf not in section, key
            if parents != ["learning", "prior_std"]:
                assert (f"# [{key}]" if table else f"# {leaf} = ") in text, key
        else:
            assert section[leaf] == msgspec.json.decode(msgspec.json.encode(default)), key


def test_the_declarations_are_a_json_schema_with_their_defaults_and_bounds():
    schema = msgspec.json.schema(DaemonFile)
    compass = schema["$defs"]["CompassConfig"]
    assert compass["required"] == ["port"] and compass["additionalProperties"] is False
    assert compass["properties"]["stale_s"] == {"type": "number", "minimum": 0.2,
                                                "maximum": 10.0, "default": 1.0}
