"""The mode state machine on a fake clock: each period's inputs (time, RC, sensor health)
given by the test, the decision read back. The daemon end to end is
test_modes_failsafes.py."""

from __future__ import annotations

import math

import pytest

from daemon.config import FailsafeConfig, RcSettings
from daemon.messages import Mode, RcInput, Severity
from daemon.modes import Health, ModeManager

S = 1_000_000_000
"""One second in ns."""
FRESH = Health(0.1, 0.2, 0.05, math.radians(2.0))
PERIOD = S // 10


class Pilot:
    """A ModeManager fed at 10 Hz on a fake clock, with the RC as the pilot sets it."""

    def __init__(self, **failsafe: object) -> None:
        self.modes = ModeManager(RcSettings(port="rc"), FailsafeConfig(**failsafe), 1.0, 3.0)
        self.t = 0
        self.rc: RcInput | None = None
        self.events: list[tuple[Severity, str]] = []

    def sticks(self, switch: str | None = "LOW", throttle: float = 0.0, azimuth: float = 0.0,
               signal: bool = True) -> None:
        self.rc = RcInput(self.t, signal, throttle, azimuth, switch,
                          "" if signal else "receiver failsafe flag")

    def run(self, seconds: float, health: Health = FRESH):
        """Periods for ``seconds``; the last decision."""
        decision = None
        for _ in range(max(1, round(seconds * S / PERIOD))):
            self.t += PERIOD
            decision = self.modes.update(self.t, self.rc, health)
            self.events += decision.events
        return decision

    def texts(self) -> list[str]:
        out, self.events = [text for _, text in self.events], []
        return out

    def arm(self) -> None:
        self.sticks("LOW", azimuth=1.0)
        assert self.run(1.2).armed
        self.sticks("LOW")
        self.run(0.1)
        self.texts()


def test_the_gesture_arms_after_its_hold_time_and_only_in_hold():
    pilot = Pilot()
    pilot.sticks("LOW")
    assert pilot.run(0.5).mode is Mode.HOLD
    pilot.sticks("LOW", azimuth=1.0)
    assert not pilot.run(0.9).armed  # arm_hold_s = 1 s, the gesture started 0.1 s in
    pilot.sticks("LOW", azimuth=0.5)  # let go: the gesture starts again
    pilot.run(0.1)
    pilot.sticks("LOW", azimuth=1.0)
    assert not pilot.run(0.9).armed
    assert pilot.run(0.3).armed
    assert "armed by the RC stick gesture" in pilot.texts()
    pilot.sticks("LOW", throttle=0.5, azimuth=-1.0)  # throttle off centre: no gesture
    assert pilot.run(2.0).armed
    pilot.sticks("LOW", azimuth=-1.0)
    assert not pilot.run(1.2).armed
    pilot.sticks("MIDDLE", azimuth=1.0)  # not in MANUAL
    decision = pilot.run(2.0)
    assert decision.mode is Mode.MANUAL and not decision.armed


def test_auto_needs_arming_and_latches_until_the_switch_leaves_it():
    pilot = Pilot()
    pilot.sticks("HIGH")  # a (re)start with the switch at AUTO never drives off
    assert pilot.run(1.0).mode is Mode.HOLD
    pilot.sticks("LOW")
    pilot.run(0.1)
    pilot.sticks("HIGH")
    decision = pilot.run(1.0)
    assert decision.mode is Mode.HOLD and not decision.armed
    assert "AUTO refused: not armed" in pilot.texts()
    pilot.sticks("LOW")
    pilot.arm()
    pilot.sticks("HIGH")
    decision = pilot.run(0.1)
    assert decision.mode is Mode.AUTO and decision.entered_auto and decision.armed
    assert not pilot.run(0.1).entered_auto


def test_the_switch_overrides_auto_and_the_ground_at_once():
    pilot = Pilot()
    pilot.sticks("LOW")
    pilot.arm()
    assert pilot.modes.command_mode(Mode.AUTO, "gcs") is None
    assert pilot.run(0.1).mode is Mode.AUTO
    pilot.sticks("MIDDLE", throttle=-0.3)
    decision = pilot.run(0.1)  # the first period that sees the switch
    assert decision.mode is Mode.MANUAL and decision.left_auto
    assert "MANUAL" in (pilot.modes.command_mode(Mode.HOLD, "gcs") or "")
    assert "RC switch only" in (pilot.modes.mode_refusal(Mode.MANUAL) or "")
    pilot.sticks("LOW")
    pilot.run(0.1)
    assert pilot.modes.command_arm(True, "gcs") is None
    assert pilot.modes.command_mode(Mode.AUTO, "gcs") is None
    assert pilot.run(0.1).mode is Mode.AUTO
    assert "arm only in HOLD" in (pilot.modes.command_arm(True, "gcs") or "")
    assert pilot.modes.command_arm(False, "gcs") is None  # disarming: always
    assert pilot.run(0.1).mode is Mode.HOLD


