"""Actuator outputs: calibration, slew, Maestro encoding, sysfs write order, the driver task."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import drivers.actuators as actuators
from algorithms.allocation import slew_azimuth
from algorithms.model import ActuatorLimits, load_vessel
from drivers.actuators import (
    ActuatorCalibration,
    ActuatorDriver,
    ActuatorError,
    AzimuthCalibration,
    SysfsPwmOutput,
    ThrottleCalibration,
    decode_word,
    describe_maestro_errors,
    encode_set_target,
)
from drivers.common import DriverHealth
from sim.plant import Plant, PlantState

RATE = math.radians(95.0)


def test_throttle_maps_onto_a_reversible_esc_beyond_its_deadband() -> None:
    esc = ThrottleCalibration(neutral_us=1500, forward_us=2000, reverse_us=1000, deadband_us=25)
    assert esc.to_us(0.0) == 1500.0
    assert esc.to_us(1.0) == 2000.0 and esc.to_us(-1.0) == 1000.0
    assert esc.to_us(0.5) == 1762.5 and esc.to_us(-0.5) == 1237.5
    assert esc.to_us(3.0) == 2000.0 and esc.to_us(-3.0) == 1000.0
    assert esc.from_us(1510) == 0.0 and esc.from_us(1762.5) == 0.5
    flipped = ThrottleCalibration(forward_us=1000, reverse_us=2000)
    assert flipped.to_us(1.0) == 1000.0 and flipped.from_us(1100) > 0 > flipped.from_us(1900)
    with pytest.raises(ValueError, match="between the ends"):
        ThrottleCalibration(neutral_us=2100)


@given(st.floats(-1, 1), st.booleans())
def test_throttle_round_trips(throttle: float, flip: bool) -> None:
    esc = ThrottleCalibration(
        neutral_us=1490, forward_us=1100 if flip else 1950, reverse_us=1950 if flip else 1100
    )
    assert esc.from_us(esc.to_us(throttle)) == pytest.approx(throttle, abs=1e-9)


def test_azimuth_maps_angle_to_pulse_within_the_sweep() -> None:
    servo = AzimuthCalibration()
    assert servo.to_us(0.0) == 1500.0
    assert servo.to_us(math.pi) == 2000.0 and servo.to_us(-math.pi) == 1000.0
    assert servo.to_us(math.pi / 2) == pytest.approx(1750.0)
    assert servo.to_us(4.0) == 2000.0
    narrow = AzimuthCalibration(us_per_deg=-5.0, max_rad=math.radians(60), min_us=1250)
    assert narrow.to_us(math.radians(30)) == 1350.0
    assert narrow.to_us(-2.0) == 1800.0  # clipped to 60 deg
    assert narrow.to_us(2.0) == 1250.0  # the pulse limit
    assert narrow.from_us(1350.0) == pytest.approx(math.radians(30))
    with pytest.raises(ValueError, match="non-zero"):
        AzimuthCalibration(us_per_deg=0)


def test_calibration_takes_the_vessel_models_limits() -> None:
    limits = ActuatorLimits(azimuth_max_rad=math.radians(120), azimuth_rate_rad_s=0.5)
    calibration = ActuatorCalibration.from_limits(limits, throttle_channel=2, azimuth_channel=0)
    assert calibration.azimuth.max_rad == pytest.approx(math.radians(120))
    assert calibration.rate_rad_s == 0.5
    assert calibration.pulses(0.0, math.pi) == {2: 1500.0, 0: pytest.approx(1833.333, abs=1e-3)}
    assert calibration.neutral_pulses() == {2: 1500.0, 0: 1500.0}
    assert calibration.commanded({2: 2000.0, 0: 1000.0}) == (1.0, -math.pi)
    with pytest.raises(ValueError, match="share"):
        ActuatorCalibration(throttle_channel=1, azimuth_channel=1)


@given(st.floats(-4, 4), st.floats(-4, 4), st.floats(0, 1))
def test_slew_moves_toward_the_target_by_at_most_the_step(
    current: float, target: float, step: float
) -> None:
    moved = float(slew_azimuth(current, target, 1.0, step))
    assert abs(moved - current) <= step + 1e-12
    assert abs(target - moved) <= abs(target - current) + 1e-12
    if abs(target - current) <= step:
        assert moved == pytest.approx(target, abs=1e-15)


def test_maestro_set_target_matches_the_users_guide_example() -> None:
    assert encode_set_target(2, 1500.0) == bytes([0x84, 0x02, 0x70, 0x2E])
    assert encode_set_target(0, 1500.0) == bytes([0x84, 0x00, 0x70, 0x2E])
    assert encode_set_target(23, 4095.75) == bytes([0x84, 23, 0x7F, 0x7F])
    for channel, width in ((24, 1500.0), (-1, 1500.0), (0, 0.0), (0, 4096.0)):
        with pytest.raises(ActuatorError):
            encode_set_target(channel, width)
    assert decode_word(b"\x70\x17") == 6000
    with pytest.raises(ActuatorError, match="2 bytes"):
        decode_word(b"\x00")
    assert describe_maestro_errors(0) == ""
    assert describe_maestro_errors(0x30) == "serial protocol, serial timeout"
    assert "unknown" in describe_maestro_errors(0x8000)


def _kernel_rules() -> tuple[list[tuple[str, int]], Callable[[Path, int], None]]:
    """Record every sysfs write and apply the kernel's rules: export creates the channel, and
    a period or duty that would put the duty above the period is refused (EINVAL)."""
    writes: list[tuple[str, int]] = []
    real_write = actuators._write_attr

    def write(path: Path, value: int) -> None:
        writes.append((f"{path.parent.name}/{path.name}", value))
        if path.name == "export":
            pwm = path.parent / f"pwm{value}"
            pwm.mkdir()
            for attr in ("period", "duty_cycle", "enable"):
                (pwm / attr).write_text("0\n")
            return
        if path.name in ("period", "duty_cycle"):
            now = {a: int((path.parent / a).read_text()) for a in ("period", "duty_cycle")}
            now[path.name] = value
            if now["duty_cycle"] > now["period"]:
                raise OSError(22, f"Invalid argument: {path.name}={value}")
        real_write(path, value)

    return writes, write


@pytest.mark.asyncio
async def test_sysfs_exports_and_writes_period_before_duty(tmp_path, monkeypatch) -> None:
    chip = tmp_path / "pwmchip0"
    chip.mkdir()
    (chip / "export").write_text("")
    writes, write = _kernel_rules()
    monkeypatch.setattr(actuators, "_write_attr", write)
    health = DriverHealth("out")
    output = SysfsPwmOutput({0: 1500.0, 1: 1250.0}, health=health, root=tmp_path)
    await output.open()
    assert writes == [
        ("pwmchip0/export", 0),
        ("pwm0/period", 20_000_000),
        ("pwm0/duty_cycle", 1_500_000),
        ("pwm0/enable", 1),
        ("pwmchip0/export", 1),
        ("pwm1/period", 20_000_000),
        ("pwm1/duty_cycle", 1_250_000),
        ("pwm1/enable", 1),
    ]
    assert health.connected and await output.check() == ""
    await output.set_pulses({0: 2000.0})
    assert (chip / "pwm0" / "duty_cycle").read_text() == "2000000\n"
    with pytest.raises(ActuatorError, match="not one of"):
        await output.set_pulses({5: 1500.0})
    (chip / "pwm1" / "enable").write_text("0\n")
    assert await output.check() == "pwm1 is disabled"


@pytest.mark.asyncio
async def test_sysfs_shortens_a_long_duty_before_the_period(tmp_path, monkeypatch) -> None:
    pwm = tmp_path / "pwmchip0" / "pwm0"
    pwm.mkdir(parents=True)
    for attr, value in (("period", 40_000_000), ("duty_cycle", 30_000_000), ("enable", 1)):
        (pwm / attr).write_text(f"{value}\n")
    writes, write = _kernel_rules()
    monkeypatch.setattr(actuators, "_write_attr", write)
    output = SysfsPwmOutput({0: 1500.0}, health=DriverHealth("out"), root=tmp_path)
    await output.open()
    assert writes[0] == ("pwm0/duty_cycle", 1_500_000)
    assert writes[1] == ("pwm0/period", 20_000_000)


@pytest.mark.asyncio
async def test_sysfs_open_fails_clearly_without_the_chip(tmp_path) -> None:
    output = SysfsPwmOutput({0: 1500.0}, health=DriverHealth("out"), root=tmp_path)
    with pytest.raises(FileNotFoundError, match="no PWM chip"):
        await output.open()
    with pytest.raises(ActuatorError, match="does not fit"):
        SysfsPwmOutput({0: 25_000.0}, health=DriverHealth("out"), root=tmp_path)


class _FakeOutput:
    """Records pulses; fails the writes it is told to."""

    def __init__(self) -> None:
        self.sent: list[dict[int, float]] = []
        self.events: list[str] = []
        self.fail_next = 0

    async def open(self) -> None:
        self.events.append("open")
        await self.neutral()

    async def set_pulses(self, pulses_us: Mapping[int, float]) -> None:
        if self.fail_next:
            self.fail_next -= 1
            raise OSError(5, "Input/output error")
        self.sent.append(dict(pulses_us))

    async def neutral(self) -> None:
        self.events.append("neutral")
        self.sent.append({0: 1500.0, 1: 1500.0})

    async def check(self) -> str:
        return ""

    async def close(self) -> None:
        self.events.append("close")


class _Clock:
    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        return self.t


@pytest.mark.asyncio
async def test_driver_starts_neutral_and_slews_the_azimuth_at_the_rate() -> None:
    output, clock = _FakeOutput(), _Clock()
    published = []
    driver = ActuatorDriver(
        output,
        ActuatorCalibration(),
        health=DriverHealth("out"),
        publish=lambda o, h: published.append((o, h)),
        clock=clock,
    )
    start = await driver.start()
    assert output.sent == [{0: 1500.0, 1: 1500.0}] and not start.fresh_command
    azimuths = []
    for _ in range(120):
        driver.command(0.5, math.pi)
        clock.t += 20_000_000
        out = await driver.step()
        azimuths.append(out.azimuth_rad)
        assert out.throttle == 0.5 and out.target_azimuth_rad == math.pi
    steps = [b - a for a, b in zip([0.0, *azimuths], azimuths, strict=False)]
    assert max(steps) == pytest.approx(RATE * 0.02)
    assert azimuths[-1] == pytest.approx(math.pi, abs=1e-15)  # 180 deg at 95 deg/s: 1.9 s
    assert azimuths[93] < math.pi
    clock.t += 5_000_000_000  # a stalled loop does not leap
    out = await driver.step()
    assert out.azimuth_rad == azimuths[-1] and not out.fresh_command and out.throttle == 0.0
    assert published[-1][1].state == "no_command"


@pytest.mark.asyncio
async def test_driver_slews_the_servo_as_the_monte_carlo_plant_does() -> None:
    """The boat's servo slew is the plant's: one slew, at the vessel's rate, per output step
    (the control loop's command is the target, not slewed again)."""
    model, clock = load_vessel(), _Clock()
    driver = ActuatorDriver(_FakeOutput(), ActuatorCalibration.from_limits(model.limits),
                            health=DriverHealth("out"), clock=clock)
    await driver.start()
    plant, state = Plant(model, np.random.default_rng(0), dt=0.02), PlantState.at(1, np.zeros(3))
    target = 1.2  # rad; the plant's allocation keeps this realisation of the force
    tau = 0.1 * np.array([[math.cos(target), math.sin(target)]])
    for _ in range(50):
        driver.command(0.5, target)
        clock.t += 20_000_000
        out = await driver.step()
        plant.thruster(state, tau)
        assert out.azimuth_rad == pytest.approx(float(state.azimuth[0]), abs=1e-12)
    assert out.azimuth_rad == pytest.approx(target)


@pytest.mark.asyncio
async def test_driver_holds_azimuth_and_zeroes_throttle_on_a_stale_or_bad_command() -> None:
    output, clock = _FakeOutput(), _Clock()
    driver = ActuatorDriver(output, ActuatorCalibration(), health=DriverHealth("out"), clock=clock)
    await driver.start()
    driver.command(1.0, 0.2)
    for _ in range(20):
        clock.t += 20_000_000
        await driver.step()
    assert output.sent[-1] == {0: 2000.0, 1: pytest.approx(1500 + math.degrees(0.2) * 500 / 180)}
    with pytest.raises(ValueError, match="finite"):
        driver.command(float("nan"), 0.0)
    clock.t += 20_000_000
    out = await driver.step()
    assert out.throttle == 0.0 and out.azimuth_rad == pytest.approx(0.2)
    driver.command(1.0, 0.2)
    clock.t += 600_000_000  # older than the 0.5 s command timeout
    assert (await driver.step()).throttle == 0.0


@pytest.mark.asyncio
async def test_driver_goes_neutral_on_a_write_error_and_recovers() -> None:
    output = _FakeOutput()
    health = DriverHealth("out")
    driver = ActuatorDriver(
        output,
        ActuatorCalibration(),
        health=health,
        period_s=0.005,
        backoff_initial_s=0.01,
    )
    task = asyncio.create_task(driver.run())
    driver.command(0.8, 0.0)
    await asyncio.sleep(0.05)
    assert output.sent[-1][0] == pytest.approx(1500 + 25 + 0.8 * 475)
    output.fail_next = 1
    driver.command(0.8, 0.0)
    async with asyncio.timeout(1):
        while output.events.count("open") < 2:
            await asyncio.sleep(0.002)
    assert output.events[:4] == ["open", "neutral", "neutral", "open"]
    assert "Input/output error" in health.last_error
    driver.command(0.8, 0.0)
    await asyncio.sleep(0.03)
    assert output.sent[-1][0] == pytest.approx(1500 + 25 + 0.8 * 475)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert output.events[-1] == "close"
