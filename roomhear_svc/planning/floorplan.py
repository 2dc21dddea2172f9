"""The fast planner in a room that is not convex: where sound went through a wall's line.

In a convex room every echo's path stays inside every wall's half-plane, so no path of a
confirmed wall's echo crosses another confirmed wall's line, and nothing here applies: the
planner keeps Theorem 1's polygon. Once such a crossing is heard (an L's far wall heard
through the opening beside the reflex corner), the room is not convex: the map becomes the
floor plan of ``estimation.floorplan``, a wall's line stops being an obstacle where sound went
through it, and the robot goes through those openings to hear what lies beyond.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from roomhear_svc.estimation.floorplan import close_floor_plan, openings, segments_of, through_opening
from roomhear_svc.estimation.walls import HeardEcho, Polygon, Wall, approx_equal


def heard_openings(walls: Sequence[Wall], heard: Sequence[HeardEcho], tols: tuple[float, float]) -> np.ndarray:
    """Where the echoes of confirmed walls crossed another confirmed wall's line (rows, map frame).

    Only confirmed walls' echoes count: they are first-order (heard from three places), so their paths
    are sound that travelled through the room; a higher-order image's bisector runs outside it.
    """
    mine = [h for h in heard if any(approx_equal(h.wall, w, *tols) for w in walls)]
    return openings(walls, mine, *tols)


def floor_plan(
    walls: Sequence[Wall], heard: Sequence[HeardEcho], through: np.ndarray, tols: tuple[float, float]
) -> Polygon | None:
    """The simple polygon the confirmed walls' heard stretches close, or None."""
    segments = [s for w in walls for s in segments_of(w, heard, *tols)]
    return close_floor_plan(segments, through)


def obstacles_along(
    here: np.ndarray, u: np.ndarray, step_m: float, walls: Sequence[Wall], through: np.ndarray
) -> list[Wall]:
    """The walls that bound a move from ``here`` along unit ``u``: a line is passed where sound went
    through it (the room goes on beyond), and one the robot is already beyond bounds nothing (its wall,
    if any, is elsewhere on the line: the robot came through an opening of it)."""
    far = here + (step_m + 1.0) * u
    return [w for w in walls if float(w.signed_distance(here)[0]) < 0 and not through_opening(here, far, w, through)]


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
    n = len(poly.corners)
    u = poly.corners[k] - poly.corners[k - 1]
    v = poly.corners[(k + 1) % n] - poly.corners[k]
    return u[0] * v[1] - u[1] * v[0] < 0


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
