"""SerialLink against a pseudo-terminal: data both ways, unplug and re-plug, stall, close."""

from __future__ import annotations

import asyncio

import pytest

from drivers.common import DriverHealth
from drivers.serial_link import SerialLink
from sim.twins.pty_device import PtyDevice


async def _read_until(link: SerialLink, wanted: bytes, timeout: float = 2.0) -> bytes:
    got = b""
    async with asyncio.timeout(timeout):
        while wanted not in got:
            got += await link.read()
    return got


@pytest.mark.asyncio
async def test_bytes_flow_both_ways(tmp_path) -> None:
    device = PtyDevice(tmp_path / "tty")
    device.plug()
    health = DriverHealth("link")
    link = SerialLink(device.path, 9600, health=health)
    device.send(b"early")  # pyserial flushes input on open, like a real port
    link_ready = asyncio.create_task(_read_until(link, b"hello"))
    await asyncio.sleep(0.05)
    device.send(b"hello")
    assert (await link_ready).endswith(b"hello")
    assert health.connected and health.state == "ok"

    async def receive_all(n: int) -> bytes:
        received = b""
        while len(received) < n:
            received += await device.receive()
        return received

    # larger than the pty buffer: the writer waits for room without blocking the reader
    payload = bytes(range(256)) * 80
    async with asyncio.timeout(2):
        received, _ = await asyncio.gather(receive_all(len(payload)), link.write(payload))
    assert received == payload
    await link.close()
    device.unplug()


@pytest.mark.asyncio
async def test_unplug_marks_disconnected_and_replug_recovers(tmp_path) -> None:
    device = PtyDevice(tmp_path / "tty")
    device.plug()
    health = DriverHealth("link")
    link = SerialLink(device.path, 9600, health=health, backoff_initial_s=0.02)
    reader = asyncio.create_task(_read_until(link, b"one"))
    await asyncio.sleep(0.05)
    device.send(b"one")
    await reader

    reader = asyncio.create_task(_read_until(link, b"two", timeout=3))
    device.unplug()
    await asyncio.sleep(0.2)  # several reopen attempts fail while unplugged
    assert not health.connected
    assert health.state == "disconnected"
    assert health.reconnects == 1
    assert "tty" in health.last_error
    with pytest.raises(ConnectionError):
        await link.write(b"cmd")

    device.plug()  # a new pty behind the same path
    async with asyncio.timeout(2):
        while not health.connected:
            await asyncio.sleep(0.01)
    device.send(b"two")
    await reader
    assert health.state == "ok" and health.reconnects == 1
    await link.write(b"cmd")
    assert await asyncio.wait_for(device.receive(), 1) == b"cmd"
    await link.close()
    device.unplug()


@pytest.mark.asyncio
async def test_backoff_grows_to_its_limit_while_the_port_is_missing(tmp_path) -> None:
    health = DriverHealth("link")
    link = SerialLink(
        str(tmp_path / "absent"), 9600, health=health, backoff_initial_s=0.01, backoff_max_s=0.04
    )
    reader = asyncio.create_task(link.read())
    await asyncio.sleep(0.25)
    assert health.state == "disconnected" and not health.connected
    # 0.01 + 0.02 + 0.04 + 0.04 ... : about 7 attempts in 0.25 s, not 25
    assert link._backoff_s == pytest.approx(0.04)
    await link.close()
    with pytest.raises(ConnectionError):
        await reader


@pytest.mark.asyncio
async def test_stall_then_recovery(tmp_path) -> None:
    device = PtyDevice(tmp_path / "tty")
    device.plug()
    health = DriverHealth("link")
    link = SerialLink(device.path, 9600, health=health, stall_timeout_s=0.1)
    reader = asyncio.create_task(_read_until(link, b"late"))
    await asyncio.sleep(0.25)
    assert health.state == "stalled" and health.connected
    device.send(b"late")
    await reader
    assert health.state == "ok"
    await link.close()
    device.unplug()


@pytest.mark.asyncio
async def test_driver_state_is_not_overwritten_by_data(tmp_path) -> None:
    device = PtyDevice(tmp_path / "tty")
    device.plug()
    health = DriverHealth("link")
    link = SerialLink(device.path, 9600, health=health)
    reader = asyncio.create_task(_read_until(link, b"a"))
    await asyncio.sleep(0.05)
    device.send(b"a")
    await reader
    health.state = "sensor_error"
    reader = asyncio.create_task(_read_until(link, b"b"))
    device.send(b"b")
    await reader
    assert health.state == "sensor_error"
    await link.close()
    device.unplug()


def test_bad_backoff_is_refused() -> None:
    with pytest.raises(ValueError, match="backoff"):
        SerialLink("/dev/null", 9600, health=DriverHealth("x"), backoff_initial_s=0)


@pytest.mark.asyncio
async def test_a_custom_rate_port_opens_again_after_its_last_opener(tmp_path) -> None:
    """SBUS's 100 kBd: a daemon restarted on the same tty (the USB adapter kept plugged) and
    a link that reopens after a drop must both open it (the second open was EINVAL)."""
    device = PtyDevice(tmp_path / "tty")
    device.plug()
    for _ in range(3):
        health = DriverHealth("rc")
        link = SerialLink(device.path, 100_000, health=health, parity="E", stopbits=2)
        reading = asyncio.create_task(_read_until(link, b"frame"))
        await asyncio.sleep(0.05)
        device.send(b"frame")
        assert (await reading).endswith(b"frame")
        assert health.connected and health.state == "ok", health.last_error
        await link.close()
