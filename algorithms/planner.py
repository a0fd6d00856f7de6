"""The robust motion planner: expanding A* over the maneuver automaton (Algorithm 8, 3.8).

A node is a plan: its maneuvers, the reference pose at its end, and the predicted error
distribution there (mean, covariance) with the log-probability of having cleared every
obstacle gate so far and the last gate's memory, on which the next leg's first gate is
conditioned. Children add one trim held for the trim duration, or, for every
waypoint, the alignment trim and the straight leg to it (3.4.2). A child whose nominal hull
touches an obstacle is discarded; otherwise only its new legs are predicted (Algorithm 5
with the gates of Algorithm 7, ``algorithms.collision.leg_with_gates``), and its cost is the
expected time to success g = T / (1 - Phit) (3.148) with T discounted by cw on waypoint legs
(3.146). f = (T + h) / (1 - Phit) with the visibility-graph heuristic h of 3.8.2, a lower
bound of the final cost at least as tight as g + h. A plan is a success only if the vessel
ends within the goal tolerance, not only its reference (not in the thesis, whose goal test
is the nominal end's): a node whose nominal end is in the goal region is also a terminal
candidate of cost T / ((1 - Phit) P_goal), P_goal the predicted probability that the end
position lies within ``success_tolerance`` of the goal (``goal_probability``). It stays in
the search too, since a longer plan may end surer; P_goal <= 1 keeps every f a lower bound.
Children are evaluated lazily, when they reach the front of the queue (``plan``); the
per-trim dynamics and their propagator caches are built once per planning call
(``_Search``). The time-only mode uses g = T and skips the prediction.

With ``PlanningProblem.uncertainty`` (free parameters and their prior covariance) the search
is Algorithm 11's: a node's Phit is the Gauss-Hermite expectation over the parameters, with
the learning the plan predicts (``algorithms.model_uncertainty``; ``_Search.uncertain_child``);
the heuristic and the bounds are unchanged, since that Phit too only grows along a plan.

Not in Algorithm 8 (issue 19): the queue is ordered by an estimate that sees the risk of
the narrow passages still ahead (``Heuristic.bound``, from ``_Search.passages``), while
the lower bound above, (T + h) / (1 - Phit), is kept beside it; the search stops at the
first plan popped, or once the cheapest plan found is within ``suboptimality`` of the
estimate's least, and returns with it its ``bound``, its cost over the least lower bound
still open: the share by which it may be off.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit
from shapely.geometry import Polygon

from algorithms.approaches import Approach, approaches, displacement
from algorithms.collision import leg_with_gates, optimal_sample_time, plan_collision_probability
from algorithms.control import Controller, design_controller
from algorithms.error_stats import (
    ALONG,
    CROSS,
    HEADING,
    ErrorPrediction,
    ManeuverDynamics,
    covariance_propagator,
    maneuver_dynamics,
    predict,
    reference_pose,
)
from algorithms.gate_kernel import NO_MEMORY
from algorithms.heuristic import Heuristic, Passages, corner_waypoints
from algorithms.hull_geometry import hull_touches
from algorithms.maneuvers import (
    POSITION_FEEDBACK,
    TRIM_GRID,
    Maneuver,
    Plan,
    PlanError,
    trim_library,
)
from algorithms.model import VesselModel
from algorithms.model_uncertainty import (
    ModelUncertainty,
    PlanRisk,
    RiskModel,
    RiskState,
    advance,
    initial_state,
    plan_risk,
    risk_model,
)
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.saturation import Saturation, predicted_saturation, probability_outside
from algorithms.scenario import Scenario

NO_PLAN_REASONS = frozenset({"start_in_obstacle", "goal_in_obstacle", "unreachable",
                             "budget_exhausted"})
MAX_ITERATIONS = 2000
"""Default search budget (expansions); when it is spent the search returns the best plan
so far with its bound, as a ``Termination`` does. Algorithm 8's search (time-only f)
needs about 1,000 on islands_narrow_gap, as its heuristic cannot see the gap's risk."""
SUBOPTIMALITY = 0.0
"""The default share a plan's cost may exceed the least estimate by (``PlanningProblem``):
0 keeps every scenario's plan; 0.01 (the random-map runs of the README) stops sooner but
picks 0.25-0.36% costlier plans on eccbaw and islands_current."""
MAX_MEAN_HEADING = 0.5
"""Predicted mean heading error (rad) beyond which a branch is outside the model's domain."""
CHECK_STEP_S = 0.25
"""Spacing of the hull poses tested against the obstacles along a nominal maneuver."""
PASSAGE_WIDTH_M = 1.5
"""Gaps between two obstacles narrower than this are passages whose risk the search
estimates (``_Search.passages``); wider ones are as good as open water for this hull."""
PASSAGE_LEG_M = (4.0, 3.0, 2.0)
"""Lengths of the straight leg through a passage that estimates its risk, the longest that
does not touch its obstacles."""
MIN_PASSAGE_LOG = 1e-4
"""Passages whose estimated -log P(no hit) is below this are left out."""
CELL_HEADING = math.radians(15.0)
SECTORS = round(2 * math.pi / CELL_HEADING)
"""Heading sectors of a search cell (``_Search.cells``)."""


