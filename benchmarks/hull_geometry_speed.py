"""Gate geometry per hull pose: shapely (as algorithms.collision queries it today) against
the compiled ``hull_nearest`` + ``point_nearest`` (algorithms.hull_geometry).

For 2,000 random hull poses over the islands_current scenario's obstacles, the shapely path
builds the hull polygon and its 4 corner points and asks ``shapely.shortest_line`` of the 5
geometries against the prepared obstacles, one call per pose as the gates do (plus reading
the coordinates out, as ``ObstacleMap.nearest_points`` does). The compiled path is one
``hull_nearest`` and 4 ``point_nearest`` calls per pose, timed both called from Python (each
call pays numba's dispatch) and from inside an njit loop (what the compiled leg kernel
pays). The first call compiles (or loads numba's cache); it is timed separately, and the
best of ``--repeat`` runs is reported:

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/hull_geometry_speed.py [--repeat N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import shapely
from numba import njit

from algorithms.hull_geometry import ObstacleEdges, hull_nearest, point_nearest
from algorithms.obstacles import Footprint
from algorithms.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
POSES = 2000


@njit(cache=True)
def _compiled_loop(corners: np.ndarray, edges: np.ndarray, starts: np.ndarray,
                   dist: np.ndarray, p: np.ndarray, q: np.ndarray) -> None:
    """All poses' hull and corner queries inside nopython (outputs overwritten per pose)."""
    for j in range(corners.shape[0]):
        hull_nearest(corners[j], edges, starts, dist[j, 0], p[j], q[j, 0])
        for a in range(4):
            point_nearest(corners[j, a, 0], corners[j, a, 1], edges, starts, dist[j, a + 1],
                          q[j, a + 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs; the fastest is kept")
    args = parser.parse_args()

    sc = load_scenario(str(ROOT / "scenarios" / "islands_current.toml"))
    polygons = sc.obstacles
    k = len(polygons)
    prepared = np.array(polygons, dtype=object)
    shapely.prepare(prepared)
    edges = ObstacleEdges.from_polygons(polygons)

    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(0.0, 7.0, POSES), rng.uniform(-2.0, 2.0, POSES),
                             rng.uniform(-np.pi, np.pi, POSES)])
    all_corners = Footprint().corners(poses)

    def shapely_run() -> np.ndarray:
        out = np.empty((POSES, 5, k, 2, 2))
        for j in range(POSES):
            corners = all_corners[j:j + 1]
            geoms = np.concatenate([shapely.polygons(corners), shapely.points(corners[0])])
            out[j] = shapely.get_coordinates(shapely.shortest_line(
                geoms[:, None], prepared[None, :])).reshape(5, k, 2, 2)
        return out

    dist, p, q = np.empty((POSES, 5, k)), np.empty((POSES, k, 2)), np.empty((POSES, 5, k, 2))

    def python_run() -> None:
        e, s = edges.edges, edges.starts
        for j in range(POSES):
            corners = all_corners[j]
            hull_nearest(corners, e, s, dist[j, 0], p[j], q[j, 0])
            for a in range(4):
                point_nearest(corners[a, 0], corners[a, 1], e, s, dist[j, a + 1], q[j, a + 1])

    def loop_run() -> None:
        _compiled_loop(all_corners, edges.edges, edges.starts, dist, p, q)

    t0 = time.perf_counter()
    hull_nearest(all_corners[0], edges.edges, edges.starts, dist[0, 0], p[0], q[0, 0])
    point_nearest(0.0, 0.0, edges.edges, edges.starts, dist[0, 1], q[0, 1])
    t1 = time.perf_counter()
    _compiled_loop(all_corners[:1], edges.edges, edges.starts, dist, p, q)
    t2 = time.perf_counter()
    print(f"first calls (compile or cache load): hull_nearest + point_nearest "
          f"{1e3 * (t1 - t0):.0f} ms, the njit loop {1e3 * (t2 - t1):.0f} ms")

    def best(run) -> float:
        times = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            run()
            times.append(time.perf_counter() - start)
        return 1e6 * min(times) / POSES

    t_shapely, t_python, t_loop = best(shapely_run), best(python_run), best(loop_run)

    ref = shapely_run()
    want = np.hypot(*(ref[..., 1, :] - ref[..., 0, :]).transpose(3, 0, 1, 2))
    loop_run()
    print(f"{POSES} poses x {k} obstacles ({len(edges.edges)} edges), best of {args.repeat}; "
          f"max |distance - shapely's| {np.abs(dist - want).max():.1e} m")
    print(f"  shapely shortest_line, one call per pose: {t_shapely:8.2f} us/pose")
    print(f"  compiled, called from Python:             {t_python:8.2f} us/pose  "
          f"({t_shapely / t_python:.0f}x)")
    print(f"  compiled, inside an njit loop:            {t_loop:8.2f} us/pose  "
          f"({t_shapely / t_loop:.0f}x)")


if __name__ == "__main__":
    main()
