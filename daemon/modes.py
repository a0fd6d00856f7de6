"""Modes, arming and failsafes: which mode the vehicle is in, decided once per control period.

MANUAL: the RC sticks drive throttle and azimuth. HOLD: thrust off. AUTO: plan to the
mission goal and execute. The RC's three-position switch selects the mode (A.5; which
position is which is configured); a ground station may ask for HOLD or AUTO, and the switch
wins as soon as it moves, and always in MANUAL (a ground station's mode request is refused
while it is there). Thrust needs arming: the stick gesture
"throttle centred, azimuth stick full right for arm_hold_s" in HOLD arms, full left disarms
(or the ground's Arm command, refused outside HOLD or with a failsafe in force). AUTO is
refused, from the switch (which then latches) or the ground alike, while the planner is
not ready (``planner_refusal``: its worker still loading its compiled kernels).

A failsafe (RC lost; positioning stale, compass stale or estimate too uncertain in AUTO;
planner failure; learner refusal) with action ``hold`` takes the vehicle to HOLD and
*latches*: it stays in HOLD until the switch is seen in a position other than AUTO with a
good RC signal. The daemon also starts latched, so a restart with the switch in AUTO never
drives off; a finished mission latches the same way. Action ``continue`` only reports.
This module is pure logic over the inputs of one period; the control loop calls it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from daemon.config import FailsafeConfig, RcSettings
from daemon.messages import Mode, RcInput, Severity

ARM_CENTRE = 0.1
ARM_EXTREME = 0.9


@dataclass(frozen=True)
class Health:
    """What the failsafes watch, as ages (s; None: never seen) and standard deviations."""

    compass_age_s: float | None
    position_age_s: float | None
    position_std_m: float | None
    heading_std_rad: float | None


@dataclass(frozen=True)
class Decision:
    """The outcome of one period: the mode in force, arming, and what changed."""

    mode: Mode
    armed: bool
    failsafe: str | None
    entered_auto: bool
    left_auto: bool
    events: tuple[tuple[Severity, str], ...]


@dataclass
class ModeManager:
    """The mode state machine (see the module docstring)."""

    rc: RcSettings
    failsafes: FailsafeConfig
    compass_stale_s: float
    positioning_stale_s: float
    mode: Mode = Mode.HOLD
    armed: bool = False
    failsafe: str | None = None
    latched: str | None = "startup"
    ground_mode: Mode | None = None
    _switch: str | None = None
    _gesture: tuple[str, int] | None = None
    _events: list[tuple[Severity, str]] = field(default_factory=list)
    _reported: set[str] = field(default_factory=set)
    _rc_seen: bool = False
    planner_refusal: str | None = None
    """Why the planner cannot take a plan request now ("planner warming up"), or None."""

    # --- inputs outside the period (from the planner, the learner, the ground) ----------

    def trip(self, name: str, reason: str) -> None:
        """A one-shot failsafe (planner failure, learner refusal) while in AUTO."""
        if self.mode is Mode.AUTO:
            self._fail(name, reason)

    def mission_complete(self, text: str) -> None:
        """The plan has ended: HOLD until the switch leaves AUTO."""
        self._events.append((Severity.INFO, text))
        if self.mode is Mode.AUTO:
            self._latch("mission complete")

    def command_arm(self, armed: bool, source: str) -> str | None:
        """Arm or disarm on request; returns a refusal reason or None. Disarming is always
        allowed; arming only in HOLD with no failsafe in force."""
        if armed and self.mode is not Mode.HOLD:
            return f"arm only in HOLD (mode is {self.mode})"
        if armed and self.failsafe is not None:
            return f"failsafe {self.failsafe} in force: clear it with the RC switch first"
        self._set_armed(armed, f"{'armed' if armed else 'disarmed'} by {source}")
        return None

    def mode_refusal(self, mode: Mode) -> str | None:
        """Why a ground station may not select ``mode`` now (None: it may)."""
        if mode is Mode.MANUAL:
            return "MANUAL is selected with the RC switch only"
        if self.mode is Mode.MANUAL:
            return "the RC switch is in MANUAL, which overrides ground commands"
        if mode is Mode.AUTO and self.failsafe is not None:
            return f"failsafe {self.failsafe} in force: move the RC switch out of AUTO first"
        if (mode is Mode.AUTO and self.mode is not Mode.AUTO and self.armed
                and self.planner_refusal):  # disarmed, "not armed" is the first reason
            return self.planner_refusal
        return None

    def command_mode(self, mode: Mode, source: str) -> str | None:
        """A ground station's HOLD or AUTO; MANUAL belongs to the RC switch."""
        if (refusal := self.mode_refusal(mode)) is not None:
            return refusal
        if mode is Mode.AUTO:
            self.latched = None
        self.ground_mode = mode
        self._events.append((Severity.INFO, f"{source} asks for {mode}"))
        return None

    # --- the period ---------------------------------------------------------------------

    def update(self, t_ns: int, rc: RcInput | None, health: Health) -> Decision:
        """Decide the mode for this period."""
        before = self.mode
        signal = rc is not None and rc.signal_ok
        switch_mode = None
        if signal:
            assert rc is not None
            if rc.switch != self._switch:
                self.ground_mode = None  # the pilot moved the switch: it wins
                self._switch = rc.switch
            switch_mode = Mode(getattr(self.rc.modes, rc.switch)) if rc.switch else None
            self._clear("rc_lost")
            self._rc_seen = True
            self._arming_gesture(t_ns, rc, switch_mode)
        else:
            reason = rc.reason if rc is not None else "no RC receiver data"
            if self.mode is not Mode.HOLD or self.failsafe is None:
                self._fail("rc_lost", reason, only_if_moving=True)
        wanted = self.ground_mode if (self.ground_mode is not None
                                      and switch_mode is not Mode.MANUAL) else switch_mode
        if wanted is None:
            wanted = Mode.HOLD
        if self.latched is not None and signal and switch_mode is not Mode.AUTO:
            self._events.append((Severity.INFO, f"{self.latched} cleared by the RC switch"))
            self.latched, self.failsafe = None, None
            self._reported.clear()
        if self.latched is not None and wanted is not Mode.MANUAL:
            wanted = Mode.HOLD
        if wanted is Mode.AUTO and not self.armed:
            self._events.append((Severity.WARNING, "AUTO refused: not armed"))
            self._latch("not armed")
            wanted = Mode.HOLD
        if wanted is Mode.AUTO and self.mode is not Mode.AUTO and self.planner_refusal:
            self._events.append((Severity.WARNING, f"AUTO refused: {self.planner_refusal}"))
            self._latch(self.planner_refusal)
            wanted = Mode.HOLD
        self.mode = wanted
        if self.mode is Mode.AUTO:
            self._sensor_failsafes(health)
        if before is not self.mode:
            self._events.append((Severity.INFO, f"mode {before} -> {self.mode}"))
        events, self._events = tuple(self._events), []
        return Decision(self.mode, self.armed, self.failsafe,
                        self.mode is Mode.AUTO and before is not Mode.AUTO,
                        before is Mode.AUTO and self.mode is not Mode.AUTO, events)

    def _sensor_failsafes(self, health: Health) -> None:
        checks = (
            ("compass_stale", health.compass_age_s, self.compass_stale_s, "s since last heading"),
            ("positioning_stale", health.position_age_s, self.positioning_stale_s,
             "s since last position fix"),
        )
        for name, age, limit, what in checks:
            if age is None or age > limit:
                shown = "never" if age is None else f"{age:.2f}"
                self._fail(name, f"{shown} {what} (limit {limit:g} s)")
            else:
                self._clear(name)
        fs = self.failsafes
        std, hstd = health.position_std_m, health.heading_std_rad
        if std is not None and hstd is not None:
            limit_h = math.radians(fs.max_heading_std_deg)
            if std > fs.max_position_std_m or hstd > limit_h:
                self._fail("covariance", f"estimate too uncertain: position sd {std:.2f} m "
                           f"(limit {fs.max_position_std_m:g}), heading sd "
                           f"{math.degrees(hstd):.1f} deg "
                           f"(limit {fs.max_heading_std_deg:g})")
            else:
                self._clear("covariance")

    def _fail(self, name: str, reason: str, only_if_moving: bool = False) -> None:
        action = self.failsafes.actions[name]
        if action == "continue":
            if name not in self._reported:
                self._reported.add(name)
                self._events.append((Severity.WARNING, f"failsafe {name} (continue): {reason}"))
            return
        if only_if_moving and self.mode is Mode.HOLD and name in self._reported:
            return
        if self.failsafe == name and self.mode is Mode.HOLD:
            return
        self._reported.add(name)
        if name == "rc_lost" and not self._rc_seen and self.mode is Mode.HOLD:
            # start-up before the receiver's first frame: nothing was lost, but AUTO stays
            # refused until the RC is there to take over
            self._events.append((Severity.WARNING, f"no RC yet ({reason}): holding, AUTO "
                                 "refused until the receiver is heard"))
        else:
            self._events.append((Severity.CRITICAL, f"failsafe {name}: {reason} -> HOLD"))
        self.failsafe = name
        self._latch(name)
        if self.mode is not Mode.HOLD:
            self._events.append((Severity.INFO, f"mode {self.mode} -> {Mode.HOLD}"))
        self.mode = Mode.HOLD

    def _latch(self, reason: str) -> None:
        self.latched, self.ground_mode = reason, None

    def _clear(self, name: str) -> None:
        if self.failsafes.actions[name] == "continue":
            self._reported.discard(name)

    def _arming_gesture(self, t_ns: int, rc: RcInput, switch_mode: Mode | None) -> None:
        if switch_mode is not Mode.HOLD or abs(rc.throttle) > ARM_CENTRE:
            self._gesture = None
            return
        side = None
        if rc.azimuth > ARM_EXTREME:
            side = "arm"
        elif rc.azimuth < -ARM_EXTREME:
            side = "disarm"
        if side is None:
            self._gesture = None
            return
        if self._gesture is None or self._gesture[0] != side:
            self._gesture = (side, t_ns)
        elif t_ns - self._gesture[1] >= self.rc.arm_hold_s * 1e9:
            wanted = side == "arm"
            if wanted != self.armed:
                self._set_armed(wanted, f"{side}ed by the RC stick gesture")

    def _set_armed(self, armed: bool, text: str) -> None:
        if armed != self.armed:
            self.armed = armed
            self._events.append((Severity.INFO, text))
