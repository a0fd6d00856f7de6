"""Learning data from the SITL plant: a plan flown on the true vessel, sampled for the learner.

Each sample covers 1/rate seconds: the finite-difference acceleration of the true velocity
plus acceleration-measurement noise drawn from W_s (A.4), with interval means of nu, the
applied thrust and cos/sin psi as regressors (``algorithms.learning.LearningData``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from algorithms.control import Controller, reference_local_error
from algorithms.execution import PlanExecutor
from algorithms.learning import LearningData
from algorithms.maneuvers import Plan
from algorithms.model import VesselModel
from sim.plant import Plant, PlantState

ManeuverEnd = Callable[[int, int, LearningData], tuple[Controller, ...] | None]
"""Called with (run, maneuver, its data) as a run ends a maneuver; may return that run's
redesigned controllers (one per maneuver of the plan) for the rest of its plan."""
ControlTick = Callable[[np.ndarray, np.ndarray], None]
"""Called every control period with the poses (runs, 3) and the mask of runs still flying."""
PLANT_DT = 0.02
"""Integration step of the SITL plant (s); the learning rate must divide its rate."""


class RunwiseExecutor(PlanExecutor):
    """The plan's executor with each run's own controllers, so that each run's learner
    redesigns its own (``replace_run_controllers``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.gains = np.array([[c.K for c in self.controllers]] * self.runs)
        self.feedforward = np.array([[c.tau_ff for c in self.controllers]] * self.runs)

    def replace_run_controllers(self, run: int, from_index: int,
                                controllers: tuple[Controller, ...]) -> None:
        """Run ``run`` flies maneuvers from_index on with ``controllers`` (one per maneuver)."""
        if len(controllers) != len(self.plan.maneuvers):
            raise ValueError(f"need {len(self.plan.maneuvers)} controllers, got {len(controllers)}")
        for j in range(from_index, len(controllers)):
            self.gains[run, j] = controllers[j].K
            self.feedforward[run, j] = controllers[j].tau_ff

    def command(self, nu: np.ndarray, eta: np.ndarray) -> np.ndarray:
        """(3.40) for every run with its own gains; sets the pace as ``PlanExecutor`` does."""
        tau_cmd = np.zeros((self.runs, 2))
        for i in np.unique(self.k):
            sel = np.flatnonzero(self.k == i)
            m = self.plan.maneuvers[i]
            e0 = reference_local_error(nu[sel], eta[sel], self.controllers[i].nu_r,
                                       m.reference(self.tau[sel]))
            tau_cmd[sel] = self.feedforward[sel, i] - np.einsum("nij,nj->ni",
                                                                 self.gains[sel, i], e0)
        magnitude = np.hypot(tau_cmd[:, 0], tau_cmd[:, 1])
        self.pace = np.minimum(1.0, self.thrust_max / np.maximum(magnitude, 1e-300))
        return tau_cmd


def sitl_learning_runs(
    plan: Plan,
    controllers: tuple[Controller, ...],
    truth: VesselModel,
    W_s: np.ndarray,
    *,
    runs: int,
    rate_hz: float,
    seed: int,
    dt: float = PLANT_DT,
    control_dt: float = 0.1,
    on_maneuver_end: ManeuverEnd | None = None,
    on_control: ControlTick | None = None,
    betas: np.ndarray | None = None,
) -> list[list[LearningData]]:
    """Execute ``plan`` ``runs`` times on the true plant; learning data per run and maneuver.

    Samples start at each maneuver's start and cover 1/rate_hz seconds each (a partial
    interval at the end of a maneuver is dropped). The acceleration of each sample is the
    true velocity's forward difference plus N(0, diag W_s) measurement noise; the regressors
    are interval means of nu, the applied thrust (constant over a plant step) and cos/sin
    psi. With ``on_maneuver_end`` the learner sees each run's maneuver data as it ends
    and may return that run's redesigned controllers for the rest of its plan;
    ``on_control`` sees the poses every control period (e.g. a hull-contact test);
    ``betas`` (runs, 10) gives each run its own true parameters (``sim.plant.Plant``).
    """
    steps = round(1.0 / (rate_hz * dt))
    if steps < 1 or not math.isclose(steps * dt * rate_hz, 1.0, rel_tol=1e-9):
        raise ValueError(f"learning rate {rate_hz} Hz must divide the plant rate {1 / dt:g} Hz")
    plant_seed, sensor_seed = np.random.SeedSequence(seed).spawn(2)
    plant = Plant(truth, np.random.default_rng(plant_seed), dt=dt, betas=betas)
    sensor = np.random.default_rng(sensor_seed)
    sensor_sd = np.sqrt(np.diag(W_s))
    state = PlantState.at(runs, plan.start, plan.start_nu)
    ex = RunwiseExecutor(plan, controllers, runs, truth.limits.thrust_max)
    n_man = len(plan.maneuvers)
    rows: list[list[list[np.ndarray]]] = [[[] for _ in range(n_man)] for _ in range(runs)]
    out: list[list[LearningData | None]] = [[None] * n_man for _ in range(runs)]
    nu0 = state.nu.copy()
    acc = np.zeros((runs, 7))  # integrals of nu (3), force (2), cos psi, sin psi
    count = np.zeros(runs, dtype=int)
    ticks = max(1, round(control_dt / dt))
    tau_cmd = np.zeros((runs, 2))
    interval = steps * dt

    def flush(i: int, k: int) -> None:
        block = np.array(rows[i][k]).reshape(-1, 10)
        data = LearningData(
            nu=block[:, 0:3], tau=block[:, 3:5], cos_psi=block[:, 5], sin_psi=block[:, 6],
            accel=block[:, 7:10], dt=np.full(len(block), interval),
        )
        out[i][k] = data
        if on_maneuver_end is not None:
            new = on_maneuver_end(i, k, data)
            if new is not None:
                ex.replace_run_controllers(i, k + 1, new)

    step = 0
    t_max = 2.0 * plan.duration + 30.0
    while not ex.done.all() and step * dt < t_max:
        active = ~ex.done
        if step % ticks == 0:
            if on_control is not None:
                on_control(state.eta, active)
            tau_cmd = np.where(active[:, None], ex.command(state.nu, state.eta), 0.0)
        nu_b, psi_b = state.nu.copy(), state.eta[:, 2].copy()
        force, _ = plant.thruster(state, tau_cmd)
        plant.step(state, force)
        step += 1
        psi_a = state.eta[:, 2]
        acc[:, 0:3] += 0.5 * (nu_b + state.nu) * dt
        acc[:, 3:5] += force * dt
        acc[:, 5] += 0.5 * (np.cos(psi_b) + np.cos(psi_a)) * dt
        acc[:, 6] += 0.5 * (np.sin(psi_b) + np.sin(psi_a)) * dt
        count[active] += 1
        k_before = ex.k.copy()
        switched = ex.advance(dt, state.eta)
        full = np.flatnonzero(active & (count == steps))
        if full.size:
            accel = (state.nu[full] - nu0[full]) / interval
            accel += sensor.standard_normal((full.size, 3)) * sensor_sd
            sample = np.hstack([acc[full] / interval, accel])
            for j, i in enumerate(full):
                rows[i][k_before[i]].append(sample[j])
        reset = (active & (count == steps)) | switched
        nu0[reset], acc[reset], count[reset] = state.nu[reset], 0.0, 0
        for i in np.flatnonzero(switched):
            flush(int(i), int(k_before[i]))
    for i in np.flatnonzero(~ex.done):
        flush(int(i), int(ex.k[i]))
    for i in range(runs):
        for k in range(n_man):
            if out[i][k] is None:
                out[i][k] = LearningData(
                    np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                    np.zeros((0, 3)), np.zeros(0),
                )
    return out  # type: ignore[return-value]
