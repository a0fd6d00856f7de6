"""`usv sitl --foxglove PORT`: a Foxglove WebSocket client (``websockets`` speaking the SDK's
protocol: advertise, subscribe, binary message data) receives the boat's live topics in
Foxglove's standard schemas, the global position converted from the origin."""

from __future__ import annotations

import asyncio
import base64
import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import websockets
from foxglove_log import FOXGLOVE_SCHEMAS, message_class
from loopback import free_tcp_port

from daemon.foxglove_view import STANDARD_TOPICS
from daemon.messages import TOPICS
from daemon.schemas import schema_name
from tools.sitl import SITL_ORIGIN

ROOT = Path(__file__).resolve().parents[2]
SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30's server accepts
RECEIVED = ("/tf", "/usv/pose", "/usv/fix", "/usv/chart", "/usv/map", "state")



async def _listen(url: str, seconds: float) -> tuple[dict[int, dict], dict[str, list]]:
    """Advertised channels by id, and the (log time, payload) of every message by topic."""
    deadline = time.monotonic() + 30.0
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL])
            break
        except OSError:  # the daemon's server is not up yet
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    channels: dict[int, dict] = {}
    received: dict[str, list] = {}
    async with ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            frame = await asyncio.wait_for(ws.recv(), 5.0)
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    channels.update({c["id"]: c for c in op["channels"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in op["channels"]]}))
            else:
                opcode, sub_id, log_time = struct.unpack_from("<BIQ", frame)
                assert opcode == 1  # message data
                received.setdefault(channels[sub_id]["topic"], []).append(
                    (log_time, frame[13:]))
    return channels, received


def test_foxglove_client_receives_the_live_topics(tmp_path) -> None:
    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "sitl", "--missions", "0", "--idle", "inf",
         "--foxglove", str(port), "--out", str(tmp_path / "out")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert f"Foxglove: Open connection > Foxglove WebSocket > ws://127.0.0.1:{port}" in "".join(
            lines), lines
        channels, received = asyncio.run(_listen(f"ws://127.0.0.1:{port}", 4.0))
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    by_topic = {c["topic"]: c for c in channels.values()}
    for topic, cls in STANDARD_TOPICS.items():
        c = by_topic[topic]
        definition = FOXGLOVE_SCHEMAS[cls.get_schema().name]
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == (
            "protobuf", definition.name, "protobuf")
        assert base64.b64decode(c["schema"]) == definition.data
    for topic, cls in TOPICS.items():
        assert (by_topic[topic]["encoding"], by_topic[topic]["schemaName"]) == (
            "json", schema_name(cls))
    assert all(len(received.get(t, ())) >= 2 for t in RECEIVED), {
        t: len(v) for t, v in received.items()}

    def decoded(topic: str) -> dict[int, object]:
        c = by_topic[topic]
        cls = message_class(c["schemaName"], base64.b64decode(c["schema"]))
        return {t: cls.FromString(payload) for t, payload in received[topic]}

    poses, fixes = decoded("/usv/pose"), decoded("/usv/fix")
    common = sorted(set(poses) & set(fixes))  # one state gives both, at one log time
    assert len(common) >= 2
    for t in common:
        p = poses[t].pose.position
        lat, lon = SITL_ORIGIN.to_global(p.x, -p.y)  # world to NED: x = X, y = -Y
        assert (fixes[t].latitude, fixes[t].longitude) == pytest.approx((lat, lon), abs=1e-9)
    chart = {e.id: e for e in next(iter(decoded("/usv/chart").values())).entities}
    (outline,) = chart["obstacles"].lines  # scenarios/eccbaw.toml's block
    assert [(q.x, q.y) for q in outline.points] == [(1.6, -1.1), (3.2, -1.1), (3.2, 1.0),
                                                     (1.6, 1.0)]
