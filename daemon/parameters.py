"""The vehicle's tunable parameters: names, units, bounds, and their persisted values.

The names are MAVLink parameter ids (at most 16 characters) so a stock ground station
lists and edits them; zenoh's ``usv/<id>/params`` answers the same table. Values persist
in ``parameters.json`` under the state directory, written atomically (temporary file,
fsync, rename, directory fsync), so a power cut leaves the old or the new file. A missing
or damaged file gives the defaults and one warning line.

A parameter that a config key also sets (a failsafe timeout, the mission's speeds, the
vessel's LQR weights) takes that value as its default (a failsafe timeout's default here is
the config key's, ``daemon.config`` declares it so); the file holds only the values a
ground station set, so they win over the config and a config change still applies to the
others.

The daemon reads values with ``store[name]`` when it needs them (planning, controller
design, failsafe checks); ground stations change them through ``SetParameter`` commands
(``daemon.vehicle_commands``), and the link writes the accepted value with ``store.set``.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from algorithms.model import PARAM_NAMES, ControlWeights
from daemon.atomic_file import write_atomically

PARAMETERS_FILE = "parameters.json"
FORMAT = "usv-parameters"
VERSION = 1

log = logging.getLogger(__name__)


class ParameterError(ValueError):
    """An unknown parameter name or a value outside its bounds."""


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: default, inclusive bounds and what it means."""

    name: str
    default: float
    low: float
    high: float
    description: str

    def check(self, value: float) -> float:
        """The value as stored, or ParameterError saying why it is refused."""
        if not math.isfinite(value):
            raise ParameterError(f"{self.name}: {value} is not a finite number")
        if not self.low <= value <= self.high:
            raise ParameterError(f"{self.name}: {value:g} outside [{self.low:g}, {self.high:g}]")
        return float(value)


def _specs() -> tuple[ParameterSpec, ...]:
    weights = ControlWeights()
    specs = [
        ParameterSpec("NOM_U", 0.15, 0.02, 2.0, "nominal speed U (m/s)"),
        ParameterSpec("NOM_R_DEG", 9.0, 1.0, 45.0, "nominal yaw rate R (deg/s)"),
        ParameterSpec("TRIM_DUR", 5.0, 0.5, 60.0, "trim maneuver duration (s)"),
        ParameterSpec("PLAN_CW", 1.0, 0.05, 1.0, "waypoint cost factor cw (3.146)"),
        ParameterSpec("FS_RC_TMO", 0.25, 0.1, 10.0, "RC signal-loss failsafe timeout (s)"),
        ParameterSpec("FS_POS_TMO", 3.0, 1.0, 60.0, "positioning stale failsafe timeout (s)"),
        ParameterSpec("FS_CMP_TMO", 1.0, 0.2, 10.0, "compass stale failsafe timeout (s)"),
        ParameterSpec("FS_PLAN_TMO", 60.0, 1.0, 600.0, "planner failsafe timeout (s)"),
        ParameterSpec("PLAN_STALE_M", 0.0, 0.0, 10.0, "re-plan if the vessel moved this far "
                      "from the plan's start (m; 0: 3 sd of the estimate, at least 0.1)"),
        ParameterSpec("PLAN_STALE_DEG", 0.0, 0.0, 180.0, "re-plan if the vessel turned this "
                      "far from the plan's start (deg; 0: 3 sd of the estimate, at least 10)"),
    ]
    for group, values in (("QP", weights.q_position), ("QV", weights.q_velocity),
                          ("R", weights.r)):
        for k, value in enumerate(values, start=1):
            specs.append(ParameterSpec(f"LQR_{group}{k}", value, 0.0, 1e4,
                                       f"LQR weight {group.lower()}[{k}]"))
    prior_sd = {"b3": 0.05, "a33": 0.5}
    for name in PARAM_NAMES:
        specs.append(ParameterSpec(f"LRN_SD_{name.upper()}", prior_sd.get(name, 0.0), 0.0,
                                   100.0, f"a priori std of {name}; 0 keeps it fixed"))
    return tuple(specs)


PARAMETERS: tuple[ParameterSpec, ...] = _specs()
"""Every parameter, in the order a ground station lists them."""

SPECS: dict[str, ParameterSpec] = {spec.name: spec for spec in PARAMETERS}


class ParameterStore:
    """The current values, persisted under ``state_dir`` (None keeps them in memory).

    ``defaults`` replaces some specs' defaults (ParameterError if one is out of bounds).
    """

    def __init__(self, state_dir: Path | None,
                 defaults: Mapping[str, float] | None = None) -> None:
        self.path = None if state_dir is None else Path(state_dir) / PARAMETERS_FILE
        self._values = {spec.name: spec.default for spec in PARAMETERS}
        for name, value in (defaults or {}).items():
            self._values[name] = self.check(name, value)
        self._set: set[str] = set()
        if self.path is not None:
            self._load()

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def values(self) -> dict[str, float]:
        """Every value, by name, in listing order."""
        return dict(self._values)

    def index(self, name: str) -> int:
        """The position of ``name`` in the listing (MAVLink param_index)."""
        return list(self._values).index(name)

    def check(self, name: str, value: float) -> float:
        """The value ``name`` would be stored as, or ParameterError."""
        spec = SPECS.get(name)
        if spec is None:
            raise ParameterError(f"no parameter named {name!r}")
        return spec.check(value)

    def set(self, name: str, value: float) -> float:
        """Check, store and persist one value; returns the stored value."""
        value = self.check(name, value)
        self._values[name] = value
        self._set.add(name)
        if self.path is not None:
            self._save()
        return value

    def _load(self) -> None:
        assert self.path is not None
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            log.warning("%s unreadable (%s); using default parameters", self.path, exc)
            return
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            log.warning("%s is not a parameter file; using default parameters", self.path)
            return
        for name, value in dict(data.get("values", {})).items():
            try:
                self._values[name] = self.check(name, float(value))
                self._set.add(name)
            except (ParameterError, TypeError, ValueError) as exc:
                log.warning("%s: %s; keeping the default", self.path, exc)

    def _save(self) -> None:
        assert self.path is not None
        values = {name: self._values[name] for name in self._values if name in self._set}
        text = json.dumps({"format": FORMAT, "version": VERSION, "values": values}, indent=1)
        write_atomically(self.path, text)
