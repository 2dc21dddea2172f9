"""Walls as segments and the simple polygon they close (estimation.floorplan), on L, T and U rooms.

The echoes are made from the true polygon, as the image method has them: a wall's first-order
echo is heard from a place only if its reflection point lies on that wall's edge and nothing
stands between (the path there and back crosses no other edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from roomhear_svc.estimation.floorplan import (
    Segment,
    chained_walls,
    close_floor_plan,
    echo_paths,
    openings,
    reflex_corners,
    segments_of,
)
from roomhear_svc.estimation.walls import Wall, canonical, room_polygon

ROOMS = {
    "L": [[0, 0], [6, 0], [6, 3], [3.2, 3], [3.2, 5], [0, 5]],
    "T": [[2, 0], [5, 0], [5, 3], [7, 3], [7, 5], [0, 5], [0, 3], [2, 3]],
    "U": [[0, 0], [6, 0], [6, 5], [4.5, 5], [4.5, 2], [1.5, 2], [1.5, 5], [0, 5]],
    "box": [[0, 0], [6, 0], [6, 4], [0, 4]],  # convex: the plan is Theorem 1's polygon
    "pentagon": [[0, 0], [5, -0.5], [6.5, 3], [3, 5.5], [-0.5, 3.5]],
}
MICS = 0.3 * np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


@dataclass(frozen=True)
class Echo:
    image: np.ndarray
    source: np.ndarray
    mics: np.ndarray
    wall: Wall


def _crosses(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    def side(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> float:
        return float((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))

    return side(p, q, a) * side(p, q, b) < -1e-12 and side(a, b, p) * side(a, b, q) < -1e-12


def inside(corners: np.ndarray, p: np.ndarray) -> bool:
    n, hit = len(corners), False
    for i in range(n):
        a, b = corners[i], corners[(i + 1) % n]
        if (a[1] > p[1]) != (b[1] > p[1]) and p[0] < a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]):
            hit = not hit
    return hit


def echoes(corners: np.ndarray, places: list[np.ndarray]) -> list[Echo]:
    """Every first-order echo each place hears in the room ``corners`` (counter-clockwise)."""
    out = []
    n = len(corners)
    for s in places:
        for i in range(n):
            a, b = corners[i], corners[(i + 1) % n]
            d = (b - a) / np.linalg.norm(b - a)
            normal = np.array([d[1], -d[0]])  # out of the room, for counter-clockwise corners
            dist = float((s - a) @ normal)
            if dist >= 0:
                continue  # the wall faces away from this place
            image = s - 2 * dist * normal
            mics = s + MICS
            ends = []
            for m in mics:  # where the path image -> microphone crosses the wall's line
                u = m - image
                ends.append(image + u * float((a - image) @ normal) / float(u @ normal))
            t = np.array([(e - a) @ d for e in ends])
            if np.any(t <= 0) or np.any(t >= float(np.linalg.norm(b - a))):
                continue  # some path reflects off the line beyond the edge: no wall there
            paths = [(x, e) for x, e in zip(mics, ends, strict=True)] + [(s, e) for e in ends]
            blocked = any(
                _crosses(x, e, corners[j], corners[(j + 1) % n]) for x, e in paths for j in range(n) if j != i
            )
            if not blocked:
                out.append(Echo(image, s, mics, canonical(normal, float(normal @ a))))
    return out


def true_lines(corners: np.ndarray) -> list[Wall]:
    """Each edge's line, in order; collinear edges (a T's shoulders, a U's arms) share one."""
    walls: list[Wall] = []
    for i in range(len(corners)):
        a, b = corners[i], corners[(i + 1) % len(corners)]
        d = (b - a) / np.linalg.norm(b - a)
        normal = np.array([d[1], -d[0]])
        w = canonical(normal, float(normal @ a))
        if not any(abs(w.angle_rad - v.angle_rad) < 1e-9 and abs(w.offset_m - v.offset_m) < 1e-9 for v in walls):
            walls.append(w)
    return walls


