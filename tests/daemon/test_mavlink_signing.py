"""MAVLink 2 signing: with a key on the vehicle, only commands signed with it are obeyed."""

from __future__ import annotations

import hashlib
import os

import pytest
from loopback import free_udp_port
from mavlink_gcs import Gcs, vehicle
from pymavlink.dialects.v20 import common as mavlink

from daemon.bus import Bus
from daemon.mavlink_link import MavlinkConfig, MavlinkLink, SigningKeyError, load_signing_key
from daemon.parameters import ParameterStore
from daemon.vehicle_commands import CommandChannel
from tools.cli import main as usv


def _key_file(tmp_path, key: bytes, mode: int = 0o600):
    path = tmp_path / "mavlink.key"
    path.write_bytes(key)
    path.chmod(mode)
    return path


def _arm(gcs: Gcs) -> None:
    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


@pytest.mark.asyncio
async def test_unsigned_and_wrongly_signed_commands_are_refused_and_counted(tmp_path) -> None:
    key = os.urandom(32)
    port = free_udp_port()
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}",
                           signing_key_file=_key_file(tmp_path, key))
    unsigned, wrong, right = Gcs(port), None, None
    try:
        async with vehicle(config) as (link, boat):
            heartbeat = await unsigned.recv("HEARTBEAT")
            assert heartbeat.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
            _arm(unsigned)
            with pytest.raises(TimeoutError):
                await unsigned.recv("COMMAND_ACK", timeout=0.7)
            assert not boat.mode.armed and link.counters.signature_refused == 1
            assert link.counters.refused_ids == {mavlink.MAVLINK_MSG_ID_COMMAND_LONG: 1}
            unsigned.close()

            wrong = Gcs(port, key=os.urandom(32))
            seen = {m.get_type() for m in await wrong.collect(1.2)}
            assert seen == {"BAD_DATA"}  # it cannot verify the vehicle either
            _arm(wrong)
            with pytest.raises(TimeoutError):
                await wrong.recv("COMMAND_ACK", timeout=0.7)
            assert not boat.mode.armed and link.counters.signature_refused >= 2
            wrong.close()

            right = Gcs(port, key=key)
            await right.recv("HEARTBEAT")
            _arm(right)
            ack = await right.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and boat.mode.armed
            assert boat.handled == [boat.handled[0]]  # only the signed command reached it
    finally:
        for gcs in (unsigned, wrong, right):
            if gcs is not None:
                gcs.close()


def test_a_key_others_can_read_or_of_the_wrong_size_is_refused(tmp_path) -> None:
    with pytest.raises(SigningKeyError, match="chmod 600"):
        MavlinkLink(Bus(), MavlinkConfig(signing_key_file=_key_file(tmp_path, b"k" * 32, 0o644)),
                    CommandChannel(), ParameterStore(None))
    with pytest.raises(SigningKeyError, match="32 bytes"):
        load_signing_key(_key_file(tmp_path, b"short"))
    hex_key = _key_file(tmp_path, os.urandom(32).hex().encode() + b"\n")
    assert len(load_signing_key(hex_key)) == 32


@pytest.mark.asyncio
async def test_usv_keygen_key_is_the_passphrase_sha256_a_ground_station_signs_with(
        tmp_path, capsys) -> None:
    key_file = tmp_path / "boat.key"
    assert usv(["keygen", "--passphrase", "harbour-7", "--out", str(key_file)]) == 0
    assert key_file.stat().st_mode & 0o077 == 0
    assert load_signing_key(key_file) == hashlib.sha256(b"harbour-7").digest()  # MAVProxy's
    assert usv(["keygen", "--passphrase", "other", "--out", str(key_file)]) == 2
    assert "--force" in capsys.readouterr().err
    assert load_signing_key(key_file) == hashlib.sha256(b"harbour-7").digest()  # kept
    port = free_udp_port()
    config = MavlinkConfig(url=f"udpout:127.0.0.1:{port}", signing_key_file=key_file)
    gcs = Gcs(port, key=hashlib.sha256(b"harbour-7").digest())
    try:
        async with vehicle(config) as (link, boat):
            await gcs.recv("HEARTBEAT")
            _arm(gcs)
            ack = await gcs.recv("COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and boat.mode.armed
            assert link.counters.signature_refused == 0
    finally:
        gcs.close()
