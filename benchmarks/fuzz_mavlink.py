"""Fuzz the vehicle's MAVLink input: random bytes, mutated frames and well-formed but invalid
messages sent over UDP into a running MavlinkLink (with the telemetry tests' boat behind it).

Counts crashes (the link task dying, or an exception inside a handler: both must be 0) and
state changes (commands reaching the daemon, missions published, parameters changed, mode
or arming changed: all must be 0, since every input sent is invalid; a mutation that
leaves a whole valid frame, e.g. junk inserted before it, is skipped and counted). Run by hand:
``.venv/bin/python benchmarks/fuzz_mavlink.py [--inputs N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import random
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "daemon"))

from mavlink_gcs import Gcs, free_udp_port, vehicle
from pymavlink.dialects.v20 import common as mavlink

from daemon.mavlink_link import MavlinkConfig
from daemon.messages import Mission

MISSION, FENCE = mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE
VALID_COMMANDS = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
                  mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_USER_1}


def _mutate(rng: random.Random, data: bytes) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(4)
        if op == 0 and buf:
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        elif op == 1 and buf:
            del buf[rng.randrange(len(buf)):]
        elif op == 2:
            i = rng.randint(0, len(buf))
            buf[i:i] = rng.randbytes(rng.randint(1, 8))
        elif buf:
            i = rng.randrange(len(buf))
            buf[i] = rng.randrange(256)
    return bytes(buf)


def _number(rng: random.Random) -> float:
    return rng.choice([math.nan, math.inf, -math.inf, -1.0, 2.0, 1e9, -1e9,
                       rng.uniform(-1e6, 1e6), 0.5])


def _invalid(rng: random.Random, mav) -> bytes:
    """A frame with a correct CRC whose content the vehicle must refuse."""
    kind = rng.randrange(7)
    if kind == 0:  # arm/disarm with a parameter that is neither 0 nor 1
        msg = mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                      _number(rng), 0, 0, 0, 0, 0, 0)
    elif kind == 1:  # set mode without the custom flag, or to an unknown custom mode
        base = rng.choice([0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED])
        custom = rng.choice([1, 2, 3, 7, 99, _number(rng)]) if base else 10
        msg = mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, base, custom,
                                      0, 0, 0, 0, 0)
    elif kind == 2:  # an unsupported command with random parameters
        command = rng.choice([c for c in range(0, 50000, 7) if c not in VALID_COMMANDS])
        msg = mav.command_long_encode(1, 1, command, 0, *[_number(rng) for _ in range(7)])
    elif kind == 3:  # a parameter that does not exist or a value out of bounds
        name = rng.choice([b"NOM_U", b"TRIM_DUR", b"LQR_R1", b"NOPE", b"", b"X" * 16])
        value = rng.choice([math.nan, math.inf, -5.0, 1e6])
        msg = mav.param_set_encode(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32)
    elif kind == 4:  # a mission item nobody asked for
        msg = mav.mission_item_int_encode(1, 1, rng.randrange(100), rng.randrange(20),
                                          rng.randrange(65536), 0, 1, *[_number(rng)] * 4,
                                          rng.randrange(-2**31, 2**31), 0, 0.0,
                                          rng.choice([MISSION, FENCE]))
    elif kind == 5:  # a mission of several goals, a fence too large, an unknown type
        msg = rng.choice([mav.mission_count_encode(1, 1, rng.randint(2, 65535), MISSION),
                          mav.mission_count_encode(1, 1, 60000, FENCE),
                          mav.mission_count_encode(1, 1, 3, 7)])
    else:  # clearing the goal, a set-mode message to an unknown mode
        msg = rng.choice([mav.mission_clear_all_encode(1, 1, MISSION),
                          mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                              rng.choice([1, 2, 3, 77]))])
    return msg.pack(mav)


def _valid_frames(mav) -> list[bytes]:
    """Frames that would change the vehicle if they arrived intact (mutation seeds)."""
    msgs = [
        mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                0, 0),
        mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 10, 0, 0, 0, 0, 0),
        mav.command_long_encode(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.param_set_encode(1, 1, b"NOM_U", 0.3, mavlink.MAV_PARAM_TYPE_REAL32),
        mav.mission_count_encode(1, 1, 1, MISSION),
        mav.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED,
                                    mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0.5, 0, 0,
                                    30000, 10000, 0, MISSION),
        mav.set_mode_encode(1, 1, 10),
    ]
    return [m.pack(mav) for m in msgs]


def _holds_a_frame(data: bytes) -> bool:
    """Whether a fresh parser finds a whole, valid frame in ``data``."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        messages = parser.parse_buffer(data) or []
    except mavlink.MAVError:
        return False
    return any(m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN")
               for m in messages)


