"""The planner service: plans in a worker process, so the control loop never waits on it.

Each PlanRequest (from the control loop on entering AUTO) is solved in a spawned worker
process on the latest mission and the model in force. A newer request cancels an older one:
the worker computing the old plan is terminated and a fresh worker takes the new request.
A plan is published twice: as a PlanMessage (plan string and JSON, predicted mean path and
cross-track sd, Phit, cost) for telemetry and the log, then as PlanReady with its
controllers for the control loop. A planner error or a worker that dies is a PlanFailure.
The planner is ``algorithms.planner`` (Algorithm 8); a new worker loads its compiled
kernels (``planner.warm_up``, tens of seconds on a machine whose numba cache is empty)
before it takes a job, and says when it has; the plan timeout runs from then. Until the
first worker has, ``planner_readiness`` says not ready and AUTO is refused ("planner
warming up", ``daemon.modes``). The search has PLAN_BUDGET_SHARE of the timeout
(``planner.Termination``): when it runs out the best plan found so far is published with
its bound instead of a failure. The parameters the config's ``[learning]`` frees are planned
with the learned model's covariance (Algorithm 11, ``learned_uncertainty``), so the boat
practices while it is unsure; the PlanMessage (zenoh's ``plan``) and the plan's event (a
MAVLink STATUSTEXT) say which were uncertain, by how much, and the Phit were they known.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import multiprocessing
import signal
import time
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from shapely.geometry import Polygon

from algorithms.control import plan_controllers
from algorithms.free_parameters import ModelUncertainty
from algorithms.maneuvers import Plan
from algorithms.model import N_PARAMS, PARAM_INDEX, PARAM_NAMES, ModelError, VesselModel
from algorithms.plan_io import format_plan, format_probability, plan_to_json
from algorithms.scenario import Scenario
from daemon import sdnotify
from daemon.bus import Bus
from daemon.handoff import PlannerReadiness, PlanReady
from daemon.messages import (
    Event,
    Mission,
    PlanFailure,
    PlanMessage,
    PlanRequest,
    Severity,
)
from daemon.parameters import ParameterStore
from daemon.parent_watch import exit_with_parent
from daemon.tuning import planning_base, tuned_vessel

log = logging.getLogger(__name__)

PATH_POINTS = 60
QUADRATURE_ORDER = 2
"""Gauss-Hermite points per free parameter by default (the thesis's 5.5 uses second order)."""
PLAN_BUDGET_SHARE = 0.5
"""Share of the plan timeout the search may take before it returns its best plan so far:
the rest is for the prediction of the plan found and the way back."""


@dataclass(frozen=True)
class PlanJob:
    """What a worker needs: the problem (scenario with the model in force) and the start."""

    request_id: int
    scenario: Scenario
    start: np.ndarray
    cw: float = 1.0
    success_tolerance: float | None = None
    """The mission's goal tolerance, which P_goal is computed for (the scenario's is the
    share of it the nominal end may use)."""
    budget_s: float = math.inf
    """The search's wall-clock budget (``planner.Termination``)."""
    uncertainty: ModelUncertainty | None = None
    """The free parameters with the learned covariance (Algorithm 11), or None: known model."""


@dataclass(frozen=True)
class PlanOutcome:
    """A worker's answer: a plan with its controllers and summary, or an error line."""

    request_id: int
    plan: Plan | None = None
    controllers: tuple = ()
    p_hit: float = 0.0
    p_goal: float = 1.0
    cost: float = 0.0
    iterations: int = 0
    planner: str = ""
    mean_path: tuple = ()
    cross_track_std: tuple = ()
    saturation: str = ""
    """``Saturation.describe()`` if the plan's command is predicted above the thrust limit
    (``Saturation.exceeded``), else empty."""
    error: str = ""
    bound: float = 1.0
    """The plan's cost over a lower bound of the least cost (``PlanResult.bound``)."""
    p_hit_known: float | None = None
    end_sd: tuple[float, ...] = ()
    """``PlanResult.phit_known`` and the free parameters' predicted sd at the plan's end."""
    unstable_points: int = 0


# --- the worker ----------------------------------------------------------------------------


def compute_plan(job: PlanJob) -> PlanOutcome:
    """Solve one job (runs in the worker process)."""
    from algorithms import planner  # numba's compiled kernels: in the worker only (memory)
    from algorithms.error_stats import CROSS

    try:
        problem = planner.PlanningProblem.from_scenario(job.scenario, start=job.start,
                                                        start_letter="e", cw=job.cw,
                                                        success_tolerance=job.success_tolerance,
                                                        uncertainty=job.uncertainty)
        result = planner.plan(problem, termination=planner.Termination(budget_s=job.budget_s))
        plan, pred = result.plan, result.prediction
        controllers = plan_controllers(job.scenario.vessel, plan)
    except (ValueError, ArithmeticError) as exc:  # NoPlanError, PlanError, ControlError
        return PlanOutcome(job.request_id, error=f"{type(exc).__name__}: {exc}")
    step = max(1, len(pred.t) // PATH_POINTS)
    return PlanOutcome(
        job.request_id, plan, controllers, float(result.p_hit), float(result.p_goal),
        float(result.cost),
        int(result.iterations), "algorithms.planner",
        tuple((float(x), float(y)) for x, y in pred.mean_pose[::step, :2]),
        tuple(float(s) for s in pred.std(CROSS)[::step]),
        result.saturation.describe() if result.saturation.exceeded else "", bound=result.bound,
        p_hit_known=result.phit_known, unstable_points=result.unstable_points,
        end_sd=() if job.uncertainty is None else tuple(
            float(result.parameter_sd.get(n, math.nan)) for n in job.uncertainty.names),
    )


def _serve(conn: Connection, uncertainty: bool = False) -> None:
    """The worker's loop: a job in, an outcome out, until the daemon closes the pipe; with
    ``uncertainty`` its warm-up loads the integrated planner's kernels too."""
    from algorithms.planner import warm_up  # the worker's process alone loads numba

    exit_with_parent()  # a plan in progress does not read the pipe: kill -9 of the daemon
    with contextlib.suppress(EOFError, KeyboardInterrupt):
        conn.send(warm_up(uncertainty))  # the seconds it took: the worker is ready
        while True:
            conn.send(compute_plan(conn.recv()))


def exit_description(code: int | None) -> str:
    """How a process ended, for a person: the signal that killed it or its exit code."""
    if code is None:
        return "no exit status yet"
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
        return f"killed by signal {-code}"
    return f"exit code {code}"


class PlanWorker:
    """One spawned worker process and its pipe."""

    def __init__(self, uncertainty: bool = False) -> None:
        """``uncertainty``: its plans will have free parameters (``_serve``)."""
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child, uncertainty),
                                   name="usv-planner", daemon=True)
        self.process.start()
        child.close()
        self._ready: asyncio.Future | None = None

    @property
    def is_ready(self) -> bool:
        """Whether the worker has said it loaded its kernels."""
        return self._ready is not None and self._ready.done() and not (
            self._ready.cancelled() or self._ready.exception())

    async def ready(self) -> float:
        """Wait (in a thread, which a cancelled caller leaves running for the next) until
        the worker has loaded or compiled its kernels; their seconds. EOFError if the
        worker dies first."""
        if self._ready is None:
            self._ready = asyncio.ensure_future(asyncio.to_thread(self.conn.recv))
            self._ready.add_done_callback(lambda f: f.cancelled() or f.exception())
        return float(await asyncio.shield(self._ready))

    async def solve(self, job: PlanJob) -> PlanOutcome:
        """Send a job and wait (in a thread) for its outcome; EOFError if the worker dies."""
        await self.ready()
        self.conn.send(job)
        return await asyncio.to_thread(self.conn.recv)

    def kill(self) -> None:
        """Terminate the worker now and reap it."""
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=5.0)
        self.conn.close()


