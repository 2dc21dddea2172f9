"""Is a corner of the closed polygon real, or could a short wall cut it unheard?

Theorem 1 closes a convex room as soon as its walls' lines meet two by two,
but a short wall across a corner (a chamfer) is heard as a first-order echo
only from the strip in front of it: stops that never stood there leave the
polygon closed with a corner that is not in the room. So before a mission
ends, every corner is checked against the family of chamfers it could hide:
a wall from a point ``a`` metres along one side to ``b`` metres along the
other, at least ``min_wall_m`` long, that cuts off no place the robot has been.
A chamfer is ruled out when

- some stop stood in its strip (its foot on the chamfer lies within it, with a
  margin for the microphones' reflection points): that stop would have heard
  it, and a heard candidate keeps the room open; or
- some stop heard the corner's second-order image (the double reflection
  across both sides) whose path touches the sides beyond the chamfer: a
  chamfer there would have blocked it. From inside a right-angled corner the
  double reflection runs through the corner itself, so one heard corner image
  proves it; obtuse corners have none from the middle of the room, and need
  a stop in front of them.

What is left is the set of chamfers still possible; the planner goes to where
it would hear them. That a corner's walls reach it at all asks more of its
echo: heard from two places apart across both walls (``corner_echo_shown``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from roomhear_svc.estimation.walls import HeardEcho, Polygon, Wall, approx_equal, reflection_points, wall_from_image

GRID = 24  # chamfer end points per side
STRIP_MARGIN_M = 0.3  # the microphones' reflection points lie within this of the stop's foot
IMAGE_TOL_M = 0.03  # a heard cluster this close to a predicted corner image is that image
STRIP_SAMPLES = 12  # chamfers whose strips give listening points of their own
CORNER_REACH_M = 1.0  # a corner is shown when echoes put both its walls this near it
ECHO_CROSS_M = 2 * IMAGE_TOL_M  # a corner's echo heard from two places this far apart across each of its walls
REFLECT_MARGIN_M = 0.05  # a reflection point this much nearer the corner than a chamfer's end rules it out
REACH_MATCH_M, REACH_MATCH_DEG = 0.2, 5.0  # an echo this near a wall of the map (and this parallel) shows that wall


@dataclass
class Chamfers:
    """The chamfers still possible at one corner: end points on side A (``p1``) and side B (``p2``)."""

    corner: int
    p1: np.ndarray  # (N, 2)
    p2: np.ndarray
    apex: np.ndarray

    def __len__(self) -> int:
        return len(self.p1)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _reflect(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``p`` mirrored across the line through ``a`` and ``b``."""
    d = (b - a) / np.linalg.norm(b - a)
    v = p - a
    return a + 2 * (v @ d) * d - v


