"""Reading the recorder's MCAP files back: messages by topic, metadata, and a summary.

Files are read as a record stream (what ``NonSeekingReader`` does), so a file whose
writer was killed reads up to its last complete chunk; ``FlightLog.complete`` says whether
the footer was there. Messages stay the JSON dicts of ``daemon.schemas`` (the channels in
Foxglove's standard schemas are for Foxglove and are skipped).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from algorithms.model import PARAM_NAMES
from algorithms.plan_io import format_probability
from daemon.errors import UserError


class FlightLogError(UserError):
    """A file that is not a readable MCAP flight log."""


@dataclass
class FlightLog:
    """One MCAP file: decoded messages per topic (with ``_log_time_ns``) and metadata."""

    path: Path
    topics: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False

    def last(self, topic: str) -> dict[str, Any] | None:
        """The last message of ``topic`` or None."""
        messages = self.topics.get(topic)
        return messages[-1] if messages else None

    def span_s(self) -> float:
        """Seconds between the first and the last message."""
        times = [m["_log_time_ns"] for ms in self.topics.values() for m in ms]
        return (max(times) - min(times)) / 1e9 if times else 0.0


def read_log(path: Path) -> FlightLog:
    """Read every complete record of ``path`` (FlightLogError if it is not MCAP)."""
    log = FlightLog(Path(path))
    channels: dict[int, str] = {}
    try:
        with open(path, "rb") as f:
            try:
                for record in StreamReader(f).records:
                    if isinstance(record, Channel) and record.message_encoding == "json":
                        channels[record.id] = record.topic
                    elif isinstance(record, Message) and record.channel_id in channels:
                        data = json.loads(record.data)
                        data["_log_time_ns"] = record.log_time
                        log.topics.setdefault(channels[record.channel_id], []).append(data)
                    elif isinstance(record, Metadata):
                        log.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Footer):
                        log.complete = True
            except McapError as exc:
                if not channels and not log.metadata:
                    raise FlightLogError(f"{path}: not an MCAP flight log ({exc})") from None
    except OSError as exc:
        raise FlightLogError(f"cannot read {path}: {exc.strerror}") from None
    return log


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def mission_start_ns(log: FlightLog) -> int | None:
    """Bus time the file's mission started: its first mode message in AUTO while armed (the
    recorder opens a mission file on that message and logs it first)."""
    starts = [m["t_ns"] for m in log.topics.get("mode", []) if m["mode"] == "AUTO" and m["armed"]]
    return min(starts, default=None)


def outcome(log: FlightLog) -> str:
    """How the file's own mission ended: the executor's result published after the mission
    started (a file starts with the latest value of every topic, the previous mission's
    result too), else why the file closed, else that a killed writer left no outcome."""
    start = mission_start_ns(log)
    results = [r for r in log.topics.get("mission_result", [])
               if start is None or r["t_ns"] >= start]
    if results:
        result = results[-1]
        verdict = "goal reached" if result["reached"] else "goal not reached"
        reason = f" ({result['reason']})" if result.get("reason") else ""
        return (f"{verdict}{reason}, {result['distance_to_goal']:.2f} m from the goal "
                f"after {result['duration']:.1f} s")
    end = log.metadata.get("usv.end", {}).get("reason")
    if end is not None:
        return end
    return "ended without an outcome" + ("" if log.complete else " (log recovered)")


def summary(log: FlightLog) -> str:
    """A few lines a person reads: what the file holds and how its mission went."""
    meta = log.metadata.get("usv", {})
    kind = meta.get("kind", "?")
    lines = [f"{log.path.name}: {meta.get('vehicle_id', '?')} {kind} {meta.get('index', '')}, "
             f"{log.span_s():.1f} s, {sum(map(len, log.topics.values()))} messages"
             + ("" if log.complete else " (recovered: no footer)")]
    mission = log.last("mission")
    if mission is not None:
        gx, gy = mission["goal"]
        lines.append(f"  mission: goal ({gx:.2f}, {gy:.2f}) +- {mission['goal_tolerance']:.2f} m"
                     f", {len(mission['obstacles'])} obstacles")
    plan = log.last("plan")
    if plan is not None and plan.get("plan"):
        lines.append(f"  plan {plan['plan']}: {plan['duration']:.1f} s, "
                     f"Phit {format_probability(plan['p_hit'])}, cost {_fmt(plan['cost'], 2)}")
    if kind == "mission":
        lines.append(f"  outcome: {outcome(log)}")
    model = log.last("model")
    if model is not None:
        params = ", ".join(f"{n}={b:.4g}+-{s:.2g}" for n, b, s in
                           zip(PARAM_NAMES, model["beta"], model["std"], strict=False))
        lines.append(f"  model after {model['missions']} missions: {params}")
    return "\n".join(lines)