PLANNING_TOLERANCE_SHARE = 0.5
"""Share of the mission's goal tolerance the plan's nominal end may use. The A* goal test
(Algorithm 8: end within epsilon) makes the cheapest plans end at the edge of the goal
region, so the vessel would arrive outside it about half the time; planning to half the
tolerance leaves the other half for the path-following error."""


def learned_uncertainty(model: Any, free: dict[str, float], order: int,
                        learning_rate_hz: float) -> ModelUncertainty | None:
    """The free parameters (the config's ``[learning]`` ones) with the covariance of the model
    in force (a ``ModelMessage``; None: before any, the config's a priori sds), as the
    planner takes them (5.4); None when none is free or uncertain."""
    names = tuple(n for n in PARAM_NAMES if n in free)
    if model is None:
        P = np.diag([free[n] ** 2 for n in names])
    else:
        cov = (np.reshape(model.covariance, (N_PARAMS, N_PARAMS)) if model.covariance
               else np.diag(np.square(model.std)))
        idx = [PARAM_INDEX[n] for n in names]
        P = cov[np.ix_(idx, idx)]
    keep = [j for j in range(len(names)) if P[j, j] > 0.0]
    if not keep:
        return None
    return ModelUncertainty(tuple(names[j] for j in keep), P[np.ix_(keep, keep)], order,
                            learning_rate_hz)


