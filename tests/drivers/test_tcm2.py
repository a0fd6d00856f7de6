"""TCM2.6 codec, heading frame and driver: example frames, properties, start-up and faults."""

from __future__ import annotations

import asyncio
import contextlib
import math

import pytest
from driver_harness import Collector, until
from hypothesis import given
from hypothesis import strategies as st

from drivers.common import DriverHealth, FramingError
from drivers.tcm2 import (
    CommandReply,
    CompassReading,
    HeadingFrame,
    Tcm2ChecksumError,
    Tcm2ConfigurationError,
    Tcm2Decoder,
    Tcm2Driver,
    Tcm2Error,
    Tcm2Fault,
    checksum,
    decode_line,
    encode_word,
    serial_link,
)
from sim.twins.compass import CompassTruth, CompassTwin


def _word(body: bytes) -> bytes:
    return b"$" + body + b"*" + f"{checksum(body):02X}".encode()


# --- example frames -----------------------------------------------------------------------


def test_nmea_heading_test_vector() -> None:
    assert decode_line(b"$HCHDM,71.33,M*2F") == CompassReading(heading_deg=71.33)


def test_manual_example_word_with_distortion_flag() -> None:
    reading = decode_line(_word(b"C328.3P28.4R-12.4X55.11Y12.33Z-18.43T22.3E001"))
    assert reading == CompassReading(
        heading_deg=328.3,
        pitch_deg=28.4,
        roll_deg=-12.4,
        field_ut=(55.11, 12.33, -18.43),
        temperature_c=22.3,
        faults=Tcm2Fault.DISTORTION,
    )


def test_error_field_after_roll_is_not_an_exponent() -> None:
    reading = decode_line(_word(b"C90.0R12.8E002"))
    assert isinstance(reading, CompassReading)
    assert reading.roll_deg == 12.8
    assert reading.faults == Tcm2Fault.INCLINOMETER_RANGE


def test_only_enabled_fields_are_present() -> None:
    assert decode_line(_word(b"C328.3T22.3")) == CompassReading(328.3, temperature_c=22.3)


@pytest.mark.parametrize(
    ("line", "error", "match"),
    [
        (b"$HCHDM,71.33,M*2E", Tcm2ChecksumError, "checksum"),
        (b"$HCHDM,71.33,M", Tcm2Error, r"\*hh"),
        (_word(b"C3200.0"), Tcm2Error, "mils"),
        (_word(b"C1.0C2.0"), Tcm2Error, "twice"),
        (_word(b"C1.0E01"), Tcm2Error, "not a number"),
        (_word(b"C1e5"), Tcm2Error, "not a number"),
        (_word(b"Q1.0"), Tcm2Error, "output word"),
        (b"hello", Tcm2Error, "not a TCM2 line"),
    ],
)
def test_bad_lines_raise_one_clear_codec_error(line: bytes, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        decode_line(line)


def test_command_replies() -> None:
    assert decode_line(b":") == CommandReply("")
    assert decode_line(b":sp=8") == CommandReply("sp=8")
    assert decode_line(b":E040") == CommandReply("E040", Tcm2Fault.PARAMETER_INVALID)


def test_decoder_resyncs_after_partial_lines_and_interleaved_replies() -> None:
    good = _word(b"C10.0P1.0R2.0") + b"\r\n"
    stream = b"\x00\xff" + good[:9] + b":\r\n" + good + b"$C1" + good + b"junk\r\n" + good
    items = list(Tcm2Decoder().feed(stream))
    readings = [item for item in items if isinstance(item, CompassReading)]
    assert readings == [CompassReading(10.0, 1.0, 2.0)] * 3
    assert CommandReply("") in items
    assert sum(isinstance(item, FramingError) for item in items) == 4


# --- properties -----------------------------------------------------------------------------

angles = st.floats(-89.9, 89.9).map(lambda v: round(v, 1))
readings = st.builds(
    CompassReading,
    heading_deg=st.floats(0, 359.9).map(lambda v: round(v, 1)),
    pitch_deg=st.none() | angles,
    roll_deg=st.none() | angles,
    field_ut=st.tuples(*[st.none() | st.floats(-99, 99).map(lambda v: round(v, 2))] * 3),
    temperature_c=st.none() | st.floats(-40, 85).map(lambda v: round(v, 1)),
    faults=st.integers(0, 0xFFF).map(Tcm2Fault),
)


@given(st.binary(max_size=120))
def test_arbitrary_bytes_raise_only_the_codec_error(data: bytes) -> None:
    with contextlib.suppress(Tcm2Error):
        decode_line(data)


@given(st.binary(max_size=120))
def test_arbitrary_dollar_lines_raise_only_the_codec_error(data: bytes) -> None:
    with contextlib.suppress(Tcm2Error):
        decode_line(b"$" + data)


@given(readings)
def test_encoded_words_decode_to_the_same_reading(reading: CompassReading) -> None:
    assert decode_line(encode_word(reading).rstrip(b"\r\n")) == reading


@given(readings, st.binary(max_size=80), st.binary(max_size=80), st.integers(1, 40))
def test_valid_word_survives_garbage_around_it(
    reading: CompassReading, before: bytes, after: bytes, chunk: int
) -> None:
    stream = before + encode_word(reading) + after
    decoder = Tcm2Decoder()
    items = [
        item for i in range(0, len(stream), chunk) for item in decoder.feed(stream[i : i + chunk])
    ]
    assert reading in items


# --- heading frame -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("frame", "compass", "psi_deg"),
    [
        (HeadingFrame(), 0.0, 0.0),  # bow north = world X
        (HeadingFrame(), 90.0, -90.0),  # east is -Y (Y is west)
        (HeadingFrame(), 270.0, 90.0),
        (HeadingFrame(declination_deg=10.0), 80.0, -90.0),  # true = magnetic + east declination
        (HeadingFrame(mounting_offset_deg=5.0), 95.0, -90.0),  # compass turned 5 deg to starboard
        (HeadingFrame(x_axis_bearing_deg=90.0), 90.0, 0.0),  # world X points east
    ],
)
def test_heading_frame_examples(frame: HeadingFrame, compass: float, psi_deg: float) -> None:
    assert frame.psi(compass) == pytest.approx(math.radians(psi_deg))