class NoPlanError(PlanError):
    """The planner found no plan; ``reason`` is one of NO_PLAN_REASONS."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason

    def __reduce__(self) -> tuple:
        return (NoPlanError, (self.reason, str(self)))


@dataclass(frozen=True)
class PlanningProblem:
    """Start, goal, obstacles and vessel, with the planner's options (3.1, 3.8)."""

    vessel: VesselModel
    start: np.ndarray
    start_letter: str
    goal: tuple[float, float]
    goal_tolerance: float
    obstacles: tuple[Polygon, ...]
    U: float
    R: float
    trim_duration: float
    footprint: Footprint = field(default_factory=Footprint)
    waypoint_offset: float | None = None
    cw: float = 1.0
    max_iterations: int = MAX_ITERATIONS
    max_step: float = 0.5
    success_tolerance: float | None = None
    """Radius about the goal that P_goal is the probability of ending in (default
    ``goal_tolerance``; the daemon plans the nominal end to a share of its mission's
    tolerance and asks P_goal of the whole)."""
    dominance_pruning: bool = True
    """Keep only the cheapest node per search cell (``_Search.cells``); False searches as
    Algorithm 8 is written, every node kept (the same plans on every scenario, 1.4-1.9x
    the iterations)."""
    uncertainty: ModelUncertainty | None = None
    """Free parameters with their prior covariance about the vessel's values: Phit then
    includes model uncertainty by Gauss-Hermite quadrature, with the learning the plan
    itself predicts (Algorithm 11, ``algorithms.model_uncertainty``). None: the model is
    known (Algorithm 8)."""
    risk_bound: bool = True
    """Let f see the narrow passages' risk (``Heuristic.bound``); False: f of time alone,
    as Algorithm 8 (3.149)."""
    suboptimality: float = SUBOPTIMALITY
    """Return the cheapest plan found once its cost is within this share of the queue's
    least f (``PlanResult.bound`` says by how much it may be off); 0: the least cost."""

    def __post_init__(self) -> None:
        if self.start_letter not in TRIM_GRID:
            raise PlanError(f"start speed '{self.start_letter}' is not a trim letter a-i")
        if not 0.0 < self.cw <= 1.0:
            raise PlanError(f"waypoint discount cw must be in (0, 1], got {self.cw}")
        if not 0.0 <= self.suboptimality < 1.0:
            raise PlanError(f"suboptimality must be in [0, 1), got {self.suboptimality}")
        if self.max_iterations < 1:
            raise PlanError(f"max_iterations must be at least 1, got {self.max_iterations}")

    @property
    def success_radius(self) -> float:
        """``success_tolerance``, or ``goal_tolerance`` when it is not given."""
        return self.goal_tolerance if self.success_tolerance is None else (
            self.success_tolerance)

    @property
    def offset(self) -> float:
        """Waypoint offset from the corners: 1.5 hull widths unless given (3.8)."""
        return 1.5 * self.footprint.width if self.waypoint_offset is None else (
            self.waypoint_offset)

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, start: np.ndarray | None = None, start_letter: str = "e",
        **options: object,
    ) -> PlanningProblem:
        """The planning problem of a scenario, optionally from another start."""
        return cls(
            vessel=scenario.vessel,
            start=np.asarray(scenario.start if start is None else start, dtype=float),
            start_letter=start_letter,
            goal=scenario.goal,
            goal_tolerance=scenario.goal_tolerance,
            obstacles=scenario.obstacles,
            U=scenario.U,
            R=scenario.R,
            trim_duration=scenario.trim_duration,
            **options,
        )


@dataclass(frozen=True)
class PlanResult:
    """The chosen plan with its duration, predicted Phit, cost and error prediction.

    ``tree`` holds the nominal path (n, 2) of every child inserted in the queue;
    ``waypoints`` the waypoint library.
    """

    plan: Plan
    duration: float
    p_hit: float
    cost: float
    prediction: ErrorPrediction
    iterations: int
    wall_time_s: float
    tree: tuple[np.ndarray, ...]
    waypoints: np.ndarray
    time_only: bool
    saturation: Saturation
    """The chosen plan's mean command against the vessel's thrust limit."""
    p_goal: float = 1.0
    """Predicted probability that the vessel ends within the success radius of the goal."""
    bound: float = 1.0
    """The plan's cost over a lower bound of the least cost: 1 when the search proved the
    plan the cheapest, more when a ``Termination`` stopped it first."""
    phit_known: float | None = None
    """With model uncertainty: the chosen plan's Phit were the model known (Algorithm 7 on
    the estimate alone); None without."""
    parameter_sd: dict[str, float] = field(default_factory=dict)
    """Each free parameter's predicted standard deviation at the plan's end."""
    unstable_points: int = 0
    """Quadrature points whose true closed loop is unstable somewhere on the plan (counted
    as collisions)."""
    risk: PlanRisk | None = None
    """With model uncertainty: the chosen plan's per-point statistics."""


COMPLETION_TRIES = 20
"""Expanded nodes, nearest the goal first, whose direct approach to the goal is tried when
a ``Termination`` stops the search before any plan reached the goal."""


@dataclass(frozen=True)
class Termination:
    """When ``plan`` stops short of proving its plan the cheapest and returns the best one
    found so far with its bound (OMPL's planner termination condition): after ``budget_s``
    seconds of ``clock`` or ``max_expansions`` expansions, whichever comes first."""

    budget_s: float = math.inf
    max_expansions: int | None = None
    clock: Callable[[], float] = time.monotonic

    def start(self) -> Callable[[int], bool]:
        """The condition of one search from now: true once the budget is spent, given the
        expansions so far."""
        t0 = self.clock()

        def spent(expansions: int) -> bool:
            if self.max_expansions is not None and expansions >= self.max_expansions:
                return True
            return self.clock() - t0 >= self.budget_s

        return spent