def mission_scenario(base: Scenario, mission: Mission, model: VesselModel) -> Scenario:
    """The planning problem: the base scenario's speeds (the mission's nominal speed if it
    has one) with the mission's goal and obstacles, the model in force, and
    PLANNING_TOLERANCE_SHARE of the goal tolerance."""
    obstacles = tuple(Polygon(o.vertices) for o in mission.obstacles)
    return replace(base, vessel=model, goal=tuple(mission.goal),
                   goal_tolerance=PLANNING_TOLERANCE_SHARE * mission.goal_tolerance,
                   obstacles=obstacles, U=base.U if mission.speed is None else mission.speed)


def uncertainty_text(message: PlanMessage) -> str:
    """``; uncertain b3 sd 0.05 -> 0.024, Phit known-model 3.1%`` for a plan made with
    model uncertainty (empty otherwise): which parameters, how uncertain at the start and
    at the plan's predicted end, and the Phit were the model known."""
    if not message.uncertain:
        return ""
    parts = []
    for j, name in enumerate(message.uncertain):
        end = message.end_sd[j] if j < len(message.end_sd) else math.nan
        parts.append(f"{name} sd {message.uncertain_sd[j]:.2g}"
                     + (f" -> {end:.2g}" if math.isfinite(end) else ""))
    known = ("" if message.p_hit_known is None
             else f", Phit known-model {format_probability(message.p_hit_known)}")
    return f"; uncertain {', '.join(parts)}{known}"


