"""The Foxglove live view on a bus: a viewer that stops reading loses its oldest messages
(foxglove-sdk's per-client backlog) instead of holding up the bus, another viewer still
gets the newest state at once, and the view stops even with a viewer that never reads."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct

import pytest
import websockets
from foxglove_log import message_class

from daemon.app import declare_topics
from daemon.bus import Bus
from daemon.foxglove_live import FoxgloveConfig, FoxgloveLive
from daemon.messages import PlanMessage, VehicleState

SUBPROTOCOL = "foxglove.sdk.v1"
PLANS = 12  # ~0.5 MB each in Foxglove's SceneUpdate: more than the sockets buffer (~4 MB)
STATES = 1500  # then more messages than the SDK keeps per client (1024)


async def _subscribe(url: str, topics: set[str], sock: socket.socket | None = None
                     ) -> tuple[object, dict[int, dict]]:
    """A client subscribed to ``topics``; the advertised channels by subscription id."""
    ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], sock=sock, close_timeout=0.5,
                                  max_queue=1 if sock else 16)
    while True:
        op = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
        if op["op"] == "advertise":
            break
    wanted = {c["id"]: c for c in op["channels"] if c["topic"] in topics}
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": k, "channelId": k} for k in wanted]}))
    return ws, wanted


def _small_socket(url: str) -> socket.socket:
    """A connected socket with a small receive buffer (no autotuning), so a client that does
    not read stalls the sender soon."""
    host, port = url.removeprefix("ws://").split(":")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    return sock


def _state(x: float, bus: Bus) -> VehicleState:
    return VehicleState(bus.clock.now_ns(), (x, 0.0, 0.0), (0.0, 0.0, 0.0))


@pytest.mark.asyncio
@pytest.mark.timeout(120, method="thread")  # a blocked event loop would never time out
async def test_a_stalled_viewer_holds_up_nothing() -> None:
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    declare_topics(bus)
    events = bus["events"].subscribe(16)
    task = asyncio.create_task(FoxgloveLive(bus, FoxgloveConfig(port=0), None).run())
    try:
        url = (await asyncio.wait_for(events.get(), 5.0)).value.text.removeprefix(
            "live view on ")
        stalled, stalled_channels = await _subscribe(url, {"/usv/plan", "state"},
                                                     _small_socket(url))
        never_reads, _ = await _subscribe(url, {"/usv/plan"}, _small_socket(url))
        path = tuple((0.01 * k, 0.0) for k in range(2000))
        for k in range(PLANS):
            bus["plan"].publish(PlanMessage(bus.clock.now_ns(), "c", "{}", 1.0, 0.0, 0.0,
                                            mean_path=path, cross_track_std=(0.1,) * len(path),
                                            request_id=k))
            await asyncio.sleep(0)  # the live view's readers run between publications
        for k in range(STATES):
            bus["state"].publish(_state(float(k), bus))
            await asyncio.sleep(0)

        fresh, channels = await _subscribe(url, {"/usv/pose"})
        (channel,) = channels.values()
        pose_class = message_class(channel["schemaName"], base64.b64decode(channel["schema"]))
        async with fresh:  # the newest state reaches a viewer that reads, at once
            bus["state"].publish(_state(-1.0, bus))
            frame = await asyncio.wait_for(fresh.recv(), 10.0)
            assert struct.unpack_from("<B", frame)[0] == 1
            assert pose_class.FromString(frame[13:]).pose.position.x == -1.0

        state_id = next(k for k, c in stalled_channels.items() if c["topic"] == "state")
        xs: list[float] = []
        async with stalled:  # reading again: the newest states, the oldest ones dropped
            while -1.0 not in xs:
                frame = await asyncio.wait_for(stalled.recv(), 10.0)
                if struct.unpack_from("<I", frame, 1)[0] == state_id:
                    xs.append(json.loads(frame[13:])["pose"][0])
        assert xs[-1] == -1.0 and xs[-2] == STATES - 1 and xs[:-1] == sorted(xs[:-1])
        assert len(xs) < STATES  # what the stalled viewer could not take was dropped

        task.cancel()  # SIGTERM with a viewer that never reads: the view still stops
        await asyncio.gather(task, return_exceptions=True)
        texts = [e.value.text for e in iter(events.get_nowait, None)]
        assert any("a viewer stopped reading" in t for t in texts), texts
        await never_reads.close()
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


@pytest.mark.asyncio
async def test_a_port_in_use_is_one_line_naming_the_config_keys() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        bus = Bus()
        declare_topics(bus)
        with pytest.raises(RuntimeError) as info:
            await FoxgloveLive(bus, FoxgloveConfig(port=port), None).run()
    assert str(info.value).startswith(f"[foxglove] host = '127.0.0.1', port = {port}: ")
    assert "in use" in str(info.value) and "\n" not in str(info.value)
