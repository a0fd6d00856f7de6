"""Modes, arming, RC override and every failsafe, in SITL: the real daemon in this process,
its drivers on the twins' ptys and sysfs tree, faults made at the twins (or a worker killed)."""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from algorithms.learning import LearningData
from daemon.config import load_config
from daemon.handoff import ManeuverData
from daemon.messages import Mode, RcInput, Severity
from daemon.modes import Health, ModeManager
from drivers.rc import SwitchPosition
from tools.sitl import arm, sitl_daemon, wait_for

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "eccbaw.toml"
SPEED = 4.0


def _mode(bus):
    return bus["mode"].latest.value if bus["mode"].latest else None


async def _until_mode(world, bus, mode: Mode, failsafe: str | None = None, timeout=10.0):
    def ok():
        m = _mode(bus)
        return m is not None and m.mode is mode and (failsafe is None or m.failsafe == failsafe)

    await wait_for(ok, world.clock, timeout, f"mode {mode} failsafe {failsafe}")


async def _events(bus, sub) -> list[str]:
    out = []
    while (item := sub.get_nowait()) is not None:
        out.append(item.value.text)
    return out


async def _auto_and_executing(world, bus):
    plans = bus["plan_ready"].subscribe(4)
    failures = bus["plan_failure"].subscribe(4)
    world.rc.set(switch=SwitchPosition.HIGH)
    await _until_mode(world, bus, Mode.AUTO)
    try:
        await asyncio.wait_for(plans.get(), 40.0)
    except TimeoutError:
        failed = failures.get_nowait()
        state = bus["state"].latest
        raise AssertionError(f"no plan in 40 s; failure: {failed and failed.value.reason}; "
                             f"mode {_mode(bus)}; pose {state and state.value.pose}") from None
    finally:
        plans.close()
        failures.close()
    # the thruster runs: the PWM pulses command thrust, after re-plans if the vessel (still
    # coasting after the last failsafe) left the plan's start while it was computed
    await wait_for(lambda: abs(world.pwm.inputs().throttle) > 0.05, world.clock, 120.0,
                   "thrust")


async def _back_to_hold(world, bus):
    """Switch to HOLD and wait for the latch to clear and the sensors to be fresh again."""
    world.rc.set(switch=SwitchPosition.LOW)
    await _until_mode(world, bus, Mode.HOLD)
    await wait_for(lambda: _mode(bus).failsafe is None, world.clock, 5.0, "latch cleared")
    clock = world.clock

    def fresh():
        heading, fix, fused = (bus[n].latest for n in ("heading", "position", "estimate"))
        now = clock.now_ns()  # the fused estimate's sd is what the uncertainty failsafe reads
        return (heading and fix and now - heading.value.t_ns < 0.5e9
                and now - fix.value.t_ns < 1e9 and fused.value.position_std < 0.03)

    await wait_for(fresh, clock, 30.0, "fresh sensors and a confident estimate")


