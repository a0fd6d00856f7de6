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
from daemon.handoff import ManeuverData
from daemon.messages import Mode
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
async def test_the_sticks_drive_the_outputs_and_every_failsafe_goes_to_hold(tmp_path):
    """The mode logic's one run through the whole daemon (its cases are test_modes.py):
    armed MANUAL reaches the PWM outputs, and each fault made at a twin or a worker is its
    failsafe, HOLD with thrust off, and the vehicle flies again after."""
    async with sitl_daemon(SCENARIO, tmp_path, speed=SPEED) as (world, bus):
        await wait_for(lambda: bus["state"].latest is not None, world.clock, 30.0, "estimate")
        await arm(world, bus)
        world.rc.set(switch=SwitchPosition.MIDDLE, throttle=0.5, azimuth=0.25)
        await _until_mode(world, bus, Mode.MANUAL)
        await wait_for(lambda: abs(world.pwm.inputs().throttle - 0.5) < 0.02, world.clock, 3.0,
                       "manual throttle at the PWM output")
        await wait_for(lambda: abs(world.pwm.inputs().azimuth_rad - 0.25 * math.pi) < 0.02,
                       world.clock, 5.0, "manual azimuth at the PWM output")
        world.rc.set(switch=SwitchPosition.LOW, throttle=0.0, azimuth=0.0)
        await _until_mode(world, bus, Mode.HOLD)
        await wait_for(lambda: world.pwm.inputs().throttle == 0.0, world.clock, 2.0, "no thrust")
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
