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

from collections.abc import Sequence

import numpy as np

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
    for other in (poly.corners[k - 1], poly.corners[(k + 1) % n]):
        along = other - c
        along /= max(float(np.linalg.norm(along)), 1e-9)
        inward = np.array([-along[1], along[0]])  # the room's side of the edge from c towards other
        if other is poly.corners[k - 1]:
            inward = -inward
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
