"""Executing a plan: current maneuver, reference r(t), termination criteria (thesis 3.6.6).

The same executor serves one vessel (the daemon's control loop) and thousands of runs at
once (the SITL Monte Carlo): every quantity is an array over runs.

A maneuver a, b, c or w ends when the along-track position relative to its planned end
pose reaches zero; d and f end when the heading reaches the planned end heading; the others
end on time. The along-track and heading checks are armed only near the planned end (within
half the maneuver, at most ``ARM_WINDOW_S``), so a long turn that passes the end pose's
line early does not end; a maneuver that overruns its planned duration by ``TIMEOUT_S`` or
its own duration, whichever is longer, ends anyway and is counted. (A reversal of turn in
place, f then d, lags its reference by several seconds: the yaw-rate loop without heading
feedback has a time constant near 4 s.)

Given the thruster's limit, a run whose command exceeds it has its maneuver clock slowed
by the ratio limit / |tau|: the reference waits for a saturated vehicle, so that its
errors do not pile up while it cannot follow (not in the thesis, which has no limits: see
``benchmarks/saturation_pacing.py``). Below the limit the clock runs at the plan's rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from algorithms.control import Controller, control_law, wrap_angle
from algorithms.maneuvers import Plan

ARM_WINDOW_S = 5.0
TIMEOUT_S = 10.0


def finished(
    letter: str, end: np.ndarray, duration: float, eta: np.ndarray, tau: np.ndarray, rate: float
) -> tuple[np.ndarray, np.ndarray]:
    """(ended, timed_out) masks for runs in one maneuver at poses eta (n, 3), times tau (n,)."""
    timeout = tau >= duration + max(TIMEOUT_S, duration)
    armed = tau >= duration - min(0.5 * duration, ARM_WINDOW_S)
    if letter in "abcw":
        along = np.cos(end[2]) * (eta[:, 0] - end[0]) + np.sin(end[2]) * (eta[:, 1] - end[1])
        crit = armed & (along >= 0.0)
    elif letter in "df":
        crit = armed & (np.sign(rate) * wrap_angle(eta[:, 2] - end[2]) >= 0.0)
    else:
        crit = tau >= duration - 1e-9
    return crit | timeout, timeout & ~crit


@dataclass
class PlanExecutor:
    """Per-run progress through a plan: maneuver index, time in maneuver, done flag."""

    plan: Plan
    controllers: tuple[Controller, ...]
    runs: int
    thrust_max: float = np.inf
    """The thruster's limit, above which the last command slows the maneuver clock."""
    k: np.ndarray = field(init=False)
    tau: np.ndarray = field(init=False)
    done: np.ndarray = field(init=False)
    timeouts: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.k = np.zeros(self.runs, dtype=int)
        self.tau = np.zeros(self.runs)
        self.done = np.zeros(self.runs, dtype=bool)
        self.pace = np.ones(self.runs)
        self._ends = [m.end for m in self.plan.maneuvers]

    def command(self, nu: np.ndarray, eta: np.ndarray) -> np.ndarray:
        """The shared control law (3.40) for every run against its own maneuver's reference;
        sets each run's ``pace``, min(1, thrust_max / |tau|), until the next command."""
        tau_cmd = np.zeros((self.runs, 2))
        for i in np.unique(self.k):
            sel = self.k == i
            m = self.plan.maneuvers[i]
            tau_cmd[sel] = control_law(
                self.controllers[i], nu[sel], eta[sel], m.reference(self.tau[sel])
            )
        magnitude = np.hypot(tau_cmd[:, 0], tau_cmd[:, 1])
        self.pace = np.minimum(1.0, self.thrust_max / np.maximum(magnitude, 1e-300))
        return tau_cmd

    def advance(self, dt: float, eta: np.ndarray) -> np.ndarray:
        """Move each run's maneuver time on by dt at its pace and apply the termination
        criteria; returns the switch mask."""
        self.tau[~self.done] += dt * self.pace[~self.done]
        switched = np.zeros(self.runs, dtype=bool)
        for i in np.unique(self.k[~self.done]):
            sel = np.flatnonzero((self.k == i) & ~self.done)
            m = self.plan.maneuvers[i]
            ended, timed_out = finished(
                m.letter, self._ends[i], m.duration, eta[sel], self.tau[sel], m.nu_r[2]
            )
            self.timeouts += int(timed_out.sum())
            switched[sel[ended]] = True
        last = len(self.plan.maneuvers) - 1
        finishing = switched & (self.k == last)
        self.done |= finishing
        moving = switched & ~finishing
        self.k[moving] += 1
        self.tau[moving] = 0.0
        return switched

    def replace_controllers(self, from_index: int, controllers: tuple[Controller, ...]) -> None:
        """Use ``controllers`` (one per maneuver of the plan) for maneuvers from_index on,
        e.g. redesigned on a learned model; maneuvers already flown keep theirs."""
        if len(controllers) != len(self.plan.maneuvers):
            raise ValueError(f"need {len(self.plan.maneuvers)} controllers, got {len(controllers)}")
        self.controllers = self.controllers[:from_index] + tuple(controllers[from_index:])
