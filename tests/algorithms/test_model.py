"""Vessel files: the shipped one loads; actuator limits that would stop the vessel (no
thrust, so the executor's pacing would hold every maneuver forever) are one clear error."""

from __future__ import annotations

from importlib import resources

import pytest

from algorithms.model import ModelError, load_vessel


def test_the_shipped_vessel_has_finite_positive_limits():
    limits = load_vessel("icebreaker").limits
    assert 0 < limits.thrust_max < float("inf") and limits.azimuth_rate_rad_s > 0


@pytest.mark.parametrize(("line", "message"), [
    ("thrust_max = 0.0", "thrust_max must be positive, got 0.0"),
    ("thrust_max = nan", "thrust_max must be positive, got nan"),
    ("azimuth_max_deg = 270.0", "azimuth_max_deg must be in (0, 180], got 270"),
    ("azimuth_rate_deg_s = -5.0", "azimuth_rate_deg_s must be positive, got -5"),
])
def test_limits_that_would_stop_the_vessel_are_refused(tmp_path, line, message):
    text = (resources.files("algorithms") / "vessels" / "icebreaker.toml").read_text()
    key = line.split(" = ")[0]
    lines = [line if ln.startswith(f"{key} =") else ln for ln in text.splitlines()]
    assert line in lines
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines))
    with pytest.raises(ModelError, match=r"\[limits\] ") as err:
        load_vessel(path)
    assert str(err.value) == f"{path} [limits] {message}"