@pytest.mark.asyncio
async def test_mode_transitions_arming_and_rc_override(tmp_path):
    async with sitl_daemon(SCENARIO, tmp_path, speed=SPEED) as (world, bus):
        await wait_for(lambda: bus["state"].latest is not None, world.clock, 30.0, "estimate")
        await _until_mode(world, bus, Mode.HOLD)
        # AUTO without arming is refused
        world.rc.set(switch=SwitchPosition.HIGH)
        await wait_for(lambda: not _mode(bus).armed, world.clock, 2.0, "disarmed")
        await world.clock.sleep(1.0)
        assert _mode(bus).mode is Mode.HOLD
        # MANUAL unarmed: no thrust whatever the sticks say
        world.rc.set(switch=SwitchPosition.MIDDLE, throttle=0.6)
        await _until_mode(world, bus, Mode.MANUAL)
        await world.clock.sleep(1.0)
        assert bus["actuator"].latest.value.throttle == 0.0
        world.rc.set(switch=SwitchPosition.LOW, throttle=0.0)
        await _until_mode(world, bus, Mode.HOLD)
        await arm(world, bus)
        # MANUAL armed: the sticks drive throttle and azimuth
        world.rc.set(switch=SwitchPosition.MIDDLE, throttle=0.5, azimuth=0.25)
        await _until_mode(world, bus, Mode.MANUAL)
        await wait_for(lambda: abs(world.pwm.inputs().throttle - 0.5) < 0.02, world.clock, 3.0,
                       "manual throttle at the PWM output")
        await wait_for(lambda: abs(world.pwm.inputs().azimuth_rad - 0.25 * math.pi) < 0.02,
                       world.clock, 5.0, "manual azimuth at the PWM output")
        # HOLD: thrust off
        world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=0.0)
        await _until_mode(world, bus, Mode.HOLD)
        await wait_for(lambda: world.pwm.inputs().throttle == 0.0, world.clock, 2.0, "no thrust")
        # AUTO: a plan request, the plan, thrust
        requests = bus["plan_request"].subscribe(4)
        await _auto_and_executing(world, bus)
        assert requests.get_nowait() is not None
        # RC override: the first command after the switch reads MANUAL is the pilot's
        commands = bus["actuator"].subscribe(64)
        rc_updates = bus["rc"].subscribe(256)
        world.rc.set(switch=SwitchPosition.MIDDLE, throttle=-0.3, azimuth=0.0)
        while (await rc_updates.get()).value.switch != "MIDDLE":
            pass
        seen_at = bus["rc"].latest.t_ns
        while True:
            cmd = await asyncio.wait_for(commands.get(), 2.0)
            if cmd.t_ns > seen_at:
                break
        assert cmd.value.throttle == pytest.approx(-0.3, abs=0.02)
        assert cmd.t_ns - seen_at <= 1e9 / 10 + 2e6  # within one control period
        assert _mode(bus).mode is Mode.MANUAL
        # disarm with the stick gesture in HOLD
        world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=-1.0)
        await wait_for(lambda: not _mode(bus).armed, world.clock, 5.0, "disarmed")


@pytest.mark.asyncio
async def test_every_failsafe_goes_to_hold_with_an_event(tmp_path):
    async with sitl_daemon(SCENARIO, tmp_path, speed=SPEED) as (world, bus):
        await wait_for(lambda: bus["state"].latest is not None, world.clock, 30.0, "estimate")
        await arm(world, bus)
        events = bus["events"].subscribe(512)

        async def check(name: str, inject, restore) -> None:
            await _auto_and_executing(world, bus)
            await _events(bus, events)
            inject()
            await _until_mode(world, bus, Mode.HOLD, name, timeout=30.0)
            texts = await _events(bus, events)
            assert any(f"failsafe {name}" in t for t in texts), (name, texts)
            await wait_for(lambda: world.pwm.inputs().throttle == 0.0, world.clock, 2.0,
                           f"thrust off after {name}")
            restore()
            await _back_to_hold(world, bus)

        def rc(on: bool):
            world.rc.sending = on

        def compass(on: bool):
            world.compass.silent = not on

        def fixes(on: bool):
            world.positioning.drop_probability = 0.03 if on else 1.0

        await check("rc_lost", lambda: rc(False), lambda: rc(True))
        await check("compass_stale", lambda: compass(False), lambda: compass(True))
        await check("positioning_stale", lambda: fixes(False), lambda: fixes(True))

        # a planner crash: the worker is killed while it plans
        world.rc.set(switch=SwitchPosition.HIGH)
        await _until_mode(world, bus, Mode.AUTO)
        workers = [p for p in multiprocessing.active_children() if p.name == "usv-planner"]
        assert workers
        for p in workers:
            os.kill(p.pid, signal.SIGKILL)
        await _until_mode(world, bus, Mode.HOLD, "planner_failure", timeout=20.0)
        assert "died (killed by SIGKILL)" in bus["plan_failure"].latest.value.reason
        await _back_to_hold(world, bus)

        # a learner refusal: the learner is handed data it must refuse
        await _auto_and_executing(world, bus)
        request_id = bus["plan_ready"].latest.value.request_id
        bad = LearningData(np.full((3, 3), np.nan), np.zeros((3, 2)), np.ones(3), np.zeros(3),
                           np.zeros((3, 3)), np.ones(3))
        statuses = bus["learner"].subscribe()
        bus["maneuver_data"].publish(ManeuverData(request_id, 0, "c", bad))
        await _until_mode(world, bus, Mode.HOLD, "learner_refusal", timeout=20.0)
        # The aborted mission's own maneuver data may be learned right after the refusal,
        # so look for the refusal among every status published, not only the latest.
        refusals = []
        while (status := statuses.get_nowait()) is not None:
            refusals.append(status.value.refused or "")
        statuses.close()
        assert any("not finite" in r for r in refusals), refusals

        # after every failsafe, the vehicle still plans and flies
        await _back_to_hold(world, bus)
        await _auto_and_executing(world, bus)


