"""The planner's compiled maneuver arithmetic: the motion group for one time (3.20) and the
waypoint approaches of 3.4.2 (alignment trim and leg) for many waypoints at once.

Apart from ``algorithms.maneuvers`` so that importing maneuvers and plans (the control loop,
the learner, the ground links) does not import numba; only the planner's process loads it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from algorithms.maneuvers import AUTO_ALIGN, Maneuver, Trim, _Turn


@njit(cache=True)
def displacement(nu: np.ndarray, t: float) -> tuple[float, float, float]:
    """``motion_group(nu, t)`` for one scalar t, in plain floats (3.20); compiled, for the
    compiled sweeps and flows as much as for Python."""
    u, v, r = nu[0], nu[1], nu[2]
    rt = r * t
    if abs(r) < 1e-12:
        return u * t, v * t, rt
    sr, cr = math.sin(rt), math.cos(rt)
    return (u * sr + v * (cr - 1.0)) / r, (u * (1.0 - cr) + v * sr) / r, rt


class Approach(NamedTuple):
    """What ``build_plan([PlanItem("w", waypoint=waypoint)], start, trims)`` makes, before
    its maneuvers are built: the alignment trim (None when already pointing at the
    waypoint) and its duration, then the leg's start pose, duration and end pose."""

    waypoint: tuple[float, float]
    align: str | None
    align_time: float
    leg_start: tuple[float, float, float]
    leg_time: float
    end: tuple[float, float, float]

    def maneuvers(self, start: np.ndarray, trims: dict[str, Trim]) -> tuple[Maneuver, ...]:
        """The approach's maneuvers from ``start``, equal to ``build_plan``'s."""
        b = trims["b"]
        if self.align is None:
            return (Maneuver("w", b.nu, b.tau, self.leg_time, start, waypoint=self.waypoint),)
        trim = trims[self.align]
        return (Maneuver(self.align, trim.nu, trim.tau, self.align_time, start, align=True),
                Maneuver("w", b.nu, b.tau, self.leg_time, np.array(self.leg_start),
                         waypoint=self.waypoint))


def approaches(start: np.ndarray, waypoints: np.ndarray, trims: dict[str, Trim]
               ) -> list[Approach | None]:
    """The approach of ``build_plan`` to each waypoint (n, 2) from one start pose, None where
    it raises PlanError (the same maneuvers, to rounding): the alignment of 3.4.2 with
    each turn's centre and radius computed once for all waypoints, the rest compiled
    (``_approaches``) but for the distances to the turns' centres (``math.hypot``, whose
    compiled twin rounds differently and could flip a near-tie), and no Maneuver built."""
    X, Y, psi = map(float, start)
    turns = [_Turn(start, trims[x].nu) for x in AUTO_ALIGN]
    turn = np.array([(t.cx, t.cy, t.k_num, t.ahead, t.psi, t.sign, t.abs_r) for t in turns])
    xy = waypoints.tolist()
    dist = np.array([[math.hypot(wx - t.cx, wy - t.cy) for wx, wy in xy] for t in turns])
    nus = np.array([trims[x].nu for x in (*AUTO_ALIGN, "b")], dtype=float)
    letter = np.empty(len(xy), dtype=np.int64)
    found = np.empty((len(xy), 8))
    _approaches(X, Y, psi, np.asarray(waypoints, dtype=float), turn, dist, nus, letter, found)
    out: list[Approach | None] = []
    for waypoint, k, (t, lx, ly, lpsi, leg_time, ex, ey, epsi) in zip(
            waypoints, letter.tolist(), found.tolist(), strict=True):
        out.append(None if k == FAILED else Approach(
            (waypoint[0], waypoint[1]), None if k == ALIGNED else AUTO_ALIGN[k], t,
            (lx, ly, lpsi), leg_time, (ex, ey, epsi)))
    return out


ALIGNED, FAILED = -1, -2
"""``_approaches``'s letter for a waypoint already straight ahead, and for no approach."""


