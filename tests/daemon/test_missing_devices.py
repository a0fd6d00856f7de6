"""The daemon without its devices: one line per device naming it, its port and why, retried,
in ``health`` (zenoh's health topic, MAVLink SYS_STATUS) and as an event (the log, STATUSTEXT);
no task crashes and no traceback."""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import time
from pathlib import Path

import pytest
import serial
from pymavlink.dialects.v20 import common as mavlink

from daemon.app import Supervised, declare_topics, health_task, supervise
from daemon.bus import Bus
from daemon.config import load_config
from daemon.devices import actuator_task, compass_task, positioning_task, rc_task, watch
from daemon.mavlink_streams import HEADING_BITS, STREAMS, BusView
from daemon.messages import Health, Severity
from daemon.schemas import decode, encode
from drivers.common import DriverHealth
from drivers.serial_link import SerialLink

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "usv.toml"


@pytest.mark.asyncio
async def test_missing_and_silent_devices_are_one_line_each_and_visible_in_health(
        tmp_path, caplog) -> None:
    master, slave = os.openpty()  # a port that exists, with no compass behind it
    silent = os.ttyname(slave)
    ports = {"/dev/ttyS0": silent, "/dev/ttyS1": str(tmp_path / "ttyS1"),
             "/dev/ttyS2": str(tmp_path / "ttyS2"), "/sys/class/pwm": str(tmp_path / "pwm")}
    text = EXAMPLE.read_text()
    for old, new in ports.items():
        text = text.replace(f'"{old}"', f'"{new}"')
    (tmp_path / "usv.toml").write_text(text)
    config = load_config(tmp_path / "usv.toml")
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    events = bus["events"].subscribe(256)
    tasks = [asyncio.create_task(supervise(bus, Supervised(name, lambda t=task: t(bus, config))))
             for name, task in (("compass", compass_task), ("positioning", positioning_task),
                                ("rc", rc_task), ("actuators", actuator_task))]
    tasks.append(asyncio.create_task(health_task(bus, 0.5)))
    caplog.set_level(logging.DEBUG)
    try:
        await asyncio.sleep(3.5)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        os.close(master)
        os.close(slave)
    texts = []
    while (item := events.get_nowait()) is not None:
        texts.append((item.value.severity, item.value.text))
    compass = {(Severity.WARNING, f"compass on {silent}: TCM2 did not answer 'h' within 1 s "
                                  "(check power, wiring and 9600 8N1); retrying"),
               (Severity.WARNING, f"compass on {silent}: port open but silent (check power, "
                                  "wiring and baud rate); retrying")}
    said = [t for t in texts if t in compass]  # which of the two first depends on timing
    assert said and len(set(said)) == len(said)
    assert sorted(t for t in texts if t not in compass) == sorted([
        (Severity.WARNING, f"positioning on {tmp_path / 'ttyS1'}: no such port; retrying"),
        (Severity.WARNING, f"rc on {tmp_path / 'ttyS2'}: no such port; retrying"),
        (Severity.WARNING, f"actuators on {tmp_path / 'pwm' / 'pwmchip0'}: FileNotFoundError: "
                           f"no PWM chip at {tmp_path / 'pwm' / 'pwmchip0'}; retrying"),
    ]), texts  # one each: no supervisor restarts, no repeats while retrying
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"

    health = decode(Health, encode(bus["health"].latest.value))  # as zenoh carries it
    details = {d.name: d.detail for d in health.drivers}
    assert details["positioning"] == f"{tmp_path / 'ttyS1'}: no such port"
    assert details["rc"] == f"{tmp_path / 'ttyS2'}: no such port"
    assert details["compass"].removeprefix(f"{silent}: ") in {
        t.removeprefix(f"compass on {silent}: ").removesuffix("; retrying") for _, t in compass}
    assert details["actuators"]
    (status,) = STREAMS[mavlink.MAVLINK_MSG_ID_SYS_STATUS](
        mavlink.MAVLink(None), BusView(bus, None), 0)
    sensors = (HEADING_BITS | mavlink.MAV_SYS_STATUS_SENSOR_GPS
               | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
               | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
    assert status.onboard_control_sensors_present == sensors | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert status.onboard_control_sensors_health & sensors == 0


@pytest.mark.asyncio
async def test_permission_denied_is_named(monkeypatch) -> None:
    def refuse(port: str, **settings: object) -> None:
        raise serial.SerialException(errno.EACCES, f"could not open port {port}: [Errno 13] "
                                                   f"Permission denied: '{port}'")

    monkeypatch.setattr(serial, "Serial", refuse)
    health = DriverHealth("rc")
    link = SerialLink("/dev/ttyS2", 100_000, health=health)
    with pytest.raises(ConnectionError):
        await link.write(b"x")
    assert health.state == "disconnected" and health.last_error == (
        "/dev/ttyS2: permission denied (the daemon's user needs the port's group, e.g. dialout)")


class _FastClock:
    """Real time, but a watcher's one-second sleep is 10 ms."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    async def sleep_until(self, deadline_ns: int) -> None:
        await asyncio.sleep(0)

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(0.01)


@pytest.mark.asyncio
async def test_each_problem_is_said_once_until_the_device_works_again() -> None:
    bus = Bus(_FastClock())
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    events = bus["events"].subscribe(64)
    health = DriverHealth("compass")
    watcher = asyncio.create_task(watch(bus, "/dev/ttyS0", health))
    steps = [("disconnected", "/dev/ttyS0: no such port"), ("stalled", ""),
             ("disconnected", "/dev/ttyS0: no such port"), ("stalled", ""), ("ok", ""),
             ("disconnected", "/dev/ttyS0: no such port")]
    try:
        for state, error in steps:
            health.state, health.last_error = state, error
            await asyncio.sleep(0.05)
    finally:
        watcher.cancel()
        await asyncio.gather(watcher, return_exceptions=True)
    texts = []
    while (item := events.get_nowait()) is not None:
        texts.append(item.value.text)
    assert texts == ["compass on /dev/ttyS0: no such port; retrying",
                     "compass on /dev/ttyS0: port open but silent (check power, wiring and baud "
                     "rate); retrying",
                     "compass on /dev/ttyS0: working",
                     "compass on /dev/ttyS0: no such port; retrying"]


@pytest.mark.asyncio
async def test_a_failure_reopened_between_two_looks_is_still_said() -> None:
    """An actuator whose write failed and whose channel was reopened before the watcher
    looked again (the health is ok at both looks) is reported, and working again."""
    bus = Bus(_FastClock())
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    events = bus["events"].subscribe(64)
    health = DriverHealth("actuators")
    health.state = "ok"
    watcher = asyncio.create_task(watch(bus, "/sys/class/pwm/pwmchip0", health))
    try:
        await asyncio.sleep(0.05)
        health.last_error, health.reconnects = "FileNotFoundError: pwm1/duty_cycle", 1
        await asyncio.sleep(0.05)
    finally:
        watcher.cancel()
        await asyncio.gather(watcher, return_exceptions=True)
    texts = []
    while (item := events.get_nowait()) is not None:
        texts.append(item.value.text)
    assert texts == ["actuators on /sys/class/pwm/pwmchip0: FileNotFoundError: pwm1/duty_cycle; "
                     "reopened", "actuators on /sys/class/pwm/pwmchip0: working"]