class PlannerService:
    """The bus task: PlanRequest in, PlanMessage + PlanReady or PlanFailure out.

    With ``params`` (the daemon's parameter store) every request is planned with the
    values in force: nominal speeds, trim duration, cw, LQR weights and the FS_PLAN_TMO
    timeout (``daemon.tuning``), and a mission from a ground station needs no ``base``.
    """

    def __init__(self, bus: Bus, base: Scenario | None, vessel: VesselModel,
                 timeout_s: float = 60.0, params: ParameterStore | None = None,
                 free: dict[str, float] | None = None, learning_rate_hz: float = 1.0,
                 quadrature: int = QUADRATURE_ORDER) -> None:
        """``free``: the config's ``[learning]`` parameters with their a priori sds, planned
        with the learned model's uncertainty (``learned_uncertainty``) by ``quadrature``
        points per parameter (0: as if known)."""
        self.bus, self.base, self.vessel, self.timeout_s = bus, base, vessel, timeout_s
        self.params = params
        self.free = dict(free or {}) if quadrature > 0 else {}
        self.learning_rate_hz, self.quadrature = learning_rate_hz, quadrature
        self.worker: PlanWorker | None = None
        self._readiness(PlannerReadiness(False))  # before any task runs: AUTO waits

    def _readiness(self, readiness: PlannerReadiness) -> None:
        self.bus["planner_readiness"].publish(readiness)

    async def _announce_ready(self, worker: PlanWorker) -> None:
        try:
            seconds = await worker.ready()
        except (EOFError, OSError):
            self._readiness(PlannerReadiness(False, "planner worker died while loading"))
            self._event(Severity.CRITICAL, "planner worker died while loading its kernels")
            return
        self._readiness(PlannerReadiness(True, "", seconds))
        sdnotify.notify("STATUS=planner ready")
        self._event(Severity.INFO, f"planner ready (compiled kernels loaded in {seconds:.1f} s)")

    async def run(self) -> None:
        """Serve requests until cancelled; the worker is killed on the way out."""
        requests = self.bus["plan_request"].subscribe(8)
        self._readiness(PlannerReadiness(False))
        self.worker = PlanWorker(bool(self.free))
        announcing = asyncio.create_task(self._announce_ready(self.worker))
        current: asyncio.Task | None = None
        try:
            while True:
                request = (await requests.get()).value
                if current is not None and not current.done():
                    current.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await current
                    self._event(Severity.INFO, f"plan request {request.request_id} "
                                "supersedes the one being computed")
                current = asyncio.create_task(self._solve(request))
        finally:
            announcing.cancel()
            if current is not None:
                current.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await current
            if self.worker is not None:
                self.worker.kill()

    def _event(self, severity: Severity, text: str) -> None:
        self.bus["events"].publish(Event(self.bus.clock.now_ns(), severity, "planner", text))

    def _fail(self, request_id: int, reason: str) -> None:
        self._event(Severity.WARNING, f"plan request {request_id} failed: {reason}")
        self.bus["plan_failure"].publish(PlanFailure(self.bus.clock.now_ns(), request_id, reason))

    def _job(self, request: PlanRequest) -> PlanJob | str:
        mission = self.bus["mission"].latest
        if mission is None or (self.base is None and self.params is None):
            return "no mission: set one in the config's 'mission' key or from a ground station"
        model_msg: Any = self.bus["model"].latest
        model, base, cw = self.vessel, self.base, 1.0
        if self.params is not None:
            try:
                model = tuned_vessel(model, self.params)
            except ModelError as exc:
                return f"LQR weights: {exc}"
            base, cw = planning_base(base, model, self.params), self.params["PLAN_CW"]
        if model_msg is not None:
            model = model.with_beta(np.array(model_msg.value.beta))
        assert base is not None
        scenario = mission_scenario(base, mission.value, model)
        uncertainty = learned_uncertainty(None if model_msg is None else model_msg.value,
                                          self.free, self.quadrature, self.learning_rate_hz)
        return PlanJob(request.request_id, scenario, np.array(request.start, dtype=float), cw,
                       mission.value.goal_tolerance, uncertainty=uncertainty)

    async def _solve(self, request: PlanRequest) -> None:
        job = self._job(request)
        if isinstance(job, str):
            self._fail(request.request_id, job)
            return
        assert self.worker is not None
        timeout_s = self.timeout_s if self.params is None else self.params["FS_PLAN_TMO"]
        job = replace(job, budget_s=PLAN_BUDGET_SHARE * timeout_s)
        if not self.worker.is_ready:  # no timeout: a cancelled request leaves it compiling
            self._event(Severity.INFO, "planner: loading its compiled kernels (the first "
                        "start after an install compiles them, up to a minute)")
            try:
                warm_up_s = await self.worker.ready()
            except (EOFError, OSError):
                await asyncio.to_thread(self.worker.process.join, 2.0)
                code = self.worker.process.exitcode
                self._replace_worker()
                self._fail(request.request_id, f"planner worker died while loading its "
                           f"kernels ({exit_description(code)})")
                return
            self._event(Severity.INFO, f"planner ready after {warm_up_s:.1f} s")
        try:
            started = time.monotonic()
            async with asyncio.timeout(timeout_s):
                outcome = await self.worker.solve(job)
        except asyncio.CancelledError:
            self._replace_worker()
            raise
        except (EOFError, OSError, TimeoutError) as exc:
            if not isinstance(exc, TimeoutError):  # its pipe closed: reap it, off the loop
                await asyncio.to_thread(self.worker.process.join, 2.0)
            code = self.worker.process.exitcode
            self._replace_worker()
            what = (f"planner worker died ({exit_description(code)})"
                    if not isinstance(exc, TimeoutError)
                    else f"planner took longer than {timeout_s:g} s")
            self._fail(request.request_id, what)
            return
        if outcome.plan is None:
            self._fail(request.request_id, outcome.error)
            return
        self._publish(outcome, job, time.monotonic() - started)

    def _replace_worker(self) -> None:
        assert self.worker is not None
        self.worker.kill()
        self.worker = PlanWorker(bool(self.free))

    def _publish(self, outcome: PlanOutcome, job: PlanJob, wall_time_s: float) -> None:
        plan = outcome.plan
        assert plan is not None
        now = self.bus.clock.now_ns()
        u = job.uncertainty
        message = PlanMessage(
            now, format_plan(plan), json.dumps(plan_to_json(plan)), plan.duration,
            outcome.p_hit, outcome.cost, outcome.iterations, wall_time_s, outcome.mean_path,
            outcome.cross_track_std, outcome.request_id, outcome.planner,
            () if u is None else u.names,
            () if u is None else tuple(float(x) for x in np.sqrt(np.diag(u.covariance))),
            outcome.end_sd, outcome.p_hit_known)
        self.bus["plan"].publish(message)
        bound = "" if outcome.bound == 1.0 else (
            f", may be off by up to {100 * (outcome.bound - 1):.1f}%: cost at most "
            f"{outcome.bound:.3f}x the least")
        self._event(Severity.INFO, f"plan {message.plan} ({plan.duration:.1f} s, Phit "
                    f"{format_probability(outcome.p_hit)}, P_goal "
                    f"{format_probability(outcome.p_goal)}, cost {outcome.cost:.1f}{bound}) by "
                    f"{outcome.planner} in {wall_time_s:.2f} s{uncertainty_text(message)}")
        if outcome.saturation:
            self._event(Severity.WARNING, f"plan {message.plan}: {outcome.saturation}")
        self.bus["plan_ready"].publish(
            PlanReady(outcome.request_id, plan, tuple(outcome.controllers), message))
