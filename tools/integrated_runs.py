"""The integrated mission in Monte Carlo: true parameters drawn from the prior, the learner
updating the controllers after every maneuver (thesis 5.4-5.5).

Every run draws its true free parameters from N(beta_hat_0, P0), the belief the plan's Phit
with model uncertainty integrates over (5.32; the Monte Carlo that matches 5.2's
predictions draws the truth around the estimate, ``../shared/thesis/INDEX.md``), and all
runs fly the plan at once (``tools.learning_runs``), starting with the controllers designed
on the estimate. After each maneuver a run's learner does what the daemon's learner service
does (``daemon.learner_service.learn_maneuver``: the guarded batch update with the
closed-loop check, the rest of the plan's controllers redesigned on the new estimate;
maneuvers with fewer than MIN_SAMPLES samples are not learned from). A run collides when
its hull touches an obstacle at a control period (``ObstacleMap.hull_hits``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from algorithms.control import Controller
from algorithms.error_stats import plan_controllers
from algorithms.learning import (
    INPUT_GAINS,
    LearningData,
    ParameterEstimate,
    end_mission,
    start_mission,
)
from algorithms.maneuvers import Plan
from algorithms.model import PARAM_INDEX, VesselModel
from algorithms.obstacles import Footprint, ObstacleMap
from daemon.learner_service import MIN_SAMPLES, learn_maneuver
from sim.collisions import clopper_pearson
from sim.montecarlo import parameter_draws
from tools.learning_runs import sitl_learning_runs


@dataclass(frozen=True)
class IntegratedRuns:
    """Per run: the true free parameters, whether the hull touched an obstacle, the final
    estimate and sd of the free parameters, the largest alpha (4.118); updates refused in
    all runs."""

    truth: np.ndarray
    hit: np.ndarray
    final: np.ndarray
    final_std: np.ndarray
    alpha: np.ndarray
    refused: int
    wall_time_s: float

    @property
    def runs(self) -> int:
        """Number of runs."""
        return len(self.hit)

    @property
    def collisions(self) -> int:
        """Runs whose hull touched an obstacle."""
        return int(self.hit.sum())

    @property
    def rate(self) -> float:
        """Measured collision rate."""
        return self.collisions / self.runs

    def flipped(self, names: list[str], estimate: np.ndarray) -> np.ndarray:
        """(runs,) mask of the runs whose true b1, b2 or b3 (among the free ``names``, in
        beta's order) has the other sign than ``estimate``'s: their controllers push the
        wrong way, and the learner may not flip the sign (``algorithms.learning``)."""
        out = np.zeros(self.runs, dtype=bool)
        for j, name in enumerate(names):
            if name in INPUT_GAINS:
                out |= self.truth[:, j] * estimate[PARAM_INDEX[name]] < 0.0
        return out

    def interval(self, level: float = 0.95) -> tuple[float, float]:
        """Clopper-Pearson interval of the collision rate."""
        return clopper_pearson(self.collisions, self.runs, level)


def integrated_runs(
    plan: Plan,
    vessel: VesselModel,
    prior: ParameterEstimate,
    obstacles: ObstacleMap,
    footprint: Footprint,
    *,
    runs: int,
    rate_hz: float,
    seed: int,
    progress: Callable[[int], None] | None = None,
) -> IntegratedRuns:
    """Fly ``plan`` (built on ``prior``'s estimate) ``runs`` times at once, each run on its
    own true parameters drawn from the prior (``sim.montecarlo.parameter_draws``), each
    learning as the daemon does; ``progress`` gets a run's index when it ends a maneuver.
    ``vessel`` carries the noise (W_nu, W_s) and the limits."""
    start = time.perf_counter()
    model = vessel.with_beta(prior.beta)
    free = prior.free
    truths = parameter_draws(prior.beta, free, prior.cov[np.ix_(free, free)], runs,
                             np.random.default_rng(seed))
    learners = [start_mission(model, prior)] * runs
    hit = np.zeros(runs, dtype=bool)
    refused = 0

    def on_end(i: int, k: int, data: LearningData) -> tuple[Controller, ...] | None:
        nonlocal refused
        if progress is not None:
            progress(i)
        if len(data) < MIN_SAMPLES:
            return None
        update, redesigned = learn_maneuver(learners[i], data, plan)
        learners[i] = update.learner
        refused += update.refused is not None
        return redesigned

    def on_control(eta: np.ndarray, active: np.ndarray) -> None:
        test = np.flatnonzero(active & ~hit)
        if test.size:
            hit[test] = obstacles.hull_hits(eta[test], footprint)

    sitl_learning_runs(plan, plan_controllers(model, plan), model, vessel.W_s, runs=runs,
                       rate_hz=rate_hz, seed=seed + 1, on_maneuver_end=on_end,
                       on_control=on_control, betas=truths)
    posteriors = [end_mission(learner) for learner in learners]
    return IntegratedRuns(
        truth=truths[:, free], hit=hit,
        final=np.array([p.adjusted.beta[free] for p in posteriors]),
        final_std=np.array([p.adjusted.std[free] for p in posteriors]),
        alpha=np.array([float(np.nanmax(p.alpha)) for p in posteriors]),
        refused=refused, wall_time_s=time.perf_counter() - start)
