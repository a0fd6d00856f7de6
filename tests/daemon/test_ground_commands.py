"""The daemon's answers to ground commands, on a real control loop's mode manager and a real
parameter store seeded from the example config."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.config import load_config
from daemon.control_loop import ControlLoop
from daemon.ground_commands import GroundCommands
from daemon.messages import Mission, Mode
from daemon.parameters import ParameterStore
from daemon.tuning import config_defaults, planning_base
from daemon.vehicle_commands import (
    Arm,
    CommandChannel,
    Replan,
    SetMission,
    SetMode,
    SetParameter,
    StartMission,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"


def test_config_seeds_the_parameters_and_only_ground_values_persist(tmp_path) -> None:
    cfg = load_config(EXAMPLE)
    defaults = config_defaults(cfg)
    assert defaults["FS_POS_TMO"] == cfg.positioning.stale_s == 3.0
    assert defaults["LRN_SD_B3"] == 0.01 and defaults["LRN_SD_A33"] == 0.0
    assert defaults["LQR_R1"] == cfg.vessel.control.r[0]
    store = ParameterStore(tmp_path, defaults)
    store.set("NOM_U", 0.2)
    saved = json.loads((tmp_path / "parameters.json").read_text())["values"]
    assert saved == {"NOM_U": 0.2}
    again = ParameterStore(tmp_path, {**defaults, "FS_POS_TMO": 4.0})  # config changed
    assert again["NOM_U"] == 0.2 and again["FS_POS_TMO"] == 4.0
    base = planning_base(None, cfg.vessel, again)
    assert base.U == 0.2 and base.trim_duration == again["TRIM_DUR"]


@pytest.mark.asyncio
async def test_every_command_is_answered_by_the_daemons_rules(tmp_path) -> None:
    cfg = load_config(EXAMPLE)
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    params = ParameterStore(tmp_path, config_defaults(cfg))
    control = ControlLoop(bus, cfg, params)
    channel = CommandChannel()
    handler = asyncio.create_task(GroundCommands(bus, channel, params, lambda: control).run())
    try:
        async def ask(command):
            return await channel.submit(command, 2.0)

        no_mission = await ask(StartMission("test"))
        assert not no_mission.accepted and "no mission" in no_mission.reason
        assert (await ask(Replan("test"))).reason == "re-plan only in AUTO (mode is HOLD)"
        assert (await ask(SetMission(Mission((1.0, 2.0), 0.5), "test"))).accepted
        bus["mission"].publish(Mission((1.0, 2.0), 0.5))  # as the link does on accept
        assert (await ask(SetMode(Mode.AUTO, "test"))).reason == "not armed"
        assert "RC switch only" in (await ask(SetMode(Mode.MANUAL, "test"))).reason

        at_start = await ask(SetParameter("FS_RC_TMO", 2.0, "test"))
        assert not at_start.accepted and "only at start" in at_start.reason
        zero = await ask(SetParameter("LQR_R1", 0.0, "test"))
        assert not zero.accepted and "r must be positive" in zero.reason
        assert (await ask(SetParameter("FS_CMP_TMO", 2.5, "test"))).accepted
        params.set("FS_CMP_TMO", 2.5)  # as the link does on accept
        control.tick(bus.clock.now_ns())  # no RC receiver data: rc_lost in HOLD
        assert control.modes.compass_stale_s == 2.5

        refused = await ask(Arm(True, "test"))
        assert not refused.accepted and "failsafe rc_lost in force" in refused.reason
        assert (await ask(Arm(False, "test"))).accepted  # disarming is always allowed
    finally:
        handler.cancel()
        await asyncio.gather(handler, return_exceptions=True)
