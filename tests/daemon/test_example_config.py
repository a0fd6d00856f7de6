"""The boat's example configuration is valid and says what the daemon will do."""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.config import ConfigError, load_config

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"


def test_example_config_validates_with_its_documented_values():
    cfg = load_config(EXAMPLE)
    assert cfg.compass.port == "/dev/ttyS0" and cfg.rc.protocol == "sbus"
    assert cfg.control_rate_hz == 10.0 and cfg.learning_rate_hz == 1.0
    assert cfg.actuators.backend == "sysfs" and cfg.failsafe.actions["rc_lost"] == "hold"
    assert cfg.prior_std == {"b3": 0.01}
    assert cfg.state_dir == Path("/var/lib/usv")


def test_every_problem_is_reported_at_once(tmp_path):
    text = EXAMPLE.read_text().replace('rate_hz = 10.0', 'rate_hz = 500.0').replace(
        'protocol = "sbus"', 'protocol = "pwm"').replace('stale_s = 1.0', 'stale_s = -1')
    path = tmp_path / "usv.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 3
    assert any("control.rate_hz = 500" in line for line in lines)
    assert any("rc.protocol" in line and "pwm" in line for line in lines)
    assert any("compass.stale_s" in line for line in lines)