@dataclass
class _Node:
    parent: int
    added: tuple[Maneuver, ...]
    pose: np.ndarray
    nu: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    T: float
    T_cost: float
    log_clear: float
    memory: np.ndarray = field(default_factory=lambda: NO_MEMORY)
    """The last gate so far, on which the next leg's first gate is conditioned
    (``collision.leg_with_gates``)."""
    risk: RiskState | None = None
    """With model uncertainty: the per-point state (``model_uncertainty.advance``); then
    mean and cov are the nominal, ungated error and log_clear that of the weighted sum."""

    def cost(self, time_only: bool, p_goal: float = 1.0) -> float:
        """T / ((1 - Phit) p_goal); p_goal 1 for a plan that goes on."""
        if time_only:
            return self.T_cost
        p_success = math.exp(self.log_clear) * p_goal
        return self.T_cost / p_success if p_success > 0 else math.inf


def goal_probability(pose: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                     goal: tuple[float, float], radius: float) -> float:
    """P(|end position - goal| <= radius) for the error N(mean, cov) of e0 (along-track,
    cross-track in the frame of the reference pose ``pose``) at a plan's end."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    gx, gy = goal[0] - pose[0], goal[1] - pose[1]
    offset = np.array([c * gx + s * gy, -s * gx + c * gy])  # the goal in the reference frame
    pos = slice(ALONG, CROSS + 1)
    return 1.0 - probability_outside(mean[pos] - offset, cov[pos, pos], radius)


@dataclass
class _Search:
    """What one plan() call precomputes: trims, per-trim dynamics, gates, heuristic."""

    problem: PlanningProblem
    time_only: bool
    trims: dict = field(init=False)
    controllers: dict[str, Controller] = field(init=False)
    dyn: dict[str, ManeuverDynamics] = field(init=False)
    obstacles: ObstacleMap = field(init=False)
    heuristic: Heuristic = field(init=False)
    dt_obs: float = field(init=False)
    f_global: np.ndarray = field(init=False)
    targets: np.ndarray = field(init=False)
    trim_letters: list[str] = field(init=False)
    trim_steps: np.ndarray = field(init=False)
    trim_nus: dict[str, tuple[float, ...]] = field(init=False)
    hull_corners: np.ndarray = field(init=False)
    risk: RiskModel | None = field(init=False)
    _unique: Iterator[int] = field(init=False, default_factory=itertools.count)

    def __post_init__(self) -> None:
        p = self.problem
        self.trims = trim_library(p.vessel, p.U, p.R)
        self.controllers = {
            letter: design_controller(p.vessel, trim.nu, letter in POSITION_FEEDBACK)
            for letter, trim in self.trims.items()}
        self.controllers["w"] = self.controllers["b"]  # the waypoint leg flies trim b
        self.dyn = {letter: maneuver_dynamics(p.vessel, ctrl, p.vessel.W_nu)
                    for letter, ctrl in self.controllers.items()}
        self.obstacles = ObstacleMap(tuple(p.obstacles))
        waypoints = corner_waypoints(self.obstacles, p.offset, p.footprint.width)
        self.dt_obs = optimal_sample_time(self.dyn["b"].A0, self.dyn["b"].W)  # (3.142)
        self.f_global = np.array([p.vessel.param("fU"), p.vessel.param("fV")])
        self.hull_corners = p.footprint.corners(np.zeros(3))[0]  # in the hull's own frame
        passages = None if self.time_only or not p.risk_bound else self.passages()
        self.heuristic = Heuristic(self.obstacles, 0.5 * p.footprint.width, waypoints, p.goal,
                                   p.goal_tolerance, p.U, p.cw, passages)
        # the waypoint library W with the goal (Algorithm 8, step 4)
        self.targets = np.concatenate([self.heuristic.waypoints, [p.goal]])
        self.trim_letters = list(self.trims)
        self.trim_steps = np.array([displacement(trim.nu, p.trim_duration)
                                    for trim in self.trims.values()])
        self.trim_nus = {letter: tuple(trim.nu.tolist()) for letter, trim in self.trims.items()}
        self.risk = None if p.uncertainty is None or self.time_only else risk_model(
            p.vessel, p.uncertainty, max_step=p.max_step, max_mean_heading=MAX_MEAN_HEADING)

    def goal_probability(self, node: _Node) -> float:
        """P_goal of a node's end (``goal_probability``); with model uncertainty that of the
        runs that cleared every gate, sum_j w_j P(clear)_j P_goal,j / sum_j w_j P(clear)_j,
        so that (1 - Phit) P_goal is the weighted sum of each point's success."""
        p, risk = self.problem, node.risk
        if risk is None:
            return goal_probability(node.pose, node.mean, node.cov, p.goal, p.success_radius)
        clear = self.risk.w * np.exp(risk.log_clear)
        if not clear.sum() > 0.0:
            return 0.0
        each = [goal_probability(node.pose, mean, cov, p.goal, p.success_radius)
                for mean, cov, c in zip(risk.mean, risk.cov, clear, strict=True) if c > 0.0]
        return float(np.dot(clear[clear > 0.0], each) / clear.sum())

    def passages(self) -> Passages:
        """The narrow passages with an estimate of the risk of crossing each: Algorithm 7
        on the straight waypoint leg along the passage's centre line, square to its
        shortest segment, gated against its two obstacles alone, from the error the leg
        from the start would have at that distance (zero mean; the covariance of trim b
        from zero, 3.62), the less risky of the two directions, the leg as long as
        PASSAGE_LEG_M allows without touching them nominally. Not a bound: a plan may
        cross more safely (obliquely, or with a spread that a gate before has cut)."""
        p, b = self.problem, self.trims["b"]
        dyn, speed = self.dyn["w"], float(b.nu[0])
        segments, logs = [], []
        for a, k, seg in Passages.candidates(self.obstacles, PASSAGE_WIDTH_M):
            pair = ObstacleMap((self.obstacles.polygons[a], self.obstacles.polygons[k]))
            mid, along = 0.5 * (seg[:2] + seg[2:]), seg[2:] - seg[:2]
            normal = np.array([-along[1], along[0]]) / np.hypot(*along)
            t = float(np.hypot(*(mid - p.start[:2]))) / speed
            cov = covariance_propagator(dyn.A0, dyn.W, t)[1] if t > 0 else np.zeros((6, 6))
            log_clear = -math.inf
            for u in (normal, -normal):
                for length in PASSAGE_LEG_M:
                    start = np.array([*(mid - 0.5 * length * u), math.atan2(u[1], u[0])])
                    m = Maneuver("w", b.nu, b.tau, length / speed, start,
                                 waypoint=tuple(mid + 0.5 * length * u))
                    path = np.empty((max(2, math.ceil(m.duration / CHECK_STEP_S) + 1), 2))
                    e = pair.edges
                    if _sweep(start, b.nu, m.duration, self.hull_corners, e.edges, e.starts,
                              e.bbox, path):
                        continue
                    with np.errstate(all="ignore"):
                        out = leg_with_gates(m, dyn, b.nu, np.zeros(6), cov, start_time=t,
                                             dt_obs=self.dt_obs, obstacles=pair,
                                             footprint=p.footprint, f_global=self.f_global,
                                             max_step=p.max_step)
                    if out is not None and math.isfinite(out[1]):
                        log_clear = max(log_clear, out[1])
                    break
            if math.isfinite(log_clear) and log_clear < -MIN_PASSAGE_LOG:
                segments.append(seg)
                logs.append(-log_clear)
        return Passages(np.array(segments[:62], dtype=float).reshape(-1, 4),
                        np.array(logs[:62], dtype=float))

    def candidates(self, node: _Node) -> tuple[list[str | Approach], np.ndarray, np.ndarray]:
        """The children of a node before their maneuvers are built (``maneuvers``): each a
        trim letter, held for the trim duration, or the Approach (alignment trim + leg,
        3.4.2) to a waypoint or the goal; with their end poses (n, 3) and the time each
        adds to T_cost (3.146)."""
        p = self.problem
        X, Y, psi = map(float, node.pose)
        c, s = math.cos(psi), math.sin(psi)
        steps, letters = self.trim_steps, self.trim_letters
        if not np.any(node.nu):  # holding still at rest changes nothing but the clock
            keep = [k for k, letter in enumerate(letters) if letter != "e"]
            steps, letters = steps[keep], [letters[k] for k in keep]
        dx, dy, dpsi = steps.T
        far = np.hypot(self.targets[:, 0] - X, self.targets[:, 1] - Y) >= 1e-6
        # None: inside the turning circle, or behind after the turn
        legs = [a for a in approaches(node.pose, self.targets[far], self.trims)
                if a is not None]
        ends = np.empty((len(letters) + len(legs), 3))
        ends[:len(letters)] = np.stack([X + c * dx - s * dy, Y + s * dx + c * dy, psi + dpsi],
                                       axis=1)
        if legs:
            ends[len(letters):] = [a.end for a in legs]
        added = [float(p.trim_duration)] * len(letters) + [
            p.cw * a.leg_time if a.align is None else a.align_time + p.cw * a.leg_time
            for a in legs]
        return [*letters, *legs], ends, np.array(added)

    def maneuvers(self, node: _Node, child: str | Approach) -> tuple[Maneuver, ...]:
        """The maneuvers of one of ``candidates(node)``."""
        if isinstance(child, str):
            trim = self.trims[child]
            return (Maneuver(child, trim.nu, trim.tau, self.problem.trim_duration, node.pose),)
        return child.maneuvers(node.pose, self.trims)

    def cells(self, ends: np.ndarray, children: list[str | Approach]) -> list[tuple]:
        """The search cell of each child's end: position on a grid of one hull width,
        heading in 15 degree sectors, and the reference velocity (exactly one trim's). Of
        the nodes inserted into one cell only a cheaper one is kept (dominance pruning, not
        in Algorithm 8: without it the trims' many orderings to nearly the same place flood
        the queue). Without ``dominance_pruning`` every child has a cell of its own."""
        if not self.problem.dominance_pruning:
            return [(next(self._unique),) for _ in children]
        w = self.problem.footprint.width
        grid = np.stack([np.rint(ends[:, 0] / w), np.rint(ends[:, 1] / w),
                         np.mod(np.rint(ends[:, 2] / CELL_HEADING), SECTORS)], axis=1)
        nus = [self.trim_nus[x if isinstance(x, str) else "b"] for x in children]  # w flies b
        return [(*g, *nu) for g, nu in zip(grid.astype(int).tolist(), nus, strict=True)]

    def nominal_path(self, ms: tuple[Maneuver, ...]) -> np.ndarray | None:
        """Reference positions (n, 2) along maneuvers ms every CHECK_STEP_S, or None where
        the hull touches an obstacle on them (``_sweep``)."""
        e, paths = self.obstacles.edges, []
        for m in ms:
            path = np.empty((max(2, math.ceil(m.duration / CHECK_STEP_S) + 1), 2))
            if _sweep(m.start, m.nu_r, float(m.duration), self.hull_corners, e.edges,
                      e.starts, e.bbox, path):
                return None
            paths.append(path)
        return np.concatenate(paths)

    def evaluate(self, parent_id: int, parent: _Node, ms: tuple[Maneuver, ...],
                 end: np.ndarray | None = None, g_max: float = math.inf
                 ) -> tuple[_Node, np.ndarray] | None:
        """The child adding ms to parent with its nominal path; None when its hull
        collides nominally, its prediction leaves the model's domain, or its cost reaches
        g_max."""
        path = self.nominal_path(ms)
        if path is None:
            return None
        node = self.child(parent_id, parent, ms, end, g_max)
        return None if node is None else (node, path)

    def child(self, parent_id: int, parent: _Node, ms: tuple[Maneuver, ...],
              end: np.ndarray | None = None, g_max: float = math.inf) -> _Node | None:
        """The node after adding maneuvers ms: only the new legs are evaluated. None when the
        predicted mean error leaves the small-error domain the prediction rests on, or as
        soon as the survival probability so far puts its cost T / (1 - Phit) at g_max or
        above (Phit only grows along the legs)."""
        if self.risk is not None:
            return self.uncertain_child(parent_id, parent, ms, end, g_max)
        p = self.problem
        mean, cov, nu, T = parent.mean, parent.cov, parent.nu, parent.T
        T_cost, log_clear, memory = parent.T_cost, parent.log_clear, parent.memory
        T_end = T_cost + sum((p.cw if m.letter == "w" else 1.0) * m.duration for m in ms)
        # below this log P(no hit) the cost is above g_max (with a margin for rounding)
        floor = math.log(T_end / g_max) - 1e-9 if 0.0 < g_max < math.inf else -math.inf
        for m in ms:
            if not self.time_only:
                try:
                    with np.errstate(all="ignore"):
                        out = leg_with_gates(
                            m, self.dyn[m.letter], nu, mean, cov, start_time=T,
                            dt_obs=self.dt_obs, obstacles=self.obstacles,
                            footprint=p.footprint, f_global=self.f_global, max_step=p.max_step,
                            stop_below=floor - log_clear, memory=memory)
                except (ValueError, np.linalg.LinAlgError):
                    return None
                if out is None:
                    return None
                leg, lc, memory = out
                mean, cov, log_clear = leg.end_mean, leg.end_cov, log_clear + lc
                if not (np.all(np.isfinite(cov)) and np.all(np.isfinite(mean))
                        and abs(mean[HEADING]) < MAX_MEAN_HEADING):
                    return None
            nu, T = m.nu_r, T + m.duration
            T_cost += (p.cw if m.letter == "w" else 1.0) * m.duration
        end = _end(ms[-1]) if end is None else end
        return _Node(parent_id, ms, end, nu, mean, cov, T, T_cost, log_clear, memory)

    def uncertain_child(self, parent_id: int, parent: _Node, ms: tuple[Maneuver, ...],
                        end: np.ndarray | None = None, g_max: float = math.inf
                        ) -> _Node | None:
        """``child`` with model uncertainty (Algorithm 11, steps 6-9): each maneuver
        advances every quadrature point, the nominal statistics and the convergence
        prediction (``model_uncertainty.advance``); Phit = 1 - sum_j w_j P(no hit)_j, which
        only grows along the legs, so the bound of ``child`` holds."""
        p, risk = self.problem, parent.risk
        nu, T, T_cost = parent.nu, parent.T, parent.T_cost
        T_end = T_cost + sum((p.cw if m.letter == "w" else 1.0) * m.duration for m in ms)
        floor = math.log(T_end / g_max) - 1e-9 if 0.0 < g_max < math.inf else -math.inf
        for m in ms:
            try:
                risk = advance(self.risk, risk, m, self.controllers[m.letter],
                               self.dyn[m.letter], nu, start_time=T, dt_obs=self.dt_obs,
                               obstacles=self.obstacles, footprint=p.footprint)[0]
            except (ValueError, np.linalg.LinAlgError):
                return None
            if not risk.total_log_clear >= floor:
                return None
            nu, T = m.nu_r, T + m.duration
            T_cost += (p.cw if m.letter == "w" else 1.0) * m.duration
        end = _end(ms[-1]) if end is None else end
        return _Node(parent_id, ms, end, nu, risk.nominal_mean, risk.nominal_cov, T, T_cost,
                     risk.total_log_clear, risk=risk)


