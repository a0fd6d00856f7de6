"""The parameter store's bounds and persistence, and the command channel's answers."""

from __future__ import annotations

import asyncio
import json
import logging

import pytest

from daemon.messages import Mode
from daemon.parameters import PARAMETERS, ParameterError, ParameterStore
from daemon.schemas import PayloadError, decode, encode
from daemon.telemetry_messages import ModeRequest
from daemon.vehicle_commands import Arm, CommandChannel, SetMode


def test_values_persist_and_a_damaged_file_gives_the_defaults(tmp_path, caplog) -> None:
    store = ParameterStore(tmp_path)
    assert store.set("FS_RC_TMO", 2.5) == 2.5
    assert ParameterStore(tmp_path)["FS_RC_TMO"] == 2.5
    assert [p.name for p in tmp_path.iterdir()] == ["parameters.json"]  # no temporary left
    with pytest.raises(ParameterError, match=r"outside \[0.1, 10\]"):
        store.set("FS_RC_TMO", 11.0)
    with pytest.raises(ParameterError, match="no parameter named"):
        store.check("FS_NOPE", 1.0)
    assert all(len(p.name) <= 16 for p in PARAMETERS)  # MAVLink param_id

    data = json.loads((tmp_path / "parameters.json").read_text())
    data["values"]["NOM_U"] = 99.0
    (tmp_path / "parameters.json").write_text(json.dumps(data))
    with caplog.at_level(logging.WARNING):
        reloaded = ParameterStore(tmp_path)
    assert reloaded["NOM_U"] == 0.15 and reloaded["FS_RC_TMO"] == 2.5
    assert "NOM_U: 99 outside" in caplog.text
    (tmp_path / "parameters.json").write_text("{ not json")
    assert ParameterStore(tmp_path).values() == ParameterStore(None).values()


@pytest.mark.asyncio
async def test_the_channel_answers_once_and_stops_waiting_for_a_silent_daemon() -> None:
    channel = CommandChannel(maxsize=1)

    async def daemon() -> None:
        pending = await channel.next()
        pending.reject("not now")
        pending.accept()  # a second answer changes nothing

    task = asyncio.create_task(daemon())
    reply = await channel.submit(Arm(True), timeout=1.0)
    await task
    assert not reply.accepted and reply.reason == "not now"

    reply = await channel.submit(SetMode(Mode.AUTO), timeout=0.05)
    assert reply.reason == "the daemon did not answer within 0.05 s"
    reply = await channel.submit(Arm(False), timeout=0.05)  # the queue still holds one
    assert reply.reason == "too many commands waiting for the daemon"


def test_payloads_carry_a_version_and_name_the_bad_field() -> None:
    payload = encode(ModeRequest(Mode.HOLD))
    assert json.loads(payload) == {"version": 1, "mode": "HOLD"}
    assert decode(ModeRequest, payload) == ModeRequest(Mode.HOLD)
    with pytest.raises(PayloadError, match="mode: expected one of MANUAL, HOLD, AUTO"):
        decode(ModeRequest, b'{"version": 1, "mode": "FLY"}')
    with pytest.raises(PayloadError, match="version: expected 1"):
        decode(ModeRequest, b'{"mode": "HOLD"}')
