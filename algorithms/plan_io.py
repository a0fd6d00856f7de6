"""Plans as text: the compact string (``eccbaw``, ``b7.5c``, ``w(4,2)``) and JSON.

String grammar: a sequence of tokens, spaces ignored.

* a trim letter ``a``..``i``, optionally followed by a duration in seconds (``c7.5``);
  without one it lasts the scenario's trim duration, or, directly before a ``w``, it is that
  waypoint's alignment trim and its duration is solved;
* ``w`` for a waypoint, followed by ``(x,y)`` or bare for the scenario's goal;
* as in the thesis, the first letter is the speed at the start (``e``: at rest, ``b``:
  underway at U) and adds no maneuver: ``eccbaw`` starts at rest, then c, c, b, and the
  alignment trim a and the leg to the goal.

JSON: ``{"version": 1, "start": [X, Y, psi], "maneuvers": [{"letter": "c", "duration": 5.0},
{"letter": "a", "align": true}, {"letter": "w", "waypoint": [x, y]}]}``. Alignment trims
and waypoint legs are solved again from the model when the plan is loaded, so the same file
stays consistent under a learned model.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np

from algorithms.maneuvers import TRIM_GRID, Plan, PlanError, PlanItem

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_TOKEN = re.compile(
    rf"(?P<trim>[a-i])(?P<dur>{_NUMBER})?|w(?:\((?P<x>{_NUMBER}),(?P<y>{_NUMBER})\))?"
)
JSON_VERSION = 1


def parse_plan(text: str) -> tuple[str, list[PlanItem]]:
    """The start-speed letter and the plan items of a compact plan string.

    PlanError names the position where the string stops parsing.
    """
    compact = re.sub(r"\s+", "", text)
    if not compact:
        raise PlanError("plan string is empty")
    items: list[PlanItem] = []
    pos = 0
    while pos < len(compact):
        m = _TOKEN.match(compact, pos)
        if m is None:
            raise PlanError(
                f"plan '{text}' does not parse at '{compact[pos:pos + 8]}' (position {pos}): "
                "expected a trim letter a-i with optional seconds, or w / w(x,y)"
            )
        if m.group("trim"):
            dur = float(m.group("dur")) if m.group("dur") else None
            if dur is not None and not dur > 0:
                raise PlanError(f"plan '{text}': duration of '{m.group(0)}' must be positive")
            items.append(PlanItem(m.group("trim"), dur))
        else:
            wp = (float(m.group("x")), float(m.group("y"))) if m.group("x") else None
            items.append(PlanItem("w", waypoint=wp))
        pos = m.end()
    head = items[0]
    if head.letter == "w" or head.duration is not None:
        raise PlanError(
            f"plan '{text}' must begin with the start-speed letter (e: at rest), e.g. 'e{text}'"
        )
    if len(items) == 1:
        raise PlanError(f"plan '{text}' has no maneuvers after its start-speed letter")
    return head.letter, items[1:]


def format_plan(plan: Plan) -> str:
    """The compact string of a built plan, durations and waypoints included."""
    out = [plan.start_letter]
    for m in plan.maneuvers:
        if m.letter == "w":
            out.append(f"w({m.waypoint[0]:.6g},{m.waypoint[1]:.6g})")
        elif m.align:
            out.append(m.letter)
        else:
            out.append(f"{m.letter}{m.duration:.6g}")
    return "".join(out)


def format_probability(p: float) -> str:
    """A probability (Phit, 3.148) as people read it: a percentage with one decimal from
    1% up ("11.4%"), two significant digits below ("0.47%", "0.0031%"), "0%" for zero or
    a round-off below it (never "-0.00%"), "<0.0001%" under 1e-6, ">99.9%" just short of
    certainty and "100%" at it."""
    if not math.isfinite(p):
        return "n/a"
    pct = 100.0 * min(max(p, 0.0), 1.0)
    if pct == 0.0:
        return "0%"
    if pct < 1e-4:
        return "<0.0001%"
    if float(f"{pct:.2g}") < 1.0:
        return f"{pct:.2g}%"
    if pct == 100.0:
        return "100%"
    text = f"{pct:.1f}%"
    return ">99.9%" if text == "100.0%" else text


def plan_to_json(plan: Plan, **extra: Any) -> dict[str, Any]:
    """A JSON-ready description of a plan; ``extra`` keys are added at the top level."""
    maneuvers = []
    for m in plan.maneuvers:
        entry: dict[str, Any] = {"letter": m.letter, "duration": round(float(m.duration), 9)}
        if m.align:
            entry["align"] = True
        if m.waypoint is not None:
            entry["waypoint"] = [float(m.waypoint[0]), float(m.waypoint[1])]
        maneuvers.append(entry)
    return {
        "version": JSON_VERSION,
        "plan": format_plan(plan),
        "start": [float(x) for x in plan.start],
        "start_speed": plan.start_letter,
        "duration": plan.duration,
        "maneuvers": maneuvers,
        **extra,
    }


def items_from_json(data: Any) -> tuple[str, list[PlanItem], np.ndarray | None]:
    """Start-speed letter, plan items and start pose (if given) of a JSON plan."""
    if not isinstance(data, dict) or "maneuvers" not in data:
        raise PlanError("JSON plan must be an object with a 'maneuvers' list")
    if data.get("version", JSON_VERSION) != JSON_VERSION:
        raise PlanError(f"JSON plan version {data.get('version')} is not {JSON_VERSION}")
    start_letter = data.get("start_speed", "e")
    if start_letter not in TRIM_GRID:
        raise PlanError("JSON plan 'start_speed' must be a trim letter a-i")
    raw = data["maneuvers"]
    if not isinstance(raw, list) or not raw:
        raise PlanError("JSON plan 'maneuvers' must be a non-empty list")
    items = []
    for k, entry in enumerate(raw):
        if not isinstance(entry, dict) or entry.get("letter") not in (*TRIM_GRID, "w"):
            raise PlanError(f"JSON plan maneuver {k}: 'letter' must be one of a-i or w")
        letter = entry["letter"]
        if letter == "w":
            wp = entry.get("waypoint")
            if wp is not None and (not isinstance(wp, list) or len(wp) != 2):
                raise PlanError(f"JSON plan maneuver {k}: 'waypoint' must be [x, y]")
            point = None if wp is None else (float(wp[0]), float(wp[1]))
            items.append(PlanItem("w", waypoint=point))
        elif entry.get("align"):
            items.append(PlanItem(letter))
        else:
            try:
                duration = float(entry["duration"])
            except (KeyError, TypeError, ValueError):
                raise PlanError(f"JSON plan maneuver {k}: needs a numeric 'duration'") from None
            if not duration > 0:
                raise PlanError(f"JSON plan maneuver {k}: duration must be positive")
            items.append(PlanItem(letter, duration))
    start = data.get("start")
    if start is not None:
        start = np.asarray(start, dtype=float)
        if start.shape != (3,):
            raise PlanError("JSON plan 'start' must be [X, Y, psi]")
    return start_letter, items, start


def read_plan_argument(text: str) -> tuple[str, list[PlanItem], np.ndarray | None]:
    """A ``--plan`` argument: a path to a JSON plan (ending in .json) or a plan string."""
    if text.endswith(".json"):
        try:
            with open(text, encoding="utf-8") as fh:
                data = json.load(fh)
        except OSError as exc:
            raise PlanError(f"cannot read plan file {text}: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise PlanError(f"plan file {text} is not valid JSON: {exc}") from None
        return items_from_json(data)
    return (*parse_plan(text), None)