@njit(cache=True)
def _approaches(X: float, Y: float, psi: float, waypoints: np.ndarray, turn: np.ndarray,
                dist: np.ndarray, nus: np.ndarray, letter: np.ndarray, found: np.ndarray
                ) -> None:
    """``approaches`` from (X, Y, psi) with the ``_Turn`` quantities (4, 7) of trims a, c, d,
    f and their distances (4, n) to the waypoints; nus (5, 3) the velocities of a, c, d,
    f and b. Per waypoint: the index of the alignment trim in AUTO_ALIGN (or ALIGNED or
    FAILED) into letter, and its duration, the leg's start, the leg's duration and its end
    into found (n, 8): the operations of ``_alignment``, ``_Turn.time_to``, ``_leg_time``
    and ``displacement``, in the same order."""
    c, s = math.cos(psi), math.sin(psi)
    for i in range(len(waypoints)):
        wx, wy = waypoints[i, 0], waypoints[i, 1]
        dX, dY = wx - X, wy - Y
        ahead, side = c * dX + s * dY, -s * dX + c * dY
        k, t = FAILED, 0.0
        if ahead > 0 and abs(math.atan2(side, ahead)) < 1e-6:
            k, lx, ly, lpsi, lc, ls = ALIGNED, X, Y, psi, c, s
        else:
            for first in (0, 2):  # forward turns a, c, then turns in place d, f
                t0 = _time_to(turn[first], dist[first, i], wx, wy)
                t1 = _time_to(turn[first + 1], dist[first + 1, i], wx, wy)
                if not (math.isnan(t0) and math.isnan(t1)):
                    k, t = (first, t0) if math.isnan(t1) or t0 <= t1 else (first + 1, t1)
                    break
            if k == FAILED:
                letter[i] = FAILED
                continue
            lx, ly, lpsi = _after(X, Y, psi, c, s, nus[k], t)
            lc, ls = math.cos(lpsi), math.sin(lpsi)
        leg_ahead = lc * (wx - lx) + ls * (wy - ly)
        if leg_ahead <= 1e-9:
            letter[i] = FAILED
            continue
        leg_time = leg_ahead / nus[4, 0]
        ex, ey, epsi = _after(lx, ly, lpsi, lc, ls, nus[4], leg_time)
        letter[i] = k
        row = found[i]
        row[0], row[1], row[2], row[3] = t, lx, ly, lpsi
        row[4], row[5], row[6], row[7] = leg_time, ex, ey, epsi


@njit(cache=True)
def _time_to(turn: np.ndarray, D: float, wx: float, wy: float) -> float:
    """``_Turn.time_to`` from its quantities and the distance D to the turn's centre; nan
    for None."""
    cx, cy, k_num, ahead = turn[0], turn[1], turn[2], turn[3]
    psi0, sign, abs_r = turn[4], turn[5], turn[6]
    phi = math.atan2(wy - cy, wx - cx)
    if D < 1e-9:
        return math.nan
    k = k_num / D
    if abs(k) > 1.0:
        return math.nan
    best = math.nan
    for delta in (math.asin(k), math.pi - math.asin(k)):
        psi = phi - delta
        if D * math.cos(delta) - ahead <= 1e-9:
            continue  # the waypoint would be behind the vehicle
        t = ((psi - psi0) * sign) % (2.0 * math.pi) / abs_r
        if math.isnan(best) or t < best:
            best = t
    return best


@njit(cache=True)
def _after(X: float, Y: float, psi: float, c: float, s: float, nu: np.ndarray, t: float
           ) -> tuple[float, float, float]:
    """``compose((X, Y, psi), motion_group(nu, t))`` for one scalar t, with c, s the cosine
    and sine of psi: the operations of ``displacement``."""
    dx, dy, rt = displacement(nu, t)
    return X + c * dx - s * dy, Y + s * dx + c * dy, psi + rt