def _meet(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Where segment p-q crosses the line a-b (None if it does not)."""
    r, s = q - p, b - a
    den = float(_cross(r, s))
    if abs(den) < 1e-12:
        return None
    t = float(_cross(a - p, s)) / den
    return p + t * r if -1e-3 <= t <= 1.0 + 1e-3 else None  # a bounce in the corner itself: on both lines, nearly


def corner_image_reach(corners: np.ndarray, k: int, stop: np.ndarray, images: np.ndarray) -> tuple[float, float] | None:
    """If ``images`` (heard from ``stop``) hold corner k's second-order image: how far from the corner
    its path touches side A and side B (the chamfers it rules out start beyond those)."""
    c = corners[k]
    pa, pb = corners[k - 1], corners[(k + 1) % len(corners)]
    if len(images) == 0:
        return None
    best: tuple[float, float] | None = None
    for first, second in (((c, pa), (c, pb)), ((c, pb), (c, pa))):
        img1 = _reflect(stop, *first)
        img2 = _reflect(img1, *second)
        if float(np.min(np.linalg.norm(images - img2, axis=1))) > IMAGE_TOL_M:
            continue
        r2 = _meet(img2, stop, *second)  # last bounce
        if r2 is None:
            continue
        r1 = _meet(img1, r2, *first)
        if r1 is None:
            continue
        ra, rb = (np.linalg.norm(r1 - c), np.linalg.norm(r2 - c))
        if first[1] is pb:
            ra, rb = rb, ra
        reach = (float(ra), float(rb))
        best = reach if best is None else (min(best[0], reach[0]), min(best[1], reach[1]))
    return best


def possible_chamfers(
    corners: np.ndarray,
    stops: list[np.ndarray],
    images: list[np.ndarray],
    visited: np.ndarray,
    min_wall_m: float,
    robot_radius_m: float,
    reached: np.ndarray | None = None,
    reflex: Collection[int] = (),
) -> list[Chamfers]:
    """For every corner of the (counter-clockwise) polygon, the chamfers nothing has ruled out yet.

    ``stops``: where each stop listened; ``images``: every cluster it heard (start frame);
    ``visited``: every place the robot has been (a chamfer cannot cut them off); ``reached``
    (``wall_reach``): how near each corner its two walls were heard reflecting, for a chamfer
    cuts off the part of a wall nearer the corner than its end, where no echo can then reflect.
    ``reflex``: a floor plan's reflex corners, which have no chamfer (the room lies outside their angle:
    what could hide there is a corner unreached, ``corners_unreached``), and whose polygon's middle may
    lie outside it: a chamfer's room side is then the side away from its corner.
    """
    out = []
    n = len(corners)
    for k in range(n):
        if k in reflex:
            continue
        c, pa, pb = corners[k], corners[k - 1], corners[(k + 1) % n]
        la, lb = float(np.linalg.norm(pa - c)), float(np.linalg.norm(pb - c))
        ua, ub = (pa - c) / la, (pb - c) / lb
        ga, gb = np.meshgrid(np.linspace(0.05, la - 0.05, GRID), np.linspace(0.05, lb - 0.05, GRID), indexing="ij")
        a, b = ga.ravel(), gb.ravel()
        p1, p2 = c + a[:, None] * ua, c + b[:, None] * ub
        seg = p2 - p1
        length = np.linalg.norm(seg, axis=1)
        keep = length >= min_wall_m
        inward = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / length[:, None]
        # towards the room: the polygon's middle, or on a floor plan (its middle maybe outside) away from c
        inside = corners.mean(axis=0) - p1 if not reflex else p1 - c
        towards = np.sum(inside * inward, axis=1)
        inward *= np.sign(towards)[:, None]
        for x in visited:  # the robot stood there: the room reaches at least its footprint beyond
            keep &= np.sum((x - p1) * inward, axis=1) >= robot_radius_m
        for s in stops:
            d = np.sum((s - p1) * inward, axis=1)
            t = np.sum((s - p1) * seg, axis=1) / length**2
            m = STRIP_MARGIN_M / length
            keep &= ~((d > 0) & (t >= m) & (t <= 1 - m))  # it stood in the strip: it would have heard it
        for s, imgs in zip(stops, images, strict=True):
            reach = corner_image_reach(corners, k, s, imgs)
            if reach is not None:  # the double reflection touched both sides beyond these
                keep &= (a <= reach[0] + STRIP_MARGIN_M) & (b <= reach[1] + STRIP_MARGIN_M)
        if reached is not None:  # a wall heard reflecting nearer the corner than a chamfer's end: no chamfer
            keep &= (a <= reached[k, 0] + REFLECT_MARGIN_M) & (b <= reached[k, 1] + REFLECT_MARGIN_M)
        if keep.any():
            out.append(Chamfers(k, p1[keep], p2[keep], c.copy()))
    return out


def listening_point(
    ch: Chamfers,
    inside: np.ndarray,
    clearance_m: float,
    walls: Sequence[Wall] = (),
    fits: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray | None:
    """Where to stand to hear most of the chamfers still possible at a corner; None where the robot
    fits in no strip of theirs (an acute corner's: only echoes reflecting near the corner rule them out).

    Candidates lie on the corner's bisector and beside it (``inside`` is a point well inside
    the room), and on the middle line of the strips of some of the chamfers themselves (a strip
    can be narrower than the bisector grid's steps), all at least ``clearance_m`` inside
    ``walls`` (the room's: a point nearer one is where the robot cannot go), or where ``fits`` says
    the robot fits (a floor plan's, whose walls' lines cut the room). A candidate counts
    the chamfers whose strip it stands in, at least ``clearance_m`` in front of them; a chamfer
    that would cut it off is one the robot hears (or bumps) on its way there.
    """
    seg = ch.p2 - ch.p1
    length = np.linalg.norm(seg, axis=1)
    inward = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / length[:, None]
    inward *= np.sign(np.sum((inside - ch.p1) * inward, axis=1))[:, None]
    axis = inside - ch.apex
    dist = float(np.linalg.norm(axis))
    axis /= dist
    side = np.array([-axis[1], axis[0]])
    grid = [
        ch.apex + r * axis + off * side for r in np.linspace(0.2, 0.9, 8) * dist for off in (-0.6, -0.3, 0, 0.3, 0.6)
    ]
    mids = (ch.p1 + ch.p2) / 2
    every = max(1, len(ch) // STRIP_SAMPLES)
    strips = [mids[i] + d * inward[i] for i in range(0, len(ch), every) for d in clearance_m + np.arange(0, 2.5, 0.25)]
    best, best_score = None, (0, -np.inf)
    m = STRIP_MARGIN_M / length
    for p in grid + strips:
        if any(float(w.signed_distance(p)[0]) > -clearance_m for w in walls) or (fits is not None and not fits(p)):
            continue
        d = np.sum((p - ch.p1) * inward, axis=1)
        t = np.sum((p - ch.p1) * seg, axis=1) / length**2
        heard = (d >= clearance_m) & (t >= m) & (t <= 1 - m)
        # among points hearing as many, the one deepest in their strips: a stop a few cm off still hears them
        depth = np.minimum(t - m, 1 - m - t) * length
        if not heard.any():
            continue
        score = (int(np.sum(heard)), float(np.min(depth[heard])))
        if score > best_score:
            best, best_score = p, score
    return best


def in_front_of(poly: Polygon, k: int, clearance_m: float, farther_m: float = 0.0) -> np.ndarray:
    """The point on corner k's bisector, inside, ``clearance_m`` (+ ``farther_m``) from both its walls:
    the nearest the robot stands to the corner, so where both walls' echoes reflect nearest it."""
    na, nb = poly.walls[k - 1].normal, poly.walls[k].normal  # outwards
    u = -(na + nb)
    u /= max(float(np.linalg.norm(u)), 1e-9)
    inward = min(float(-na @ u), float(-nb @ u))
    return poly.corners[k] + (clearance_m + farther_m) / max(inward, 1e-3) * u


def wall_reflections(poly: Polygon, heard: Sequence[HeardEcho]) -> list[np.ndarray]:
    """Per wall of ``poly``: the first-order reflection points (rows) of the echoes heard of it, matched
    within ``REACH_MATCH_DEG`` and ``REACH_MATCH_M`` (the wall is there: drift may have moved its view)."""
    near = math.radians(REACH_MATCH_DEG), REACH_MATCH_M
    out = []
    for w in poly.walls:
        pts = [reflection_points(h.image, h.mics, h.source) for h in heard if approx_equal(h.wall, w, *near)]
        flat = np.concatenate(pts) if pts else np.zeros((0, 2))
        out.append(flat[np.all(np.isfinite(flat), axis=1)])
    return out


def _chains(poly: Polygon, p: np.ndarray, order: int) -> list[tuple[np.ndarray, tuple[int, ...]]]:
    """The images of ``polygon_images``, each with the edges it reflects on, in turn."""
    out: list[tuple[np.ndarray, tuple[int, ...]]] = []
    layer: list[tuple[np.ndarray, tuple[int, ...]]] = [(np.asarray(p, dtype=float), ())]
    for _ in range(order):
        layer = [
            (q - 2 * float(w.signed_distance(q)[0]) * w.normal, (*ks, i))
            for q, ks in layer
            for i, w in enumerate(poly.walls)
            if not ks or ks[-1] != i
        ]
        out += layer
    return out


def chain_bounces(
    poly: Polygon, ps: np.ndarray, edges: tuple[int, ...], ends: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For each point of ``ps`` (m x 2), where the path from it through ``edges`` to ``ends`` (m x 2; the
    point itself by default) reflects, last edge first: metres from each edge's first corner
    (m x len(edges)), and whether every reflection falls on its edge (m,): such a path exists in the map."""
    n, m = len(poly.walls), len(ps)
    images = [ps]
    for i in edges:
        w = poly.walls[i]
        images.append(images[-1] - 2 * w.signed_distance(images[-1])[:, None] * w.normal)
    r = ps if ends is None else ends
    at = np.zeros((m, len(edges)))
    ok = np.ones(m, dtype=bool)
    for j in range(len(edges), 0, -1):
        k = edges[j - 1]
        w, target = poly.walls[k], images[j]
        dr, dt = w.signed_distance(r), w.signed_distance(target)
        ok &= dr * dt < 0
        r = r + (target - r) * np.where(ok, dr / np.where(ok, dr - dt, 1.0), 0.0)[:, None]
        a, b = poly.corners[k], poly.corners[(k + 1) % n]
        t = (r - a) @ ((b - a) / float(poly.sides[k]))
        ok &= (t >= 0.0) & (t <= float(poly.sides[k]))
        at[:, len(edges) - j] = t
    return at, ok


def sure_bounces(
    poly: Polygon, ps: np.ndarray, edges: tuple[int, ...], reach_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """``chain_bounces`` from each point back to itself, where hearing the image shows the wall standing there:
    the paths to microphones anywhere within ``reach_m`` of the point exist too and reflect within
    ``reach_m / 2`` of those points (as a first-order echo's do). A wall's opening there would leave the
    image heard still by the microphones whose paths reflect beside it, so an image whose paths spread
    farther, or fall off an edge for some of them, shows no point of the wall."""
    at, ok = chain_bounces(poly, ps, edges)
    for a in np.arange(RECEIVER_WAYS) * (2 * math.pi / RECEIVER_WAYS):
        ends = ps + reach_m * np.array([math.cos(a), math.sin(a)])
        at_m, ok_m = chain_bounces(poly, ps, edges, ends)
        ok &= ok_m & np.all(np.abs(at_m - at) <= reach_m / 2 + 1e-9, axis=1)
    return at, ok


def unheard_stretches(
    poly: Polygon,
    heard: Sequence[HeardEcho],
    places: Sequence[np.ndarray],
    images: Sequence[np.ndarray],
    gap_m: float,
    reach_m: float,
) -> list[tuple[int, float, float]]:
    """The stretches of ``poly``'s edges longer than ``gap_m`` where no echo was heard reflecting, as (edge,
    from, to) in metres from the edge's first corner. Sound reflects only where a wall stands: where it was
    not heard reflecting, the wall may have an opening (a side room off a wall's middle: from anywhere but
    in front of it, nothing says it is there). Heard reflecting: a first-order echo of the edge's wall, or
    a stop's cluster at one of the map's images to the third order (within ``THROUGH_IMAGE_M``), where the
    path of that image from the stop meets the edge, where the paths to microphones within ``reach_m`` of
    the stop meet it near there too (``sure_bounces``)."""
    n = len(poly.walls)
    along: list[list[float]] = [[] for _ in range(n)]
    for k, pts in enumerate(wall_reflections(poly, heard)):
        if len(pts):
            a, b = poly.corners[k], poly.corners[(k + 1) % n]
            along[k] += ((pts - a) @ ((b - a) / float(poly.sides[k]))).tolist()
    for p, imgs in zip(places, images, strict=True):
        chains = _chains(poly, p, THROUGH_ORDER)
        if not len(imgs) or not chains:
            continue
        pos = np.array([q for q, _ in chains])
        d = np.linalg.norm(pos[:, None, :] - np.asarray(imgs)[None], axis=2)
        for j in np.flatnonzero(np.min(d, axis=1) <= THROUGH_IMAGE_M):
            edges = chains[j][1]
            at, ok = sure_bounces(poly, np.asarray(p, dtype=float)[None], edges, reach_m)
            if ok[0]:
                for k, t in zip(reversed(edges), at[0].tolist(), strict=True):
                    along[k].append(t)
    out = []
    for k in range(n):
        side = float(poly.sides[k])
        t = np.asarray(along[k])
        ts = np.sort(np.r_[0.0, t[(t >= 0) & (t <= side)], side])
        for t0, t1 in zip(ts[:-1], ts[1:], strict=True):
            if t1 - t0 > gap_m:
                out.append((k, float(t0), float(t1)))
    return out


def unheard_reason(poly: Polygon, stretches: Sequence[tuple[int, float, float]], gap_m: float) -> str:
    """What ``unheard_stretches`` leaves open, as a mission's reason names it (start frame)."""
    n = len(poly.walls)
    where = []
    for k, t0, t1 in stretches[:3]:
        a, b = poly.corners[k], poly.corners[(k + 1) % n]
        u = (b - a) / float(poly.sides[k])
        p, q = a + t0 * u, a + t1 * u
        where.append(f"({p[0]:.2f}, {p[1]:.2f})-({q[0]:.2f}, {q[1]:.2f})")
    more = f" and {len(stretches) - 3} more" if len(stretches) > 3 else ""
    return (
        f"walls not heard along {', '.join(where)}{more} m (start frame), over {gap_m:g} m each: an opening may"
        " be there"
    )


def wall_reach(poly: Polygon, heard: Sequence[HeardEcho]) -> np.ndarray:
    """Per corner k of ``poly``: how near it its wall before (``walls[k-1]``) and its wall after
    (``walls[k]``) were heard reflecting, the nearest first-order reflection point of an echo of
    that wall (inf where none): a wall reflects only where it is, inside the room."""
    n = len(poly.walls)
    reach = np.full((n, 2), np.inf)
    for i, pts in enumerate(wall_reflections(poly, heard)):
        if len(pts) == 0:
            continue
        for k, side in ((i, 1), ((i + 1) % n, 0)):  # wall i runs from corner i (after) to corner i+1 (before)
            reach[k, side] = float(np.min(np.linalg.norm(pts - poly.corners[k], axis=1)))
    return reach


def corners_unreached(
    poly: Polygon, heard: Sequence[HeardEcho], places: Sequence[np.ndarray], images: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """Corners of ``poly`` whose two walls no echo shows reaching them: a wall heard only far from its
    corner may stop short of it (an L room's arm opens there), and the polygon's corner is then not in
    the room. A corner is shown by its own echo (``corner_echo_shown``) or by both walls' first-order
    reflection points within ``CORNER_REACH_M`` of it (``wall_reach``)."""
    reach = wall_reach(poly, heard)
    out = []
    for k in range(len(poly.walls)):
        if max(reach[k]) <= CORNER_REACH_M:
            continue
        if corner_echo_shown(poly, k, places, images):
            continue
        out.append(poly.corners[k])
    return out


def corner_echo_places(
    poly: Polygon, k: int, places: Sequence[np.ndarray], images: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """The places that heard corner k's own echo (among their ``images``), its path touching both walls
    within ``CORNER_REACH_M`` of it."""
    heard = []
    for s, imgs in zip(places, images, strict=True):
        reach = corner_image_reach(poly.corners, k, s, imgs)
        if reach is not None and max(reach) <= CORNER_REACH_M:
            heard.append(np.asarray(s, dtype=float))
    return heard


def echo_crosses(poly: Polygon, k: int, p: np.ndarray, q: np.ndarray) -> bool:
    """``q`` is apart from ``p`` by ``ECHO_CROSS_M`` across each of corner k's walls."""
    return all(abs(float((q - p) @ w.normal)) >= ECHO_CROSS_M for w in (poly.walls[k - 1], poly.walls[k]))


def corner_echo_shown(poly: Polygon, k: int, places: Sequence[np.ndarray], images: Sequence[np.ndarray]) -> bool:
    """Corner k's own echo heard from two places apart across each of its walls (``echo_crosses``).
    From one place another path's image can sit on the corner's (an L's stub: the floor wall, the side,
    then the stub's wall parallel to the top), and from places along one wall it stays there: an odd
    number of reflections mirrors a move, the corner's two turn it, and the two agree along one
    direction, that of a wall where walls are parallel or at right angles. A move across both walls
    parts them."""
    heard = corner_echo_places(poly, k, places, images)
    return any(echo_crosses(poly, k, p, q) for p, q in combinations(heard, 2))


def unreached_reason(corners: Sequence[np.ndarray]) -> str:
    """What ``corners_unreached`` leaves open, as a mission's reason names it (start frame)."""
    where = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in corners)
    return (
        f"corners at {where} m (start frame) that no echo shows both walls reaching (within {CORNER_REACH_M:g} m):"
        " the room may go on there"
    )


THROUGH_CLEAR_M = 0.5  # a path crossing a wall's line this far from where that wall reflected: sound went through
THROUGH_END_M = 0.3  # ... and at least this far from the polygon's corners (a corner's own echo passes there)
RECEIVER_WAYS = 8  # microphone places round a stop that ``sure_bounces`` traces paths to
THROUGH_ORDER, THROUGH_IMAGE_M = 3, 0.05  # an image within this of the polygon's own (to this order) is theirs


def polygon_images(poly: Polygon, p: np.ndarray, order: int) -> np.ndarray:
    """The image sources of ``p`` in ``poly``'s wall lines up to ``order`` (no visibility test: a superset)."""
    return np.asarray([q for q, _ in _chains(poly, p, order)]).reshape(-1, 2)


def heard_through(
    poly: Polygon,
    heard: Sequence[HeardEcho],
    places: Sequence[np.ndarray],
    images: Sequence[np.ndarray],
    min_places: int = 2,
) -> list[tuple[np.ndarray, Wall]]:
    """Where sound was heard through a wall of ``poly``: (the crossing point, the wall heard beyond).

    An image that the reflective-point test dropped as of higher order, read as a first-order echo,
    reflects beyond one of the polygon's walls. If it is no image of the polygon's own walls (to the
    third order), its path crosses that wall's line well away from every point where the wall was
    heard reflecting, and the same wall beyond is heard so from two places at least 0.2 m apart, the
    line may hold an opening there: the room is not convex (an L's far wall heard through the opening
    beside its reflex corner). Not proof: in convex rooms an image of a higher order, or a spurious
    one, can pass these tests too, so a mission names it only in a failure, as what it could not explain
    (``walls_beyond`` is the strict form a success must not leave).
    """
    n = len(poly.walls)
    edges = [(poly.corners[(i + 1) % n] - poly.corners[i]) / poly.sides[i] for i in range(n)]
    # per wall of the polygon: where along its edge it was heard reflecting
    along = [(pts - poly.corners[i]) @ edges[i] for i, pts in enumerate(wall_reflections(poly, heard))]
    found: list[tuple[np.ndarray, Wall, np.ndarray]] = []  # crossing, wall beyond, heard from
    for p, imgs in zip(places, images, strict=True):
        known = polygon_images(poly, p, THROUGH_ORDER)
        for q in imgs:
            if len(known) and float(np.min(np.linalg.norm(known - q, axis=1))) <= THROUGH_IMAGE_M:
                continue  # an image of the polygon's own walls: its path bounced where they are
            m = (p + q) / 2  # where the robot's own path to the image would reflect
            for i, w in enumerate(poly.walls):
                dp, dm = float(w.signed_distance(p)[0]), float(w.signed_distance(m)[0])
                if not (dp < 0 < dm):
                    continue
                x = p + (m - p) * (dp / (dp - dm))
                t = float((x - poly.corners[i]) @ edges[i])
                clear = len(along[i]) == 0 or float(np.min(np.abs(along[i] - t))) >= THROUGH_CLEAR_M
                if THROUGH_END_M <= t <= poly.sides[i] - THROUGH_END_M and clear:
                    found.append((x, wall_from_image(q, p), p))
    out = []
    for x, w, _ in found:
        if independent_places([r for _, v, r in found if approx_equal(v, w)]) >= min_places:
            out.append((x, w))
    return out


def independent_places(places: Sequence[np.ndarray], apart_m: float = 0.2) -> int:
    """How many of ``places`` lie at least ``apart_m`` from each other (a revisited place adds nothing)."""
    kept: list[np.ndarray] = []
    for p in places:
        if all(np.linalg.norm(p - q) >= apart_m for q in kept):
            kept.append(p)
    return len(kept)


BEYOND_PLACES = 3  # a wall beyond the map's, heard from this many places: as many as confirm a wall


def walls_beyond(
    poly: Polygon, heard: Sequence[HeardEcho], places: Sequence[np.ndarray], loud: Sequence[np.ndarray]
) -> list[tuple[np.ndarray, Wall]]:
    """``heard_through`` on the evidence that confirms a wall: among each stop's strong images (``loud``,
    heard as loudly as a first-order echo), the same wall beyond one of ``poly``'s, heard from
    ``BEYOND_PLACES`` places. The map cannot explain a wall it would confirm: a T's stem, heard through
    the gap in its bar's wall. Convex rooms' stray images come from two places at most, and faint."""
    return heard_through(poly, heard, places, loud, BEYOND_PLACES)


def beyond_reason(found: Sequence[tuple[np.ndarray, Wall]]) -> str:
    """What ``walls_beyond`` found, as a mission's reason names it (start frame); empty if nothing."""
    if not found:
        return ""
    where = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in _apart([x for x, _ in found])[:3])
    return (
        f"a wall heard through the map's walls at {where} m (start frame), as loud and from as many places"
        f" ({BEYOND_PLACES}) as a wall is confirmed from: the room goes on there"
    )


def _apart(points: Sequence[np.ndarray], apart_m: float = 0.5) -> list[tuple[float, float]]:
    where: list[tuple[float, float]] = []
    for x in points:
        if all(math.dist(x, q) > apart_m for q in where):
            where.append((float(x[0]), float(x[1])))
    return where


def through_reason(found: Sequence[tuple[np.ndarray, Wall]]) -> str:
    """What ``heard_through`` found, as a mission's reason names it (start frame); empty if nothing."""
    if not found:
        return ""
    where = _apart([x for x, _ in found])
    text = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in where[:3])
    more = f" and {len(where) - 3} more places" if len(where) > 3 else ""
    return (
        f"sound heard through the map's walls at {text}{more} m (start frame), away from where they reflected,"
        " from two places or more, that no image of the map's walls explains: an opening (the room not convex"
        " there; walls beyond one are not mapped yet) or an echo of a higher order"
    )


def not_closed_reason(
    why: str,
    poly: Polygon,
    heard: Sequence[HeardEcho],
    places: Sequence[np.ndarray],
    images: Sequence[np.ndarray],
    confirmed: int,
) -> str:
    """A closed polygon the evidence does not support, as a mission's reason says it (both planners):
    what is open, sound heard through its walls (``heard_through``), and the walls confirmed."""
    through = through_reason(heard_through(poly, heard, places, images))
    return f"room not closed: {why}{'; ' + through if through else ''}; {confirmed} walls confirmed"
