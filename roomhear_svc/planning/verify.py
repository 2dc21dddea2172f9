"""Where a planner whose walls closed a polygon goes so that the evidence can support it.

A closed polygon is a success under closure ``evidence`` only when echoes show every corner reached by
both its walls (``corners.corners_unreached``). A planner that searches for walls and never for
corners (the paper's) closes a pentagon with every wall right to 0.003 cm and then ends ``success:
false``, because nothing took it where a corner's walls are heard reaching it: a correct map reported
as a failure. The stops that would verify it are the same whichever planner found the walls, so they
are computed here, from the polygon and what was heard, not from a planner's state:

- ``corner_goal``: the open corner nearest the robot that has tries left, and where to stand for it;
- ``step_toward``: one straight move of the base toward that place, the clearance kept from the
  polygon's walls (a verification never leaves the room it verifies).

Each arrival is one try; ``VERIFY_TRIES`` per corner, then the corner is left open and the mission says
so. The planner counts these stops apart (``MapState.verification_stops``): they are what the
closure rule asked, not what the planner's search cost.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from roomhear_svc.config import MissionConfig
from roomhear_svc.estimation.walls import Polygon
from roomhear_svc.planning.base import Move, reach
from roomhear_svc.planning.corners import in_front_of
from roomhear_svc.planning.floorplan import inside_clear, is_reflex, reflex_listening_points

VERIFY_TRIES = 2  # arrivals in front of one corner before it is left open (and said so)
FARTHER_M = 0.25  # each try again stands this much farther in: other reflection points, other paths
ARRIVED_M = 0.1  # a place this near is reached
BLOCKED_M = 0.05  # a move shorter than this is no move: listen where the robot is

CornerKey = tuple[int, int]


def corner_key(p: np.ndarray) -> CornerKey:
    """A corner, to 5 cm: the same corner from one polygon to the next."""
    return round(float(p[0]) * 20), round(float(p[1]) * 20)


@dataclass(frozen=True)
class CornerGoal:
    """A corner to show, and the place in front of it to listen from."""

    key: CornerKey
    corner: np.ndarray
    point: np.ndarray


def listening_place(poly: Polygon, k: int, clearance_m: float, tries: int) -> np.ndarray:
    """Where corner k's walls are heard reaching it: a convex corner's bisector, as near as the clearance
    lets the robot stand (each wall's first-order echo reflects beside the corner there), farther in on
    each try again; a reflex corner's room lies outside its angle, so in front of one wall, then the other."""
    if is_reflex(poly, k):
        return reflex_listening_points(poly, k, clearance_m)[tries % 2]
    return in_front_of(poly, k, clearance_m + 0.05, FARTHER_M * tries)


def corner_goal(
    poly: Polygon,
    open_corners: Sequence[np.ndarray],
    tries: Mapping[CornerKey, int],
    here: np.ndarray,
    clearance_m: float,
) -> CornerGoal | None:
    """The open corner nearest ``here`` with tries left whose listening place the robot fits in; None when
    every open corner has had its ``VERIFY_TRIES`` (or has no such place: a corner too acute to stand in)."""
    best: tuple[float, CornerGoal] | None = None
    for c in open_corners:
        key = corner_key(c)
        n = tries.get(key, 0)
        if n >= VERIFY_TRIES:
            continue
        k = int(np.argmin(np.linalg.norm(poly.corners - c, axis=1)))
        point = listening_place(poly, k, clearance_m, n)
        if not inside_clear(poly, point, clearance_m):
            continue
        dist = float(np.linalg.norm(point - here))
        if best is None or dist < best[0]:
            best = (dist, CornerGoal(key, poly.corners[k].copy(), point))
    return None if best is None else best[1]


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
