"""The A* heuristic of 3.8.2 and the waypoint library of Algorithm 8 (step 4).

Obstacles are expanded by half the hull's width (a round buffer whose polygon is inscribed
in the true offset curve, so no path it allows is shorter than a real one); the corners of
the expanded obstacles, the waypoints and the goal are the nodes of a visibility graph whose
edges cost length / U, scaled by cw for edges that end at a waypoint or the goal (3.146).
scipy's Dijkstra gives every node's cost to the goal once; online, the plan's end is joined
to every node it sees, h = min_n (C_n + c_n) (3.149), less the goal tolerance.
``Heuristic.bound`` adds, for the planner's queue order (not in the thesis), an estimate
that charges the narrow passages a route to the goal crosses (``Passages``).
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from numba import njit
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Polygon

from algorithms.obstacles import ObstacleMap


def corner_waypoints(
    obstacles: ObstacleMap, offset: float, clearance: float
) -> np.ndarray:
    """Waypoints off every convex corner of every obstacle, offset by ``offset`` in X and in
    Y away from the obstacle (3.8); those closer than ``clearance`` to an obstacle dropped."""
    points = []
    for poly in obstacles.polygons:
        ring = np.asarray(shapely.geometry.polygon.orient(poly, 1.0).exterior.coords)[:-1]
        prev, nxt = np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0)
        e1, e2 = ring - prev, nxt - ring
        convex = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 1e-12
        # outward normals of the two edges (counter-clockwise ring: normal = (dy, -dx))
        n1 = np.stack([e1[:, 1], -e1[:, 0]], -1) / np.linalg.norm(e1, axis=1)[:, None]
        n2 = np.stack([e2[:, 1], -e2[:, 0]], -1) / np.linalg.norm(e2, axis=1)[:, None]
        bisector = n1 + n2
        sign = np.where(np.abs(bisector) > 1e-9, np.sign(bisector), 0.0)
        points.append(ring[convex] + offset * sign[convex])
    if not points:
        return np.zeros((0, 2))
    pts = np.concatenate(points)
    dist, _ = obstacles.nearest(pts)
    return pts[dist.min(axis=1) >= clearance]


CLEAR, TOUCHING, UNSURE = 0, 1, 2
"""What ``ConvexPieces`` finds of a segment: apart from the geometry, touching it, or unsure."""


class ConvexPieces:
    """Which segments from many points to a few fixed targets touch a polygonal geometry, in
    numpy, shapely deciding only what the arithmetic leaves unsure: the answers of
    ``shapely.intersects(segment, geometry)``.

    The geometry is cut into convex pieces K with its own vertices (``_convex_pieces``); a
    part it cannot cut is one piece, its convex hull, which can only show a segment clear.
    A segment touches the geometry when it touches a piece. Seen from a target t outside K, the
    wedge from t spanned by K ends at K's two tangent vertices; the segment from p to t
    touches K exactly when p is in the wedge and beyond the chord joining them, or in K
    (then on K's side of every edge facing t). Each signed distance decides with a margin
    of 1e-9 of the coordinates' size, far above its rounding; a value within the margin
    leaves the segment unsure, and so does a target within the margin of an edge's line.
    """

    def __init__(self, geometry: shapely.Geometry) -> None:
        self.geometry = geometry
        self.pieces: list[np.ndarray] = []
        convex: list[bool] = []
        for part in shapely.get_parts(shapely.remove_repeated_points(geometry)):
            if part.is_empty:
                continue
            cut = _convex_pieces(part)
            self.pieces += [_ccw_ring(part.convex_hull)] if cut is None else cut
            convex += [False] if cut is None else [True] * len(cut)
        self.convex = np.array(convex, dtype=bool)
        self.margin = 1e-9 * max([1.0] + [float(np.abs(r).max()) for r in self.pieces])
        # the rings padded to one length by repeating their last vertex, with the next and
        # previous vertex of each, and each edge's outward unit normal and offset (zero on
        # the padding)
        count = np.array([len(r) for r in self.pieces], dtype=int)
        size = int(count.max(initial=3))
        edge_no = np.arange(size)
        self.count, self.real = count, edge_no < count[:, None]  # (k, e)
        self.ring = np.array([np.concatenate([r, np.repeat(r[-1:], size - len(r), axis=0)])
                              for r in self.pieces]).reshape(-1, size, 2)
        self.nxt = np.where(self.real, (edge_no + 1) % np.maximum(count, 1)[:, None], edge_no)
        self.prev = np.where(self.real, (edge_no - 1) % np.maximum(count, 1)[:, None], edge_no)
        edge = self.ring[np.arange(len(count))[:, None], self.nxt] - self.ring
        length = np.where(self.real, np.hypot(edge[..., 0], edge[..., 1]), 1.0)
        self.normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1) / length[..., None]
        self.offset = (self.normal * self.ring).sum(axis=-1)

    def shadows(self, targets: np.ndarray) -> np.ndarray:
        """The signed-distance lines (l, m, k, 3) = (a, b, c), value a x + b y + c, that
        ``segments`` tests for each of m targets and k pieces, positive toward K: the
        wedge's two sides, the chord, then the edges facing t (padding: c = inf); a target
        near a piece's edge lines gets lines that always leave it unsure, one inside it
        lines that always touch."""
        count, real, ring, nxt, prev = self.count, self.real, self.ring, self.nxt, self.prev
        normal, offset, margin = self.normal, self.offset, self.margin
        k_no = np.arange(len(count))
        out_of = np.einsum("md,ked->mke", targets, normal) - offset  # > 0: faces the target
        facing = (out_of > 0) & real
        starts = facing & ~facing[:, k_no[:, None], prev]
        faces = facing.sum(axis=-1)  # (m, k)
        first = starts.argmax(axis=-1)
        last = (facing & ~facing[:, k_no[:, None], nxt]).argmax(axis=-1)
        ends = ring[k_no, first], ring[k_no, nxt[k_no, last]]  # the tangent vertices
        t = np.broadcast_to(targets[:, None], ends[0].shape)
        wedge0, ok0 = _lines(t, ends[0], ends[1], margin)
        wedge1, ok1 = _lines(t, ends[1], ends[0], margin)
        chord, ok2 = _lines(ends[0], ends[1], t, margin)
        ok = (ok0 & ok1 & ok2 & (starts.sum(axis=-1) == 1) & (faces < count)
              & ~np.any((np.abs(out_of) <= margin) & real, axis=-1))  # else unsure
        inside = np.all((out_of < -margin) | ~real, axis=-1)  # always touching
        chain_len = max(1, int(faces[ok].max(initial=0)))
        lines = np.zeros((3 + chain_len, *ok.shape, 3))
        lines[0], lines[1], lines[2] = wedge0, wedge1, -chord  # the chord: + away from t
        step = np.arange(chain_len)[:, None, None]
        chain = (first + step) % count  # (c, m, k)
        on = step < faces
        k_all = np.broadcast_to(k_no, chain.shape)
        lines[3:, ..., 0] = np.where(on, -normal[k_all, chain, 0], 0.0)
        lines[3:, ..., 1] = np.where(on, -normal[k_all, chain, 1], 0.0)
        lines[3:, ..., 2] = np.where(on, offset[k_all, chain], np.inf)
        lines[:4, ~ok] = 0.0
        lines[4:, ~ok] = 0.0, 0.0, np.inf
        lines[:, inside] = 0.0, 0.0, np.inf
        return lines

    def segments(self, points: np.ndarray, lines: np.ndarray) -> np.ndarray:
        """CLEAR, TOUCHING or UNSURE (n, m) for the segment from each point (n, 2) to each
        target whose ``shadows`` are lines."""
        out = np.empty((len(points), lines.shape[1]), dtype=np.int8)
        _segments(np.ascontiguousarray(points, dtype=float), lines, self.convex, self.margin,
                  out)
        return out


@njit(cache=True)
def _segments(points: np.ndarray, lines: np.ndarray, convex: np.ndarray, margin: float,
              out: np.ndarray) -> None:
    """``ConvexPieces.segments`` into out (n, m)."""
    for i in range(points.shape[0]):
        for j in range(lines.shape[1]):
            out[i, j] = _segment(points[i, 0], points[i, 1], lines[:, j], convex, margin)


@njit(cache=True)
def _segment(x: float, y: float, lines: np.ndarray, convex: np.ndarray, margin: float
             ) -> int:
    """CLEAR, TOUCHING or UNSURE for the segment from (x, y) to the target whose shadows
    behind the pieces are lines (l, k, 3)."""
    status = CLEAR
    for k in range(lines.shape[1]):
        a = lines[:, k]
        wedge = min(a[0, 0] * x + a[0, 1] * y + a[0, 2], a[1, 0] * x + a[1, 1] * y + a[1, 2])
        chord = a[2, 0] * x + a[2, 1] * y + a[2, 2]
        inside = math.inf
        for q in range(3, len(a)):
            inside = min(inside, a[q, 0] * x + a[q, 1] * y + a[q, 2])
        if wedge > margin and (chord > margin or inside > margin) and convex[k]:
            return TOUCHING
        if not (wedge < -margin or (chord < -margin and inside < -margin)):
            status = UNSURE
    return status


@njit(cache=True)
def _first_seen(points: np.ndarray, nodes: np.ndarray, cost: np.ndarray, U: float,
                discount: np.ndarray, lines: np.ndarray, convex: np.ndarray, margin: float,
                known: np.ndarray, total: np.ndarray, ask: np.ndarray) -> None:
    """``Heuristic.__call__``'s min before the tolerance into total (n,): per point the
    bound c_n + C_n (c_n = distance / U x discount, with the operations of numpy's norm) of
    its first node in increasing bound whose segment is clear, by ``known`` (n, m) where
    shapely has answered (-1 where not), else by the shadows; ask (n,) the node whose unsure
    segment comes first, -1 where none does (then total is final)."""
    for i in range(points.shape[0]):
        x, y = points[i, 0], points[i, 1]
        bound = np.empty(len(nodes))
        for j in range(len(nodes)):
            dx, dy = x - nodes[j, 0], y - nodes[j, 1]
            bound[j] = math.sqrt(dx * dx + dy * dy) / U * discount[j] + cost[j]
        total[i], ask[i] = math.inf, -1
        for j in np.argsort(bound):
            seen = known[i, j] if known[i, j] >= 0 else _segment(x, y, lines[:, j], convex,
                                                                 margin)
            if seen == CLEAR:
                total[i] = bound[j]
                break
            if seen == UNSURE:
                ask[i] = j
                break


def _lines(p: np.ndarray, q: np.ndarray, towards: np.ndarray, margin: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """The unit lines (n, 3) = (a, b, c) through points p and q (n, 2), positive on the side
    of ``towards``, and whether ``towards`` is clearly off each."""
    a, b = q[..., 1] - p[..., 1], p[..., 0] - q[..., 0]
    norm = np.hypot(a, b)
    norm[norm == 0.0] = np.inf
    a, b = a / norm, b / norm
    c = -(a * p[..., 0] + b * p[..., 1])
    side = a * towards[..., 0] + b * towards[..., 1] + c
    return np.stack([a, b, c], axis=-1) * np.where(side > 0, 1.0, -1.0)[..., None], (
        np.abs(side) > margin)


def _ccw_ring(polygon: Polygon) -> np.ndarray:
    """The exterior vertices (n, 2) of a polygon, counter-clockwise, not closed."""
    return np.asarray(shapely.geometry.polygon.orient(polygon, 1.0).exterior.coords)[:-1]


def _turns(ring: np.ndarray) -> np.ndarray:
    """The cross product of the edges into and out of each vertex of a ring (>= 0 convex)."""
    e1, e2 = ring - np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0) - ring
    return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]


def _convex_pieces(part: Polygon) -> list[np.ndarray] | None:
    """A polygon without holes as convex polygons (ccw rings) with its own vertices: itself
    when convex, else the Delaunay triangles of its vertices that lie inside it, merged
    across their shared edges wherever the merge stays convex (Hertel and Mehlhorn); None
    unless those triangles tile it exactly (each of its edges a triangle edge, every other
    triangle edge shared by two)."""
    ring = _ccw_ring(part)
    if part.interiors:
        return None
    if np.all(_turns(ring) >= 0):
        return [ring]
    tris = shapely.get_coordinates(shapely.delaunay_triangles(part)).reshape(-1, 4, 2)[:, :3]
    tris = tris[shapely.contains_xy(part, *tris.mean(axis=1).T)]
    e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    index = {v: i for i, v in enumerate(map(tuple, ring.tolist()))}
    try:
        pieces = [[index[v] for v in map(tuple, t)] for t in tris.tolist()]
    except KeyError:
        return None  # a triangle corner that is not a vertex
    if np.any(area == 0):
        return None
    pieces = [p if a > 0 else p[::-1] for p, a in zip(pieces, area.tolist(), strict=True)]
    owner = {(p[i - 1], p[i]): k for k, p in enumerate(pieces) for i in range(3)}
    boundary = {(i, (i + 1) % len(ring)) for i in range(len(ring))}
    if not (boundary <= owner.keys()
            and all(e[::-1] in owner for e in owner.keys() - boundary)):
        return None
    xy = ring.tolist()

    def convex_at(prev: int, v: int, nxt: int) -> bool:
        (x0, y0), (x1, y1), (x2, y2) = xy[prev], xy[v], xy[nxt]
        return (x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1) >= 0

    for a, b in [e for e in owner if e not in boundary and e[0] < e[1]]:
        ka, kb = owner[a, b], owner[b, a]
        pa, pb = pieces[ka], pieces[kb]
        ia, ib = pa.index(b), pb.index(a)
        side_a, side_b = pa[ia:] + pa[:ia], pb[ib:] + pb[:ib]  # b .. a and a .. b
        if convex_at(side_a[-2], a, side_b[1]) and convex_at(side_b[-2], b, side_a[1]):
            merged = side_a + side_b[1:-1]
            pieces[ka], pieces[kb] = merged, []
            owner.update({(merged[i - 1], merged[i]): ka for i in range(len(merged))})
    return [ring[p] for p in pieces if p]


@dataclass(frozen=True)
class Heuristic:
    """Cost-to-go lower bound h of (3.149) over a visibility graph precomputed once."""

    obstacles: ObstacleMap
    half_width: float
    waypoints: np.ndarray
    goal: tuple[float, float]
    goal_tolerance: float
    U: float
    cw: float = 1.0
    passages: Passages | None = None
    """The narrow passages whose risk ``bound`` estimates; None: time alone."""

    @cached_property
    def grown(self) -> shapely.Geometry:
        """The obstacles grown by half the hull width: the visibility graph's corners."""
        grown = [p.buffer(self.half_width, quad_segs=2) for p in self.obstacles.polygons]
        return shapely.union_all(grown) if grown else Polygon()

    @cached_property
    def expanded(self) -> shapely.Geometry:
        """``grown`` slightly shrunk, for the visibility tests: a segment that ends on a
        grown corner or runs along a grown edge stays visible."""
        geom = self.grown.buffer(-1e-7) if not self.grown.is_empty else Polygon()
        shapely.prepare(geom)
        return geom

    @cached_property
    def _pieces(self) -> ConvexPieces:
        return ConvexPieces(self.expanded)

    @cached_property
    def nodes(self) -> np.ndarray:
        """Grown corners (of every ring: a hole in the grown obstacles is free water), then
        waypoints, then the goal (last). Taken from ``grown``, not from the shrunk
        ``expanded``: a corner on the shrunk boundary is touched by every segment to it, so
        no corner was ever visible and h ran through the waypoints alone, which sit farther
        out than the grown corners (h above the cost of a real plan)."""
        corners = [np.asarray(ring.coords)[:-1]
                   for g in shapely.get_parts(self.grown)
                   for ring in (g.exterior, *g.interiors)] if not self.grown.is_empty else []
        parts = [*corners, self.waypoints, np.array([self.goal])]
        return np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in parts])

    @cached_property
    def _discounted(self) -> np.ndarray:
        """Per node: cw for waypoints and the goal, 1 for corners."""
        n_wp = len(self.waypoints) + 1
        out = np.ones(len(self.nodes))
        out[len(out) - n_wp:] = self.cw
        return out

    def visible(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n, m) whether the segment from each point to each target avoids the expanded
        obstacles. A segment with an end on a vertex of them touches them (the corner
        nodes are such vertices); ``ConvexPieces`` decides the others, shapely those it
        leaves unsure."""
        corner = set(map(tuple, shapely.get_coordinates(self.expanded).tolist()))
        p_free = np.array([p not in corner for p in map(tuple, points.tolist())], dtype=bool)
        t_free = np.array([t not in corner for t in map(tuple, targets.tolist())], dtype=bool)
        free_p, free_t = points[p_free], targets[t_free]
        status = self._pieces.segments(free_p, self._pieces.shadows(free_t))
        i, j = np.nonzero(status == UNSURE)
        lines = shapely.linestrings(np.stack([free_p[i], free_t[j]], axis=1))
        status[i, j] = np.where(shapely.intersects(lines, self.expanded), TOUCHING, CLEAR)
        out = np.zeros((len(points), len(targets)), dtype=bool)
        out[np.ix_(p_free, t_free)] = status == CLEAR
        return out

    @cached_property
    def _graph(self) -> tuple[np.ndarray, np.ndarray]:
        """The visibility graph: whether node i sees node j (n, n), and the cost of the
        edge i -> j (length / U, times cw into a waypoint or the goal)."""
        P = self.nodes
        vis = self.visible(P, P)
        np.fill_diagonal(vis, False)
        length = np.linalg.norm(P[:, None] - P[None], axis=-1)
        return vis, np.where(vis, length / self.U * self._discounted[None, :], 0.0)

    @cached_property
    def cost_to_goal(self) -> np.ndarray:
        """C_n: the least cost from every node to the goal (Dijkstra, Algorithm 8 step 5)."""
        # edges i -> j; Dijkstra from the goal on the transpose gives costs to the goal
        return dijkstra(csr_matrix(self._graph[1].T), indices=len(self.nodes) - 1)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """h at plan ends (n, 2): min over visible nodes of c_n + C_n, less the tolerance.

        Only the nodes with a finite C_n can give the min: the first one visible in
        increasing c_n + C_n. ``ConvexPieces`` sorts every segment from a point to one of
        them into clear, blocked and unsure, and shapely is asked only about the unsure
        segments before a point's first clear one in that order.
        """
        points = np.ascontiguousarray(np.atleast_2d(points), dtype=float)
        reach = self._reaching
        P, C = self.nodes[reach], self.cost_to_goal[reach]
        known = np.full((len(points), len(P)), -1, dtype=np.int8)
        total, ask = np.empty(len(points)), np.empty(len(points), dtype=np.int64)
        while True:
            _first_seen(points, P, C, float(self.U), self._discounted[reach],
                        self._reaching_shadows, self._pieces.convex, self._pieces.margin,
                        known, total, ask)
            asked = np.flatnonzero(ask >= 0)
            if asked.size == 0:
                break
            lines = shapely.linestrings(np.stack([points[asked], P[ask[asked]]], axis=1))
            known[asked, ask[asked]] = np.where(shapely.intersects(lines, self.expanded),
                                                TOUCHING, CLEAR)
        return np.maximum(total - self.goal_tolerance / self.U, 0.0)

    @cached_property
    def _reaching(self) -> np.ndarray:
        """The nodes with a finite cost to the goal."""
        return np.flatnonzero(np.isfinite(self.cost_to_goal))

    @cached_property
    def _reaching_shadows(self) -> np.ndarray:
        return self._pieces.shadows(self.nodes[self._reaching])

    def bound(self, points: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For plans that have spent T (cost time) when they reach the points (n, 2): an
        estimate G of T_final / P(no hit after here), the least over visibility-graph
        routes to the goal of (T + time to go) / prod (1 - q_k) over the passages k the
        route crosses (``Passages``, each counted once); and h of ``__call__``. G is at
        least T + h, and T + h without passages; (T + h) / (1 - Phit so far) is a lower
        bound of the final cost, G / (1 - Phit so far) only as good as the q_k are."""
        points = np.ascontiguousarray(np.atleast_2d(points), dtype=float)
        T = np.ascontiguousarray(np.broadcast_to(np.asarray(T, float), len(points)))
        if self.passages is None or not len(self.passages.log_clear):
            h = self(points)
            return T + h, h
        reach = self._reaching
        P = self.nodes[reach]
        lab_T, lab_mask, lab_count = self._labels
        known = np.full((len(points), len(P)), -1, dtype=np.int8)
        total, h = np.empty(len(points)), np.empty(len(points))
        todo = np.arange(len(points))
        while todo.size:  # the points whose last run asked shapely about a segment
            G, hh, ask = (np.empty(todo.size), np.empty(todo.size),
                          np.empty(todo.size, dtype=np.int64))
            sub = np.ascontiguousarray(known[todo])
            _route_bound(points[todo], T[todo], P, self.cost_to_goal[reach], float(self.U),
                         self._discounted[reach], self._reaching_shadows, self._pieces.convex,
                         self._pieces.margin, sub, lab_T[reach], lab_mask[reach],
                         lab_count[reach], self.passages.segments, self.passages.log_clear,
                         self.goal_tolerance / self.U, G, hh, ask)
            total[todo], h[todo] = G, hh
            asked = ask >= 0
            todo, ask = todo[asked], ask[asked]
            lines = shapely.linestrings(np.stack([points[todo], P[ask]], axis=1))
            known[todo, ask] = np.where(shapely.intersects(lines, self.expanded), TOUCHING,
                                        CLEAR)
        return total, h

    @cached_property
    def _labels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per node, the routes to the goal none of which is both faster and through a
        subset of another's passages: their cost (n, MAX_LABELS), passage bit masks and
        count (``_route_labels``)."""
        vis, weight = self._graph
        P = self.nodes
        segments = self.passages.segments
        masks = np.zeros(vis.shape, dtype=np.int64)
        i, j = np.nonzero(vis)
        masks[i, j] = _crossings(P[i], P[j], segments)
        return _route_labels(vis, weight, masks, len(P) - 1, MAX_LABELS)


MAX_LABELS = 32
"""Routes kept per visibility-graph node; a node with more keeps only its fastest time
with no passage (still a lower bound, a looser one)."""


@dataclass(frozen=True)
class Passages:
    """Narrow passages: the shortest segment (k, 4) = (ax, ay, bx, by) between two
    obstacles, which any route between them crosses, and what crossing it costs in
    survival, -log(1 - q_k) (``planner._Search.passages`` estimates q_k)."""

    segments: np.ndarray
    log_clear: np.ndarray

    @staticmethod
    def candidates(obstacles: ObstacleMap, width: float) -> list[tuple[int, int, np.ndarray]]:
        """The pairs of obstacles (a, b) with a gap between them narrower than ``width``
        and its shortest segment (ax, ay, bx, by), unless a third obstacle cuts it (then
        the passages on either side of that one are pairs of their own)."""
        polys, out = obstacles.polygons, []
        for a, b in itertools.combinations(range(len(polys)), 2):
            if not 0.0 < polys[a].distance(polys[b]) < width:
                continue
            line = shapely.shortest_line(polys[a], polys[b])
            if not any(line.intersects(p) for k, p in enumerate(polys) if k not in (a, b)):
                out.append((a, b, np.asarray(line.coords).ravel()))
        return out


def _crossings(p: np.ndarray, q: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Bit masks (n,) of the passages each segment from p to q (n, 2) crosses."""
    out = np.zeros(len(p), dtype=np.int64)
    _crossing_masks(np.ascontiguousarray(p), np.ascontiguousarray(q), segments, out)
    return out


