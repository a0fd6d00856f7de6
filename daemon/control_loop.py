"""The fixed-rate control loop: modes, plan execution, control law, thrust allocation.

Scheduled against absolute deadlines t0 + k T on the injected clock, so it never drifts; a
period that ends after the next deadline is an overrun (counted, the missed deadlines
skipped). Each period it predicts the estimator's latest fused estimate (topic
``estimate``) to the tick time with the model in force and the thrust applied, and
publishes that on ``state`` stamped with the tick: ``state`` is the control-rate state
(nothing is published on it before the first estimate). It reads the RC and the sensors'
ages (on a clock that gains at most two periods a tick, so a stall of the loop itself is
not blamed on the sensors whose bytes wait unread), lets ``daemon.modes`` decide the mode
(its uncertainty failsafe on the fused estimate's standard deviations, as the estimator left
them), and then:

* MANUAL: throttle and azimuth from the sticks;
* HOLD: zero throttle, azimuth held;
* AUTO: on entering (or on :meth:`ControlLoop.replan`), a PlanRequest from the pose the
  estimate predicts for when the plan will be ready (the last plan's latency ahead, with
  the thruster off meanwhile: a vessel at rest still turns and drifts); once the plan
  arrives, if the vessel is farther from the plan's start than PLAN_STALE_M or turned
  from it by more than PLAN_STALE_DEG (by default 3 sd of that predicted start, at least
  STALE_FLOOR_M and STALE_FLOOR_DEG: farther than its prediction could say, the plan
  starts from where the vessel is not), a new PlanRequest (at most
  MAX_STALE_REPLANS in a row, then the planner failsafe); else the plan executor
  (maneuver, reference, termination criteria of 3.6.6), the shared control law (3.40)
  and the allocation of (tau_x, tau_y) to signed thrust and an azimuth nearest the
  servo's, saturated (the output driver slews the servo toward it, once, as the plant's
  thruster does in ``sim.plant``). Poses, the applied thrust and
  times are collected per maneuver and handed to the learner when the maneuver ends;
  redesigned controllers replace those of the remaining maneuvers. The end of the plan is
  the end of the mission: MissionResult, then HOLD.

Without arming the throttle is zero whatever the mode. The command is published on
``actuator``; the actuator task sends it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from algorithms.allocation import allocate
from algorithms.control import wrap_angle
from algorithms.estimator import Estimate, EstimatorNoise, predict
from algorithms.execution import PlanExecutor
from algorithms.learning import LearningData, accelerations_from_pose
from algorithms.model import VesselModel
from daemon.bus import Bus
from daemon.config import DaemonConfig
from daemon.handoff import ControllerUpdate, ManeuverData, PlanReady
from daemon.messages import (
    ActuatorCommand,
    Event,
    LoopTiming,
    ManeuverProgress,
    MissionResult,
    Mode,
    ModeState,
    PlanRequest,
    Severity,
    VehicleState,
)
from daemon.modes import Health, ModeManager
from daemon.parameters import ParameterStore
from drivers.common import StallTolerantClock

TIMING_WINDOW = 600
"""Periods over which lateness percentiles are published (a minute at 10 Hz)."""
STALE_SIGMAS = 3.0
STALE_FLOOR_M = 0.1
STALE_FLOOR_DEG = 10.0
"""Floors of the stale-start limits: offsets the plans' controllers absorb within their
first seconds (a plan's predicted cross-track sd is 5-10 cm; the vessel at rest turns a
few degrees a second in the SITL plant's process noise)."""
MAX_STALE_REPLANS = 5
FIRST_PLAN_LATENCY_S = 1.0
"""The planning latency assumed before a plan has arrived."""


def empty_learning_data() -> LearningData:
    """No learning samples (a maneuver too short for one)."""
    return LearningData(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                        np.zeros((0, 3)), np.zeros(0))


class Execution:
    """One plan being flown: its executor and the samples of the current maneuver."""

    def __init__(self, ready: PlanReady, every: int, thrust_max: float) -> None:
        self.request_id = ready.request_id
        self.plan = ready.plan
        self.executor = PlanExecutor(ready.plan, ready.controllers, 1, thrust_max)
        self.every = every
        self.rows: list[tuple[float, float, float, float, float, float]] = []
        self.elapsed = 0.0
        self.closest = math.inf  # to the goal, over the last maneuver

    def learning_data(self) -> LearningData:
        """The current maneuver's samples as learning data; cleared for the next."""
        rows, self.rows = np.array(self.rows), []
        if len(rows) < self.every + 2:
            return empty_learning_data()
        eta = rows[:, 1:4].copy()
        eta[:, 2] = np.unwrap(eta[:, 2])
        return accelerations_from_pose(rows[:, 0], eta, rows[:, 4:6], self.every)


class ControlLoop:
    """The loop task (see the module docstring)."""

    def __init__(self, bus: Bus, config: DaemonConfig,
                 params: ParameterStore | None = None) -> None:
        """With ``params`` the compass and positioning failsafe timeouts are FS_CMP_TMO and
        FS_POS_TMO, read every period."""
        self.bus, self.config, self.params = bus, config, params
        self.period_ns = round(1e9 / config.control_rate_hz)
        self.vessel: VesselModel = config.vessel
        self.limits = config.vessel.limits
        self.modes = ModeManager(config.rc, config.failsafe, config.compass.stale_s,
                                 config.positioning.stale_s)
        self.every = round(config.control_rate_hz / config.learning_rate_hz)
        self.noise = EstimatorNoise()
        self.request_id = 0
        self.execution: Execution | None = None
        self.ticks = 0
        self.overruns = 0
        self.lateness_ns: deque[int] = deque(maxlen=TIMING_WINDOW)
        self.max_late_ns = 0
        self._last_tick_ns: int | None = None
        self._judging = StallTolerantClock(self.period_ns)
        self._last_mode: ModeState | None = None
        self._replan = False
        self._arrived: PlanReady | None = None
        self._stale_replans = 0
        self._requested_ns = 0
        self._stale_limits = (STALE_FLOOR_M, math.radians(STALE_FLOOR_DEG))
        self.plan_latency_s = FIRST_PLAN_LATENCY_S
        self._subs = {name: bus[name].subscribe(16) for name in
                      ("plan_ready", "plan_failure", "learner", "controllers", "model")}

    # --- scheduling ---------------------------------------------------------------------

    async def run(self) -> None:
        """Tick at the fixed rate until cancelled."""
        clock = self.bus.clock
        t0 = clock.now_ns()
        k = 0
        while True:
            deadline = t0 + k * self.period_ns
            await clock.sleep_until(deadline)
            now = clock.now_ns()
            late = max(now - deadline, 0)
            self.lateness_ns.append(late)
            self.max_late_ns = max(self.max_late_ns, late)
            self.tick(now)
            k += 1
            done = clock.now_ns()
            if done > t0 + k * self.period_ns:
                self.overruns += 1
                k = math.ceil((done - t0) / self.period_ns)
            if self.ticks % max(1, round(self.config.control_rate_hz)) == 0:
                self._publish_timing(done)

    def _publish_timing(self, now: int) -> None:
        late = np.array(self.lateness_ns) / 1e6
        self.bus["timing"].publish(LoopTiming(
            now, self.ticks, self.overruns, self.period_ns / 1e6, float(np.percentile(late, 50)),
            float(np.percentile(late, 99)), self.max_late_ns / 1e6))

    def replan(self) -> None:
        """Plan again from the current state at the next period (in AUTO; the plan being
        flown ends there)."""
        self._replan = True

    # --- one period ---------------------------------------------------------------------

    def tick(self, now: int) -> None:
        """One control period at time ``now`` (ns)."""
        self.ticks += 1
        last = self._last_tick_ns
        dt = self.period_ns / 1e9 if last is None else (now - last) / 1e9
        self._last_tick_ns = now
        judged = self._judging.judge(now)  # a stall of this loop is not the sensors' fault
        was_auto = self.modes.mode is Mode.AUTO
        self._drain()
        if self.params is not None:
            self.modes.compass_stale_s = self.params["FS_CMP_TMO"]
            self.modes.positioning_stale_s = self.params["FS_POS_TMO"]
        rc = self.bus["rc"].latest
        readiness = self.bus["planner_readiness"].latest
        self.modes.planner_refusal = (None if readiness is None or readiness.value.ready
                                      else readiness.value.reason)
        estimate = self._estimate(now)
        decision = self.modes.update(now, rc.value if rc else None, self._health(judged))
        replan, self._replan = self._replan and decision.mode is Mode.AUTO, False
        if replan and self.execution is not None:
            self._end_mission(now, estimate, reason="replaced by a new plan")
        if decision.entered_auto:
            self._stale_replans = 0
        if decision.entered_auto or replan:
            self._request_plan(now, estimate)
        if self._arrived is not None and estimate is not None:
            self._take_plan(now, self._arrived, estimate)
        if was_auto and decision.mode is not Mode.AUTO and self.execution is not None:
            reason = decision.failsafe or "left AUTO"
            self._end_mission(now, estimate, reason=f"aborted: {reason}")
        throttle, tau = 0.0, (0.0, 0.0)
        target = self._servo_azimuth()
        if decision.mode is Mode.MANUAL and rc is not None and rc.value.signal_ok:
            throttle = rc.value.throttle
            target = rc.value.azimuth * self.limits.azimuth_max_rad
        elif decision.mode is Mode.AUTO and self.execution is not None and estimate is not None:
            throttle, target, tau = self._execute(now, dt, estimate)
        if not decision.armed:
            throttle = 0.0
        self.bus["actuator"].publish(ActuatorCommand(now, float(throttle), float(target), tau))
        for severity, text in decision.events:
            self.bus["events"].publish(Event(now, severity, "modes", text))
        mode = ModeState(now, decision.mode, decision.armed, decision.failsafe)
        last = self._last_mode
        if last is None or (last.mode, last.armed, last.failsafe) != (
                mode.mode, mode.armed, mode.failsafe) or now - last.t_ns >= 1e9:
            self.bus["mode"].publish(mode)
            self._last_mode = mode

    def _drain(self) -> None:
        for name, sub in self._subs.items():
            while (item := sub.get_nowait()) is not None:
                value = item.value
                current = getattr(value, "request_id", None) == self.request_id
                if name == "model":
                    self.vessel = self.vessel.with_beta(np.array(value.beta))
                elif name == "plan_ready" and current and self.modes.mode is Mode.AUTO:
                    self._arrived = value  # flown once the start is checked (_take_plan)
                elif name == "plan_failure" and current:
                    self.modes.trip("planner_failure", value.reason)
                elif name == "learner" and current and value.refused is not None:
                    self.modes.trip("learner_refusal", value.refused)
                elif (name == "controllers" and current and self.execution is not None
                      and isinstance(value, ControllerUpdate)):
                    self.execution.executor.replace_controllers(value.from_index,
                                                                value.controllers)

    def stale_start_limits(self, est: Estimate) -> tuple[float, float]:
        """(distance m, heading rad) beyond which a plan's start, predicted as ``est``, is no
        longer the vessel's: PLAN_STALE_M and PLAN_STALE_DEG, or where those are 0 (the
        default), STALE_SIGMAS sd of ``est``, at least STALE_FLOOR_M and STALE_FLOOR_DEG."""
        distance = STALE_SIGMAS * est.position_std()
        heading = STALE_SIGMAS * est.heading_std()
        distance, heading = max(distance, STALE_FLOOR_M), max(heading,
                                                               math.radians(STALE_FLOOR_DEG))
        if self.params is not None:
            distance = self.params["PLAN_STALE_M"] or distance
            heading = math.radians(self.params["PLAN_STALE_DEG"]) or heading
        return distance, heading

    def _take_plan(self, now: int, ready: PlanReady, est: Estimate) -> None:
        """Fly the plan that arrived, or plan again if the vessel has left its start."""
        self._arrived = None
        if ready.request_id != self.request_id or self.modes.mode is not Mode.AUTO:
            return
        self.plan_latency_s = (now - self._requested_ns) / 1e9
        start = ready.plan.start
        moved = float(np.hypot(*(est.pose[:2] - start[:2])))
        turned = abs(float(wrap_angle(est.pose[2] - start[2])))
        limit_m, limit_rad = self._stale_limits
        if moved <= limit_m and turned <= limit_rad:
            self._stale_replans = 0
            self.execution = Execution(ready, self.every, float(self.limits.thrust_max))
            self._event(Severity.INFO, f"executing plan {ready.message.plan}")
            return
        what = (f"plan {ready.message.plan} starts {moved:.2f} m and "
                f"{math.degrees(turned):.0f} deg from the vessel {self.plan_latency_s:.1f} s "
                f"after its request (limits {limit_m:.2f} m, {math.degrees(limit_rad):.0f} deg)")
        if self._stale_replans >= MAX_STALE_REPLANS:
            self.modes.trip("planner_failure", f"{what}, after {self._stale_replans} re-plans")
            return
        self._stale_replans += 1
        self._event(Severity.WARNING, f"{what}: re-planning from the current state")
        self._request_plan(now, est)

    def _estimate(self, now: int) -> Estimate | None:
        """The latest fused estimate predicted to ``now``, also published on ``state``
        (None, and nothing published, before the first estimate)."""
        latest = self.bus["estimate"].latest
        if latest is None:
            return None
        s: VehicleState = latest.value
        est = Estimate(s.t_ns / 1e9, np.array([*s.pose, *s.nu]), np.array(s.cov).reshape(6, 6))
        out = self.bus["actuator_output"].latest
        force = np.zeros(2)
        if out is not None:
            thrust = out.value.throttle * float(self.limits.thrust_max)
            force = thrust * np.array([math.cos(out.value.azimuth), math.sin(out.value.azimuth)])
        est = predict(est, self.vessel, force, now / 1e9, self.noise)
        x = est.x.tolist()
        self.bus["state"].publish(VehicleState(
            now, (x[0], x[1], x[2]), (x[3], x[4], x[5]), tuple(est.P.ravel().tolist()),
            est.position_std(), est.heading_std(), s.heading_rejected, s.position_rejected))
        return est

    def _servo_azimuth(self) -> float:
        """Where the servo points: the output driver's last azimuth (0 before it sent one)."""
        out = self.bus["actuator_output"].latest
        return 0.0 if out is None else float(out.value.azimuth)

    def _health(self, now: int) -> Health:
        def age(name: str) -> float | None:
            latest = self.bus[name].latest
            return None if latest is None else (now - latest.value.t_ns) / 1e9

        fused = self.bus["estimate"].latest  # not ``state``: that is this loop's output
        return Health(age("heading"), age("position"),
                      fused.value.position_std if fused else None,
                      fused.value.heading_std if fused else None)

    def _request_plan(self, now: int, estimate: Estimate | None) -> None:
        self.request_id += 1
        self.execution = None
        self._arrived = None
        self._requested_ns = now
        if estimate is None:
            self.modes.trip("planner_failure", "no state estimate to plan from")
            return
        ahead = predict(estimate, self.vessel, np.zeros(2), now / 1e9 + self.plan_latency_s,
                        self.noise)
        self._stale_limits = self.stale_start_limits(ahead)
        pose = tuple(float(x) for x in ahead.pose)
        self.bus["plan_request"].publish(
            PlanRequest(now, self.request_id, pose, (0.0, 0.0, 0.0)))  # type: ignore[arg-type]

    def _execute(self, now: int, dt: float, est: Estimate) -> tuple[float, float, tuple]:
        ex = self.execution
        assert ex is not None
        nu, eta = est.nu[None, :], est.pose[None, :]
        index = int(ex.executor.k[0])
        tau = ex.executor.command(nu, eta)[0]
        thrust, target = allocate(tau, np.array(self._servo_azimuth()), self.limits)
        out = self.bus["actuator_output"].latest
        applied = (0.0, 0.0)
        if out is not None:
            t_applied = out.value.throttle * float(self.limits.thrust_max)
            applied = (t_applied * math.cos(out.value.azimuth),
                       t_applied * math.sin(out.value.azimuth))
        ex.rows.append((now / 1e9, *map(float, est.pose), *applied))
        switched = ex.executor.advance(dt, eta)
        ex.elapsed += dt
        mission = self.bus["mission"].latest
        if mission is not None and index == len(ex.plan.maneuvers) - 1:
            goal = np.array(mission.value.goal)
            ex.closest = min(ex.closest, float(np.hypot(*(est.pose[:2] - goal))))
        m = ex.plan.maneuvers[index]
        if switched[0]:
            self.bus["maneuver_data"].publish(
                ManeuverData(ex.request_id, index, m.letter, ex.learning_data()))
        ref = m.reference(ex.executor.tau[0] if not switched[0] else m.duration)
        d = est.pose[:2] - ref[:2]
        cross = float(-math.sin(ref[2]) * d[0] + math.cos(ref[2]) * d[1])
        self.bus["progress"].publish(ManeuverProgress(
            now, index, m.letter, float(ex.executor.tau[0]), cross,
            float(np.hypot(*(m.end[:2] - est.pose[:2])))))
        if ex.executor.done[0]:
            self._end_mission(now, est, reason="plan complete")
            return 0.0, self._servo_azimuth(), (0.0, 0.0)
        throttle = float(thrust) / float(self.limits.thrust_max)
        return throttle, float(target), (float(tau[0]), float(tau[1]))

    def _end_mission(self, now: int, est: Estimate | None, reason: str) -> None:
        ex = self.execution
        assert ex is not None
        self.execution = None
        mission = self.bus["mission"].latest
        distance, reached = math.nan, False
        if mission is not None and est is not None:
            goal = np.array(mission.value.goal)
            distance = min(float(np.hypot(*(est.pose[:2] - goal))), ex.closest)
            reached = distance <= mission.value.goal_tolerance
        if reason != "plan complete" and ex.rows:
            index = int(ex.executor.k[0])
            self.bus["maneuver_data"].publish(ManeuverData(
                ex.request_id, index, ex.plan.maneuvers[index].letter, ex.learning_data()))
        outcome = "reached the goal" if reached else "did not reach the goal"
        self.bus["mission_result"].publish(MissionResult(
            now, ex.request_id, reached, distance, ex.elapsed, ex.executor.timeouts, reason))
        text = (f"mission {reason}: {outcome} (closest {distance:.2f} m) after "
                f"{ex.elapsed:.1f} s")
        if reason == "plan complete":
            self.modes.mission_complete(text)
        else:
            self._event(Severity.WARNING, text)

    def _event(self, severity: Severity, text: str) -> None:
        self.bus["events"].publish(Event(self.bus.clock.now_ns(), severity, "control", text))
