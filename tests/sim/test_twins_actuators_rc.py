"""Output and RC twins against their real drivers over ptys and sysfs: values, rates, faults."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
from collections.abc import AsyncIterator, Callable

import pytest

from drivers.actuators import ActuatorCalibration, ActuatorDriver, SysfsPwmOutput, maestro_output
from drivers.common import DriverHealth
from drivers.rc import (
    RcConfig,
    RcLoss,
    RcReceiver,
    RcState,
    SwitchPosition,
    serial_link,
    stream_decoder,
)
from sim.twins.actuators import (
    PROTOCOL_ERROR_BIT,
    MaestroCommand,
    MaestroParser,
    MaestroTwin,
    PwmSysfsTwin,
)
from sim.twins.rc import PpmCaptureTwin, SbusTwin

CAL = ActuatorCalibration()
RATE = CAL.rate_rad_s
NEUTRAL = CAL.neutral_pulses()


async def _until(condition: Callable[[], object], timeout: float = 2.0) -> None:
    async with asyncio.timeout(timeout):
        while not condition():
            await asyncio.sleep(0.005)


@contextlib.asynccontextmanager
async def _running(*coroutines) -> AsyncIterator[None]:
    tasks = [asyncio.create_task(c) for c in coroutines]
    try:
        yield
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


def _assert_slew_limited(history: list[tuple[int, dict[int, float]]], period_s: float) -> None:
    """Between any two readings the azimuth moved no faster than the rate allows."""
    seen = [(t, CAL.azimuth.from_us(p[1])) for t, p in history if 1 in p]
    for (t0, a0), (t1, a1) in itertools.pairwise(seen):
        assert abs(a1 - a0) <= RATE * ((t1 - t0) / 1e9 + 2 * period_s) + 1e-9


def _starts_neutral(history: list[tuple[int, dict[int, float]]]) -> bool:
    """Channels come up one by one at neutral, and the first full output is neutral."""
    for _, pulses in history:
        if any(NEUTRAL[ch] != us for ch, us in pulses.items()):
            return False
        if pulses == NEUTRAL:
            return True
    return False


async def _command_until(driver: ActuatorDriver, twin, throttle: float, azimuth: float) -> None:
    async with asyncio.timeout(3):
        while True:
            driver.command(throttle, azimuth)
            inputs = twin.inputs()
            if (
                inputs
                and abs(inputs.azimuth_rad - azimuth) < 1e-3
                and inputs.throttle == pytest.approx(throttle, abs=1e-3)
            ):
                return
            await asyncio.sleep(0.01)


@pytest.mark.asyncio
async def test_maestro_twin_follows_the_driver_and_answers_queries(tmp_path) -> None:
    twin = MaestroTwin(tmp_path / "maestro", CAL)
    health = DriverHealth("outputs")
    output = maestro_output(twin.path, NEUTRAL, health=health, backoff_initial_s=0.02)
    driver = ActuatorDriver(output, CAL, health=health, check_period_s=0.05)
    async with _running(twin.run(), driver.run()):
        await _until(lambda: twin.inputs() is not None)
        assert _starts_neutral(twin.history)  # neutral before any command
        await _command_until(driver, twin, 0.6, math.radians(60))
        _assert_slew_limited(twin.history, 0.02)
        moving = [t for t, p in twin.history if p.get(1, NEUTRAL[1]) != NEUTRAL[1]]
        travel_s = (moving[-1] - moving[0]) / 1e9
        assert travel_s >= 60 / 95 - 0.05  # 60 deg cannot take less than 0.63 s
        assert health.rate_hz == pytest.approx(50, rel=0.3)
        assert await output.read_position(1) == pytest.approx(
            CAL.azimuth.to_us(math.radians(60)), abs=0.25
        )

        twin.parser.errors = PROTOCOL_ERROR_BIT  # the device saw a garbled packet
        await _until(lambda: health.state == "device_fault")
        assert "serial protocol" in health.last_error
        await _until(lambda: health.state == "ok")


@pytest.mark.asyncio
async def test_maestro_unplug_goes_neutral_and_replug_restarts_from_neutral(tmp_path) -> None:
    twin = MaestroTwin(tmp_path / "maestro", CAL)
    health = DriverHealth("outputs")
    output = maestro_output(
        twin.path, NEUTRAL, health=health, backoff_initial_s=0.02, backoff_max_s=0.05
    )
    driver = ActuatorDriver(output, CAL, health=health, backoff_initial_s=0.01, backoff_max_s=0.05)
    async with _running(twin.run(), driver.run()):
        await _command_until(driver, twin, 0.4, 0.3)
        twin.unplug()
        await _until(lambda: not health.connected)
        assert health.state == "disconnected" and health.reconnects >= 1
        driver.command(0.4, 0.3)
        mark = len(twin.history)
        twin.plug()
        await _until(lambda: len(twin.history) > mark)
        await _until(lambda: len(twin.history) > mark + 2)
        assert _starts_neutral(twin.history[mark:])  # back from a fault: neutral first
        await _command_until(driver, twin, 0.4, 0.3)
        assert health.connected
        _assert_slew_limited(twin.history[mark:], 0.02)


@pytest.mark.asyncio
async def test_sysfs_twin_follows_the_driver_and_a_vanished_channel_leaves_the_esc_neutral(
    tmp_path,
) -> None:
    twin = PwmSysfsTwin(tmp_path, CAL)
    health = DriverHealth("outputs")
    output = SysfsPwmOutput(NEUTRAL, health=health, root=tmp_path)
    driver = ActuatorDriver(output, CAL, health=health, backoff_initial_s=0.02, backoff_max_s=0.05)
    async with _running(twin.run(), driver.run()):
        await _until(lambda: twin.inputs() is not None)
        assert _starts_neutral(twin.history)
        await _command_until(driver, twin, -0.7, -0.5)
        _assert_slew_limited(twin.history, 0.02)
        assert twin.violations == []

        twin.remove_channel(1)  # the servo channel disappears: its writes fail
        await _until(lambda: twin.pulses_us().get(0) == NEUTRAL[0])
        assert "duty_cycle" in health.last_error
        await _command_until(driver, twin, -0.7, -0.5)  # re-exported and following again
        assert health.reconnects >= 1 and twin.violations == []


def test_maestro_parser_reads_commands_and_flags_protocol_errors() -> None:
    parser = MaestroParser(channels=6)
    commands = parser.feed(bytes([0x84, 0x02, 0x70, 0x2E, 0xA1, 0x90, 0x01]))
    assert commands == [
        MaestroCommand(0x84, 2, 6000),
        MaestroCommand(0xA1),
        MaestroCommand(0x90, 1),
    ]
    assert parser.errors == 0
    assert parser.feed(bytes([0x9F, 2, 3, 0x70, 0x2E, 0x00, 0x20])) == [
        MaestroCommand(0x84, 3, 6000),
        MaestroCommand(0x84, 4, 4096),
    ]
    assert parser.feed(bytes([0x84, 0x01, 0x70, 0x84, 0x06, 0, 0, 0x55, 0xF0, 0xAA])) == []
    assert parser.errors == PROTOCOL_ERROR_BIT and parser.protocol_errors == 4
    assert parser.feed(bytes([0x84, 0x00, 0x70, 0x2E])) == [MaestroCommand(0x84, 0, 6000)]


STICKS = RcConfig()


def _recorder() -> tuple[
    list[RcState], Callable[[RcState, DriverHealth], None], list[DriverHealth]
]:
    states: list[RcState] = []
    healths: list[DriverHealth] = []

    def publish(state: RcState, health: DriverHealth) -> None:
        states.append(state)
        healths.append(health)

    return states, publish, healths


def _receiver(port: str, protocol: str, config: RcConfig, publish,
              **link_options: float) -> RcReceiver:
    health = DriverHealth("rc")
    return RcReceiver(serial_link(port, protocol, health, **link_options),
                      stream_decoder(protocol), config, health=health, publish=publish)


@pytest.mark.asyncio
async def test_sbus_twin_round_trips_sticks_and_switch_at_its_rate(tmp_path) -> None:
    twin = SbusTwin(tmp_path / "sbus", STICKS, period_s=0.007)
    states, publish, healths = _recorder()
    receiver = _receiver(twin.path, "sbus", STICKS, publish)
    async with _running(twin.run(), receiver.run()):
        for throttle, azimuth, switch in (
            (0.5, -0.25, SwitchPosition.MIDDLE),
            (-1.0, 1.0, SwitchPosition.HIGH),
            (0.0, 0.0, SwitchPosition.LOW),
        ):
            twin.set(throttle=throttle, azimuth=azimuth, switch=switch)
            await _until(lambda s=switch: states and states[-1].switch is s)
            await asyncio.sleep(0.03)
            state = states[-1]
            assert state.signal_ok
            assert state.throttle == pytest.approx(throttle, abs=2e-3)  # 11-bit steps
            assert state.azimuth == pytest.approx(azimuth, abs=2e-3)
        await asyncio.sleep(0.4)
        assert healths[-1].rate_hz == pytest.approx(1 / 0.007, rel=0.25)
        assert healths[-1].resyncs == 0 and healths[-1].state == "ok"


@pytest.mark.asyncio
async def test_sbus_failsafe_silence_garbage_and_unplug_each_end_in_the_right_state(
    tmp_path,
) -> None:
    config = RcConfig(timeout_s=0.1)
    twin = SbusTwin(tmp_path / "sbus", config, end_byte=0x04)  # SBUS2-style end byte
    states, publish, _ = _recorder()
    receiver = _receiver(twin.path, "sbus", config, publish, backoff_initial_s=0.02,
                         backoff_max_s=0.05, stall_timeout_s=0.05)
    health = receiver.health
    twin.set(throttle=0.3)
    async with _running(twin.run(), receiver.run()):
        await _until(lambda: receiver.state.signal_ok)

        twin.failsafe = True
        await _until(lambda: receiver.state.loss is RcLoss.FAILSAFE)
        assert receiver.state.throttle == 0.0 and health.state == "signal_lost"
        twin.failsafe = False
        await _until(lambda: receiver.state.signal_ok)

        twin.sending = False  # the receiver stops talking: a stalled stream
        await _until(lambda: receiver.state.loss is RcLoss.TIMEOUT)
        await _until(lambda: health.state == "stalled")
        twin.sending = True
        await _until(lambda: receiver.state.signal_ok and health.state == "ok")

        before = health.resyncs + health.dropped_frames
        for _ in range(5):
            twin.send_garbage(bytes(range(0x10, 0x50)))
            await asyncio.sleep(0.02)
        await _until(lambda: receiver.state.signal_ok)
        assert health.resyncs + health.dropped_frames > before
        assert all(s.throttle == pytest.approx(0.3, abs=2e-3) for s in states[-3:])

        reconnects = health.reconnects
        twin.unplug()
        await _until(lambda: health.state == "disconnected")
        await _until(lambda: receiver.state.loss is RcLoss.TIMEOUT)
        twin.plug()
        await _until(lambda: receiver.state.signal_ok)
        assert health.reconnects > reconnects and health.connected


@pytest.mark.asyncio
async def test_ppm_twin_round_trips_and_bad_widths_or_silence_are_loss(tmp_path) -> None:
    config = RcConfig(timeout_s=0.1)
    twin = PpmCaptureTwin(tmp_path / "ppm", config)
    states, publish, healths = _recorder()
    receiver = _receiver(twin.path, "ppm", config, publish)
    twin.set(throttle=-0.4, azimuth=0.9, switch=SwitchPosition.HIGH)
    async with _running(twin.run(), receiver.run()):
        await _until(lambda: receiver.state.signal_ok)
        state = receiver.state
        assert (state.throttle, state.azimuth, state.switch) == (
            pytest.approx(-0.4),
            pytest.approx(0.9),
            SwitchPosition.HIGH,
        )
        await asyncio.sleep(0.4)
        assert healths[-1].rate_hz == pytest.approx(1 / 0.0225, rel=0.25)

        twin.set_width(config.throttle_channel, 2600.0)  # FM noise on the throttle channel
        await _until(lambda: receiver.state.loss is RcLoss.OUT_OF_RANGE)
        assert "throttle" in receiver.state.reason
        twin.set_width(config.throttle_channel, None)
        await _until(lambda: receiver.state.signal_ok)

        twin.sending = False
        await _until(lambda: receiver.state.loss is RcLoss.TIMEOUT)
        twin.sending = True
        await _until(lambda: receiver.state.signal_ok)
        assert states[-1].switch is SwitchPosition.HIGH