@njit(cache=True)
def _sweep(pose: np.ndarray, nu: np.ndarray, duration: float, hull: np.ndarray,
           edges: np.ndarray, starts: np.ndarray, bbox: np.ndarray, path: np.ndarray
           ) -> bool:
    """The hull every CHECK_STEP_S along a maneuver from ``pose`` held at ``nu`` for
    ``duration`` (3.20) against the obstacles: True as soon as one touches
    (``hull_geometry.hull_touches``); else path (n, 2) holds the reference positions, to
    the bit those of ``motion_group`` at ``np.linspace(0, duration, n)`` moved to the pose.
    """
    n = len(path)
    X, Y, psi = pose[0], pose[1], pose[2]
    c0, s0 = math.cos(psi), math.sin(psi)
    step = duration / (n - 1)
    corners = np.empty((4, 2))
    for i in range(n):
        if i == n - 1:
            t = duration
        elif step == 0.0:
            t = i / (n - 1) * duration
        else:
            t = i * step
        dx, dy, rt = displacement(nu, t)
        c, s = math.cos(rt), math.sin(rt)
        path[i, 0] = X + c0 * dx - s0 * dy
        path[i, 1] = Y + s0 * dx + c0 * dy
        for j in range(4):
            lx = dx + (hull[j, 0] * c - hull[j, 1] * s)
            ly = dy + (hull[j, 0] * s + hull[j, 1] * c)
            corners[j, 0] = X + c0 * lx - s0 * ly
            corners[j, 1] = Y + s0 * lx + c0 * ly
        if hull_touches(corners, edges, starts, bbox):
            return True
    return False


