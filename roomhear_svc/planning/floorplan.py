"""The fast planner in a room that is not convex: walls as segments, lines passable where sound went through.

The planner maps with Theorem 1's polygon of wall lines, and comes here only where that polygon
failed and the evidence says the room is not it (``FastPlanner._not_convex``: sound heard through
one of its walls, or a contact inside it). A convex room the polygon maps is never mapped any
other way; the reverted first attempt switched on any crossing of a confirmed line, and a convex
room's spurious line sent it exploring. Here the map becomes the floor plan of
``estimation.floorplan``, a wall's line stops being an obstacle where sound went through it, and
the robot goes through those openings to hear what lies beyond.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from roomhear_svc.estimation.floorplan import Stretch, reflex_corners
from roomhear_svc.estimation.walls import HeardEcho, Polygon, Wall, approx_equal


def confirmed_echoes(walls: Sequence[Wall], heard: Sequence[HeardEcho], tols: tuple[float, float]) -> list[HeardEcho]:
    """The echoes of ``walls`` among ``heard``: the confirmed walls' own (heard from three places, so first
    order), whose paths are sound that went through the room; a candidate heard once may be of a higher
    order, its bisector outside the room and its "path" not one sound took."""
    return [h for h in heard if any(approx_equal(h.wall, w, *tols) for w in walls)]


def clear_run(p: np.ndarray, u: np.ndarray, stands: Sequence[Stretch], clearance_m: float, limit_m: float) -> float:
    """How far (up to ``limit_m``) the robot may go from ``p`` along unit ``u`` and stay ``clearance_m``
    from every stretch: a wall bounds a move only where it stands (past a reflex corner, its line goes
    on through the room), from whichever side the robot is on (it may have come round the wall's end)."""
    s = limit_m
    for st in stands:
        w = st.wall
        d, nd = float(w.signed_distance(p)[0]), float(w.normal @ u)
        if d <= 0 < nd:
            run = (-clearance_m - d) / nd
        elif nd < 0 <= d:
            run = (d - clearance_m) / -nd
        else:
            continue  # moving away from the line
        if run >= s:
            continue
        if st.covers(p + max(run, 0.0) * u, clearance_m):
            s = max(run, 0.0)
    return s


def opening_crossings(walls: Sequence[Wall], through: np.ndarray, here: np.ndarray, clearance_m: float) -> list:
    """For each wall line sound went through: (its opening's middle, the place square in front of it on
    the robot's side, the place as far past it), the robot's clearance and half a metre from the line."""
    out = []
    for w in walls:
        on = through[np.abs(w.signed_distance(through).ravel()) < 0.05] if len(through) else through
        if len(on) == 0:
            continue
        mid = on.mean(axis=0)
        side = 1.0 if float(w.signed_distance(here)[0]) < 0 else -1.0  # towards the line from here
        gap = (clearance_m + 0.5) * w.normal
        out.append((mid, mid - side * gap, mid + side * gap))
    return out


def is_reflex(poly: Polygon, k: int) -> bool:
    """Is corner k reflex (the room outside its angle)?"""
    return k in reflex_corners(poly)


def reflex_listening_points(poly: Polygon, k: int, clearance_m: float) -> list[np.ndarray]:
    """Where to hear each wall of reflex corner k reaching it: in front of each wall, beside the corner
    (the room lies outside the angle, so no one place faces both)."""
    n = len(poly.corners)
    c = poly.corners[k]
    out = []
    for other, side in ((poly.corners[k - 1], -1.0), (poly.corners[(k + 1) % n], 1.0)):
        along = other - c
        along /= max(float(np.linalg.norm(along)), 1e-9)
        inward = side * np.array([-along[1], along[0]])  # the room's side: on the left going counter-clockwise
        out.append(c + (clearance_m + 0.3) * along + (clearance_m + 0.05) * inward)
    return out


def edge_distance(poly: Polygon, p: np.ndarray) -> float:
    """How far ``p`` is from the polygon's nearest edge (a segment, not its line)."""
    a, b = poly.corners, np.roll(poly.corners, -1, axis=0)
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


def inside_clear(poly: Polygon, p: np.ndarray, clearance_m: float) -> bool:
    """``p`` inside the polygon, ``clearance_m`` from each of its edges."""
    if edge_distance(poly, p) < clearance_m:
        return False
    a, b = poly.corners, np.roll(poly.corners, -1, axis=0)
    crosses = (a[:, 1] > p[1]) != (b[:, 1] > p[1])
    dy = np.where(crosses, b[:, 1] - a[:, 1], 1.0)
    x = a[:, 0] + (p[1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
    return bool(np.sum(crosses & (x > p[0])) % 2)


ROUTE_CELL_M = 0.1  # the grid a route is searched on
ROUTE_MARGIN_M = 1.0  # ... around the places it may use: where the robot has been, and the goal


def route(
    here: np.ndarray, goal: np.ndarray, stands: Sequence[Stretch], clearance_m: float, places: np.ndarray
) -> np.ndarray | None:
    """Where to head for first on the way to ``goal`` round the walls where they stand: the farthest point
    of the shortest way (on a grid, 8-connected, kept ``clearance_m`` from every stretch as ``clear_run``
    keeps it) that the robot reaches from ``here`` in a straight line. None if no way is known.

    A floor plan's listening point is often behind a wall from where the robot is (the other arm of a U):
    the straight way stops at the wall, and a step along it goes nowhere. The way is searched within the
    box of the places the robot has been, so it runs through space it knows."""
    pts = np.vstack([places, here, goal])
    lo, hi = pts.min(axis=0) - ROUTE_MARGIN_M, pts.max(axis=0) + ROUTE_MARGIN_M
    nx, ny = (np.ceil((hi - lo) / ROUTE_CELL_M).astype(int) + 1).tolist()
    xs, ys = lo[0] + ROUTE_CELL_M * np.arange(nx), lo[1] + ROUTE_CELL_M * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    free = np.ones((nx, ny), dtype=bool)
    keep = clearance_m + ROUTE_CELL_M / 2  # a cell's centre this far: the whole cell keeps the clearance
    for st in stands:
        w, d = st.wall, st.b - st.a
        length = float(np.linalg.norm(d))
        along = ((gx - st.a[0]) * d[0] + (gy - st.a[1]) * d[1]) / max(length, 1e-9)
        across = gx * w.normal[0] + gy * w.normal[1] - w.offset_m
        free &= ~((np.abs(across) < keep) & (along > -keep) & (along < length + keep))
    start, end = (_cell(p, lo, (nx, ny)) for p in (here, goal))
    free[start] = free[end] = True  # chosen clear of the walls: a cell's half-width must not shut them
    way = _shortest_way(free, start, end)
    if way is None:
        return None
    path = [lo + ROUTE_CELL_M * np.asarray(c, dtype=float) for c in way]
    path[-1] = np.asarray(goal, dtype=float)
    for q in reversed(path[1:]):
        gap = q - here
        dist = float(np.linalg.norm(gap))
        if dist > 1e-6 and clear_run(here, gap / dist, stands, clearance_m, dist) >= dist - 1e-6:
            return q
    return path[1] if len(path) > 1 else None


def _cell(p: np.ndarray, lo: np.ndarray, shape: tuple[int, int]) -> tuple[int, int]:
    i, j = np.clip(np.round((p - lo) / ROUTE_CELL_M).astype(int), 0, np.asarray(shape) - 1).tolist()
    return i, j


def _shortest_way(free: np.ndarray, start: tuple[int, int], end: tuple[int, int]) -> list[tuple[int, int]] | None:
    """The free cells from ``start`` to ``end``, 8-connected (diagonals cost sqrt 2); None if cut off."""
    nx, ny = free.shape
    ids = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, costs = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        (ax, bx), (ay, by) = _shifted(nx, dx), _shifted(ny, dy)
        both = free[ax, ay] & free[bx, by]
        rows.append(ids[ax, ay][both])
        cols.append(ids[bx, by][both])
        costs.append(np.full(int(both.sum()), math.hypot(dx, dy)))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(costs)
    graph = coo_matrix((w, (r, c)), shape=(nx * ny, nx * ny)).tocsr()
    s, e = int(ids[start]), int(ids[end])
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[e]):
        return None
    out, k = [], e
    while k != s and k >= 0:
        out.append(k)
        k = int(pred[k])
    out.append(s)
    return [divmod(k, ny) for k in reversed(out)]


def _shifted(n: int, k: int) -> tuple[slice, slice]:
    """The index ranges ``i`` and ``i + k`` over ``range(n)`` where both are in it."""
    return (slice(0, n - k), slice(k, n)) if k >= 0 else (slice(-k, n), slice(0, n + k))