def places_in(corners: np.ndarray, step: float = 0.6, margin: float = 0.5) -> list[np.ndarray]:
    """Listening places on a grid over the room, ``margin`` from every wall."""
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    out = []
    for x in np.arange(lo[0] + margin, hi[0] - margin + 1e-9, step):
        for y in np.arange(lo[1] + margin, hi[1] - margin + 1e-9, step):
            p = np.array([x, y])
            n = len(corners)
            near = min(_point_segment(p, corners[i], corners[(i + 1) % n]) for i in range(n))
            if inside(corners, p) and near >= margin:
                out.append(p)
    return out


def _turn(corners: np.ndarray, i: int) -> float:
    u, v = corners[i] - corners[i - 1], corners[(i + 1) % len(corners)] - corners[i]
    return float(u[0] * v[1] - u[1] * v[0])


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(float((p - a) @ (b - a)) / float((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


@pytest.mark.parametrize("name", sorted(ROOMS))
def test_walls_heard_from_the_room_close_the_true_polygon_reflex_corners_included(name):
    """Convex or not, the heard walls close the true polygon, and its reflex corners are named."""
    corners = np.asarray(ROOMS[name], dtype=float)
    heard = echoes(corners, places_in(corners))
    lines = true_lines(corners)
    paths = echo_paths(heard)  # built once for every wall, as the planner does
    segments = [s for w in lines for s in segments_of(w, paths)]
    poly = close_floor_plan(segments, openings(lines, paths))
    assert poly is not None
    assert len(poly.corners) == len(corners)
    for c in corners:  # every true corner, to the millimetre
        assert np.min(np.linalg.norm(poly.corners - c, axis=1)) < 1e-3
    x, y = corners[:, 0], corners[:, 1]
    assert poly.area == pytest.approx(0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))), rel=1e-6)
    true_reflex = {i for i in range(len(corners)) if _turn(corners, i) < 0}
    got = {int(np.argmin(np.linalg.norm(corners - poly.corners[k], axis=1))) for k in reflex_corners(poly)}
    assert got == true_reflex and bool(got) == (name in "LTU")
    if not got:  # convex: the same polygon as Theorem 1's from the lines
        lines_poly = room_polygon(true_lines(corners - corners.mean(axis=0)))  # lines' frame: inside the room
        assert lines_poly is not None and lines_poly.area == pytest.approx(poly.area)


def test_the_lines_alone_close_the_l_as_its_bounding_rectangle_and_the_segments_do_not():
    """Issue 20's mission heard the L's four outer walls from its lower arm: their lines close a 6 x 5 m
    rectangle (Theorem 1), but the heard parts stop where the arm ends and close nothing: not a room yet."""
    corners = np.asarray(ROOMS["L"], dtype=float)
    lower = [p for p in places_in(corners) if p[1] < 2.6]
    heard = echoes(corners, lower)
    lines = true_lines(corners)
    outer = [lines[i] for i in (0, 1, 4, 5)]  # y = 0, x = 6, y = 5, x = 0
    assert room_polygon(outer) is not None  # the rectangle the lines make
    assert segments_of(lines[3], heard) == []  # the inner wall x = 3.2 is not heard from the lower arm
    assert close_floor_plan([s for w in lines for s in segments_of(w, heard)]) is None


def test_a_wall_heard_from_its_far_side_keeps_the_room_on_the_side_it_was_heard_from():
    """In a U the notch's right wall faces away from the start: its segment's normal points out of the
    room, whichever way the start-frame line has it."""
    corners = np.asarray(ROOMS["U"], dtype=float)
    heard = echoes(corners, places_in(corners))
    notch_right = true_lines(corners)[3]  # x = 4.5 from y = 5 down to y = 2, the room at x > 4.5
    (seg,) = segments_of(notch_right, heard)
    assert seg.normal == pytest.approx([-1.0, 0.0])
    assert seg.offset_m == pytest.approx(-4.5)
    top, bottom = seg.at(seg.lo_m), seg.at(seg.hi_m)  # the way round the room runs down this wall
    assert 5.0 >= top[1] > bottom[1] >= 2.0