@pytest.mark.parametrize(("failsafe", "health", "rc_signal"), [
    ("rc_lost", FRESH, False),
    ("compass_stale", Health(1.5, 0.2, 0.05, 0.03), True),
    ("positioning_stale", Health(0.1, None, 0.05, 0.03), True),
    ("covariance", Health(0.1, 0.2, 1.5, 0.03), True),
    ("covariance", Health(0.1, 0.2, 0.05, math.radians(25.0)), True),
])
def test_each_failsafe_holds_and_latches_until_the_switch_leaves_auto(failsafe, health,
                                                                       rc_signal):
    pilot = Pilot()
    pilot.sticks("LOW")
    pilot.arm()
    pilot.sticks("HIGH")
    assert pilot.run(0.5).mode is Mode.AUTO
    pilot.sticks("HIGH", signal=rc_signal)
    decision = pilot.run(0.1, health)
    assert (decision.mode, decision.failsafe, decision.left_auto) == (Mode.HOLD, failsafe, True)
    assert any(s is Severity.CRITICAL and f"failsafe {failsafe}" in t for s, t in decision.events)
    pilot.sticks("HIGH")
    assert pilot.run(2.0).mode is Mode.HOLD  # healthy again, the switch still at AUTO
    assert "failsafe" in (pilot.modes.command_mode(Mode.AUTO, "gcs") or "")
    pilot.sticks("LOW")
    assert pilot.run(0.1).failsafe is None
    pilot.sticks("HIGH")
    assert pilot.run(0.1).mode is Mode.AUTO


def test_a_failsafe_set_to_continue_only_reports_once():
    pilot = Pilot(compass_stale="continue")
    pilot.sticks("LOW")
    pilot.arm()
    pilot.sticks("HIGH")
    pilot.run(0.2)
    pilot.texts()
    stale = Health(5.0, 0.2, 0.05, 0.03)
    assert pilot.run(1.0, stale).mode is Mode.AUTO
    assert pilot.texts() == ["failsafe compass_stale (continue): 5.00 s since last heading "
                             "(limit 1 s)"]


def test_one_shot_failsafes_and_the_end_of_a_mission_latch_hold():
    pilot = Pilot()
    pilot.sticks("LOW")
    pilot.arm()
    pilot.sticks("HIGH")
    pilot.run(0.2)
    pilot.modes.trip("planner_failure", "worker died")
    decision = pilot.run(0.1)
    assert (decision.mode, decision.failsafe) == (Mode.HOLD, "planner_failure")
    pilot.sticks("LOW")
    pilot.run(0.1)
    pilot.sticks("HIGH")
    assert pilot.run(0.1).mode is Mode.AUTO
    pilot.modes.mission_complete("goal reached")
    decision = pilot.run(1.0)
    assert decision.mode is Mode.HOLD and decision.failsafe is None


def test_auto_is_refused_while_the_planner_warms_up():
    pilot = Pilot()
    pilot.sticks("LOW")
    pilot.arm()
    pilot.modes.planner_refusal = "planner warming up"
    assert pilot.modes.command_mode(Mode.AUTO, "gcs") == "planner warming up"
    pilot.sticks("HIGH")
    assert pilot.run(0.5).mode is Mode.HOLD
    assert "AUTO refused: planner warming up" in pilot.texts()
    pilot.modes.planner_refusal = None
    assert pilot.run(0.5).mode is Mode.HOLD  # latched: the switch must leave AUTO first
    pilot.sticks("LOW")
    pilot.run(0.1)
    pilot.sticks("HIGH")
    assert pilot.run(0.1).mode is Mode.AUTO


def test_no_rc_at_start_up_is_a_warning_but_losing_it_is_critical():
    modes = Pilot().modes
    first = modes.update(0, None, FRESH)
    assert [s for s, _ in first.events] == [Severity.WARNING]
    assert "no RC yet" in first.events[0][1] and first.failsafe == "rc_lost"
    assert "rc_lost" in (modes.command_mode(Mode.AUTO, "gcs") or "")  # still refused
    modes.update(1, RcInput(1, True, switch="LOW"), FRESH)
    lost = modes.update(2, RcInput(2, False, reason="receiver failsafe flag"), FRESH)
    assert (Severity.CRITICAL, "failsafe rc_lost: receiver failsafe flag -> HOLD") in lost.events
