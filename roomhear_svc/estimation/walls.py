"""Walls from first-order images, wall matching, and the room polygon (Theorem 1).

A wall is a line ``n . p = d`` in the robot's start frame with ``n`` the unit
normal pointing out of the room (away from the start) and ``d > 0`` its
distance from the start. The first-order image ``I`` of a source ``S`` gives the
perpendicular bisector: ``n = (I - S) / |I - S|``, ``d = n . (S + I) / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from roomhear_svc.geometry import polygon_area, rotation


@dataclass(frozen=True)
class Wall:
    """A wall line: outward unit normal at ``angle_rad``, ``offset_m`` from the origin of its frame."""

    angle_rad: float
    offset_m: float
    spread_m: float = 0.0  # how far the contributing estimates scatter along the normal
    support: int = 0  # candidates behind it

    @property
    def normal(self) -> np.ndarray:
        return np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])

    @property
    def point(self) -> np.ndarray:
        """The foot of the perpendicular from the origin."""
        return self.normal * self.offset_m

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Positive outside (beyond the wall), negative on the origin's side."""
        return np.atleast_2d(p) @ self.normal - self.offset_m

    def to_dict(self) -> dict[str, object]:
        return {
            "point": self.point.tolist(),
            "normal": self.normal.tolist(),
            "offset_m": self.offset_m,
            "spread_m": self.spread_m,
            "support": self.support,
        }