def _end(m: Maneuver) -> np.ndarray:
    """``m.end`` without the array overhead of ``Maneuver.reference``."""
    return np.array(reference_pose(m, m.duration))


def _check_endpoints(search: _Search) -> None:
    p = search.problem
    if search.obstacles.hull_hits(p.start, p.footprint)[0]:
        raise NoPlanError("start_in_obstacle", f"no plan: the hull at the start pose "
                          f"({p.start[0]:g}, {p.start[1]:g}) touches an obstacle")
    dist, _ = search.obstacles.nearest(np.array(p.goal))
    if dist.size and dist.min() < 0.5 * p.footprint.width:
        raise NoPlanError("goal_in_obstacle", f"no plan: the goal ({p.goal[0]:g}, "
                          f"{p.goal[1]:g}) is within half a hull width of an obstacle")


def _plan_of(nodes: list[_Node], i: int, problem: PlanningProblem, trims: dict) -> Plan:
    maneuvers: list[Maneuver] = []
    while i > 0:
        maneuvers[:0] = nodes[i].added
        i = nodes[i].parent
    return Plan(np.asarray(problem.start, float), problem.start_letter,
                trims[problem.start_letter].nu, tuple(maneuvers))


def plan(problem: PlanningProblem, *, time_only: bool = False,
         termination: Termination | None = None) -> PlanResult:
    """Algorithm 8: a least-cost plan from the start to within tolerance of the goal.

    The search is lazy: a child enters the queue with the f that the parent's survival
    probability gives (Phit only grows along a plan), and is evaluated (nominal hull
    check, Algorithm 7 on its new legs; ``_Search.evaluate``) only when it reaches the
    front; then it re-enters with its true f. The queue pops the least estimate
    (``_Queue``; with ``risk_bound`` off, or no narrow passage, the estimate is the lower
    bound and the plan is the least-cost one up to ``suboptimality``); ``bound`` is the
    plan's cost over the least lower bound left open, at least 1.

    With ``termination``, or once ``max_iterations`` are spent, the search returns the
    cheapest evaluated plan that reaches the goal (or, if there is none yet, the first of
    the goal approaches from the COMPLETION_TRIES expanded nodes nearest the goal that is
    collision-free), with ``bound`` its cost over the queue's least lower bound.

    Raises NoPlanError (reason start_in_obstacle, goal_in_obstacle, unreachable or
    budget_exhausted) when there is none.
    """
    t0 = time.perf_counter()
    spent = None if termination is None else termination.start()
    search = _Search(problem, time_only)
    _check_endpoints(search)
    h0 = float(search.heuristic(problem.start[:2])[0])
    if not math.isfinite(h0):
        raise NoPlanError("unreachable", "no plan: no obstacle-free route joins the start "
                          "and the goal for a hull of this width")
    start_nu = search.trims[problem.start_letter].nu
    nodes = [_Node(-1, (), np.asarray(problem.start, float), start_nu, np.zeros(6),
                   np.zeros((6, 6)), 0.0, 0.0, 0.0, NO_MEMORY,
                   None if search.risk is None else initial_state(search.risk))]
    pending: list[tuple[int, str | Approach, float, float, np.ndarray, float, tuple]] = []
    cells: list[tuple] = [()]  # each node's search cell (the start's is never looked up)
    G0, _ = search.heuristic.bound(problem.start[None, :2], 0.0)
    queue = _Queue()
    queue.push(float(G0[0]), h0, _NODE, 0)
    tree: list[np.ndarray] = []
    goal = np.asarray(problem.goal)
    best: dict[tuple, float] = {}
    iterations = 0
    p_goals: dict[int, float] = {}
    incumbent = -1  # the cheapest evaluated node whose end is the plan (a _GOAL entry)
    while queue:
        f_popped, lower, kind, i = queue.pop()
        if kind == _GOAL:
            return _bounded(_result(search, nodes, i, iterations, tree, t0, p_goals[i]),
                            queue.lower(lower))
        if incumbent >= 0 and (nodes[incumbent].cost(time_only, p_goals[incumbent])
                               <= (1.0 + problem.suboptimality) * f_popped):
            return _bounded(_result(search, nodes, incumbent, iterations, tree, t0,
                                    p_goals[incumbent]), queue.lower(lower))
        if kind == _PENDING:
            parent_id, child, G, h, end, g_low, key = pending[i]
            g_max = best.get(key, math.inf)
            if g_max <= g_low:
                continue  # a cheaper node reached its cell while it waited
            parent = nodes[parent_id]
            n = search.evaluate(parent_id, parent, search.maneuvers(parent, child), end, g_max)
            if n is None:
                continue
            node, path = n
            g = node.cost(time_only)
            if not math.isfinite(g) or best.get(key, math.inf) <= g:
                continue
            best[key] = g
            nodes.append(node)
            cells.append(key)
            tree.append(path)
            k = len(nodes) - 1
            if np.hypot(*(node.pose[:2] - goal)) <= problem.goal_tolerance:
                p_goals[k] = 1.0 if time_only else search.goal_probability(node)
                terminal = node.cost(time_only, p_goals[k])
                if math.isfinite(terminal):  # before its _NODE entry at equal f
                    queue.push(terminal, terminal, _GOAL, k)
                    if incumbent < 0 or terminal < nodes[incumbent].cost(
                            time_only, p_goals[incumbent]):
                        incumbent = k
            queue.push(_f(node, G, time_only), _f(node, node.T_cost + h, time_only), _NODE, k)
            continue
        node = nodes[i]
        if i > 0 and best[cells[i]] < node.cost(time_only):
            continue  # dominated by a cheaper node that reached its cell after it
        if (spent is not None and spent(iterations)) or iterations >= problem.max_iterations:
            return _best_so_far(search, nodes, incumbent, p_goals, queue.lower(lower),
                                iterations, tree, t0)
        iterations += 1
        children, ends, added = search.candidates(node)
        p_clear = math.exp(node.log_clear)
        T_cost = node.T_cost + added
        G, h = search.heuristic.bound(ends[:, :2], T_cost)
        g_low = T_cost if time_only else T_cost / p_clear
        for child, end, key, Gn, hn, g, T in zip(
                children, ends, search.cells(ends, children), G.tolist(), h.tolist(),
                g_low.tolist(), T_cost.tolist(), strict=True):
            if not math.isfinite(Gn) or best.get(key, math.inf) <= g:
                continue
            pending.append((i, child, Gn, hn, end, g, key))
            queue.push(Gn / p_clear, (T + hn) / p_clear, _PENDING, len(pending) - 1)
    raise NoPlanError("unreachable", "no plan: every branch of the search collides "
                      "before reaching the goal")


