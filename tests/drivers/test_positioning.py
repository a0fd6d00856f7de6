"""HX900 positioning: line grammar, two-circle fix and covariance, pairing, driver faults."""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pytest
from driver_harness import Collector, until
from hypothesis import given
from hypothesis import strategies as st

from drivers.common import DriverHealth, FramingError
from drivers.positioning import (
    Baseline,
    PingPairer,
    PingStart,
    PositioningDecoder,
    PositioningDriver,
    PositioningError,
    RangeReading,
    Rejected,
    grammar,
    intersect,
    serial_link,
)
from sim.twins.positioning import PositioningTwin

DEFAULT = grammar("hexamite-rxc")


# --- grammar --------------------------------------------------------------------------------


def test_default_grammar_examples() -> None:
    assert DEFAULT.parse(b"R1 X2 C6353") == RangeReading(1, 2, 6.353)
    assert DEFAULT.parse(b"R2 X1 C6105 U1") == RangeReading(2, 1, 6.105)
    assert DEFAULT.parse(b"X1") == PingStart(1)
    with pytest.raises(PositioningError, match="hexamite-rxc"):
        DEFAULT.parse(b"R1 X2 C-5")


def test_unknown_grammar_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"'hx900-real'.*known: hexamite-rxc"):
        grammar("hx900-real")


def test_decoder_salvages_a_report_after_noise_and_counts_the_resync() -> None:
    items = list(PositioningDecoder(DEFAULT).feed(b"R1 X1 C12R2 X1 C2345\r\n\xff\xfe\r\n"))
    assert isinstance(items[0], FramingError)
    assert items[1] == RangeReading(2, 1, 2.345)
    assert isinstance(items[2], PositioningError)


ranges = st.builds(
    RangeReading,
    pilot=st.integers(0, 999),
    beacon=st.integers(0, 999),
    range_m=st.integers(0, 999_999).map(lambda mm: mm / 1000),
)


@given(st.binary(max_size=100))
def test_arbitrary_bytes_raise_only_the_codec_error(data: bytes) -> None:
    with contextlib.suppress(PositioningError):
        DEFAULT.parse(data)
    for item in PositioningDecoder(DEFAULT).feed(data):
        assert isinstance(item, RangeReading | PingStart | PositioningError | FramingError)


@given(ranges)
def test_encoded_ranges_parse_back(reading: RangeReading) -> None:
    assert DEFAULT.parse(DEFAULT.encode_range(reading).rstrip()) == reading


@given(ranges, st.binary(max_size=60), st.binary(max_size=60), st.integers(1, 30))
def test_valid_line_survives_garbage_around_it(
    reading: RangeReading, before: bytes, after: bytes, chunk: int
) -> None:
    stream = before + DEFAULT.encode_range(reading) + after
    decoder = PositioningDecoder(DEFAULT)
    chunks = [stream[i : i + chunk] for i in range(0, len(stream), chunk)]
    assert reading in [item for part in chunks for item in decoder.feed(part)]


# --- geometry -------------------------------------------------------------------------------

BASE = Baseline(positions=((0.0, 0.0), (2.0, 0.0)), range_sigma_m=0.01)


def test_square_crossing_has_isotropic_covariance() -> None:
    fix = intersect(math.sqrt(2), math.sqrt(2), BASE)
    np.testing.assert_allclose(fix.xy, [1.0, 1.0])
    np.testing.assert_allclose(fix.covariance, 1e-4 * np.eye(2), atol=1e-12)
    assert fix.crossing_deg == pytest.approx(90.0)


def test_water_side_picks_the_solution() -> None:
    right = Baseline(positions=BASE.positions, water_side="right")
    np.testing.assert_allclose(intersect(math.sqrt(2), math.sqrt(2), right).xy, [1.0, -1.0])


@pytest.mark.parametrize(
    ("r_a", "r_b", "reason"),
    [
        (10.5, 10.0, "out_of_range"),
        (0.1, 2.0, "out_of_range"),
        (0.5, 0.5, "no_intersection"),
        (5.0, 8.0, "no_intersection"),
        (1.01, 1.01, "poor_geometry"),  # almost on the baseline
        (9.9, 9.9, "poor_geometry"),  # far away: nearly parallel circles
    ],
)
def test_bad_ranges_and_geometry_are_rejected_with_a_reason(
    r_a: float, r_b: float, reason: str
) -> None:
    with pytest.raises(Rejected) as rejected:
        intersect(r_a, r_b, BASE)
    assert rejected.value.reason == reason


water_points = st.tuples(st.floats(-4.0, 6.0), st.floats(0.5, 6.0))