def test_two_parts_of_one_wall_make_one_edge_unless_sound_went_through_between_them():
    """A wall heard in two parts (nobody listened in front of its middle) is still one wall; but an echo
    whose path crossed its line between them shows an opening there, and the plan does not close."""
    bottom = [Segment(np.array([0.0, -1.0]), 0.0, 0.4, 1.5), Segment(np.array([0.0, -1.0]), 0.0, 3.5, 5.6)]
    rest = [
        Segment(np.array([1.0, 0.0]), 6.0, 0.4, 3.6),
        Segment(np.array([0.0, 1.0]), 4.0, -5.6, -0.4),
        Segment(np.array([-1.0, 0.0]), 0.0, -3.6, -0.4),
    ]
    poly = close_floor_plan(bottom + rest)
    assert poly is not None and len(poly.corners) == 4 and poly.area == pytest.approx(24.0)
    assert close_floor_plan(bottom + rest, np.array([[2.5, 0.0]])) is None
    assert close_floor_plan(bottom + rest, np.array([[2.5, 0.3]])) is not None  # not on the wall: no matter


def test_a_corner_cannot_cut_off_a_heard_part_of_a_wall():
    """Two walls whose heard parts overlap past their lines' crossing cannot follow one another."""
    bottom = Segment(np.array([0.0, -1.0]), 0.0, 0.5, 5.5)  # y = 0, heard from x = 0.5 to 5.5
    right = Segment(np.array([1.0, 0.0]), 4.0, 0.5, 2.5)  # x = 4: its corner with the bottom at x = 4 < 5.5
    top = Segment(np.array([0.0, 1.0]), 3.0, -5.0, -1.0)
    left = Segment(np.array([-1.0, 0.0]), 0.0, -2.5, -0.5)
    assert close_floor_plan([bottom, right, top, left]) is None
    ok = Segment(np.array([1.0, 0.0]), 6.0, 0.5, 2.5)
    poly = close_floor_plan([bottom, ok, Segment(np.array([0.0, 1.0]), 3.0, -5.5, -0.5), left])
    assert poly is not None and poly.area == pytest.approx(18.0)
    assert math.isclose(float(np.max(poly.corners[:, 0])), 6.0)


def test_a_known_wall_stands_where_it_was_heard_so_sound_and_the_robot_pass_its_line_elsewhere():
    """The L's wall at y = 3 heard from its lower arm only stands over x >= 3.2 (and a little past where
    it was heard): a path up into the other arm at x = 1.5 crosses its line and is not blocked, one at
    x = 4.5 is; a wall known from its line only stands everywhere."""
    from roomhear_svc.estimation.floorplan import stretches
    from roomhear_svc.planning.floorplan import clear_run

    corners = np.array(ROOMS["L"], dtype=float)
    heard = echoes(corners, [np.array([x, 1.5]) for x in (4.0, 4.6, 5.2)])
    y3 = canonical(np.array([0.0, 1.0]), 3.0)
    (st,) = stretches(y3, heard)
    assert min(st.a[0], st.b[0]) >= 3.2 and max(st.a[0], st.b[0]) <= 6.0
    assert not st.blocks(np.array([1.5, 1.5]), np.array([1.5, 4.5]))
    assert st.blocks(np.array([4.5, 1.5]), np.array([4.5, 4.5]))
    (line,) = stretches(y3, [])
    assert line.blocks(np.array([1.5, 1.5]), np.array([1.5, 4.5]))
    up, c = np.array([0.0, 1.0]), 0.6
    assert clear_run(np.array([1.5, 2.0]), up, [st], c, 2.0) == 2.0  # past the reflex corner, into the other arm
    assert math.isclose(clear_run(np.array([4.5, 1.5]), up, [st], c, 2.0), 3.0 - c - 1.5)
    assert math.isclose(clear_run(np.array([4.5, 3.9]), -up, [st], c, 2.0), 3.9 - 3.0 - c)  # from beyond it
    moved = st.seen_from(np.array([1.0, 1.0, math.pi / 2]))  # the robot at (1, 1) facing +y: y = 3 is 2 m ahead
    assert math.isclose(float(moved.wall.signed_distance(np.array([0.0, 0.0]))[0]), -2.0)