class _Queue:
    """The open list: entries popped in order of their estimate f (``Heuristic.bound``'s
    G over the survival so far), with the least of their lower bounds (T + h) / (1 - Phit)
    still open at hand (``lower``), a second heap of the same entries."""

    def __init__(self) -> None:
        self.by_estimate: list[tuple[float, int, int, int, float]] = []
        self.by_bound: list[tuple[float, int]] = []
        self.closed: set[int] = set()
        self.order = itertools.count()

    def __bool__(self) -> bool:
        return bool(self.by_estimate)

    def push(self, estimate: float, bound: float, kind: int, i: int) -> None:
        n = next(self.order)
        bound = min(bound, estimate)
        heapq.heappush(self.by_estimate, (estimate, n, kind, i, bound))
        heapq.heappush(self.by_bound, (bound, n))

    def pop(self) -> tuple[float, float, int, int]:
        """The entry of least estimate: its estimate, its lower bound, kind and index."""
        estimate, n, kind, i, bound = heapq.heappop(self.by_estimate)
        self.closed.add(n)
        return estimate, bound, kind, i

    def lower(self, popped: float) -> float:
        """The least lower bound of the final cost among the open entries and the one just
        popped (whose lower bound is ``popped``)."""
        heap = self.by_bound
        while heap and heap[0][1] in self.closed:
            self.closed.discard(heapq.heappop(heap)[1])
        return min(popped, heap[0][0]) if heap else popped


