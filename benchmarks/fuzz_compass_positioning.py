"""Fuzz the TCM2.6 and HX900 codecs: random and mutated inputs, crash count and throughput.

A crash is any exception other than the codec's own error type. Run by hand:

    .venv/bin/python benchmarks/fuzz_compass_positioning.py [--cases 100000] [--seed 0]
"""

from __future__ import annotations

import argparse
import random
import time
from collections.abc import Callable

from drivers.common import CodecError
from drivers.positioning import PositioningDecoder, RangeReading, grammar
from drivers.tcm2 import (
    CompassReading,
    Tcm2Decoder,
    Tcm2Fault,
    checksum,
    decode_line,
    encode_hdm,
    encode_word,
)

HX = grammar("hexamite-rxc")


def compass_seed(rng: random.Random) -> bytes:
    """A valid TCM2 line: a standard word with random fields, or an NMEA heading."""
    if rng.random() < 0.2:
        return encode_hdm(rng.uniform(0, 359.9))
    maybe = lambda value: value if rng.random() < 0.7 else None  # noqa: E731
    return encode_word(
        CompassReading(
            heading_deg=maybe(round(rng.uniform(0, 359.9), 1)),
            pitch_deg=maybe(round(rng.uniform(-90, 90), 1)),
            roll_deg=maybe(round(rng.uniform(-90, 90), 1)),
            field_ut=(maybe(rng.uniform(-99, 99)), maybe(rng.uniform(-99, 99)), None),
            temperature_c=maybe(round(rng.uniform(-40, 85), 1)),
            faults=Tcm2Fault(rng.getrandbits(12) if rng.random() < 0.3 else 0),
        )
    )


def compass_resealed(rng: random.Random) -> bytes:
    """A mutated TCM2 line with its checksum recomputed, so the field parser is exercised."""
    body = compass_seed(rng)[1:].split(b"*")[0]
    mutated = mutate(body, rng).replace(b"*", b"")
    return b"$" + mutated + b"*" + f"{checksum(mutated):02X}".encode() + b"\r\n"


def positioning_seed(rng: random.Random) -> bytes:
    """A valid range line or ping line in the default grammar."""
    if rng.random() < 0.2:
        return HX.encode_ping(rng.randint(1, 3))
    return HX.encode_range(RangeReading(rng.randint(1, 2), rng.randint(1, 3), rng.uniform(0, 16)))


def mutate(data: bytes, rng: random.Random) -> bytes:
    """Flip, insert, delete, duplicate or truncate a few bytes of ``data``."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        pos = rng.randrange(len(buf) + 1)
        if op == 0 and buf:
            buf[min(pos, len(buf) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1:
            buf[pos:pos] = bytes([rng.randrange(256)])
        elif op == 2 and buf:
            del buf[min(pos, len(buf) - 1)]
        elif op == 3:
            buf[pos:pos] = buf[pos : pos + rng.randint(1, 8)]
        else:
            del buf[pos:]
    return bytes(buf)


def fuzz(
    name: str,
    generators: list[Callable[[random.Random], bytes]],
    decode_one: Callable[[bytes], object],
    stream_decoder: Callable[[], object],
    cases: int,
    rng: random.Random,
) -> int:
    """Feed ``cases`` inputs to the line decoder and a streaming decoder; print the results."""
    generators = [lambda rng: rng.randbytes(rng.randint(0, 80)), *generators]
    inputs = [generators[i % len(generators)](rng) for i in range(cases)]
    crashes = decoded = 0
    start = time.perf_counter()
    for data in inputs:
        try:
            decode_one(data.rstrip(b"\r\n"))
            decoded += 1
        except CodecError:
            pass
        except Exception as exc:  # the fuzzer's whole point is to catch anything else
            crashes += 1
            if crashes <= 5:
                print(f"  CRASH {name}: {type(exc).__name__}: {exc} on {data!r}")
    line_s = time.perf_counter() - start

    decoder = stream_decoder()
    stream = b"".join(inputs)
    start = time.perf_counter()
    items = 0
    try:
        for offset in range(0, len(stream), 64):
            items += sum(1 for _ in decoder.feed(stream[offset : offset + 64]))
    except Exception as exc:
        crashes += 1
        print(f"  CRASH {name} stream: {type(exc).__name__}: {exc}")
    stream_s = time.perf_counter() - start
    print(
        f"{name}: {cases} inputs, {crashes} crashes, {decoded} decoded as valid; "
        f"line decode {cases / line_s:,.0f} lines/s; "
        f"stream decode {len(stream) / stream_s / 1e6:.2f} MB/s ({items} items)"
    )
    return crashes


def main() -> None:
    """Fuzz both codecs and exit non-zero on any crash."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    compass = [lambda rng: mutate(compass_seed(rng), rng), compass_resealed]
    crashes = fuzz("tcm2", compass, decode_line, Tcm2Decoder, args.cases, rng)
    positioning = [lambda rng: mutate(positioning_seed(rng), rng)]
    crashes += fuzz(
        "positioning", positioning, HX.parse, lambda: PositioningDecoder(HX), args.cases, rng
    )
    print(f"total crashes: {crashes}")
    raise SystemExit(1 if crashes else 0)


if __name__ == "__main__":
    main()
