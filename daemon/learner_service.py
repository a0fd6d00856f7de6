"""The learner service: a batch update after every maneuver, the posterior at mission end.

The model in force is read from the state directory at start (``daemon.model_store``; a
missing or damaged file gives the vessel's a priori model) and published on ``model``. A
mission starts with each new plan: its prior is the stored estimate. After each maneuver
the control loop hands over the data it collected; the guarded update of (4.30), with the
closed-loop check of every maneuver of the plan, and the controller redesign for the
remaining maneuvers run in a worker process so the loop's process stays free. A refused
update keeps the estimate and is published (the control loop's learner-refusal failsafe).
When the plan ends the posterior adjustment of 4.5.2 gives the next mission's prior, which
is saved atomically and published.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import multiprocessing
from dataclasses import dataclass

import numpy as np

from algorithms.control import Controller, plan_controllers, stability_check
from algorithms.learning import (
    Learner,
    LearningData,
    Posterior,
    Update,
    a_priori,
    end_mission,
    learn,
    start_mission,
)
from algorithms.maneuvers import Plan
from algorithms.model import PARAM_INDEX, PARAM_NAMES, VesselModel
from daemon.bus import Bus
from daemon.handoff import ControllerUpdate, ManeuverData, PlanReady
from daemon.messages import Event, LearnerStatus, MissionResult, ModelMessage, Severity
from daemon.model_store import StoredModel, load_model, save_model
from daemon.parameters import ParameterStore
from daemon.parent_watch import exit_with_parent
from daemon.tuning import tuned_vessel

MIN_SAMPLES = 2
"""Maneuvers with fewer learning samples are not learned from (a short alignment turn)."""


def a_priori_model(vessel: VesselModel, prior_std: dict[str, float]) -> StoredModel:
    """The vessel file's beta with the configured a priori standard deviations."""
    sd = np.zeros(len(PARAM_NAMES))
    for name, value in prior_std.items():
        sd[PARAM_INDEX[name]] = value
    return StoredModel.a_priori(vessel, np.diag(sd**2))


def learn_maneuver(learner: Learner, data: LearningData, plan: Plan,
                   ) -> tuple[Update, tuple[Controller, ...] | None]:
    """One guarded update and, if accepted, the plan's controllers on the new estimate."""
    update = learn(learner, data, stability_check({m.letter: m.nu_r for m in plan.maneuvers}))
    if update.refused is not None:
        return update, None
    model = learner.vessel.with_beta(update.learner.estimate.beta)
    return update, plan_controllers(model, plan)


def finish_mission(learner: Learner) -> Posterior:
    """The posterior adjustment (runs in the worker)."""
    return end_mission(learner)


@dataclass
class _Mission:
    request_id: int
    plan: Plan
    learner: Learner
    learned: int = 0


class LearnerService:
    """The bus task: ManeuverData in, ControllerUpdate and LearnerStatus out; the model at
    mission end saved and published."""

    def __init__(self, bus: Bus, vessel: VesselModel, prior_std: dict[str, float],
                 state_dir, params: ParameterStore | None = None) -> None:
        """With ``params``, each mission's controllers are redesigned with the LQR weights
        in force when its plan arrived (those its plan was made with)."""
        self.bus, self.vessel, self.state_dir, self.params = bus, vessel, state_dir, params
        self.stored = load_model(state_dir, a_priori_model(vessel, prior_std))
        self._mission: _Mission | None = None

    def publish_model(self) -> None:
        """Publish the model in force."""
        s = self.stored
        alpha = tuple(float(a) for a in s.alpha_history[-1]) if s.missions else ()
        self.bus["model"].publish(ModelMessage(
            self.bus.clock.now_ns(), tuple(map(float, s.beta)), tuple(map(float, s.std)),
            s.missions, tuple(np.nan_to_num(alpha, nan=0.0)), tuple(map(float, s.cov.ravel()))))

    def _event(self, severity: Severity, text: str) -> None:
        self.bus["events"].publish(Event(self.bus.clock.now_ns(), severity, "learner", text))

    async def run(self) -> None:
        """Serve until cancelled."""
        self.publish_model()
        plans = self.bus["plan_ready"].subscribe(8)
        data = self.bus["maneuver_data"].subscribe(64)
        results = self.bus["mission_result"].subscribe(8)
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
                1, mp_context=ctx, initializer=exit_with_parent) as pool:
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(pool, np.zeros, 1)  # start the worker before a mission
            while True:
                waiters = {asyncio.create_task(s.get()): s for s in (plans, data, results)}
                done, pending = await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
                for task in done:
                    await self._handle(waiters[task], task.result().value, pool)
                for s in (plans, data, results):
                    while (item := s.get_nowait()) is not None:
                        await self._handle(s, item.value, pool)

    async def _handle(self, source, value, pool) -> None:
        loop = asyncio.get_running_loop()
        if isinstance(value, PlanReady):
            free = np.diag(self.stored.cov) > 0
            prior = a_priori(self.stored.beta, self.stored.cov, free)
            vessel = self.vessel if self.params is None else tuned_vessel(self.vessel,
                                                                          self.params)
            self._mission = _Mission(value.request_id, value.plan, start_mission(vessel, prior))
        elif isinstance(value, ManeuverData):
            m = self._mission
            if m is None or m.request_id != value.request_id:
                return
            if len(value.data) < MIN_SAMPLES:
                self._status(value, len(value.data), None)
                return
            update, controllers = await loop.run_in_executor(
                pool, learn_maneuver, m.learner, value.data, m.plan)
            m.learner = update.learner
            m.learned += 1
            if controllers is not None:
                self.bus["controllers"].publish(
                    ControllerUpdate(value.request_id, value.index + 1, controllers))
            else:
                self._event(Severity.WARNING, f"update after maneuver {value.index + 1} "
                            f"({value.letter}) refused: {update.refused}")
            self._status(value, len(value.data), update.refused)
        elif isinstance(value, MissionResult):
            m = self._mission
            if m is None or m.request_id != value.request_id:
                return
            self._mission = None
            if m.learned == 0:
                self._event(Severity.INFO, "mission ended with no maneuver learned; "
                            "model unchanged")
                return
            posterior = await loop.run_in_executor(pool, finish_mission, m.learner)
            adjusted = posterior.adjusted
            self.stored = self.stored.after_mission(adjusted.beta, adjusted.cov, posterior.alpha)
            await asyncio.to_thread(save_model, self.state_dir, self.stored)
            self.publish_model()
            free = [n for n in PARAM_NAMES if adjusted.free[PARAM_INDEX[n]]]
            text = ", ".join(f"{n} = {adjusted.beta[PARAM_INDEX[n]]:.4g} +- "
                             f"{adjusted.std[PARAM_INDEX[n]]:.2g}" for n in free)
            self._event(Severity.INFO, f"mission {self.stored.missions} learned: {text}")

    def _status(self, value: ManeuverData, samples: int, refused: str | None) -> None:
        m = self._mission
        assert m is not None
        est = m.learner.estimate
        self.bus["learner"].publish(LearnerStatus(
            self.bus.clock.now_ns(), value.request_id, value.index, value.letter, samples,
            tuple(map(float, est.beta)), tuple(map(float, est.std)), refused))