def test_the_way_from_one_arm_of_a_u_to_the_other_goes_round_the_inner_walls_and_keeps_the_clearance():
    """In the U, from its right arm to its left: the straight way meets the inner wall x = 4.3, so the way
    starts down the right arm, below the inner walls' ends; followed leg by leg (each a straight run the
    walls allow), it reaches the left arm. Walled in, there is no way."""
    from roomhear_svc.estimation.floorplan import Stretch
    from roomhear_svc.planning.floorplan import clear_run, route

    def stand(a: tuple[float, float], b: tuple[float, float], normal: tuple[float, float]) -> Stretch:
        n = np.asarray(normal, dtype=float)
        return Stretch(canonical(n, float(n @ np.asarray(a, dtype=float))), np.asarray(a, float), np.asarray(b, float))

    inner = [stand((4.3, 2.2), (4.3, 5.0), (1.0, 0.0)), stand((1.7, 2.2), (4.3, 2.2), (0.0, 1.0))]
    inner.append(stand((1.7, 2.2), (1.7, 5.0), (-1.0, 0.0)))
    c, here, goal = 0.57, np.array([5.1, 4.0]), np.array([0.85, 4.0])
    visited = np.array([[3.0, 1.0], [5.1, 4.0], [0.85, 1.0]])
    first = route(here, goal, inner, c, visited)
    assert first is not None and first[1] < 2.2 - c + 0.1  # below the inner walls' ends
    for _ in range(6):  # leg by leg, as the planner goes
        q = route(here, goal, inner, c, visited)
        if q is None:
            break
        gap = float(np.linalg.norm(q - here))
        assert clear_run(here, (q - here) / gap, inner, c, gap) >= gap - 1e-6
        here = q
    assert np.linalg.norm(here - goal) < 1e-9
    box = [stand((0.0, 0.0), (6.0, 0.0), (0.0, -1.0)), stand((6.0, 0.0), (6.0, 5.0), (1.0, 0.0))]
    box += [stand((6.0, 5.0), (0.0, 5.0), (0.0, 1.0)), stand((0.0, 5.0), (0.0, 0.0), (-1.0, 0.0))]
    assert route(np.array([3.0, 2.5]), np.array([8.0, 2.5]), box, c, np.array([[3.0, 2.5], [8.0, 2.5]])) is None


def test_an_unheard_short_wall_leaves_the_ends_of_its_neighbours_free_and_says_which_way_the_room_lies():
    """An L whose reflex wall at y = 2 is 0.8 m long, never heard (too near the arm's end wall to stand in
    front of with the arms out): the plan stays open at the end wall's top and the reflex wall's foot, each
    with the room on its -x side; heard, it closes and nothing is free."""
    from roomhear_svc.estimation.floorplan import free_ends

    corners = np.array([[0, 0], [3.1, 0], [3.1, 2], [2.3, 2], [2.3, 4.2], [0, 4.2]], dtype=float)
    heard = echoes(corners, places_in(corners, step=0.3, margin=0.3))
    lines = true_lines(corners)
    short = lines[2]
    assert abs(short.offset_m - 2.0) < 1e-9 and segments_of(short, heard)
    unheard = [h for h in heard if h.wall is not short]
    ends = free_ends([s for w in lines if w is not short for s in segments_of(w, unheard)])
    assert len(ends) == 2
    (top, out1, n1), (foot, out2, n2) = sorted(ends, key=lambda e: -float(e[0][0]))
    assert abs(top[0] - 3.1) < 1e-9 and 1.5 < top[1] <= 2.0  # the end wall, heard up to below the short wall
    assert abs(foot[0] - 2.3) < 1e-9 and 2.0 <= foot[1] < 2.5  # the reflex wall, from above it
    assert np.allclose(out1, [0.0, 1.0]) and np.allclose(out2, [0.0, -1.0])  # each goes on towards the other
    assert np.allclose(n1, [-1.0, 0.0]) and np.allclose(n2, [-1.0, 0.0])
    assert free_ends([s for w in lines for s in segments_of(w, heard)]) == []


