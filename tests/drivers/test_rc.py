"""RC receiver codecs and interpretation: SBUS frames, PPM capture lines, switch, sticks, loss."""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from driver_harness import FakeClock, until
from hypothesis import given
from hypothesis import strategies as st

from drivers.common import DriverHealth
from drivers.rc import (
    SBUS_FRAME_LEN,
    PpmError,
    PpmFrame,
    PpmStreamDecoder,
    RcConfig,
    RcLoss,
    RcReceiver,
    RcState,
    SbusError,
    SbusFrame,
    SbusStreamDecoder,
    StickCalibration,
    SwitchPosition,
    SwitchThresholds,
    decode_ppm_line,
    decode_sbus_frame,
    decode_switch,
    encode_ppm_line,
    encode_sbus_frame,
    interpret,
    sbus_raw_to_us,
    sbus_us_to_raw,
)

MS = 1_000_000
CENTRED = (992,) * 16

raw_channels = st.lists(st.integers(0, 0x7FF), min_size=16, max_size=16).map(tuple)
sbus_frames = st.builds(
    SbusFrame, raw_channels, st.booleans(), st.booleans(), st.booleans(), st.booleans()
)


def _frame_bytes(channels: dict[int, int], flags: int = 0, end: int = 0) -> bytes:
    """A frame written out by hand: channel i's bit b is bit 11 i + b of bytes 1..22."""
    data = bytearray(22)
    for channel, raw in channels.items():
        for b in range(11):
            if raw >> b & 1:
                bit = 11 * channel + b
                data[bit // 8] |= 1 << (bit % 8)
    return bytes([0x0F, *data, flags, end])


def test_sbus_example_frames_decode_bit_by_bit() -> None:
    assert _frame_bytes({0: 1})[1] == 0x01
    assert _frame_bytes({1: 1})[2] == 0x08  # channel 2 starts at bit 11
    assert _frame_bytes({0: 0x7FF})[1:3] == b"\xff\x07"
    channels = {0: 172, 1: 1811, 2: 992, 7: 0x555, 15: 0x7FF}
    frame = decode_sbus_frame(_frame_bytes(channels, flags=0x0C, end=0x04))
    assert frame.channels == tuple(channels.get(i, 0) for i in range(16))
    assert frame.failsafe and frame.frame_lost and not frame.ch17 and not frame.ch18
    digital = decode_sbus_frame(_frame_bytes({}, flags=0x03))
    assert digital.ch17 and digital.ch18 and not digital.failsafe and not digital.frame_lost
    assert encode_sbus_frame(frame, end_byte=0x04) == _frame_bytes(channels, flags=0x0C, end=0x04)


def test_sbus_widths_follow_the_172_1811_convention() -> None:
    assert sbus_raw_to_us(172) == 1000.0 and sbus_raw_to_us(1811) == 2000.0
    assert sbus_us_to_raw(1500.0) == 992 and sbus_us_to_raw(5000.0) == 0x7FF
    assert sbus_us_to_raw(-100.0) == 0


def test_sbus_rejects_bad_frames_with_one_line() -> None:
    with pytest.raises(SbusError, match="25 bytes"):
        decode_sbus_frame(b"\x0f" * 24)
    with pytest.raises(SbusError, match="header"):
        decode_sbus_frame(b"\x00" * 25)
    with pytest.raises(SbusError, match="11 bits"):
        encode_sbus_frame(SbusFrame((2048,) * 16))


@given(st.binary(max_size=60))
def test_sbus_decoder_raises_only_its_error(data: bytes) -> None:
    with contextlib.suppress(SbusError):
        decode_sbus_frame(data)


@given(sbus_frames, st.integers(0, 255))
def test_sbus_round_trip(frame: SbusFrame, end: int) -> None:
    assert decode_sbus_frame(encode_sbus_frame(frame, end)) == frame


@given(
    st.lists(st.binary(max_size=80), max_size=3),
    st.lists(sbus_frames, min_size=1, max_size=4),
    st.lists(st.binary(max_size=80), max_size=3),
    st.data(),
)
def test_sbus_frames_survive_garbage_before_and_after(
    before: list[bytes], frames: list[SbusFrame], after: list[bytes], data: st.DataObject
) -> None:
    decoder = SbusStreamDecoder()
    t = 0
    out: list[SbusFrame] = []
    for chunk in before:
        out += decoder.feed(chunk, t)
        t += 7 * MS
    for frame in frames:  # each frame in pieces over its 3 ms on the wire, then a gap
        raw = encode_sbus_frame(frame)
        cut = sorted(data.draw(st.lists(st.integers(0, SBUS_FRAME_LEN), max_size=3)))
        for start, end in zip([0, *cut], [*cut, SBUS_FRAME_LEN], strict=True):
            out += decoder.feed(raw[start:end], t)
            t += MS // 4
        t += 7 * MS
    for chunk in after:
        out += decoder.feed(chunk, t)
        t += 7 * MS
    found = iter(out)
    assert all(any(f == g for g in found) for f in frames)  # in order, bogus ones allowed


def test_sbus_resyncs_inside_one_burst_on_a_confirmed_header() -> None:
    frames = [SbusFrame(tuple(range(i, i + 16))) for i in (3, 40, 900)]
    burst = b"\x01\x02\xff" * 9 + b"".join(encode_sbus_frame(f) for f in frames)
    decoder = SbusStreamDecoder()
    assert decoder.feed(b"\x0f\x00", 0) == []  # a header cut short, then the line idles
    assert decoder.feed(burst, 10 * MS) == frames
    assert decoder.dropped_frames == 1 and decoder.resyncs == 1


@given(st.lists(st.binary(max_size=64), max_size=8))
def test_sbus_stream_never_raises(chunks: list[bytes]) -> None:
    decoder = SbusStreamDecoder()
    for i, chunk in enumerate(chunks):
        for frame in decoder.feed(chunk, i * MS):
            assert len(frame.channels) == 16


def test_ppm_line_examples() -> None:
    assert decode_ppm_line(b"1500 1500 1000 1500 1500 1500") == PpmFrame(
        (1500.0, 1500.0, 1000.0, 1500.0, 1500.0, 1500.0)
    )
    assert decode_ppm_line(b"1012.5\t1987  1500\r").widths_us == (1012.5, 1987.0, 1500.0)
    assert encode_ppm_line([1500.0, 1012.25]) == b"1500.0 1012.2\n"
    for bad, message in ((b"", r"1\.\.16"), (b"1500 x", "decimal"), (b"-5", "decimal")):
        with pytest.raises(PpmError, match=message):
            decode_ppm_line(bad)
    with pytest.raises(PpmError, match=r"1\.\.16"):
        decode_ppm_line(b"1500 " * 17)


@given(st.binary(max_size=200))
def test_ppm_decoder_raises_only_its_error(line: bytes) -> None:
    try:
        frame = decode_ppm_line(line)
    except PpmError:
        return
    assert 1 <= len(frame.widths_us) <= 16


widths = st.lists(st.integers(0, 99_999_0).map(lambda tenths: tenths / 10), min_size=1, max_size=16)


@given(st.binary(max_size=300), st.lists(widths, min_size=1, max_size=4), st.binary(max_size=300))
def test_ppm_lines_survive_garbage_before_and_after(
    before: bytes, lines: list[list[float]], after: bytes
) -> None:
    stream = before + b"\n" + b"".join(encode_ppm_line(w) for w in lines) + after
    decoder = PpmStreamDecoder()
    out = []
    for i in range(0, len(stream), 7):  # chunked
        out += decoder.feed(stream[i : i + 7])
    found = iter(f.widths_us for f in out)
    assert all(any(tuple(w) == g for g in found) for w in lines)


def test_ppm_stream_skips_the_partial_first_line_and_counts_bad_lines() -> None:
    decoder = PpmStreamDecoder()
    frames = decoder.feed(b"00 1500 1500\n1500 1600 1700\nnoise\n" + b"9" * 200 + b"1500\n")
    assert [f.widths_us for f in frames] == [(1500.0, 1600.0, 1700.0)]
    assert decoder.resyncs == 2  # the bad line and the overlong one
    assert [f.widths_us for f in decoder.feed(b"1400\n")] == [(1400.0,)]


def test_switch_positions_need_the_hysteresis_to_change() -> None:
    t = SwitchThresholds(low_middle_us=1333, middle_high_us=1667, hysteresis_us=40)
    assert decode_switch(1000, None, t) is SwitchPosition.LOW
    assert decode_switch(1500, None, t) is SwitchPosition.MIDDLE
    assert decode_switch(1700, None, t) is SwitchPosition.HIGH
    assert decode_switch(1360, SwitchPosition.LOW, t) is SwitchPosition.LOW
    assert decode_switch(1380, SwitchPosition.LOW, t) is SwitchPosition.MIDDLE
    assert decode_switch(1300, SwitchPosition.MIDDLE, t) is SwitchPosition.MIDDLE
    assert decode_switch(1290, SwitchPosition.MIDDLE, t) is SwitchPosition.LOW
    assert decode_switch(1640, SwitchPosition.HIGH, t) is SwitchPosition.HIGH
    assert decode_switch(1620, SwitchPosition.HIGH, t) is SwitchPosition.MIDDLE
    assert decode_switch(1000, SwitchPosition.HIGH, t) is SwitchPosition.LOW
    with pytest.raises(ValueError, match="thresholds"):
        SwitchThresholds(low_middle_us=1500, middle_high_us=1550, hysteresis_us=40)


@given(st.floats(1000, 2000), st.sampled_from(list(SwitchPosition)))
def test_switch_jitter_inside_the_hysteresis_never_toggles(
    width: float, start: SwitchPosition
) -> None:
    t = SwitchThresholds()
    settled = decode_switch(width, start, t)
    for jitter in (-39.0, 39.0, -20.0, 0.0):
        assert decode_switch(width + jitter, settled, t) in (
            settled,
            decode_switch(width + jitter, None, t),
        )
    assert decode_switch(width, settled, t) is settled


def test_stick_normalisation_endpoints_deadband_and_reverse() -> None:
    stick = StickCalibration(min_us=1100, centre_us=1520, max_us=1940, deadband_us=10)
    assert stick.normalise(1520) == 0.0 and stick.normalise(1529) == 0.0
    assert stick.normalise(1940) == 1.0 and stick.normalise(1100) == -1.0
    assert stick.normalise(2100) == 1.0 and stick.normalise(900) == -1.0
    assert stick.normalise(1735) == pytest.approx(0.5)
    reverse = StickCalibration(reversed=True)
    assert reverse.normalise(2000) == -1.0 and reverse.width_us(-1.0) == 2000.0
    with pytest.raises(ValueError, match="min < centre < max"):
        StickCalibration(min_us=1500, centre_us=1500)


@given(st.floats(-1, 1), st.booleans())
def test_stick_width_is_the_inverse_of_normalise(value: float, reverse: bool) -> None:
    stick = StickCalibration(
        min_us=990, centre_us=1510, max_us=2010, deadband_us=8, reversed=reverse
    )
    assert stick.normalise(stick.width_us(value)) == pytest.approx(value, abs=1e-9)


CONFIG = RcConfig(throttle_channel=3, azimuth_channel=1, mode_channel=5)


def test_interpret_reads_sticks_and_switch() -> None:
    state = interpret(PpmFrame((1750.0, 1500.0, 1250.0, 1500.0, 2000.0, 1500.0)), CONFIG, None, 7)
    assert state.signal_ok and not state.lost and state.reason == ""
    assert (state.throttle, state.azimuth, state.switch) == (-0.5, 0.5, SwitchPosition.HIGH)
    assert state.t_ns == 7


def test_interpret_declares_failsafe_and_bad_widths_lost() -> None:
    failsafe = interpret(SbusFrame(CENTRED, failsafe=True), CONFIG, SwitchPosition.HIGH, 0)
    assert failsafe.lost and failsafe.loss is RcLoss.FAILSAFE and failsafe.switch is None
    assert failsafe.throttle == 0.0
    wild = interpret(PpmFrame((1500.0, 1500.0, 2500.0, 1500.0, 1500.0)), CONFIG, None, 0)
    assert wild.loss is RcLoss.OUT_OF_RANGE and "throttle channel 3 at 2500 us" in wild.reason
    short = interpret(PpmFrame((1500.0, 1500.0, 1500.0)), CONFIG, None, 0)
    assert short.loss is RcLoss.OUT_OF_RANGE and "no mode channel" in short.reason


class _Chunks:
    """A byte source fed by the test."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[bytes] = asyncio.Queue()
        self.closed = False

    async def read(self) -> bytes:
        return await self.queue.get()

    async def close(self) -> None:
        self.closed = True


@pytest.mark.asyncio
async def test_receiver_publishes_states_and_declares_silence_lost() -> None:
    source, clock = _Chunks(), FakeClock()
    published: list[tuple[object, DriverHealth]] = []
    config = RcConfig(timeout_s=0.04)
    health = DriverHealth("rc")
    receiver = RcReceiver(
        source,
        PpmStreamDecoder(),
        config,
        health=health,
        publish=lambda s, h: published.append((s, h)),
        clock=clock.now_ns,
        sleep=clock.sleep,
    )
    task = asyncio.create_task(receiver.run())
    await clock.advance(0.03)
    assert receiver.state.loss is RcLoss.NO_SIGNAL
    source.queue.put_nowait(b"\n1500 1500 2000 1500 1500 1500\n")
    await until(lambda: receiver.state.signal_ok)
    assert receiver.state.throttle == 1.0
    assert health.samples == 1 and health.state == "ok"
    await clock.advance(0.03)  # within the timeout: still live
    assert receiver.state.signal_ok
    await clock.advance(0.05)
    assert receiver.state.loss is RcLoss.TIMEOUT and health.state == "signal_lost"
    source.queue.put_nowait(b"1500 1500 1500 1500 1000 1500\n")
    await until(lambda: receiver.state.signal_ok)
    assert receiver.state.switch is SwitchPosition.LOW
    assert published[-1][1].samples == 2 and published[-1][1] is not health
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert source.closed


@pytest.mark.asyncio
async def test_a_stalled_process_is_not_a_silent_receiver() -> None:
    # The watchdog on a fake clock, frames arriving every check. One check wakes 1 s
    # late with the frame sent meanwhile still unread: not a loss. Then the receiver
    # really falls silent: a loss, declared once the judging clock has caught up.
    source = _Chunks()
    now = [0]
    phase = ["live"]
    checks = {"live": 0, "stall": 0, "dead": 0}
    frame = b"1500 1500 1500 1500 1000 1500\n"

    async def sleep(seconds: float) -> None:
        await asyncio.sleep(0)
        checks[phase[0]] += 1
        now[0] += 1_000_000_000 if phase[0] == "stall" else round(seconds * 1e9)
        if phase[0] != "dead":
            source.queue.put_nowait(frame)  # after the yield: read after this check
        if phase[0] == "stall":
            phase[0] = "live"

    losses: list[tuple[str, RcLoss]] = []

    def publish(state: RcState, health: DriverHealth) -> None:
        if state.loss is not None:
            losses.append((phase[0], state.loss))

    receiver = RcReceiver(source, PpmStreamDecoder(), RcConfig(timeout_s=0.04),
                          health=DriverHealth("rc"), publish=publish,
                          clock=lambda: now[0], sleep=sleep)
    source.queue.put_nowait(b"\n" + frame)
    task = asyncio.create_task(receiver.run())

    async def until(condition, limit: int) -> None:
        for _ in range(limit):
            if condition():
                return
            await asyncio.sleep(0)
        raise AssertionError("condition not reached")

    await until(lambda: checks["live"] >= 5, 1000)
    phase[0] = "stall"
    await until(lambda: checks["live"] >= 12, 1000)
    assert receiver.state.signal_ok and losses == []  # the stall was not taken for silence
    phase[0] = "dead"
    await until(lambda: receiver.state.loss is RcLoss.TIMEOUT, 5000)
    assert checks["dead"] <= 1.0 / 0.02 + 4  # within the stall's length of catching up
    assert losses[0] == ("dead", RcLoss.TIMEOUT)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
