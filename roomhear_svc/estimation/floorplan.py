"""Floor plans that need not be convex: walls as segments, and the simple polygon they close.

Theorem 1 closes a convex room from wall *lines*: the half-planes intersect in the room. In an
L-shaped room the lines of the two walls at the reflex corner cut the room in two, and the
lines' polygon is wrong (issue 20: the L's bounding rectangle). Here a wall is the part of its
line where its echoes were heard reflecting (each first-order echo reflects at the point where
its path meets the wall), oriented by where it was heard from: the room is on the listener's
side. The room is then the simple polygon whose edges run along the walls in turn, each corner
where one wall's line meets the next one's *beyond* both walls' heard parts (a wall goes on at
least as far as it was heard, and a corner cannot cut a heard part off).

Which wall follows which is an assignment: every wall has one successor and one predecessor,
and the choice that extends the heard parts least is taken (linear_sum_assignment). A closed
plan is one cycle through every wall, counter-clockwise and simple; anything else is not
closed. This is the structure; what the evidence must also show before a plan is a success
(every corner reached, every echo explained) is the planner's, as for Theorem 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from roomhear_svc.estimation.walls import (
    HeardEcho,
    Polygon,
    Wall,
    canonical,
    reflection_points,
    to_local,
)
from roomhear_svc.geometry import polygon_area, rotation

STRETCH_MARGIN_M = 0.3  # a wall is taken to go on this far past where it was heard reflecting
GAP_M = 0.6  # reflection points farther apart than this along a wall are two parts (maybe one wall)
MIN_TURN_DEG = 10.0  # walls meeting at a shallower angle than this are not told apart from one wall
UNREACHABLE = 1e9  # the cost of a successor that cannot follow (no corner beyond both heard parts)


@dataclass(frozen=True)
class Segment:
    """The heard part of a wall: its line ``normal . p = offset_m`` (``normal`` out of the room) and the
    stretch ``[lo_m, hi_m]`` along ``direction`` (the way round the room with the room on the left)."""

    normal: np.ndarray
    offset_m: float
    lo_m: float
    hi_m: float

    @property
    def direction(self) -> np.ndarray:
        return np.array([-self.normal[1], self.normal[0]])

    def at(self, t: float) -> np.ndarray:
        """The point ``t`` metres along the wall's line."""
        return self.normal * self.offset_m + t * self.direction

    def along(self, p: np.ndarray) -> float:
        return float(np.asarray(p, dtype=float) @ self.direction)

    @property
    def wall(self) -> Wall:
        return canonical(self.normal, self.offset_m)