def test_a_wall_two_ends_reach_for_leaves_one_of_them_free():
    """An L whose stub (1.6 x 0.9 m) the robot has not entered: its wall x = 1.59 unheard. Each end beside
    the stub has a wall within reach alone (the top wall's end the right wall, the reflex wall's end the
    left wall), but not both at once: the stub is where the plan goes on, and an end there is free."""
    from roomhear_svc.estimation.floorplan import free_ends

    corners = np.array([[0, 0], [2.26, 0], [2.26, 3.06], [1.59, 3.06], [1.59, 3.95], [0, 3.95]], dtype=float)
    main = [p for p in places_in(corners, step=0.25, margin=0.35) if p[1] < 2.9]
    heard = echoes(corners, main)
    lines = true_lines(corners)
    stub = next(w for w in lines if abs(w.offset_m - 1.59) < 1e-9 and abs(math.cos(w.angle_rad)) > 0.99)
    assert not segments_of(stub, heard)  # not heard from the main part
    ends = free_ends([s for w in lines for s in segments_of(w, heard)])
    near = [_point_segment(e[0], corners[3], corners[4]) for e in ends]
    assert len(ends) == 2 and max(near) < 0.3  # the two ends beside the unheard wall


def test_sound_through_a_wall_holds_the_plan_open_but_a_crossing_where_two_lines_meet_does_not():
    """A path that crossed the L's reflex wall line y = 3 right beside the wall x = 0 lies on both lines:
    no evidence against x = 0. Sound through x = 0 anywhere else is: no plan with that edge."""
    corners = np.asarray(ROOMS["L"], dtype=float)
    heard = echoes(corners, places_in(corners))
    lines = true_lines(corners)
    segments = [s for w in lines for s in segments_of(w, heard)]
    assert close_floor_plan(segments, np.array([[0.0, 3.0]])) is not None
    assert close_floor_plan(segments, np.array([[0.0, 2.0]])) is None


def test_a_line_where_three_parallel_walls_mirror_an_echo_is_named_a_chain():
    """Reflections across parallel lines at a, b, c make the reflection across a - b + c: an echo that
    bounced so is heard as a first-order echo of that line. A line past a room's bottom by its depth
    (bottom, top, bottom: 2 * 0 - 8.12) is one, and the top, its mirror across the bottom, is one with
    it; so is every line of a symmetric U's four (0 - 1.7 + 4.3 = 6 and so on); the walls of a room
    without such a coincidence are none."""
    bar = [Wall(-math.pi / 2, 0.0), Wall(math.pi / 2, 8.12), Wall(0.0, 5.37), Wall(math.pi, 0.0)]
    past = Wall(-math.pi / 2, 8.12)  # the line y = -8.12
    assert chained_walls(bar) == []
    assert chained_walls([*bar, past]) == [1, 4]
    u = [Wall(math.pi, 0.0), Wall(0.0, 1.7), Wall(math.pi, -4.3), Wall(0.0, 6.0), Wall(-math.pi / 2, 0.0)]
    assert chained_walls(u) == [0, 1, 2, 3]
    assert chained_walls([Wall(math.pi, 0.0), Wall(0.0, 1.7), Wall(math.pi, -4.1), Wall(0.0, 6.0)]) == []


@pytest.mark.parametrize("name", ["L", "T", "U"])
def test_a_reflex_corners_listening_points_stand_in_the_room_in_front_of_each_of_its_walls(name):
    """The room lies outside a reflex corner's angle: one place in front of each wall, beside the corner,
    inside the true room, the clearance from every edge, nearest to the wall it listens to."""
    from roomhear_svc.planning.floorplan import reflex_listening_points

    corners = np.asarray(ROOMS[name], dtype=float)
    lines = true_lines(corners)
    paths = echo_paths(echoes(corners, places_in(corners)))
    poly = close_floor_plan([s for w in lines for s in segments_of(w, paths)], openings(lines, paths))
    assert poly is not None and reflex_corners(poly)
    n, clear = len(poly.corners), 0.65
    edges = [(poly.corners[i], poly.corners[(i + 1) % n]) for i in range(n)]
    for k in reflex_corners(poly):
        for p, edge in zip(reflex_listening_points(poly, k, clear), ((k - 1) % n, k), strict=True):
            assert inside(corners, p)
            away = [_point_segment(p, a, b) for a, b in edges]
            assert min(away) >= clear - 1e-9 and int(np.argmin(away)) == edge
            assert away[edge] == pytest.approx(clear + 0.05)
