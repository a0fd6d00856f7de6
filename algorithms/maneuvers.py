"""Trims, motion groups, waypoint alignment and plans as maneuver sequences (thesis 3.3-3.4).

Poses are arrays [X, Y, psi] in the world frame (psi counter-clockwise from X). A maneuver
holds a constant reference velocity nu_r = [u, v, r] for its duration; its reference pose
follows the motion group of (3.19)-(3.20) from its start pose, and maneuvers concatenate
by (3.21), so a plan's reference is continuous in position and heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from algorithms.model import VesselModel

TRIM_GRID: dict[str, tuple[int, int]] = {
    "a": (1, 1), "b": (1, 0), "c": (1, -1),
    "d": (0, 1), "e": (0, 0), "f": (0, -1),
    "g": (-1, 1), "h": (-1, 0), "i": (-1, -1),
}
"""The 3x3 grid of (u, r) setpoints of (3.23) as multiples of the nominal (U, R)."""

POSITION_FEEDBACK = frozenset("abcw")
"""Maneuvers with position feedback (3.41): forward trims and the waypoint leg."""

ALONG_TRACK_END = frozenset("abcw")
HEADING_END = frozenset("df")
"""Termination criteria of 3.6.6: along-track error zero, or heading error zero, at the end."""


class PlanError(ValueError):
    """A plan that cannot be built: bad string, bad duration, unreachable waypoint."""


@dataclass(frozen=True)
class Trim:
    """One speed-controller setpoint with its steady sideslip and steady inputs."""

    letter: str
    nu: np.ndarray
    tau: np.ndarray


def steady_trim(model: VesselModel, u: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Sideslip v and inputs tau that hold (u, r) steady: 0 = a nu + b tau (3.4 at rest).

    The surge row gives tau_x directly; sway and yaw rows are two equations in (v, tau_y).
    """
    a, b = model.a, model.b
    tau_x = -a[0, 0] * u / b[0, 0]
    lhs = np.array([[a[1, 1], b[1, 1]], [a[2, 1], b[2, 1]]])
    rhs = -np.array([a[1, 2] * r, a[2, 2] * r])
    try:
        v, tau_y = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        raise PlanError("the model's sway/yaw rows are singular: no steady trim exists") from None
    return np.array([u, v, r]), np.array([tau_x, tau_y])


def trim_library(model: VesselModel, U: float, R: float) -> dict[str, Trim]:
    """The trims a..i of (3.23) for nominal surge speed U (m/s) and yaw rate R (rad/s)."""
    if not (U > 0 and R > 0 and math.isfinite(U) and math.isfinite(R)):
        raise PlanError(f"nominal U and R must be positive, got U={U}, R={R}")
    library = {}
    for letter, (ku, kr) in TRIM_GRID.items():
        nu, tau = steady_trim(model, ku * U, kr * R)
        library[letter] = Trim(letter, nu, tau)
    return library