@dataclass(frozen=True)
class Stretch:
    """Where a known wall stands: from ``a`` to ``b`` on its line, the part heard reflecting (or, for a
    wall known from its line only, the whole line: ``a`` and ``b`` far apart)."""

    wall: Wall
    a: np.ndarray
    b: np.ndarray

    def covers(self, x: np.ndarray, margin_m: float) -> bool:
        """Is ``x`` (on or near the line) within the stretch, ``margin_m`` past its ends?"""
        d = self.b - self.a
        length = float(np.linalg.norm(d))
        t = float((x - self.a) @ d) / max(length, 1e-9)
        return -margin_m <= t <= length + margin_m

    def distance(self, x: np.ndarray) -> float:
        """How far ``x`` is from the stretch (a segment)."""
        d = self.b - self.a
        t = float(np.clip((x - self.a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0))
        return float(np.linalg.norm(self.a + t * d - x))

    def blocks(self, p: np.ndarray, q: np.ndarray, margin_m: float = STRETCH_MARGIN_M) -> bool:
        """Does the segment p -> q cross the wall's line within the stretch (``margin_m`` past its ends)?"""
        dp, dq = float(self.wall.signed_distance(p)[0]), float(self.wall.signed_distance(q)[0])
        if dp * dq >= 0:
            return False
        return self.covers(p + (q - p) * (dp / (dp - dq)), margin_m)

    def seen_from(self, pose: np.ndarray) -> Stretch:
        """The stretch in the frame of a robot at ``pose`` (x, y, heading)."""
        r = rotation(pose[2])
        return Stretch(to_local(self.wall, pose), r.T @ (self.a - pose[:2]), r.T @ (self.b - pose[:2]))


def stretches(
    wall: Wall,
    heard: Sequence[HeardEcho],
    angle_tol_rad: float = math.radians(2.0),
    offset_tol_m: float = 0.05,
) -> list[Stretch]:
    """``wall``'s heard parts (``segments_of``) as stretches; its whole line if no echo matched it."""
    return stretches_of(wall, segments_of(wall, heard, angle_tol_rad, offset_tol_m))


def stretches_of(wall: Wall, parts: Sequence[Segment]) -> list[Stretch]:
    """``stretches`` from ``wall``'s heard parts, already found."""
    if not parts:
        d = np.array([-wall.normal[1], wall.normal[0]])
        return [Stretch(wall, wall.point - 1e3 * d, wall.point + 1e3 * d)]
    return [Stretch(wall, s.at(s.lo_m), s.at(s.hi_m)) for s in parts]


@dataclass(frozen=True)
class EchoPaths:
    """Echoes heard, as arrays: each echo's wall, its reflection points and the legs of its paths (source
    to reflection point, reflection point to microphone). Built once for the many walls a planner asks
    ``segments_of`` and ``openings`` about."""

    angles: np.ndarray  # [echoes] each echo's wall
    offsets: np.ndarray  # [echoes]
    points: list[np.ndarray]  # per echo, its finite reflection points [k, 2]
    sources: list[np.ndarray]  # per echo, its source
    legs_a: np.ndarray  # [legs, 2]: every source -> point leg, then every microphone -> point leg, echo by echo
    legs_b: np.ndarray  # [legs, 2]
    owner: np.ndarray  # [legs] the echo each leg belongs to


def echo_paths(heard: Sequence[HeardEcho] | EchoPaths) -> EchoPaths:
    """``heard``'s paths (``EchoPaths``); ``heard`` itself if it is one already."""
    if isinstance(heard, EchoPaths):
        return heard
    points, sources, legs_a, legs_b, owner = [], [], [], [], []
    for i, h in enumerate(heard):
        refl = reflection_points(h.image, h.mics, h.source)
        ok = np.all(np.isfinite(refl), axis=1)
        pts = refl[ok]
        points.append(pts)
        sources.append(np.asarray(h.source, dtype=float))
        legs_a += [np.broadcast_to(h.source, pts.shape), h.mics[ok]]
        legs_b += [pts, pts]
        owner.append(np.full(2 * len(pts), i))
    return EchoPaths(
        np.array([h.wall.angle_rad for h in heard], dtype=float),
        np.array([h.wall.offset_m for h in heard], dtype=float),
        points,
        sources,
        np.concatenate(legs_a).reshape(-1, 2) if legs_a else np.zeros((0, 2)),
        np.concatenate(legs_b).reshape(-1, 2) if legs_b else np.zeros((0, 2)),
        np.concatenate(owner) if owner else np.zeros(0, dtype=int),
    )


def _matching(paths: EchoPaths, wall: Wall, angle_tol_rad: float, offset_tol_m: float) -> np.ndarray:
    """Which echoes are of ``wall`` (``approx_equal``, every echo at once)."""
    turn = np.abs((paths.angles - wall.angle_rad + math.pi) % (2 * math.pi) - math.pi)
    return (turn <= angle_tol_rad) & (np.abs(paths.offsets - wall.offset_m) <= offset_tol_m)


def segments_of(
    wall: Wall,
    heard: Sequence[HeardEcho] | EchoPaths,
    angle_tol_rad: float = math.radians(2.0),
    offset_tol_m: float = 0.05,
    gap_m: float = GAP_M,
) -> list[Segment]:
    """The heard parts of ``wall``'s line, each oriented so that where it was heard from lies inside.

    A part is a run of the reflection points of the echoes that match the wall. The run breaks
    where some other echo's path crosses the line (sound went through: an opening, as between a T
    room's shoulders) and where the points leave a gap over ``gap_m`` (a U's arms, whose notch no
    path crosses because it is outside the room); ``close_floor_plan`` may join two parts across
    a gap again, never across a crossing. Empty if no echo matches (a wall known from its line only).
    """
    paths = echo_paths(heard)
    mine = np.flatnonzero(_matching(paths, wall, angle_tol_rad, offset_tol_m))
    if not sum(len(paths.points[i]) for i in mine):
        return []
    line = Segment(wall.normal, wall.offset_m, 0.0, 0.0)
    t = np.concatenate([paths.points[i] for i in mine]) @ line.direction
    order = np.argsort(t)
    src = np.concatenate([np.repeat(paths.sources[i][None], len(paths.points[i]), axis=0) for i in mine])
    t, src = t[order], src[order]
    crossed = openings([wall], paths, angle_tol_rad, offset_tol_m) @ line.direction
    out = []
    start = 0
    for k in range(1, len(t) + 1):
        if k < len(t) and t[k] - t[k - 1] <= gap_m and not np.any((crossed > t[k - 1]) & (crossed < t[k])):
            continue
        n, off, lo, hi = wall.normal, wall.offset_m, float(t[start]), float(t[k - 1])
        if float(np.mean(src[start:k] @ n - off)) > 0:  # heard from beyond the canonical side: flip it
            n, off, lo, hi = -n, -off, -hi, -lo
        out.append(Segment(n, off, lo, hi))
        start = k
    return out


def openings(
    walls: Sequence[Wall],
    heard: Sequence[HeardEcho] | EchoPaths,
    angle_tol_rad: float = math.radians(2.0),
    offset_tol_m: float = 0.05,
) -> np.ndarray:
    """Points (rows) where the paths of the echoes heard cross the lines of ``walls``, each echo's own
    wall aside: sound went through there, so no wall of the room stands on that spot."""
    paths = echo_paths(heard)
    a, b = paths.legs_a, paths.legs_b
    out = [np.zeros((0, 2))]
    for w in walls:
        n = w.normal
        other = ~_matching(paths, w, angle_tol_rad, offset_tol_m)[paths.owner]
        da = a[:, 0] * n[0] + a[:, 1] * n[1] - w.offset_m
        db = b[:, 0] * n[0] + b[:, 1] * n[1] - w.offset_m
        cross = other & (da * db < 0)
        f = (da[cross] / (da[cross] - db[cross]))[:, None]
        out.append(a[cross] + (b[cross] - a[cross]) * f)
    return np.concatenate(out)


CHAIN_TOL_M = 0.03  # a wall's line this near where an odd chain of three parallel walls mirrors is that chain's


def chained_walls(walls: Sequence[Wall], tol_m: float = CHAIN_TOL_M) -> list[int]:
    """The walls whose line is where others parallel to it mirror an echo: reflections across lines at a, b
    and c (b neither a nor c; a may be c) make the reflection across a - b + c, so an echo that bounced across
    them is heard as a first-order echo of that line, from everywhere it reaches. On a floor plan such a
    line can be confirmed past the room: a far wall heard again across the two walls facing each other,
    its path crossing the near one's line where that wall was not heard. It may be a real wall too (in a
    symmetric U each of the four parallel lines is the chain of the other three)."""
    out = []
    for k, w in enumerate(walls):
        along = [
            float(np.sign(v.normal @ w.normal)) * v.offset_m
            for j, v in enumerate(walls)
            if j != k and abs(float(v.normal @ w.normal)) > math.cos(math.radians(2.0))
        ]
        if any(
            abs(a - b + c - w.offset_m) < tol_m
            for i, a in enumerate(along)
            for j, b in enumerate(along)
            for m, c in enumerate(along)
            if i != j and j != m
        ):
            out.append(k)
    return out


def meet(a: Segment, b: Segment) -> np.ndarray | None:
    """Where the two walls' lines cross; None when they turn by less than ``MIN_TURN_DEG``."""
    m = np.array([a.normal, b.normal])
    if abs(float(np.linalg.det(m))) < math.sin(math.radians(MIN_TURN_DEG)):
        return None
    return np.linalg.solve(m, np.array([a.offset_m, b.offset_m]))


def _successor_costs(segments: Sequence[Segment], tol_m: float) -> tuple[np.ndarray, dict[tuple[int, int], np.ndarray]]:
    """How far each wall would have to go on past its heard part (and the next one start before its
    own) to meet each other as its successor, and those corners."""
    m = len(segments)
    cost = np.full((m, m), UNREACHABLE)
    corners: dict[tuple[int, int], np.ndarray] = {}
    for i, a in enumerate(segments):
        for j, b in enumerate(segments):
            if i == j:
                continue
            c = meet(a, b)
            if c is None:
                if _same_line(a, b, tol_m) and b.lo_m >= a.hi_m - tol_m:  # b goes on where a's part ends
                    cost[i, j] = max(b.lo_m - a.hi_m, 0.0)
                    corners[(i, j)] = a.at((a.hi_m + b.lo_m) / 2)
                continue
            past_a, before_b = a.along(c) - a.hi_m, b.lo_m - b.along(c)
            if past_a < -tol_m or before_b < -tol_m:
                continue  # that corner would cut off part of a wall that was heard
            cost[i, j] = max(past_a, 0.0) + max(before_b, 0.0)
            corners[(i, j)] = c
    return cost, corners


JOIN_M = 2.0  # a heard part's end that no wall meets within this (past both parts) is free


def free_ends(segments: Sequence[Segment], tol_m: float = 0.05) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Where an open plan goes on unheard: the ends of heard parts that no other wall meets within ``JOIN_M``
    (past both parts), each as (the end, the way out of the part there, its inward normal). The wall that
    turns there was not heard: a short wall at a reflex corner, too near the room's other walls to stand in
    front of with the arms out, is heard from in front of its neighbour's end.

    Also the ends the walls' one-to-one joining leaves without a partner (the choice that extends the
    parts least, as ``close_floor_plan`` makes it): each end alone may have a wall near it to meet, the
    same wall for two ends (an L's short reflex wall unheard, both walls beside it reaching for the end
    wall that only one of them meets)."""
    cost, _ = _successor_costs(segments, tol_m)
    no_succ = {i for i in range(len(segments)) if float(np.min(cost[i])) > JOIN_M}  # none near where it ends
    no_pred = {i for i in range(len(segments)) if float(np.min(cost[:, i])) > JOIN_M}  # ... where it starts
    if len(segments) >= 2:
        rows, cols = linear_sum_assignment(cost)
        unpaired = cost[rows, cols] >= UNREACHABLE
        no_succ |= set(rows[unpaired].tolist())
        no_pred |= set(cols[unpaired].tolist())
    out = []
    for i, seg in enumerate(segments):
        if i in no_succ:
            out.append((seg.at(seg.hi_m), seg.direction, -seg.normal))
        if i in no_pred:
            out.append((seg.at(seg.lo_m), -seg.direction, -seg.normal))
    return out


def _same_line(a: Segment, b: Segment, tol_m: float) -> bool:
    return float(a.normal @ b.normal) > math.cos(math.radians(1.0)) and abs(a.offset_m - b.offset_m) <= tol_m


def close_floor_plan(
    segments: Sequence[Segment], through: np.ndarray | None = None, tol_m: float = 0.05
) -> Polygon | None:
    """The simple counter-clockwise polygon the heard walls close; None while they close none (a wall
    with no successor, walls in more than one cycle, a polygon that crosses itself, or one with an
    edge where sound went ``through``: ``openings``). Two parts of one line may make one edge."""
    m = len(segments)
    if m < 3:
        return None
    cost, corners = _successor_costs(segments, tol_m)
    rows, cols = linear_sum_assignment(cost)
    if np.any(cost[rows, cols] >= UNREACHABLE):
        return None
    succ = dict(zip(rows.tolist(), cols.tolist(), strict=True))
    order = [0]
    while succ[order[-1]] != 0:
        order.append(succ[order[-1]])
        if len(order) > m:
            return None
    if len(order) != m:
        return None  # more than one cycle: not one room
    # corner k starts wall order[k]; where a part goes on along its own line there is no corner
    turns = [k for k in range(m) if meet(segments[order[k - 1]], segments[order[k]]) is not None]
    if len(turns) < 3:
        return None
    pts = np.array([corners[(order[k - 1], order[k])] for k in turns])
    if polygon_area(pts) <= 0 or not _simple(pts):
        return None
    if through is not None and _edge_through(pts, through, tol_m):
        return None
    sides = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
    return Polygon(pts, [segments[order[k]].wall for k in turns], sides)


def _edge_through(pts: np.ndarray, through: np.ndarray, tol_m: float) -> bool:
    """Does some point sound went through lie on an edge (off its ends by more than ``tol_m``)?

    A point where a path crossed another edge's line, and which lies on this edge only because the two
    lines meet there (a path up the room beside its wall crosses a reflex wall's line at the side
    wall), is no evidence against this edge: points on two lines at once are not counted."""
    n = len(pts)
    lines: list[tuple[np.ndarray, float]] = []  # distinct lines (unit normal, offset); collinear edges share one
    line_of = []
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        d = (b - a) / float(np.linalg.norm(b - a))
        normal = np.array([d[1], -d[0]])
        k = next(
            (k for k, (m, o) in enumerate(lines) if float(m @ normal) > 1 - 1e-6 and abs(o - float(normal @ a)) < 0.01),
            None,
        )
        if k is None:
            k = len(lines)
            lines.append((normal, float(normal @ a)))
        line_of.append(k)
    on = np.array([np.abs(through @ m - o) < 0.01 for m, o in lines])  # (line, point)
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        length = float(np.linalg.norm(b - a))
        along = (through - a) @ ((b - a) / length)
        alone = on[line_of[i]] & (on.sum(axis=0) == 1)
        if np.any(alone & (along > tol_m) & (along < length - tol_m)):
            return True
    return False


def _simple(pts: np.ndarray) -> bool:
    """No two edges that are not neighbours cross."""
    n = len(pts)
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if _crosses(a, b, pts[j], pts[(j + 1) % n]):
                return False
    return True


def _crosses(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    def side(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> float:
        return float((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))

    return side(p, q, a) * side(p, q, b) < 0 and side(a, b, p) * side(a, b, q) < 0


def reflex_corners(poly: Polygon) -> list[int]:
    """Indices of the corners where the room lies on the outside of the angle (the walls turn right)."""
    n = len(poly.corners)
    out = []
    for k in range(n):
        u = poly.corners[k] - poly.corners[k - 1]
        v = poly.corners[(k + 1) % n] - poly.corners[k]
        if u[0] * v[1] - u[1] * v[0] < 0:
            out.append(k)
    return out
