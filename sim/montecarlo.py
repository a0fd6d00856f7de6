"""Vectorised Monte Carlo: thousands of runs of one plan on the true plant at once.

Every run executes the plan with the shared control law (``algorithms.control``) at the
control rate, through the thruster model, with its own noise; each run ends its maneuvers
by the termination criteria of 3.6.6 (``algorithms.execution``). Errors are sampled at the
prediction's sample points in plan progress (maneuver k, time tau since it started), so a
run that ends a maneuver early or late is compared at the same place in the plan.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from algorithms.control import Controller, reference_local_error
from algorithms.execution import PlanExecutor
from algorithms.maneuvers import Plan
from algorithms.model import VesselModel
from sim.plant import Plant, PlantState


@dataclass(frozen=True)
class MonteCarloResult:
    """Sampled errors of every run and what the runs did that the prediction ignores."""

    e0: np.ndarray
    pose: np.ndarray
    trajectories: np.ndarray
    saturated_fraction: float
    slew_limited_fraction: float
    timeouts: int
    unfinished: int
    wall_time_s: float
    first_contact: np.ndarray | None = None
    durations: np.ndarray | None = None
    """Each run's flown time from the start to its plan's end (s; NaN if unfinished)."""

    def collision_rate(self) -> float:
        """Fraction of runs whose hull touched an obstacle (needs a ``contact`` hook)."""
        if self.first_contact is None:
            raise ValueError("this Monte Carlo ran without a contact test")
        return float(np.mean(np.isfinite(self.first_contact)))

    @property
    def runs(self) -> int:
        """Number of runs."""
        return self.e0.shape[0]

    def mean(self) -> np.ndarray:
        """Sample mean of e0 at each sample point, (n_samples, 6); NaN where no run has
        the sample (all had switched before it)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the all-NaN samples
            return np.nanmean(self.e0, axis=0)

    def std(self) -> np.ndarray:
        """Sample standard deviation of e0 at each sample point, (n_samples, 6); NaN where
        fewer than two runs have the sample."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the under-two-run samples
            return np.nanstd(self.e0, axis=0, ddof=1)


def run_plan(
    plan: Plan,
    controllers: tuple[Controller, ...],
    truth: VesselModel,
    *,
    runs: int,
    samples: tuple[np.ndarray, np.ndarray],
    seed: int = 0,
    dt: float = 0.02,
    control_dt: float = 0.1,
    keep_trajectories: int = 30,
    contact: Callable[[np.ndarray], np.ndarray] | None = None,
    count_above: float | None = None,
    executor_thrust_max: float | None = None,
    progress: Callable[[float], None] | None = None,
    betas: np.ndarray | None = None,
) -> MonteCarloResult:
    """Run ``plan`` ``runs`` times on the plant ``truth``; sample e0 at (maneuver, tau) points.

    ``dt`` is the integration step and ``control_dt`` the control period (zero-order hold);
    choose sample times that are multiples of dt so every run is sampled exactly there.
    ``contact`` (poses (n, 3) -> bool (n,), e.g. ``sim.collisions.hull_contact``) is tested
    every control period on the runs still executing; the time of each run's first contact
    is in ``first_contact`` (inf for none). Runs continue after contact, as in (3.148).
    ``saturated_fraction`` counts the commands above ``count_above`` (default: the
    truth's thrust limit, which saturates them; a larger one only counts them). The
    executor paces the reference by ``executor_thrust_max`` (default: the truth's limit,
    as the daemon's executor does by its vessel's; ``inf`` runs it at the plan's rate).
    ``progress`` is called every control period with the simulated time (s).
    ``betas`` (runs, 10) gives each run its own true parameter vector (``parameter_draws``)
    in place of ``truth.beta``; the plant's noise, nonlinear terms and limits stay the
    truth's, and the controllers stay as given (designed on the estimate).
    """
    start = time.perf_counter()
    sample_k, sample_tau = (np.asarray(x) for x in samples)
    n_samples = len(sample_k)
    if betas is not None and np.shape(betas) != (runs, len(truth.beta)):
        raise ValueError(f"betas must be (runs, {len(truth.beta)}), got {np.shape(betas)}")
    plant = Plant(truth, np.random.default_rng(seed), dt=dt, betas=betas)
    state = PlantState.at(runs, plan.start, plan.start_nu)
    pace_limit = truth.limits.thrust_max if executor_thrust_max is None else executor_thrust_max
    ex = PlanExecutor(plan, controllers, runs, float(pace_limit))
    e0 = np.full((runs, n_samples, 6), np.nan)
    pose = np.full((runs, n_samples, 3), np.nan)
    next_j = np.zeros(runs, dtype=int)
    keep = min(keep_trajectories, runs)
    track = [state.eta[:keep].copy()]
    ticks_per_control = max(1, round(control_dt / dt))
    tau_cmd = np.zeros((runs, 2))
    saturated = slew_limited = commands = 0
    t_max = 2.0 * plan.duration + 30.0
    step = 0

    durations = np.array([m.duration for m in plan.maneuvers])
    at_end = sample_tau >= durations[sample_k] - 1e-9

    def record() -> None:
        while True:
            pending = next_j < n_samples
            j = np.minimum(next_j, n_samples - 1)
            here = (ex.k == sample_k[j]) & (ex.tau >= sample_tau[j] - 1e-9)
            passed = ex.done | (ex.k > sample_k[j])
            due = pending & (here | passed)
            if not due.any():
                return
            # A run already past the sample point (it ended the maneuver early) has no
            # state there: NaN, left out of the statistics. At the plan's end every run
            # is compared with the end pose, where its termination criterion put it.
            take = due & (here | (ex.done & at_end[j]))
            idx = np.flatnonzero(take)
            for i in np.unique(ex.k[idx]):
                sel = idx[ex.k[idx] == i]
                m = plan.maneuvers[i]
                tau_ref = np.where(ex.done[sel], m.duration, ex.tau[sel])
                e0[sel, next_j[sel]] = reference_local_error(
                    state.nu[sel], state.eta[sel], m.nu_r, m.reference(tau_ref)
                )
                pose[sel, next_j[sel]] = state.eta[sel]
            next_j[due] += 1

    first_contact = None if contact is None else np.full(runs, np.inf)
    durations = np.full(runs, np.nan)
    record()
    while not ex.done.all() and step * dt < t_max:
        active = ~ex.done
        if step % ticks_per_control == 0:
            if first_contact is not None:
                test = np.flatnonzero(active & ~np.isfinite(first_contact))
                if test.size:
                    hit = test[contact(state.eta[test])]
                    first_contact[hit] = step * dt
            tau_cmd = np.where(active[:, None], ex.command(state.nu, state.eta), 0.0)
            lim = truth.limits.thrust_max if count_above is None else count_above
            saturated += int(np.sum(np.hypot(tau_cmd[active, 0], tau_cmd[active, 1]) > lim))
            commands += int(active.sum())
            if progress is not None:
                progress(step * dt)
        force, limited = plant.thruster(state, tau_cmd)
        slew_limited += int(np.sum(limited & active))
        plant.step(state, force)
        step += 1
        ex.advance(dt, state.eta)
        durations[ex.done & np.isnan(durations)] = step * dt
        record()
        if step % 5 == 0:
            track.append(np.where(ex.done[:keep, None], np.nan, state.eta[:keep]))
    return MonteCarloResult(
        e0=e0,
        pose=pose,
        trajectories=np.stack(track, axis=1),
        saturated_fraction=saturated / max(commands, 1),
        slew_limited_fraction=slew_limited / max(step * runs, 1),
        timeouts=ex.timeouts,
        unfinished=int((~ex.done).sum()),
        wall_time_s=time.perf_counter() - start,
        first_contact=first_contact,
        durations=durations,
    )


def parameter_draws(beta: np.ndarray, free: np.ndarray, P: np.ndarray, runs: int,
                    rng: np.random.Generator) -> np.ndarray:
    """``runs`` true parameter vectors (runs, 10): ``beta`` with its free entries (mask (10,))
    drawn from N(beta_free, P) (P the free block's covariance), the rest as given: the model
    uncertainty the integrated planner integrates over (thesis 5.3)."""
    out = np.tile(np.asarray(beta, dtype=float), (runs, 1))
    free = np.asarray(free, dtype=bool)
    out[:, free] = rng.multivariate_normal(out[0, free], np.asarray(P, dtype=float), size=runs)
    return out
