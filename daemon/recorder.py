"""The flight log: every bus topic into MCAP files that Foxglove and ``usv log`` read.

One file per mission (from the mode becoming AUTO while armed until it leaves AUTO or
disarms) and one for each stretch between missions, named
``<vehicle>-<UTC start>-<n>-<mission|idle>.mcap`` under the log directory. Channels are
the bus topic names; schemas are ``daemon.schemas``' JSON schemas (encoding
``jsonschema``, messages ``json``). Beside them, ``daemon.foxglove_view``'s channels carry
the pose, fix, chart, plan and events in Foxglove's standard schemas (``foxglove.*``,
protobuf), so Foxglove's Map and 3D panels show the mission as it is. ``log_time`` is
wall-clock ns derived from the bus clock, ``publish_time`` the bus time itself. Each file
starts with the latest value of every topic (logged at the file's start, published when it
was) so it stands alone, and carries ``usv`` metadata (vehicle, kind, index) and, when
closed, ``usv.end`` (why).

The open chunk is closed and handed to the OS every ``flush_period_s`` (0.5 s), so a kill
-9 loses at most that; such a file has no footer and is read with
``NonSeekingReader(f).iter_messages(log_time_order=False)`` up to its last complete chunk.
Cancelling ``run()`` (SIGTERM) finishes the file with its summary and index.

Disk use: a file that grows past ``file_max_bytes`` is finished ("rotated") and the next
one of the same kind opened; as each file opens, the vehicle's oldest finished files are
deleted until they and a full open file take at most ``budget_bytes`` (a file may pass its
limit by what arrives in one flush period). A write that
fails (the disk full, the card gone) stops the recording with a CRITICAL event; the
vehicle goes on without its log.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from daemon.bus import Bus, Clock, Stamped
from daemon.foxglove_view import FoxgloveView
from daemon.mavlink_streams import Origin
from daemon.messages import TOPICS, Event, Mode, ModeState, Severity
from daemon.schemas import encode, schema, schema_name

log = logging.getLogger(__name__)

PROFILE = "usv"


class WallTime:
    """Wall-clock ns of bus times: the bus clock's offset from the wall clock, taken once (a
    SITL clock runs faster, and so do these times)."""

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._wall0_ns = time.time_ns()
        self._mono0_ns = clock.now_ns()

    def of(self, t_ns: int) -> int:
        """The wall-clock time of bus time ``t_ns``."""
        return self._wall0_ns + (t_ns - self._mono0_ns)

    def now(self) -> int:
        """The wall-clock time of the bus clock's now."""
        return self.of(self._clock.now_ns())


@dataclass(frozen=True)
class RecorderConfig:
    """Where logs go and how often the open chunk is written out."""

    log_dir: Path
    vehicle_id: str = "usv1"
    flush_period_s: float = 0.5
    chunk_size: int = 256 * 1024
    origin: Origin | None = None
    """The world frame's latitude and longitude: with it, LocationFix and GeoJSON too."""
    file_max_bytes: int = 32 * 2**20
    """A file this long is finished and the recording goes on in a new one."""
    budget_bytes: int = 1024 * 2**20
    """The most the vehicle's files in ``log_dir`` may take: the oldest are deleted first."""


class _Segment:
    """One open MCAP file with a channel per topic."""

    def __init__(self, path: Path, vehicle_id: str, kind: str, index: int,
                 chunk_size: int) -> None:
        self.path = path
        self.kind = kind
        self._file = open(path, "wb")  # noqa: SIM115  (closed in finish)
        self.writer = Writer(self._file, chunk_size=chunk_size,
                             compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="usv recorder")
        self.writer.add_metadata("usv", {"vehicle_id": vehicle_id, "kind": kind,
                                         "index": str(index)})
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.messages = 0

    def write(self, name: str, stamped: Stamped[Any], log_time_ns: int) -> None:
        channel = self._channels.get(name)
        if channel is None:
            cls = type(stamped.value)
            schema_id = self.writer.register_schema(
                schema_name(cls), "jsonschema", json.dumps(schema(cls)).encode())
            channel = self._channels[name] = self.writer.register_channel(
                name, "json", schema_id)
        self.writer.add_message(channel, log_time_ns, encode(stamped.value), stamped.t_ns)
        self.messages += 1

    def write_standard(self, topic: str, message: Any, log_time_ns: int,
                       publish_time_ns: int) -> None:
        """One foxglove-sdk message, protobuf-encoded under its own Foxglove schema."""
        channel = self._channels.get(topic)
        if channel is None:
            schema_ = message.get_schema()
            schema_id = self._schemas.get(schema_.name)
            if schema_id is None:
                schema_id = self._schemas[schema_.name] = self.writer.register_schema(
                    schema_.name, schema_.encoding, schema_.data)
            channel = self._channels[topic] = self.writer.register_channel(
                topic, "protobuf", schema_id)
        self.writer.add_message(channel, log_time_ns, message.encode(), publish_time_ns)
        self.messages += 1

    def flush(self) -> int:
        """Hand what is written to the OS; the file's length."""
        self.writer.flush()
        self._file.flush()
        return self._file.tell()

    def finish(self, reason: str) -> None:
        self.writer.add_metadata("usv.end", {"reason": reason})
        self.writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def abandon(self) -> None:
        """Close the file as it is, after a write failed (no footer: read as recovered)."""
        with contextlib.suppress(OSError):
            self._file.close()


