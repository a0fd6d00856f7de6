"""The ground station's side of zenoh: every vehicle's latest status, and commands to one.

``Fleet`` keeps a VehicleStatus per vehicle id, first from ``usv/*/status`` queries, then
updated by the published topics (zenoh threads write under a lock; the terminal reads).
``render`` draws the table ``usv gcs`` shows. Commands are zenoh queries on
``usv/<id>/cmd/...`` answered by that vehicle only (see ``daemon.zenoh_link``).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Any

import zenoh

from algorithms.plan_io import format_probability
from algorithms.scenario import Scenario
from daemon.messages import (
    Event,
    Health,
    ManeuverProgress,
    Mission,
    ModeState,
    Obstacle,
    PlanMessage,
    VehicleState,
)
from daemon.schemas import PayloadError, decode, encode
from daemon.telemetry_messages import CommandReply, VehicleStatus

LIVE_TOPICS: dict[str, type] = {"state": VehicleState, "mode": ModeState, "health": Health,
                                "progress": ManeuverProgress, "plan": PlanMessage,
                                "events": Event, "mission": Mission}
LAST_EVENTS = 3
STABLE_QUERIES = 3
DISCOVERY_PAUSE_S = 0.15


def mission_from_scenario(scenario: Scenario, source: str) -> Mission:
    """The scenario's goal and obstacles as a Mission."""
    obstacles = tuple(
        Obstacle(tuple((float(x), float(y)) for x, y in list(poly.exterior.coords)[:-1]))
        for poly in scenario.obstacles)
    return Mission(scenario.goal, scenario.goal_tolerance, obstacles, source)


class Fleet:
    """The latest status of every vehicle seen on the network."""

    def __init__(self, vehicle: str | None = None) -> None:
        self.vehicle = vehicle
        self._lock = threading.Lock()
        self._status: dict[str, VehicleStatus] = {}
        self.bad_payloads = 0

    def snapshot(self) -> dict[str, VehicleStatus]:
        """A copy of the statuses by vehicle id."""
        with self._lock:
            return dict(sorted(self._status.items()))

    def _selector(self, topic: str) -> str:
        return f"usv/{self.vehicle or '*'}/{topic}"

    def query(self, session: zenoh.Session, timeout: float) -> None:
        """Ask every (or the chosen) vehicle for its status."""
        for reply in session.get(self._selector("status"), target=zenoh.QueryTarget.ALL,
                                 timeout=timeout):
            if reply.ok is None:
                continue
            try:
                status = decode(VehicleStatus, reply.ok.payload.to_bytes())
            except PayloadError:
                self.bad_payloads += 1
                continue
            with self._lock:
                self._status[status.vehicle_id] = status

    def discover(self, session: zenoh.Session, timeout: float) -> None:
        """Query statuses until the set of vehicles answering stops growing (or ``timeout``):
        peers found by gossip connect one after another."""
        deadline = time.monotonic() + timeout
        seen: set[str] = set()
        stable = 0
        while time.monotonic() < deadline and stable < STABLE_QUERIES:
            self.query(session, max(0.1, min(1.0, deadline - time.monotonic())))
            ids = set(self.snapshot())
            stable = stable + 1 if ids and ids == seen else 0
            seen = ids
            time.sleep(DISCOVERY_PAUSE_S)

    def subscribe(self, session: zenoh.Session) -> None:
        """Follow every vehicle's published topics (until the session closes)."""
        for topic, cls in LIVE_TOPICS.items():
            session.declare_subscriber(self._selector(topic),
                                       lambda sample, t=topic, c=cls: self._update(sample, t, c))

    def _update(self, sample: zenoh.Sample, topic: str, cls: type) -> None:
        vehicle_id = str(sample.key_expr).split("/")[1]
        try:
            value = decode(cls, sample.payload.to_bytes())
        except PayloadError:
            self.bad_payloads += 1
            return
        with self._lock:
            status = self._status.get(vehicle_id) or VehicleStatus(
                vehicle_id, 0, None, None, None, None, None, None)
            if topic == "events":
                changes: dict[str, Any] = {
                    "last_events": (*status.last_events[-(LAST_EVENTS - 1):], value)}
            elif topic == "plan":
                changes = {"p_hit": value.p_hit}
            else:
                changes = {topic: value}
            self._status[vehicle_id] = dataclasses.replace(status, **changes)


def send_command(session: zenoh.Session, vehicle: str, command: str, payload: Any,
                 timeout: float) -> CommandReply:
    """Send ``payload`` (a message or None) to ``usv/<vehicle>/cmd/<command>``."""
    data = b"" if payload is None else encode(payload)
    for reply in session.get(f"usv/{vehicle}/cmd/{command}", payload=data, timeout=timeout):
        if reply.ok is not None:
            return decode(CommandReply, reply.ok.payload.to_bytes())
    return CommandReply(command, False, f"no answer from vehicle {vehicle!r} in {timeout:g} s")


def _health(health: Health | None) -> str:
    if health is None:
        return "-"
    bad = [d.name for d in health.drivers if not d.connected or d.state != "ok"]
    return "ok" if not bad else "bad: " + ",".join(bad)


def render(statuses: dict[str, VehicleStatus]) -> str:
    """The fleet as a table, one row per vehicle, and each vehicle's last events."""
    header = (f"{'vehicle':<10} {'mode':<6} {'armed':<5} {'X m':>7} {'Y m':>7} {'hdg':>5} "
              f"{'m/s':>5} {'maneuver':<9} {'Phit':>8} {'health':<12} failsafe")
    lines = [header, "-" * len(header)]
    events = []
    for vid, s in statuses.items():
        mode = s.mode.mode.value if s.mode else "?"
        armed = ("yes" if s.mode.armed else "no") if s.mode else "?"
        x = y = hdg = speed = "-"
        if s.state is not None:
            x, y = f"{s.state.pose[0]:7.2f}", f"{s.state.pose[1]:7.2f}"
            hdg = f"{math.degrees(-s.state.pose[2]) % 360.0:5.0f}"  # compass style, NED
            speed = f"{math.hypot(s.state.nu[0], s.state.nu[1]):5.2f}"
        maneuver = f"{s.progress.index}:{s.progress.letter}" if s.progress else "-"
        p_hit = format_probability(s.p_hit) if s.p_hit is not None else "-"
        failsafe = (s.mode.failsafe or "") if s.mode else ""
        lines.append(f"{vid:<10} {mode:<6} {armed:<5} {x:>7} {y:>7} {hdg:>5} {speed:>5} "
                     f"{maneuver:<9} {p_hit:>8} {_health(s.health):<12} {failsafe}")
        events += [f"  {vid}: [{e.severity.value}] {e.source}: {e.text}"
                   for e in s.last_events[-LAST_EVENTS:]]
    if not statuses:
        lines.append("(no vehicle answered)")
    if events:
        lines += ["", "last events:", *events]
    return "\n".join(lines)