def motion_group(nu: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Local displacement [dx, dy, dpsi] after time t at constant body velocity nu (3.20).

    t may be an array; the result then has shape (len(t), 3).
    """
    u, v, r = nu
    t = np.asarray(t, dtype=float)
    rt = r * t
    if abs(r) < 1e-12:
        dx, dy = u * t, v * t
    else:
        dx = (u * np.sin(rt) + v * (np.cos(rt) - 1.0)) / r
        dy = (u * (1.0 - np.cos(rt)) + v * np.sin(rt)) / r
    return np.stack([dx, dy, rt], axis=-1)


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Global pose after a local motion group, M0 m of (3.21); delta may be (n, 3)."""
    X, Y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    delta = np.asarray(delta, dtype=float)
    dx, dy, dpsi = delta[..., 0], delta[..., 1], delta[..., 2]
    return np.stack([X + c * dx - s * dy, Y + s * dx + c * dy, psi + dpsi], axis=-1)


def relative(pose0: np.ndarray, pose1: np.ndarray) -> np.ndarray:
    """Local motion group taking pose0 to pose1, m = M0^-1 M1 (3.24)."""
    c, s = math.cos(pose0[2]), math.sin(pose0[2])
    dX, dY = pose1[0] - pose0[0], pose1[1] - pose0[1]
    return np.array([c * dX + s * dY, -s * dX + c * dY, pose1[2] - pose0[2]])


@dataclass(frozen=True)
class Maneuver:
    """One leg of a plan: a reference velocity held from a start pose for a duration.

    ``letter`` is a trim letter a..i or ``w`` for the straight leg to a waypoint;
    ``align`` marks a trim whose duration was solved to line up with the next waypoint.
    """

    letter: str
    nu_r: np.ndarray
    tau_r: np.ndarray
    duration: float
    start: np.ndarray
    waypoint: tuple[float, float] | None = None
    align: bool = False

    @property
    def end(self) -> np.ndarray:
        """The reference pose at the end of the maneuver."""
        return compose(self.start, motion_group(self.nu_r, self.duration))

    @property
    def position_feedback(self) -> bool:
        """Whether the controller regulates position on this maneuver (3.41)."""
        return self.letter in POSITION_FEEDBACK

    @property
    def termination(self) -> str:
        """'along_track', 'heading' or 'time': how the executor ends the maneuver (3.6.6)."""
        if self.letter in ALONG_TRACK_END:
            return "along_track"
        if self.letter in HEADING_END:
            return "heading"
        return "time"

    def reference(self, tau: float | np.ndarray) -> np.ndarray:
        """Reference pose at time tau since the maneuver started (3.29)."""
        return compose(self.start, motion_group(self.nu_r, tau))


def align_time(pose: np.ndarray, nu: np.ndarray, waypoint: np.ndarray) -> float | None:
    """Time in trim nu after which the heading points straight at the waypoint (3.4.2).

    Exact for any trim with r != 0 (forward turn or turn in place, sideslip included): the
    vehicle moves on a circle of radius rho about C with heading psi = theta + kappa, and
    the bearing to the waypoint equals the heading when D sin(phi - psi) = -rho sin(kappa),
    with the waypoint ahead. Returns None when the waypoint is inside the turning circle.
    """
    if abs(nu[2]) < 1e-12:
        return None
    return _Turn(pose, nu).time_to(float(waypoint[0]), float(waypoint[1]))


class _Turn:
    """What ``align_time`` needs of one pose and turning trim, shared by all waypoints: the
    turn's centre C, rho sin(kappa) and rho cos(kappa) (3.4.2), in plain floats."""

    __slots__ = ("abs_r", "ahead", "cx", "cy", "k_num", "psi", "sign")

    def __init__(self, pose: np.ndarray, nu: np.ndarray) -> None:
        u, v, r = map(float, nu)
        X, Y, psi = map(float, pose)
        cb0, cb1 = -v / r, u / r  # centre of the turn in the start body frame
        cps, sps = math.cos(psi), math.sin(psi)
        self.cx, self.cy = X + (cps * cb0 - sps * cb1), Y + (sps * cb0 + cps * cb1)
        rho = math.hypot(u, v) / abs(r)
        theta1 = math.atan2(Y - self.cy, X - self.cx) if rho > 1e-12 else psi
        kappa = psi - theta1
        self.k_num, self.ahead = -rho * math.sin(kappa), rho * math.cos(kappa)
        self.psi, self.sign, self.abs_r = psi, math.copysign(1.0, r), abs(r)

    def time_to(self, wx: float, wy: float) -> float | None:
        """``align_time`` to the waypoint (wx, wy)."""
        tx, ty = wx - self.cx, wy - self.cy
        D = math.hypot(tx, ty)
        phi = math.atan2(ty, tx)
        if D < 1e-9:
            return None
        k = self.k_num / D
        if abs(k) > 1.0:
            return None
        best = None
        for delta in (math.asin(k), math.pi - math.asin(k)):
            psi = phi - delta
            if D * math.cos(delta) - self.ahead <= 1e-9:
                continue  # the waypoint would be behind the vehicle
            turn = ((psi - self.psi) * self.sign) % (2.0 * math.pi)
            t = turn / self.abs_r
            if best is None or t < best:
                best = t
        return best


@dataclass(frozen=True)
class PlanItem:
    """One token of a plan before geometry: a trim letter with an optional duration, or a
    waypoint (``letter == 'w'``) with coordinates or ``None`` for the scenario's goal."""

    letter: str
    duration: float | None = None
    waypoint: tuple[float, float] | None = None


TURN_IN_PLACE = {"a": "d", "c": "f", "d": "d", "f": "f"}


@dataclass(frozen=True)
class Plan:
    """A start pose and velocity and the maneuvers that follow it."""

    start: np.ndarray
    start_letter: str
    start_nu: np.ndarray
    maneuvers: tuple[Maneuver, ...]

    @property
    def starts(self) -> np.ndarray:
        """Start time of each maneuver in plan time."""
        return np.concatenate([[0.0], np.cumsum([m.duration for m in self.maneuvers])[:-1]])

    @property
    def duration(self) -> float:
        """Nominal plan duration T."""
        return float(sum(m.duration for m in self.maneuvers))

    @property
    def end(self) -> np.ndarray:
        """The reference pose at the end of the plan."""
        return self.maneuvers[-1].end if self.maneuvers else self.start

    def letters(self) -> str:
        """The thesis's compact code, e.g. ``eccbaw`` (durations and waypoints omitted)."""
        return self.start_letter + "".join(m.letter for m in self.maneuvers)

    def reference(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Maneuver index, reference pose (n, 3) and reference velocity (n, 3) at plan times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.maneuvers) - 1)
        pose = np.empty((len(t), 3))
        nu = np.empty((len(t), 3))
        for i, m in enumerate(self.maneuvers):
            sel = k == i
            if np.any(sel):
                pose[sel] = m.reference(t[sel] - self.starts[i])
                nu[sel] = m.nu_r
        return k, pose, nu