def _state(link, boat) -> tuple:
    mission = boat.bus.topic("mission", Mission)
    return (len(boat.handled), mission.published, boat.mode.mode, boat.mode.armed,
            tuple(link.params_protocol.store.values().items()))


async def _fuzz(inputs: int, seed: int) -> int:
    rng = random.Random(seed)
    port = free_udp_port()
    gcs = Gcs(port)  # only to learn where the vehicle sends from, and to encode frames
    async with vehicle(MavlinkConfig(url=f"udpout:127.0.0.1:{port}")) as (link, boat):
        await gcs.recv("HEARTBEAT")
        (target,) = gcs.conn.clients
        gcs.close()
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(("127.0.0.1", port))
        raw.setblocking(False)
        seeds = _valid_frames(gcs.mav)
        groups = {  # name -> (input maker, whether a whole valid frame in it is skipped)
            "random bytes": (lambda: rng.randbytes(rng.randint(1, 300)), True),
            "mutated frames": (lambda: _mutate(rng, rng.choice(seeds)), True),
            "valid CRC, invalid content": (lambda: _invalid(rng, gcs.mav), False),
        }
        task = next(t for t in asyncio.all_tasks() if "MavlinkLink.run" in repr(t.get_coro()))
        failures = 0
        for name, (make, skip_intact) in groups.items():
            before = _state(link, boat)
            errors0 = link.counters.handler_errors
            seen0 = link.counters.received + link.counters.bad_data
            t0 = time.perf_counter()
            intact = 0
            for k in range(inputs):
                data = make()
                if skip_intact and _holds_a_frame(data):
                    intact += 1  # the mutation left a whole valid frame: not invalid input
                    continue
                raw.sendto(data, target)
                if k % 20 == 19:
                    await asyncio.sleep(0.002)
                    while True:  # drop the vehicle's answers
                        try:
                            raw.recv(65536)
                        except BlockingIOError:
                            break
            await asyncio.sleep(1.0)  # uploads in progress time out; commands get answered
            elapsed = time.perf_counter() - t0
            after = _state(link, boat)
            crashes = (link.counters.handler_errors - errors0) + (1 if task.done() else 0)
            changes = sum(a != b for a, b in zip(before, after, strict=True))
            seen = link.counters.received + link.counters.bad_data - seen0
            print(f"{name:26s} {inputs - intact:6d} inputs ({intact} intact frames skipped)  "
                  f"{seen:6d} frames seen  "
                  f"{crashes} crashes  {changes} state changes  {inputs / elapsed:8.0f} inputs/s")
            failures += crashes + changes
        raw.close()
        c = link.counters
        print(f"link counters: received {c.received}, bad_data {c.bad_data}, commands refused "
              f"{c.commands_refused}, handler errors {c.handler_errors}; "
              f"mission uploads refused {link.mission.uploads_refused}, "
              f"parameter sets refused {link.params_protocol.sets_refused}")
    return failures


def main() -> int:
    """Run the three groups and print the counts; exit code 1 on any crash or change."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--inputs", type=int, default=20000, help="inputs per group")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)  # every refusal is a warning line; count them
    return 1 if asyncio.run(_fuzz(args.inputs, args.seed)) else 0


if __name__ == "__main__":
    sys.exit(main())