@given(water_points)
def test_fix_recovers_the_point_and_its_covariance_matches_finite_differences(point) -> None:
    p = np.array(point)
    r_a, r_b = (float(np.linalg.norm(p - q)) for q in np.array(BASE.positions))
    try:
        fix = intersect(r_a, r_b, BASE)
    except Rejected:
        return  # outside the trusted region; the rejection cases are tested above
    np.testing.assert_allclose(fix.xy, p, atol=1e-9)
    h = 1e-6
    jacobian = np.column_stack(
        [
            (intersect(r_a + h, r_b, BASE).xy - intersect(r_a - h, r_b, BASE).xy) / (2 * h),
            (intersect(r_a, r_b + h, BASE).xy - intersect(r_a, r_b - h, BASE).xy) / (2 * h),
        ]
    )
    expected = BASE.range_sigma_m**2 * jacobian @ jacobian.T
    np.testing.assert_allclose(fix.covariance, expected, rtol=1e-4, atol=1e-12)


def test_baseline_validation() -> None:
    with pytest.raises(ValueError, match="distinct"):
        Baseline(positions=((1.0, 1.0), (1.0, 1.0)))
    with pytest.raises(ValueError, match="water_side"):
        Baseline(water_side="up")  # type: ignore[arg-type]


# --- pairing --------------------------------------------------------------------------------


def test_pairing_by_ping_window_and_sequence() -> None:
    pairer = PingPairer((1, 2), window_ns=100)
    a, b = RangeReading(1, 7, 3.0), RangeReading(2, 7, 4.0)
    assert pairer.add(b, 0) == (None, [])
    assert pairer.add(a, 50) == ((a, b), [])  # ordered (pilot 1, pilot 2) whatever the arrival
    assert pairer.add(a, 100) == (None, [])
    assert pairer.add(b, 300) == (None, [a])  # too late: a different ping
    assert pairer.start_ping() == [b]
    assert pairer.add(RangeReading(1, 7, 3.0, sequence=1), 0) == (None, [])
    assert pairer.add(RangeReading(2, 7, 4.0, sequence=2), 1) == (
        None,
        [RangeReading(1, 7, 3.0, sequence=1)],
    )


# --- driver faults ---------------------------------------------------------------------------


def test_driver_counts_each_rejection_reason() -> None:
    sink = Collector()
    driver = PositioningDriver(serial_link("/nonexistent", health := DriverHealth("pos")), sink,
                               health=health, baseline=BASE)
    stream = b"X1\r\nR1 X1 C1414\r\nR2 X1 C1414\r\nR1 X1 C500\r\nR2 X1 C500\r\n"
    stream += b"R3 X1 C1000\r\nR1 X1 C1000\r\nX1\r\nR1 X1 C11000\r\nR2 X1 C11000\r\nbad\r\n"
    for item in PositioningDecoder(DEFAULT).feed(stream):
        driver.handle(item, 0)
    assert len(sink.items) == 1
    np.testing.assert_allclose(sink.items[0][0].xy, [1.0, 1.0], atol=2e-3)
    assert driver.health.rejections == {
        "no_intersection": 1,
        "unknown_pilot": 1,
        "unpaired": 1,
        "out_of_range": 1,
    }
    assert driver.health.dropped_frames == 1


@pytest.mark.asyncio
async def test_unplug_replug_stall_and_garbage(tmp_path) -> None:
    twin = PositioningTwin(
        lambda: (1.0, 1.5), baseline=BASE, rate_hz=20.0, link_path=tmp_path / "radio"
    )
    sink = Collector()
    health = DriverHealth("positioning")
    driver = PositioningDriver(serial_link(twin.path, health, stall_timeout_s=0.2), sink,
                               health=health, baseline=BASE)
    tasks = [asyncio.create_task(twin.run()), asyncio.create_task(driver.run())]
    await sink.wait_for(2)

    twin.device.send(b"\x00\xff garbage \r\nR1 X1 C99\x00\r\n")
    await sink.wait_for(len(sink.items) + 2)
    assert sink.items[-1][1].dropped_frames >= 2 and sink.items[-1][1].state == "ok"

    twin.drop_probability = 1.0  # the boat out of radio range
    await until(lambda: driver.health.state == "stalled")
    twin.drop_probability = 0.0
    await until(lambda: driver.health.state == "ok")

    twin.device.unplug()
    await until(lambda: driver.health.state == "disconnected")
    twin.device.plug()
    await sink.wait_for(len(sink.items) + 2)
    measurement, health = sink.items[-1]
    assert health.reconnects == 1 and health.connected and health.state == "ok"
    np.testing.assert_allclose(measurement.xy, [1.0, 1.5], atol=2e-3)
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