def canonical(normal: np.ndarray, offset: float, spread: float = 0.0, support: int = 0) -> Wall:
    """A wall with ``offset >= 0`` (flip the normal if the line passes on the other side)."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    if offset < 0:
        n, offset = -n, -offset
    return Wall(math.atan2(n[1], n[0]), float(offset), spread, support)


def wall_from_image(image: np.ndarray, source: np.ndarray, spread: float = 0.0, support: int = 0) -> Wall:
    """Perpendicular bisector of source and image, in the frame both are given in."""
    image, source = np.asarray(image, dtype=float), np.asarray(source, dtype=float)
    n = (image - source) / np.linalg.norm(image - source)
    return canonical(n, float(n @ (image + source) / 2), spread, support)


def transform(wall: Wall, pose: np.ndarray) -> Wall:
    """A wall seen from a robot at ``pose`` (x, y, heading in the target frame) into the target frame."""
    n = rotation(pose[2]) @ wall.normal
    return canonical(n, wall.offset_m + float(n @ pose[:2]), wall.spread_m, wall.support)


def to_local(wall: Wall, pose: np.ndarray) -> Wall:
    """The inverse of ``transform``: a start-frame wall as seen from a robot at ``pose``."""
    n = wall.normal
    return canonical(rotation(pose[2]).T @ n, wall.offset_m - float(n @ pose[:2]), wall.spread_m, wall.support)


def mean_wall(walls: list[Wall], by_support: bool = False) -> Wall:
    """Average of matched estimates: circular mean of the angles, mean offset, spread = offset std.

    ``by_support``: each estimate weighs as many configurations as found its image (its
    variance falls as one over that), so a far, faint view does not pull as much as a near one.
    """
    wt = np.array([max(w.support, 1) if by_support else 1 for w in walls], dtype=float)
    ang = math.atan2(
        float(np.dot(wt, [math.sin(w.angle_rad) for w in walls])),
        float(np.dot(wt, [math.cos(w.angle_rad) for w in walls])),
    )
    off = np.array([w.offset_m for w in walls])
    return Wall(ang, float(np.average(off, weights=wt)), float(np.std(off)), sum(w.support for w in walls))


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def approx_equal(a: Wall, b: Wall, angle_tol_rad: float = math.radians(2.0), offset_tol_m: float = 0.03) -> bool:
    """The paper's "approximately equal": similar angle, and perpendiculars from the start pose that
    point the same way with similar length (which keeps parallel opposite walls apart)."""
    return angle_diff(a.angle_rad, b.angle_rad) <= angle_tol_rad and abs(a.offset_m - b.offset_m) <= offset_tol_m


def reflection_points(image: np.ndarray, mics: np.ndarray, source: np.ndarray) -> np.ndarray:
    """Where the lines from ``image`` to each microphone cross the bisector of source and image."""
    n = (image - source) / np.linalg.norm(image - source)
    mid = (image + source) / 2
    d = mics - image  # direction image -> mic
    denom = d @ n
    t = np.where(np.abs(denom) > 1e-12, ((mid - image) @ n) / np.where(denom == 0, 1, denom), np.nan)
    return image + t[:, None] * d


class HeardEcho(Protocol):
    """A first-order echo as the planners keep it (``planning.base.Heard``), in the start frame."""

    @property
    def image(self) -> np.ndarray: ...
    @property
    def source(self) -> np.ndarray: ...
    @property
    def mics(self) -> np.ndarray: ...
    @property
    def wall(self) -> Wall: ...


def reflective_point_ok(image: np.ndarray, mics: np.ndarray, source: np.ndarray, walls: list[Wall]) -> bool:
    """The paper's reflective-point test against established or candidate walls.

    A real first-order image reflects inside the room: every reflection point
    lies on the source's side of every known wall. A higher-order image's
    reflection points lie beyond its last wall, so once that wall is known the
    image is rejected.
    """
    pts = reflection_points(image, mics, source)
    if not np.all(np.isfinite(pts)):
        return False
    for w in walls:
        side_src = float(w.signed_distance(source)[0])
        side_pts = w.signed_distance(pts)
        if np.any(np.sign(side_pts) != np.sign(side_src)) and np.any(np.abs(side_pts) > 1e-3):
            return False
    return True


@dataclass(frozen=True)
class Polygon:
    """The room from its walls: corners counter-clockwise, ``sides[i]`` = length along ``walls[i]``."""

    corners: np.ndarray
    walls: list[Wall]
    sides: np.ndarray

    @property
    def area(self) -> float:
        return polygon_area(self.corners)


def room_polygon(walls: list[Wall], box_m: float = 1e3, drop_redundant: bool = False) -> Polygon | None:
    """Theorem 1 for convex rooms: the half-planes of the walls intersect in a closed polygon on
    which every wall line meets two others. None while that is not yet so.

    ``drop_redundant``: a line that bounds nothing (it lies outside the others'
    polygon) cannot be a wall of a convex room; it is the bisector of a
    higher-order image, and is left out instead of keeping the room open. So is
    a line that bounds less than ``MIN_EDGE_M``: it runs through a corner of
    the others (the bisector of that corner's image), it is no wall.
    """
    if len(walls) < 3:
        return None
    poly = np.array([[-box_m, -box_m], [box_m, -box_m], [box_m, box_m], [-box_m, box_m]])
    for w in walls:
        poly = _clip(poly, w)
        if poly.shape[0] < 3:
            return None
    if np.max(np.abs(poly)) >= box_m * 0.999:
        return None  # unbounded: some wall lacks a second intersection
    # each polygon edge lies on one wall line; every wall must own exactly one edge
    edge_wall = []
    for k in range(poly.shape[0]):
        a, b = poly[k], poly[(k + 1) % poly.shape[0]]
        mid = (a + b) / 2
        dist = [abs(float(w.signed_distance(mid)[0])) for w in walls]
        edge_wall.append(int(np.argmin(dist)))
    redundant_only = drop_redundant and len(set(edge_wall)) == len(edge_wall) >= 3
    if sorted(edge_wall) != list(range(len(walls))) and not redundant_only:
        return None
    ordered = [walls[i] for i in edge_wall]
    sides = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    if drop_redundant:
        short = [w for w, side in zip(ordered, sides, strict=True) if side < MIN_EDGE_M]
        if short and len(walls) - len(short) >= 3:
            return room_polygon([w for w in walls if not any(w is x for x in short)], box_m, drop_redundant=True)
    return Polygon(poly, ordered, sides)


MIN_EDGE_M = 0.05


def _clip(poly: np.ndarray, w: Wall) -> np.ndarray:
    """Sutherland-Hodgman: keep the part of a convex polygon on the origin's side of ``w``."""
    out = []
    n = poly.shape[0]
    s = w.signed_distance(poly)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        sa, sb = s[k], s[(k + 1) % n]
        if sa <= 0:
            out.append(a)
        if (sa < 0 < sb) or (sb < 0 < sa):
            out.append(a + (b - a) * (sa / (sa - sb)))
    pts = np.array(out) if out else np.zeros((0, 2))
    if pts.shape[0] > 1:  # drop repeated vertices
        keep = np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1) > 1e-9
        pts = pts[keep]
    return pts