@njit(cache=True)
def _crossing_masks(p: np.ndarray, q: np.ndarray, segments: np.ndarray, out: np.ndarray
                    ) -> None:
    for i in range(len(p)):
        out[i] = _crossed(p[i, 0], p[i, 1], q[i, 0], q[i, 1], segments)


@njit(cache=True)
def _crossed(x0: float, y0: float, x1: float, y1: float, segments: np.ndarray) -> np.int64:
    """The bit mask of the passages the segment (x0, y0)-(x1, y1) crosses: its ends on
    either side of a passage's line (an end on the line counts as the left side, so a
    route through a vertex on the line crosses once) and the passage's ends not both on
    one side of its own."""
    mask = np.int64(0)
    for k in range(len(segments)):
        ax, ay, bx, by = segments[k, 0], segments[k, 1], segments[k, 2], segments[k, 3]
        s0 = (bx - ax) * (y0 - ay) - (by - ay) * (x0 - ax)
        s1 = (bx - ax) * (y1 - ay) - (by - ay) * (x1 - ax)
        if (s0 < 0.0) == (s1 < 0.0):
            continue
        t0 = (x1 - x0) * (ay - y0) - (y1 - y0) * (ax - x0)
        t1 = (x1 - x0) * (by - y0) - (y1 - y0) * (bx - x0)
        if (t0 > 0.0 and t1 > 0.0) or (t0 < 0.0 and t1 < 0.0):
            continue
        mask |= np.int64(1) << np.int64(k)
    return mask