_PENDING, _NODE, _GOAL = 0, 1, 2
"""Queue entries: a child not yet evaluated, a node to expand, a node's end as the plan."""


def _best_so_far(search: _Search, nodes: list[_Node], incumbent: int,
                 p_goals: dict[int, float], lower: float, iterations: int,
                 tree: list[np.ndarray], t0: float) -> PlanResult:
    """The plan a spent ``Termination`` returns (see ``plan``): the incumbent, or a goal
    approach from an expanded node; ``lower`` is the least f still open."""
    p, time_only = search.problem, search.time_only
    if incumbent < 0:
        goal = np.array([p.goal])
        expanded = sorted((i for i in {n.parent for n in nodes[1:]} | {0}),
                          key=lambda i: float(search.heuristic(nodes[i].pose[None, :2])[0]))
        for i in expanded[:COMPLETION_TRIES]:
            a = approaches(nodes[i].pose, goal, search.trims)[0]
            n = None if a is None else search.evaluate(i, nodes[i], search.maneuvers(nodes[i], a))
            if n is None:
                continue
            node = n[0]
            p_goal = 1.0 if time_only else search.goal_probability(node)
            if math.isfinite(node.cost(time_only, p_goal)):
                nodes.append(node)
                tree.append(n[1])
                incumbent = len(nodes) - 1
                p_goals[incumbent] = p_goal
                break
        else:
            spent = (f"search budget of {p.max_iterations} iterations"
                     if iterations >= p.max_iterations else "planning budget")
            raise NoPlanError("budget_exhausted", f"no plan: the {spent} ran out before "
                              "any plan reached the goal")
    return _bounded(_result(search, nodes, incumbent, iterations, tree, t0,
                            p_goals[incumbent]), lower)