class Recorder:
    """Records the bus; start ``run()`` in the daemon's TaskGroup, cancel it to finish."""

    def __init__(self, bus: Bus, config: RecorderConfig) -> None:
        self.bus = bus
        self.config = config
        self.files: list[Path] = []
        self._segment: _Segment | None = None
        self._index = 0
        self._view = FoxgloveView(config.origin)
        self._wall = WallTime(bus.clock)
        self.stopped: str | None = None
        """Why the recording stopped (a write failed), or None while it records."""

    @property
    def path(self) -> Path | None:
        """The file being written (None before ``run()`` and after it ends)."""
        return None if self._segment is None else self._segment.path

    def _open(self, kind: str) -> None:
        self._index += 1
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        path = self.config.log_dir / f"{self.config.vehicle_id}-{stamp}-{self._index}-{kind}.mcap"
        self._segment = _Segment(path, self.config.vehicle_id, kind, self._index,
                                 self.config.chunk_size)
        self.files.append(path)
        opened_ns = self._wall.now()
        for topic in self.bus:
            if topic.name in TOPICS and topic.latest is not None:
                self._write(topic.name, topic.latest, opened_ns)
        log.info("recording %s", path)
        self._keep_to_budget()

    def _keep_to_budget(self) -> None:
        """Delete the vehicle's oldest finished files until they and a full open file fit
        the budget. Oldest: earlier runs' files by modification time, then this run's in
        the order written (a step of the wall clock cannot make a new file look old)."""
        ours = {path: k for k, path in enumerate(self.files)}
        files = []
        for path in self.config.log_dir.glob(f"{self.config.vehicle_id}-*.mcap"):
            with contextlib.suppress(FileNotFoundError):  # deleted meanwhile
                if path != self.path:
                    st = path.stat()
                    age = (1, ours[path]) if path in ours else (0, st.st_mtime_ns)
                    files.append((age, st.st_size, path))
        total = sum(size for _, size, _ in files) + self.config.file_max_bytes
        for _, size, old in sorted(files):
            if total <= self.config.budget_bytes:
                break
            old.unlink(missing_ok=True)
            total -= size
            log.info("deleted %s: the vehicle's logs may take %d MB", old.name,
                     self.config.budget_bytes // 2**20)

    def _close(self, reason: str) -> None:
        if self._segment is not None:
            self._segment.finish(reason)
            self._segment = None

    def _write(self, name: str, stamped: Stamped[Any], log_time_ns: int) -> None:
        assert self._segment is not None
        self._segment.write(name, stamped, log_time_ns)
        for topic, message in self._view.messages(name, stamped.value, log_time_ns):
            self._segment.write_standard(topic, message, log_time_ns, stamped.t_ns)

    def _record(self, name: str, stamped: Stamped[Any]) -> None:
        if self.stopped is not None:
            return
        try:
            self._record_or_raise(name, stamped)
        except OSError as exc:
            self._stop(exc)

    def _stop(self, exc: OSError) -> None:
        """A write failed: stop recording, say so once, keep everything else running."""
        where = self.path
        if self._segment is not None:
            self._segment.abandon()
            self._segment = None
        self.stopped = f"{exc.strerror or exc} writing {where or self.config.log_dir}"
        log.critical("flight log stopped: %s", self.stopped)
        self.bus["events"].publish(Event(self.bus.clock.now_ns(), Severity.CRITICAL, "recorder",
                                         f"flight log stopped: {self.stopped}; "
                                         "control goes on without it"))

    def _record_or_raise(self, name: str, stamped: Stamped[Any]) -> None:
        if name == "mode":
            mode: ModeState = stamped.value
            in_mission = mode.mode is Mode.AUTO and mode.armed
            assert self._segment is not None
            if in_mission != (self._segment.kind == "mission"):
                why = "mission started" if in_mission else (
                    f"mode {mode.mode.value}" + ("" if mode.armed else ", disarmed")
                    + (f", failsafe {mode.failsafe}" if mode.failsafe else ""))
                self._close(why)
                self._open("mission" if in_mission else "idle")
                return  # the new file starts with the latest values, this one included
        self._write(name, stamped, self._wall.of(stamped.t_ns))

    async def run(self) -> None:
        """Record until cancelled; the open file is finished on every exit path."""
        subs = {name: self.bus.topic(name, cls).subscribe(1024) for name, cls in TOPICS.items()}
        try:
            self.config.log_dir.mkdir(parents=True, exist_ok=True)
            self._open("idle")
        except OSError as exc:
            self._stop(exc)
        try:
            async with asyncio.TaskGroup() as tg:
                for name, sub in subs.items():
                    tg.create_task(self._drain(name, sub))
                tg.create_task(self._flusher())
        finally:
            for sub in subs.values():
                sub.close()
            try:
                self._close("recorder stopped")
            except OSError as exc:
                self._stop(exc)

    async def _drain(self, name: str, sub: Any) -> None:
        while True:
            self._record(name, await sub.get())

    async def _flusher(self) -> None:
        while True:
            await asyncio.sleep(self.config.flush_period_s)
            if self._segment is None:
                continue
            try:
                if self._segment.flush() > self.config.file_max_bytes:
                    kind = self._segment.kind
                    self._close("rotated: file size limit")
                    self._open(kind)
            except OSError as exc:
                self._stop(exc)