@njit(cache=True)
def _route_labels(vis: np.ndarray, weight: np.ndarray, masks: np.ndarray, goal: int,
                  cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multi-objective Dijkstra from the goal over the visibility graph: per node the
    routes to the goal (cost, passages crossed) that no other beats in both: a route is
    kept unless one kept at its node costs no more through a subset of its passages. A
    node that would keep more than ``cap`` keeps only its
    fastest with no passage."""
    n = len(vis)
    lab_T = np.full((n, cap), np.inf)
    lab_mask = np.zeros((n, cap), dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    full = np.zeros(n, dtype=np.bool_)
    heap = [(0.0, goal, np.int64(0))]
    while heap:
        T, j, mask = heapq.heappop(heap)
        if full[j]:
            continue
        kept = False
        for k in range(count[j]):
            if lab_T[j, k] <= T and lab_mask[j, k] & ~mask == 0:
                kept = True
                break
        if kept:
            continue
        if count[j] == cap:  # its fastest route, as if through no passage
            full[j] = True
            lab_T[j, 0] = lab_T[j, :cap].min()
            count[j] = 1
            lab_mask[j, 0] = 0
            for i in range(n):
                if vis[i, j]:
                    heapq.heappush(heap, (lab_T[j, 0] + weight[i, j], i, masks[i, j]))
            continue
        lab_T[j, count[j]], lab_mask[j, count[j]] = T, mask
        count[j] += 1
        for i in range(n):
            if vis[i, j]:
                heapq.heappush(heap, (T + weight[i, j], i, mask | masks[i, j]))
    return lab_T, lab_mask, count


@njit(cache=True)
def _route_bound(points: np.ndarray, T0: np.ndarray, nodes: np.ndarray, cost: np.ndarray,
                 U: float, discount: np.ndarray, lines: np.ndarray, convex: np.ndarray,
                 margin: float, known: np.ndarray, lab_T: np.ndarray, lab_mask: np.ndarray,
                 lab_count: np.ndarray, segments: np.ndarray, log_clear: np.ndarray,
                 tolerance: float, total: np.ndarray, h: np.ndarray, ask: np.ndarray
                 ) -> None:
    """``Heuristic.bound`` into total and h (n,): h from the first clear node in
    increasing time bound (``_first_seen``), then the nodes in increasing least estimate
    (time bound times its least risky route's factor) until that reaches the best route
    so far; ask as ``_first_seen``."""
    n_nodes = len(nodes)
    least = np.empty(n_nodes)  # each node's least passage cost over its routes
    for j in range(n_nodes):
        least[j] = math.inf
        for k in range(lab_count[j]):
            lc = 0.0
            for b in range(len(log_clear)):
                if lab_mask[j, k] >> b & 1:
                    lc += log_clear[b]
            least[j] = min(least[j], lc)
    seen = np.empty(n_nodes, dtype=np.int64)
    for i in range(points.shape[0]):
        x, y = points[i, 0], points[i, 1]
        bound = np.empty(n_nodes)
        edge = np.empty(n_nodes)
        estimate = np.empty(n_nodes)
        for j in range(n_nodes):
            dx, dy = x - nodes[j, 0], y - nodes[j, 1]
            edge[j] = math.sqrt(dx * dx + dy * dy) / U * discount[j]
            bound[j] = edge[j] + cost[j]
            estimate[j] = (T0[i] + max(bound[j] - tolerance, 0.0)) * math.exp(least[j])
            seen[j] = known[i, j]
        best, ask[i], h[i], total[i] = math.inf, -1, math.inf, math.inf
        for j in np.argsort(bound):
            if seen[j] < 0:
                seen[j] = _segment(x, y, lines[:, j], convex, margin)
            if seen[j] == UNSURE:
                ask[i] = j
                break
            if seen[j] == CLEAR:
                h[i] = max(bound[j] - tolerance, 0.0)
                break
        if ask[i] >= 0:
            continue
        for j in np.argsort(estimate):
            if estimate[j] >= best:
                break
            if seen[j] < 0:
                seen[j] = _segment(x, y, lines[:, j], convex, margin)
            if seen[j] == UNSURE:
                ask[i] = j
                break
            if seen[j] == TOUCHING:
                continue
            crossed = _crossed(x, y, nodes[j, 0], nodes[j, 1], segments)
            for k in range(lab_count[j]):
                mask = lab_mask[j, k] | crossed
                lc = 0.0
                for b in range(len(log_clear)):
                    if mask >> b & 1:
                        lc += log_clear[b]
                best = min(best, (T0[i] + max(edge[j] + lab_T[j, k] - tolerance, 0.0))
                           * math.exp(lc))
        total[i] = best