def _bounded(result: PlanResult, lower: float) -> PlanResult:
    """result with its bound: its cost over ``lower``, a lower bound of the least cost."""
    cost = result.cost
    return replace(result, bound=cost / min(lower, cost) if lower > 0 else math.inf)


def _f(node: _Node, F: float, time_only: bool) -> float:
    """f of a node: F / (1 - Phit), F = ``Heuristic.bound`` at its end and T_cost, at
    least (T + h) (3.148, 3.149). Phit can only grow and T only by at least h on the way
    to the goal, so this is a lower bound of the final cost, and a tighter one than
    g + h."""
    return F if time_only else F / math.exp(node.log_clear)


def _result(search: _Search, nodes: list[_Node], i: int, iterations: int,
            tree: list[np.ndarray], t0: float, p_goal: float) -> PlanResult:
    p = search.problem
    chosen = _plan_of(nodes, i, p, search.trims)
    node = nodes[i]
    controllers = tuple(search.controllers[m.letter] for m in chosen.maneuvers)
    if search.time_only:
        p_hit = plan_collision_probability(chosen, p.vessel, search.obstacles, p.footprint,
                                           dt_obs=search.dt_obs, controllers=controllers)
    else:
        p_hit = float(-math.expm1(node.log_clear))
    prediction = predict(chosen, p.vessel, controllers=controllers)
    if search.time_only:  # judged on the chosen plan's prediction, as its Phit is
        p_goal = goal_probability(prediction.ref_pose[-1], prediction.mean[-1],
                                  prediction.cov[-1], p.goal, p.success_radius)
    saturation = predicted_saturation(prediction, controllers, p.vessel.limits.thrust_max)
    uncertain = {}
    if search.risk is not None:
        uncertain = {
            "phit_known": plan_collision_probability(
                chosen, p.vessel, search.obstacles, p.footprint, dt_obs=search.dt_obs,
                controllers=controllers),
            "parameter_sd": node.risk.parameter_sd(search.risk),
            "unstable_points": int(node.risk.unstable.sum()),
            "risk": plan_risk(chosen, search.risk, search.obstacles, p.footprint,
                              dt_obs=search.dt_obs, controllers=controllers,
                              dynamics=tuple(search.dyn[m.letter] for m in chosen.maneuvers)),
        }
    return PlanResult(
        plan=chosen,
        duration=chosen.duration,
        p_hit=p_hit,
        cost=node.cost(search.time_only, p_goal),
        prediction=prediction,
        iterations=iterations,
        wall_time_s=time.perf_counter() - t0,
        tree=tuple(tree),
        waypoints=search.heuristic.waypoints,
        time_only=search.time_only,
        saturation=saturation,
        p_goal=p_goal,
        **uncertain,
    )


def plan_risk_of(problem: PlanningProblem, chosen: Plan) -> PlanRisk:
    """The model-uncertainty risk of any plan of ``problem`` (which must have an
    ``uncertainty``) as the integrated planner scores it: per-point statistics, Phit and the
    predicted sd of the free parameters (``model_uncertainty.plan_risk``)."""
    if problem.uncertainty is None:
        raise ValueError("plan_risk_of needs a problem with free parameters (uncertainty)")
    search = _Search(problem, False)
    controllers, dynamics = [], []
    for m in chosen.maneuvers:  # the search's own, unless the plan flies another trim
        ctrl = search.controllers.get(m.letter)
        if ctrl is not None and np.array_equal(ctrl.nu_r, m.nu_r):
            controllers.append(ctrl)
            dynamics.append(search.dyn[m.letter])
            continue
        ctrl = design_controller(problem.vessel, m.nu_r, m.position_feedback)
        controllers.append(ctrl)
        dynamics.append(maneuver_dynamics(problem.vessel, ctrl, problem.vessel.W_nu))
    return plan_risk(chosen, search.risk, search.obstacles, problem.footprint,
                     dt_obs=search.dt_obs, controllers=tuple(controllers),
                     dynamics=tuple(dynamics))


def warm_up(uncertainty: bool = False) -> float:
    """Plan a small problem with a narrow passage so that the compiled kernels
    (``algorithms.gate_kernel``, ``algorithms.error_flow``, ``algorithms.hull_geometry``,
    the heuristic's passage estimate, and with ``uncertainty`` those of
    ``algorithms.model_uncertainty`` and ``algorithms.convergence``) are loaded from
    numba's cache, or compiled into it (20 s or more without one), before a mission waits on
    them; returns the seconds it took."""
    from algorithms.model import load_vessel

    t0 = time.perf_counter()
    blocks = (Polygon([(1.0, -0.8), (1.6, -0.8), (1.6, -0.3), (1.0, -0.3)]),
              Polygon([(1.0, 0.3), (1.6, 0.3), (1.6, 0.8), (1.0, 0.8)]))  # a passage
    plan(PlanningProblem(vessel=load_vessel("icebreaker"), start=np.zeros(3),
                         start_letter="e", goal=(3.0, 0.0), goal_tolerance=0.5,
                         obstacles=blocks, U=0.15, R=math.radians(9.0), trim_duration=5.0,
                         uncertainty=ModelUncertainty(("b3",), np.array([[1e-4]]))
                         if uncertainty else None))
    return time.perf_counter() - t0
