"""Where a planner whose walls closed a polygon goes so that the evidence can support it.

A closed polygon is a success under closure ``evidence`` only when echoes show every corner reached by
both its walls (``corners.corners_unreached``); under ``walls`` also when every wall was heard reflecting
along its edge, no stretch over ``WALL_GAP_M`` unheard (``corners.unheard_stretches``). A planner that
searches for walls and never for corners or stretches (the paper's) closes a pentagon with every wall
right to 0.003 cm and then ends ``success: false``, because nothing took it where a corner's walls are
heard reaching it: a correct map reported as a failure. The stops that would verify it are the same
whichever planner found the walls, so they are computed here, from the polygon and what was heard, not
from a planner's state:

- ``next_goal``: the open corner or unheard stretch nearest the robot that has tries left, and where to
  stand for it (``corner_place``, ``stretch_places``);
- ``step_toward``: one straight move of the base toward that place, the clearance kept from the
  polygon's walls (a verification never leaves the room it verifies).

Each arrival is one try; ``VERIFY_TRIES`` per corner or stretch, then it is left open and the mission
says so. The planner counts these stops apart (``MapState.verification_stops``): they are what the
closure rule asked, not what the planner's search cost.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from roomhear_svc.config import MissionConfig
from roomhear_svc.estimation.walls import Polygon
from roomhear_svc.planning.base import MapState, Move, reach
from roomhear_svc.planning.corners import corners_unreached, in_front_of, unheard_stretches
from roomhear_svc.planning.floorplan import inside_clear, is_reflex, reflex_listening_points

VERIFY_TRIES = 2  # arrivals in front of one corner or stretch before it is left open (and said so)
WALL_GAP_M = 1.0  # closure 'walls': the longest stretch of a wall's edge a success may leave unheard
STRETCH_IN_M = 0.5  # in front of a stretch: the clearance and this much in (a first-order echo's strip)
FARTHER_M = 0.25  # each try again stands this much farther in: other reflection points, other paths
ARRIVED_M = 0.1  # a place this near is reached
BLOCKED_M = 0.05  # a move shorter than this is no move: listen where the robot is

CornerKey = tuple[int, int]


def corner_key(p: np.ndarray) -> CornerKey:
    """A corner, to 5 cm: the same corner from one polygon to the next."""
    return round(float(p[0]) * 20), round(float(p[1]) * 20)


Stretch = tuple[int, float, float]  # (edge, from, to): metres from the edge's first corner


@dataclass(frozen=True)
class Goal:
    """A corner to show or a stretch to hear, and the place to listen from."""

    key: CornerKey  # the corner, or the stretch's middle, to 5 cm
    kind: Literal["corner", "stretch"]
    where: np.ndarray  # the corner, or the stretch's middle
    point: np.ndarray


def corner_place(poly: Polygon, k: int, clearance_m: float, tries: int) -> np.ndarray:
    """Where corner k's walls are heard reaching it: a convex corner's bisector, as near as the clearance
    lets the robot stand (each wall's first-order echo reflects beside the corner there), farther in on
    each try again; a reflex corner's room lies outside its angle, so in front of one wall, then the other."""
    if is_reflex(poly, k):
        return reflex_listening_points(poly, k, clearance_m)[tries % 2]
    return in_front_of(poly, k, clearance_m + 0.05, FARTHER_M * tries)


def edge(poly: Polygon, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge k as its first corner and its unit direction (counter-clockwise: the room on its left)."""
    a, b = poly.corners[k], poly.corners[(k + 1) % len(poly.walls)]
    return a, (b - a) / float(np.linalg.norm(b - a))


def inward_normal(poly: Polygon, k: int) -> np.ndarray:
    """The unit normal into the room of edge k."""
    d = edge(poly, k)[1]
    return np.array([-d[1], d[0]])


def stretch_middle(poly: Polygon, gap: Stretch) -> np.ndarray:
    """The middle of a stretch; a stretch's key (``corner_key``) is its middle's."""
    k, t0, t1 = gap
    a, b = poly.corners[k], poly.corners[(k + 1) % len(poly.walls)]
    return a + (t0 + t1) / 2 * (b - a) / float(poly.sides[k])


def stretch_places(poly: Polygon, gap: Stretch, clearance_m: float) -> list[np.ndarray]:
    """Where to hear a stretch, best first: in front of a point of it, the clearance and ``STRETCH_IN_M``
    in, or nearer (down to 5 cm past the clearance). A wall's first-order echo reflects within half the
    arms' reach of the foot of the perpendicular, so it is heard there if the wall stands there, and one
    stop splits the stretch (the halves, if still too long, are goals of their own). The middle first,
    then points toward the end away from a corner: beside an acute corner the middle's place can be too
    near the other wall (a trapezoid's 1.02 m stretch at its 69-degree corner had none)."""
    k, t0, t1 = gap
    (a, d), n = edge(poly, k), inward_normal(poly, k)
    mid = (t0 + t1) / 2
    ts = [mid, *np.linspace(mid, t1 - 0.05, 5)[1:], *np.linspace(mid, t0 + 0.05, 5)[1:]]
    return [a + t * d + (clearance_m + into) * n for into in (STRETCH_IN_M, 0.25, 0.05) for t in ts]


def next_goal(
    poly: Polygon,
    open_corners: Sequence[np.ndarray],
    stretches: Sequence[Stretch],
    tries: Mapping[CornerKey, int],
    here: np.ndarray,
    clearance_m: float,
) -> Goal | None:
    """The open corner or unheard stretch nearest ``here`` with tries left whose listening place the robot
    fits in; None when every one has had its ``VERIFY_TRIES`` (or has no such place: a corner too acute to
    stand in)."""
    goals: list[Goal] = []
    for c in open_corners:
        key = corner_key(c)
        if tries.get(key, 0) >= VERIFY_TRIES:
            continue
        k = int(np.argmin(np.linalg.norm(poly.corners - c, axis=1)))
        point = corner_place(poly, k, clearance_m, tries.get(key, 0))
        if inside_clear(poly, point, clearance_m):
            goals.append(Goal(key, "corner", poly.corners[k].copy(), point))
    for gap in stretches:
        mid = stretch_middle(poly, gap)
        key = corner_key(mid)
        if tries.get(key, 0) < VERIFY_TRIES:
            fit = next((p for p in stretch_places(poly, gap, clearance_m) if inside_clear(poly, p, clearance_m)), None)
            if fit is not None:
                goals.append(Goal(key, "stretch", mid, fit))
    return min(goals, key=lambda g: float(np.linalg.norm(g.point - here)), default=None)


def step_toward(pose: np.ndarray, point: np.ndarray, poly: Polygon, cfg: MissionConfig) -> Move | None:
    """One straight move toward ``point`` (at most the config's step, the clearance kept from ``poly``'s
    walls); None when the robot is there, or can get no nearer that way: then it listens where it is."""
    d = point - pose[:2]
    dist = float(np.linalg.norm(d))
    if dist <= ARRIVED_M:
        return None
    u = d / dist
    s = min(dist, reach(pose, u, list(poly.walls), cfg))
    if s < BLOCKED_M:
        return None
    return Move(float(u[0] * s), float(u[1] * s))


def stretch_ends(poly: Polygon, gap: Stretch) -> list[float]:
    """A stretch as [x0, y0, x1, y1] (start frame)."""
    k, t0, t1 = gap
    a, d = edge(poly, k)
    p, q = a + t0 * d, a + t1 * d
    return [float(p[0]), float(p[1]), float(q[0]), float(q[1])]


def open_evidence(m: MapState, reach_m: float) -> tuple[list[list[float]], list[list[float]]]:
    """What the map's polygon still lacks, whichever planner made it, from the evidence kept in the map:
    the corners no echo shows both walls reaching, and the stretches of its edges over ``WALL_GAP_M`` no
    echo was heard reflecting from ([x0, y0, x1, y1], start frame). Both empty when there is no polygon
    (nothing to verify) or nothing is open. A result lists them so that a success under a closure that
    does not ask for them (``evidence``, ``paper``) says what it did not verify."""
    poly = m.polygon
    if poly is None:
        return [], []
    corners = [[float(c[0]), float(c[1])] for c in corners_unreached(poly, m.echoes, m.places, m.images)]
    stretches = unheard_stretches(poly, m.echoes, m.places, m.images, WALL_GAP_M, reach_m)
    return corners, [stretch_ends(poly, g) for g in stretches]