def build_plan(
    items: list[PlanItem],
    start: np.ndarray,
    trims: dict[str, Trim],
    *,
    trim_duration: float,
    goal: tuple[float, float] | None = None,
    start_letter: str = "e",
) -> Plan:
    """Turn plan items into maneuvers by concatenation (3.21).

    A trim directly before a waypoint with no explicit duration is that waypoint's
    alignment trim; a waypoint with no alignment trim before it gets the quickest forward
    turn (a or c), falling back to turning in place (d or f) when the waypoint is inside
    the turning circle. The leg to the waypoint is trim b's speed along the new heading.
    The vehicle starts at the velocity of trim ``start_letter`` (the thesis's leading
    letter; ``e`` is at rest).
    """
    if start_letter not in trims:
        raise PlanError(f"start speed '{start_letter}' is not a trim letter a-i")
    if trim_duration <= 0:
        raise PlanError(f"trim duration must be positive, got {trim_duration}")
    pose = np.asarray(start, dtype=float)
    maneuvers: list[Maneuver] = []
    for i, item in enumerate(items):
        if item.letter == "w":
            target = item.waypoint if item.waypoint is not None else goal
            if target is None:
                raise PlanError("plan has a bare 'w' but the scenario has no goal")
            wp = np.array(target, dtype=float)
            prev = items[i - 1] if i > 0 else None
            if not (prev is not None and prev.letter != "w" and prev.duration is None):
                align = _auto_align(pose, wp, trims)
                if align is not None:
                    maneuvers.append(align)
                    pose = align.end
            leg = _straight_leg(pose, wp, trims["b"])
            maneuvers.append(leg)
            pose = leg.end
            continue
        nxt = items[i + 1] if i + 1 < len(items) else None
        if item.duration is None and nxt is not None and nxt.letter == "w":
            target = nxt.waypoint if nxt.waypoint is not None else goal
            if target is None:
                raise PlanError("plan has a bare 'w' but the scenario has no goal")
            m = _align_with(item.letter, pose, np.array(target, dtype=float), trims)
        else:
            duration = trim_duration if item.duration is None else item.duration
            if not (duration > 0 and math.isfinite(duration)):
                raise PlanError(f"maneuver {item.letter}: duration must be positive")
            trim = trims[item.letter]
            m = Maneuver(item.letter, trim.nu, trim.tau, float(duration), pose)
        if m.duration > 0:
            maneuvers.append(m)
            pose = m.end
    if not maneuvers:
        raise PlanError("plan has no maneuvers")
    nu0 = trims[start_letter].nu
    return Plan(np.asarray(start, dtype=float), start_letter, nu0, tuple(maneuvers))