@given(st.floats(0, 359.99), st.floats(-30, 30), st.floats(-180, 180), st.floats(-180, 180))
def test_heading_frame_inverts(compass: float, decl: float, mount: float, bearing: float) -> None:
    frame = HeadingFrame(mount, decl, bearing)
    assert -math.pi <= frame.psi(compass) < math.pi
    back = frame.compass_deg(frame.psi(compass))
    assert math.cos(math.radians(back - compass)) == pytest.approx(1.0)


# --- driver against its twin ---------------------------------------------------------------


def _start(twin: CompassTwin, stall_timeout_s: float = 0.5,
           **kwargs) -> tuple[Tcm2Driver, Collector, list[asyncio.Task]]:
    sink, health = Collector(), DriverHealth("compass")
    link = serial_link(twin.path, health, stall_timeout_s=stall_timeout_s)
    driver = Tcm2Driver(link, sink, health=health, frame=twin.frame, **kwargs)
    return driver, sink, [asyncio.create_task(twin.run()), asyncio.create_task(driver.run())]


async def _stop(tasks: list[asyncio.Task]) -> None:
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


@pytest.mark.asyncio
async def test_startup_commands_configure_the_compass(tmp_path) -> None:
    twin = CompassTwin(lambda: CompassTruth(0.3), continuous=False, rate_hz=20.0)
    _, sink, tasks = _start(twin)
    await sink.wait_for(2)
    assert twin.commands == ["h", "sp=8", "sdo=t", "go"]
    assert twin.rate_hz == 8.0 and twin.continuous
    assert sink.items[-1][0].psi == pytest.approx(0.3, abs=1e-3)
    await _stop(tasks)


@pytest.mark.asyncio
async def test_silent_device_gives_one_clear_startup_error() -> None:
    twin = CompassTwin(lambda: CompassTruth(0.0), continuous=False)
    twin.answers_commands = False
    _, _, tasks = _start(twin, reply_timeout_s=0.1)
    with pytest.raises(Tcm2ConfigurationError, match=r"did not answer 'h' within 0\.1 s"):
        await tasks[1]
    await _stop(tasks)


@pytest.mark.asyncio
async def test_refused_command_is_reported() -> None:
    twin = CompassTwin(lambda: CompassTruth(0.0), continuous=False)
    twin._execute = lambda command: twin.device.send(b":E010\r\n")  # an older firmware
    _, _, tasks = _start(twin, reply_timeout_s=0.5)
    with pytest.raises(Tcm2ConfigurationError, match="refused 'h': E010"):
        await tasks[1]
    await _stop(tasks)


@pytest.mark.asyncio
async def test_out_of_range_samples_are_discarded_and_distortion_is_flagged() -> None:
    twin = CompassTwin(lambda: CompassTruth(1.0), rate_hz=40.0)
    driver, sink, tasks = _start(twin, configure=False)
    await sink.wait_for(2)
    twin.faults = Tcm2Fault.MAGNETOMETER_RANGE | Tcm2Fault.DISTORTION
    await until(lambda: driver.health.rejections.get("sensor_range", 0) >= 3)
    assert driver.health.state == "sensor_error"
    published = len(sink.items)
    twin.faults = Tcm2Fault.DISTORTION
    await sink.wait_for(published + 2)
    measurement, health = sink.items[-1]
    assert measurement.distortion and health.state == "ok"
    assert health.rejected >= 3 and "MAGNETOMETER_RANGE" in health.last_error
    await _stop(tasks)


@pytest.mark.asyncio
async def test_garbage_bursts_are_counted_and_samples_keep_flowing() -> None:
    twin = CompassTwin(lambda: CompassTruth(-2.0), rate_hz=40.0)
    _, sink, tasks = _start(twin, configure=False)
    await sink.wait_for(2)
    twin.device.send(b"\x00\x13$C12.\xff\xfe*ZZ\r\n$C1.0*00\r\n" + b"\xaa" * 300)
    await sink.wait_for(len(sink.items) + 3)
    health = sink.items[-1][1]
    assert health.resyncs >= 1 and health.checksum_errors == 1 and health.dropped_frames >= 1
    assert health.state == "ok"
    await _stop(tasks)


@pytest.mark.asyncio
async def test_unplug_stall_and_replug(tmp_path) -> None:
    twin = CompassTwin(lambda: CompassTruth(0.5), rate_hz=40.0, link_path=tmp_path / "compass")
    driver, sink, tasks = _start(twin, configure=False, stall_timeout_s=0.15)
    await sink.wait_for(2)

    twin.silent = True
    await until(lambda: driver.health.state == "stalled")
    twin.silent = False
    await until(lambda: driver.health.state == "ok")

    twin.device.unplug()
    await until(lambda: driver.health.state == "disconnected")
    assert not driver.health.connected and driver.health.reconnects == 1
    twin.device.plug()
    published = len(sink.items)
    await sink.wait_for(published + 2)
    measurement, health = sink.items[-1]
    assert health.connected and health.state == "ok" and health.reconnects == 1
    assert measurement.psi == pytest.approx(0.5, abs=1e-3)
    await _stop(tasks)
