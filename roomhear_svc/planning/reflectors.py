"""Reflectors: surfaces heard inside the room (a shelf's face, a sofa's back), told from its walls.

A piece of furniture that spans the microphones' plane reflects like a wall wherever the robot's
reflection point falls on it: from in front of it, it is heard as a wall some way in front of the
one behind it. From beside it, the wall behind it is heard through that line, where the polygon says
sound cannot go (``corners.heard_through``). A convex room has no wall behind a wall, so the nearer
of the two is not the room's boundary: it is a finite surface inside it, a reflector, and the wall
behind is the room's. The mission keeps mapping with the wall behind and lists the reflector apart.

The rule needs a prior, stated here because it decides: a reflector stands at most
``MAX_DEPTH_M`` in front of the wall behind it (furniture against a wall: shelves 0.3-0.6 m deep,
a sofa 1 m). A step of the boundary that shallow is mapped as its outer wall with a reflector in
front, whatever it is made of; a deeper one (an L's arm, a T's stem: 1.5 m or more in the scenarios)
is the room going on, as before. A free-standing piece farther out is not told apart: its face cuts
the polygon and the mission ends unresolved, never with it as a wall and the room's beyond it.

Either may be heard first: the surface as a wall of the polygon, the wall behind then heard through
it (``walls_behind``); or the wall behind confirmed, the surface heard inside the polygon it closes
(``in_front``), from two places at least (one is a stray, as before).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roomhear_svc.estimation.walls import (
    HeardEcho,
    Polygon,
    Wall,
    angle_diff,
    approx_equal,
    reflection_points,
    wall_from_image,
)
from roomhear_svc.planning.corners import (
    BEYOND_PLACES,
    THROUGH_IMAGE_M,
    THROUGH_ORDER,
    independent_places,
    polygon_images,
)

MAX_DEPTH_M = 1.0  # a reflector stands at most this far in front of the wall behind it (the prior above)
MIN_DEPTH_M = 0.05  # ... and at least this far: nearer, the two are one wall's scatter
PARALLEL_RAD = np.radians(3.0)  # the wall behind faces the same way as the reflector, within this
SAME_WALL_M = 0.03  # views of the wall behind within this of one another are of one wall


@dataclass(frozen=True)
class Behind:
    """A wall heard behind one of the polygon's, parallel to it: the polygon's wall ``index`` is then a
    reflector. ``views``: (place index, the wall behind as heard from there)."""

    index: int
    wall: Wall
    views: tuple[tuple[int, Wall], ...]


def walls_behind(
    poly: Polygon,
    heard: Sequence[HeardEcho],
    places: Sequence[np.ndarray],
    loud: Sequence[np.ndarray],
    tols: tuple[float, float],
    places_needed: int = BEYOND_PLACES,
) -> list[Behind]:
    """Each of ``poly``'s walls with a parallel wall heard behind it, ``MIN_DEPTH_M``-``MAX_DEPTH_M``
    beyond, from ``places_needed`` places apart (as many as confirm a wall), among the stops' strong
    images (``loud``; an image of the polygon's own walls to the third order is theirs, not one)."""
    views: dict[int, list[tuple[int, Wall]]] = {}
    for k, (p, imgs) in enumerate(zip(places, loud, strict=True)):
        known = polygon_images(poly, p, THROUGH_ORDER)
        for q in imgs:
            if len(known) and float(np.min(np.linalg.norm(known - q, axis=1))) <= THROUGH_IMAGE_M:
                continue
            b = wall_from_image(q, p)
            for i, w in enumerate(poly.walls):
                depth = b.offset_m - w.offset_m
                if abs(angle_diff(b.angle_rad, w.angle_rad)) <= PARALLEL_RAD and MIN_DEPTH_M <= depth <= MAX_DEPTH_M:
                    views.setdefault(i, []).append((k, b))
    out = []
    for i, vs in views.items():
        groups: list[list[tuple[int, Wall]]] = []
        for v in vs:
            for g in groups:
                if abs(g[0][1].offset_m - v[1].offset_m) <= SAME_WALL_M:
                    g.append(v)
                    break
            else:
                groups.append([v])
        span = heard_stretch(poly.walls[i], heard, tols)
        for g in groups:
            # where each view reflected: the foot of the perpendicular from its place on the wall behind
            feet = [
                np.asarray(places[k]) + (w.offset_m - float(np.asarray(places[k]) @ w.normal)) * w.normal for k, w in g
            ]
            if span is None or not on_both_sides(poly.walls[i], span, feet):
                continue
            if independent_places([np.asarray(places[k]) for k, _ in g]) >= places_needed:
                mean = Wall(
                    float(np.mean([w.angle_rad for _, w in g])),
                    float(np.mean([w.offset_m for _, w in g])),
                    float(np.std([w.offset_m for _, w in g])),
                    len(g),
                )
                out.append(Behind(i, mean, tuple(g)))
                break
    return out


def in_front(poly: Polygon, wall: Wall, heard: Sequence[HeardEcho], tols: tuple[float, float]) -> bool:
    """``wall`` (heard, not the polygon's) stands in front of one of ``poly``'s walls, parallel,
    ``MIN_DEPTH_M``-``MAX_DEPTH_M`` inside, and that wall was heard reflecting past both its ends
    (``on_both_sides``): the other way round of ``walls_behind`` (the wall behind confirmed first, the
    surface in front heard inside the polygon it closed)."""
    span = heard_stretch(wall, heard, tols)
    if span is None:
        return False
    return any(
        abs(angle_diff(w.angle_rad, wall.angle_rad)) <= PARALLEL_RAD
        and MIN_DEPTH_M <= w.offset_m - wall.offset_m <= MAX_DEPTH_M
        and on_both_sides(w, span, list(reflections(w, heard, tols)))
        for w in poly.walls
    )


SIDE_M = 0.05  # the wall behind heard this far past an end of the surface's stretch: beside it


def on_both_sides(wall: Wall, span: tuple[float, float], points: Sequence[np.ndarray]) -> bool:
    """Some of ``points`` (reflection points on the wall behind) lie past each end of ``span`` (where the
    surface in front was heard, along its line): the surface has two free ends, as a piece of furniture
    along a wall has. A step of the boundary (an L whose arm reaches 0.5 m past the other's width) has
    the wall behind on one side only, and sounds, to first order, like a shelf in a corner: it is left
    to the polygon's other evidence, and a shelf in a corner goes unresolved."""
    t = [float(np.asarray(p) @ tangent(wall)) for p in points]
    return any(v < span[0] - SIDE_M for v in t) and any(v > span[1] + SIDE_M for v in t)


SURFACE_BEYOND_M = 0.5  # a reflector stands this far past either end of where it was heard reflecting, at most


def tangent(wall: Wall) -> np.ndarray:
    """The unit direction along ``wall``'s line (its normal turned a quarter counter-clockwise)."""
    return np.array([-wall.normal[1], wall.normal[0]])


def reflections(wall: Wall, heard: Sequence[HeardEcho], tols: tuple[float, float]) -> np.ndarray:
    """The first-order reflection points (rows) of the echoes heard of ``wall``, within ``tols``."""
    pts = [reflection_points(h.image, h.mics, h.source) for h in heard if approx_equal(h.wall, wall, *tols)]
    flat = np.concatenate(pts) if pts else np.zeros((0, 2))
    return flat[np.all(np.isfinite(flat), axis=1)]


def heard_stretch(wall: Wall, heard: Sequence[HeardEcho], tols: tuple[float, float]) -> tuple[float, float] | None:
    """Where along ``wall``'s line (from the foot of its perpendicular, along its tangent) its echoes
    reflected: the surface, as far as they show it; None if none did."""
    flat = reflections(wall, heard, tols)
    if not len(flat):
        return None
    t = flat @ tangent(wall)
    return float(t.min()), float(t.max())


def surface_distance(wall: Wall, span: tuple[float, float] | None, p: np.ndarray) -> float:
    """How far ``p`` is from a reflector's surface: its heard stretch (``heard_stretch``), ``SURFACE_BEYOND_M``
    longer at each end."""
    if span is None:
        return float("inf")
    t = float(np.clip(p @ tangent(wall), span[0] - SURFACE_BEYOND_M, span[1] + SURFACE_BEYOND_M))
    return float(np.linalg.norm(p - (wall.point + t * tangent(wall))))


def reflector_dict(wall: Wall, heard: Sequence[HeardEcho], tols: tuple[float, float]) -> dict[str, object]:
    """A reflector as a result lists it: its line, and the stretch of it the echoes reflected on (start
    frame): the surface as far as they show it (it may go on where no reflection point fell)."""
    out = wall.to_dict()
    span = heard_stretch(wall, heard, tols)
    if span is not None:
        out["heard_m"] = [(wall.point + v * tangent(wall)).tolist() for v in span]
    return out
