"""The carry between SITL missions (issue 18 item 9): the harness puts the vessel back at the
start and waits for the estimator to find it. Set down at rest, the vessel turns and drifts
under the process noise (sd of r about 2.4 deg/s at rest) while the estimator re-initialises,
so about one carry in 17 never had its estimate come within 0.1 rad of the start heading
and the soak died. A vessel set down turning is found where it is. About 15 s."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from algorithms.control import wrap_angle
from tools.sitl import CARRY_TOLERANCE, carry_to_start, estimate_agrees, sitl_daemon, wait_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "eccbaw.toml"
YAW_RATE = 0.1  # rad/s when set down: it turns about 1 rad before the damping stops it


@pytest.mark.asyncio
async def test_a_vessel_set_down_turning_is_found_where_it_is(tmp_path) -> None:
    async with sitl_daemon(SCENARIO, tmp_path, speed=4.0) as (world, bus):
        clock = world.clock
        await wait_for(lambda: bus["state"].latest is not None, clock, 30.0, "a state estimate")
        world.teleport(np.array([4.3, -1.0, 1.2]))  # where a mission ends
        await wait_for(lambda: estimate_agrees(world, bus), clock, 30.0, "the far end")
        events = bus["events"].subscribe(64)
        set_down = world.teleport

        def set_down_turning(pose: np.ndarray) -> None:
            set_down(pose)
            world.state.nu[0, 2] = YAW_RATE

        world.teleport = set_down_turning
        await carry_to_start(world, bus)
        await clock.sleep(2.0)
        assert estimate_agrees(world, bus)
        turned = float(wrap_angle(world.state.eta[0, 2] - world.scenario.start[2]))
        assert abs(turned) > 2 * CARRY_TOLERANCE[1]  # so the estimate is not at the start either
        texts = []
        while (item := events.get_nowait()) is not None:
            texts.append(item.value.text)
        assert any("re-initialised" in t for t in texts), texts  # it was a carry


def test_a_harness_timeout_ends_the_run_with_one_line(tmp_path, monkeypatch, capsys) -> None:
    from tools import cli
    from tools.commands import sitl as command
    from tools.sitl import HarnessTimeoutError

    async def times_out(*args, **kwargs):
        raise HarnessTimeoutError("SITL: timed out after 30 s waiting for the estimate")

    monkeypatch.setattr(command, "run_sitl", times_out)
    rc = cli.main(["sitl", str(SCENARIO), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip().splitlines() == [
        f"usv sitl: error: {SCENARIO}: SITL: timed out after 30 s waiting for the estimate"]
