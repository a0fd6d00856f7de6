"""The unit file passes `systemd-analyze verify` with nothing on stderr (bad values are only
warnings there, with exit code 0)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "usv.service"


def test_unit_verifies_cleanly(tmp_path):
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is missing: install the 'systemd' apt package "
                    "(.ci/run does)")
    # verify checks that ExecStart exists: point it at this checkout's usv command
    usv = Path(sys.executable).parent / "usv"
    text = UNIT.read_text().replace("/opt/usv/venv/bin/usv", str(usv))
    unit = tmp_path / "usv.service"
    unit.write_text(text)
    result = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True)
    assert result.returncode == 0 and result.stderr == "", result.stderr


def test_missing_systemd_analyze_is_a_skip_with_the_reason(tmp_path):
    """Where systemd-analyze is not on PATH the verify test skips and says why."""
    bin_dir = tmp_path / "bin"  # only this Python on PATH
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)
    result = subprocess.run(
        [str(bin_dir / "python"), "-m", "pytest", "-rs", "-p", "no:cacheprovider",
         f"{__file__}::test_unit_verifies_cleanly"],
        capture_output=True, text=True, env={"PATH": str(bin_dir)}, cwd=UNIT.parents[1])
    assert result.returncode == 0, result.stdout
    assert "1 skipped" in result.stdout and "systemd-analyze is missing" in result.stdout


def test_unit_is_hardened_and_supervised():
    keys = dict(line.split("=", 1) for line in UNIT.read_text().splitlines()
                if "=" in line and not line.startswith("#"))
    assert keys["Type"] == "notify" and keys["Restart"] == "on-failure"
    assert float(keys["WatchdogSec"]) > 0
    assert keys["User"] == "usv" and keys["SupplementaryGroups"] == "dialout"
    for key, value in (("ProtectSystem", "strict"), ("NoNewPrivileges", "yes"),
                       ("PrivateTmp", "yes"), ("ProtectHome", "yes")):
        assert keys[key] == value
    assert keys["StateDirectory"] == "usv" and keys["LogsDirectory"] == "usv"