@pytest.mark.asyncio
async def test_too_uncertain_an_estimate_goes_to_hold(tmp_path):
    """Fixes lost for less than the stale timeout: the covariance failsafe, not the stale one."""
    extra = "\n[failsafe]\nmax_position_std_m = 0.04\n"
    async with sitl_daemon(SCENARIO, tmp_path, speed=SPEED, extra=extra) as (world, bus):
        await wait_for(lambda: bus["state"].latest is not None, world.clock, 30.0, "estimate")
        await arm(world, bus)
        events = bus["events"].subscribe(512)

        def fixes(on: bool):
            world.positioning.drop_probability = 0.03 if on else 1.0

        # the estimate too uncertain: fixes lost for less than the stale timeout (3 s)
        async def lose_fixes_briefly():
            fixes(False)
            await world.clock.sleep(2.5)
            fixes(True)

        await _auto_and_executing(world, bus)
        await _events(bus, events)
        for _ in range(3):
            await lose_fixes_briefly()
            if _mode(bus).failsafe == "covariance":
                break
            await world.clock.sleep(0.3)
        await _until_mode(world, bus, Mode.HOLD, "covariance")
        texts = await _events(bus, events)
        assert any("failsafe covariance" in t for t in texts), texts
        assert not any("positioning_stale" in t for t in texts), texts



def test_no_rc_at_start_up_is_a_warning_but_losing_it_is_critical():
    cfg = load_config(Path(__file__).parents[2] / "examples" / "usv.toml")
    modes = ModeManager(cfg.rc, cfg.failsafe, 1.0, 1.0)
    health = Health(0.1, 0.1, 0.1, 0.01)
    first = modes.update(0, None, health)
    assert [s for s, _ in first.events] == [Severity.WARNING]
    assert "no RC yet" in first.events[0][1] and first.failsafe == "rc_lost"
    assert "rc_lost" in (modes.command_mode(Mode.AUTO, "gcs") or "")  # still refused
    modes.update(1, RcInput(1, True, switch="LOW"), health)
    lost = modes.update(2, RcInput(2, False, reason="receiver failsafe flag"), health)
    assert (Severity.CRITICAL, "failsafe rc_lost: receiver failsafe flag -> HOLD") in lost.events


@pytest.mark.asyncio
async def test_a_stalled_loop_does_not_blame_its_sensors(tmp_path):
    """The daemon's own event loop blocked for 1.6 s (simulated) while it flies: longer than
    the compass (1 s) and RC (0.25 s) timeouts, but the devices kept sending and the bytes
    wait in the ptys. No sensor failsafe fires and the plan goes on."""
    async with sitl_daemon(SCENARIO, tmp_path, speed=SPEED) as (world, bus):
        await wait_for(lambda: bus["state"].latest is not None, world.clock, 30.0, "estimate")
        await arm(world, bus)
        events = bus["events"].subscribe(512)
        await _auto_and_executing(world, bus)
        await world.clock.sleep(1.0)
        time.sleep(1.6 / SPEED)  # the whole process stalls, as under a CPU hog
        await world.clock.sleep(1.5)
        texts = await _events(bus, events)
        assert not any("failsafe" in t for t in texts), texts
        assert _mode(bus).mode is Mode.AUTO
        assert abs(world.pwm.inputs().throttle) > 0.05