def _align_with(
    letter: str, pose: np.ndarray, wp: np.ndarray, trims: dict[str, Trim]
) -> Maneuver:
    """The alignment trim ``letter`` (falling back to turning in place) toward wp."""
    if letter not in TURN_IN_PLACE:
        raise PlanError(f"'{letter}' before a waypoint must be a turn (a, c, d or f)")
    for candidate in dict.fromkeys((letter, TURN_IN_PLACE[letter])):
        t = align_time(pose, trims[candidate].nu, wp)
        if t is not None:
            trim = trims[candidate]
            return Maneuver(candidate, trim.nu, trim.tau, t, pose, align=True)
    raise PlanError(f"waypoint {tuple(wp)} cannot be lined up with trim {letter}")


def _auto_align(pose: np.ndarray, wp: np.ndarray, trims: dict[str, Trim]) -> Maneuver | None:
    """The quickest forward-turn alignment, else the quickest turn in place, else None if
    the vehicle already points at the waypoint."""
    turns = {x: _Turn(pose, trims[x].nu) for x in AUTO_ALIGN}
    found = _alignment(pose, float(wp[0]), float(wp[1]), turns)
    if found is None:
        return None
    x, t = found
    return Maneuver(x, trims[x].nu, trims[x].tau, t, pose, align=True)


AUTO_ALIGN = ("a", "c", "d", "f")
"""The alignment trims a bare waypoint may get: forward turns first, then turns in place."""


def _alignment(pose: np.ndarray, wx: float, wy: float, turns: dict[str, _Turn]
               ) -> tuple[str, float] | None:
    """``_auto_align``'s trim letter and duration, or None."""
    dX, dY = wx - float(pose[0]), wy - float(pose[1])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ahead, side = c * dX + s * dY, -s * dX + c * dY
    if ahead > 0 and abs(math.atan2(side, ahead)) < 1e-6:
        return None
    for group in (("a", "c"), ("d", "f")):
        options = [(turns[x].time_to(wx, wy), x) for x in group]
        options = [(t, x) for t, x in options if t is not None]
        if options:
            t, x = min(options)
            return x, t
    raise PlanError(f"waypoint {(wx, wy)} cannot be lined up from pose {tuple(pose)}")


def _straight_leg(pose: np.ndarray, wp: np.ndarray, trim_b: Trim) -> Maneuver:
    """The leg 'w': trim b's velocity along the current heading up to the waypoint."""
    duration = _leg_time(pose, float(wp[0]), float(wp[1]), trim_b)
    return Maneuver("w", trim_b.nu, trim_b.tau, duration, pose, waypoint=(wp[0], wp[1]))


def _leg_time(pose: np.ndarray | tuple, wx: float, wy: float, trim_b: Trim) -> float:
    """Duration of the leg 'w' from pose to the waypoint (wx, wy) straight ahead."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ahead = c * (wx - pose[0]) + s * (wy - pose[1])
    if ahead <= 1e-9:
        raise PlanError(f"waypoint {(wx, wy)} is not ahead of the vehicle")
    return ahead / trim_b.nu[0]
