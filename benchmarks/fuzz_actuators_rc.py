"""Fuzz the SBUS stream decoder, the PPM line decoder and the Maestro twin's parser.

Each gets random bytes and mutated valid input (bit flips, cuts, insertions, splices); the only
exception allowed is the codec's own error. Prints crashes (must be 0) and throughput.
Run by hand: ``.venv/bin/python benchmarks/fuzz_actuators_rc.py [--inputs N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import random
import time
import traceback
from collections.abc import Callable

from drivers.actuators import encode_set_target
from drivers.common import CodecError
from drivers.rc import (
    PpmStreamDecoder,
    SbusFrame,
    SbusStreamDecoder,
    decode_ppm_line,
    decode_sbus_frame,
    encode_ppm_line,
    encode_sbus_frame,
)
from sim.twins.actuators import MaestroParser


def _mutate(rng: random.Random, data: bytes) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(4)
        if op == 0 and buf:
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1 and buf:
            del buf[rng.randrange(len(buf)) :]
        elif op == 2:
            i = rng.randint(0, len(buf))
            buf[i:i] = rng.randbytes(rng.randint(1, 8))
        elif buf:
            i, j = sorted(rng.randrange(len(buf)) for _ in range(2))
            buf[i:i] = buf[i:j]
    return bytes(buf)


def _sbus_input(rng: random.Random) -> bytes:
    frames = b"".join(
        encode_sbus_frame(
            SbusFrame(tuple(rng.randrange(2048) for _ in range(16)), failsafe=rng.random() < 0.1),
            rng.randrange(256),
        )
        for _ in range(rng.randint(1, 3))
    )
    return frames if rng.random() < 0.3 else _mutate(rng, frames)


def _ppm_input(rng: random.Random) -> bytes:
    widths = [rng.uniform(800, 2200) for _ in range(rng.randint(1, 16))]
    return _mutate(rng, encode_ppm_line(widths))


def _maestro_input(rng: random.Random) -> bytes:
    commands = b"".join(
        encode_set_target(rng.randrange(6), rng.uniform(500, 2500)) for _ in range(3)
    )
    return _mutate(rng, commands + bytes([0xA1, 0x90, rng.randrange(8)]))


def _fuzz(
    name: str,
    n: int,
    make: Callable[[random.Random], bytes],
    consume: Callable[[bytes, int], object],
    rng: random.Random,
) -> int:
    inputs = [make(rng) if i % 2 else rng.randbytes(rng.randint(0, 64)) for i in range(n)]
    crashes = 0
    start = time.perf_counter()
    for i, data in enumerate(inputs):
        try:
            consume(data, i)
        except CodecError:
            pass
        except Exception:
            crashes += 1
            if crashes <= 3:
                traceback.print_exc()
    elapsed = time.perf_counter() - start
    total = sum(map(len, inputs))
    print(
        f"{name:<26} {n:>8} inputs  {crashes} crashes  "
        f"{n / elapsed:>10.0f} inputs/s  {total / elapsed / 1e6:6.2f} MB/s"
    )
    return crashes


def main() -> int:
    """Run every fuzzer; exit status 1 if any crashed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    sbus_stream, ppm_stream, maestro = SbusStreamDecoder(), PpmStreamDecoder(), MaestroParser()
    crashes = sum(
        (
            _fuzz("SBUS frame decoder", args.inputs, _sbus_input,
                  lambda d, i: decode_sbus_frame(d[:25]), rng),
            _fuzz("SBUS stream decoder", args.inputs, _sbus_input,
                  lambda d, i: sbus_stream.feed(d, i * 4_000_000 * (i % 3 == 0)), rng),
            _fuzz("PPM line decoder", args.inputs, _ppm_input,
                  lambda d, i: decode_ppm_line(d.split(b"\n")[0]), rng),
            _fuzz("PPM stream decoder", args.inputs, _ppm_input,
                  lambda d, i: ppm_stream.feed(d), rng),
            _fuzz("Maestro twin parser", args.inputs, _maestro_input,
                  lambda d, i: maestro.feed(d), rng),
        )
    )  # fmt: skip
    print(f"total crashes: {crashes}")
    return 1 if crashes else 0


if __name__ == "__main__":
    raise SystemExit(main())
