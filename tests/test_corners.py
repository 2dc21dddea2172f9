"""A closed polygon's corners checked for a short wall that no stop could have heard (planning.corners)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roomhear_svc.estimation.walls import Wall, room_polygon
from roomhear_svc.planning.corners import corners_unreached, listening_point, possible_chamfers
from sim.images import image_sources
from sim.room import Room

RECT = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [0.0, 5.0]])
MIDDLE = [np.array([3.0, 2.5]), np.array([3.4, 2.3]), np.array([2.7, 2.8])]


def corner_images(stop: np.ndarray) -> np.ndarray:
    """A right-angled room's corner images from ``stop`` (the point mirrored through each corner)."""
    return np.array([2 * c - stop for c in RECT])


def test_from_the_middle_without_corner_images_every_corner_may_hide_a_short_wall():
    left = possible_chamfers(RECT, MIDDLE, [np.zeros((0, 2))] * 3, np.array(MIDDLE), 1.0, 0.2)
    assert sorted(c.corner for c in left) == [0, 1, 2, 3]


def test_heard_corner_images_prove_right_angled_corners():
    images = [corner_images(s) for s in MIDDLE]
    assert possible_chamfers(RECT, MIDDLE, images, np.array(MIDDLE), 1.0, 0.2) == []
    images[0] = images[0][[0, 1, 3]]  # corner 2's image heard by nobody
    images[1] = images[1][[0, 1, 3]]
    images[2] = images[2][[0, 1, 3]]
    left = possible_chamfers(RECT, MIDDLE, images, np.array(MIDDLE), 1.0, 0.2)
    assert [c.corner for c in left] == [2]


def heard_from(room: Room, stops: list[np.ndarray]) -> list[np.ndarray]:
    """Every image ``room`` gives a stop (to the third order) that the simulator lets one of its four
    microphones (arms out 0.3 m) hear."""
    arms = 0.3 * np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    return [np.array([im.position for im in image_sources(room, s, s + arms, 3) if im.visible.any()]) for s in stops]


def test_an_l_rooms_missing_corner_is_not_shown_by_an_echo_that_only_sits_on_its_image():
    """The L's stub is 0.68 m deep; from 0.68 m above the floor wall, the floor wall, the side and the
    stub's wall parallel to the top give an image on the bounding rectangle's corner's, and moving
    along the floor wall keeps it there. Only places apart across both walls show a corner by echo."""
    l_room = Room(np.array([[0, 0], [6, 0], [6, 2.95], [3.8, 2.95], [3.8, 3.63], [0, 3.63]], dtype=float))
    box = room_polygon([Wall(-math.pi / 2, 0.0), Wall(0.0, 6.0), Wall(math.pi / 2, 3.63), Wall(math.pi, 0.0)])
    assert box is not None
    top_right = int(np.argmin(np.linalg.norm(box.corners - [6.0, 3.63], axis=1)))
    along = [np.array([x, 3.63 - 2.95]) for x in (2.3, 2.8, 3.3)]
    images = heard_from(l_room, along)
    for s, imgs in zip(along, images, strict=True):  # the coincidence, from the simulator's own images
        assert np.min(np.linalg.norm(imgs - (2 * box.corners[top_right] - s), axis=1)) < 1e-9
    assert any(np.allclose(c, [6.0, 3.63]) for c in corners_unreached(box, [], along, images))

    across = [np.array([2.3, 0.68]), np.array([2.6, 1.1]), np.array([2.9, 1.5])]
    rect = Room(box.corners)
    left = corners_unreached(box, [], across, heard_from(rect, across))
    assert left == []  # the rectangle's corners, each heard from places apart across its walls
    left = corners_unreached(box, [], across, heard_from(l_room, across))
    assert [tuple(np.round(c, 2)) for c in left] == [(6.0, 3.63)]


def test_a_wall_heard_reflecting_near_a_corner_rules_out_the_chamfers_that_would_cut_it_off():
    """A chamfer from ``a`` metres along one side to ``b`` along the other removes both walls nearer the
    corner than its ends: an echo reflecting there rules it out. Only the chamfers that leave every heard
    reflection point in the room stay possible."""
    empty = [np.zeros((0, 2))] * 3
    both = np.full((4, 2), 0.2)  # both walls of every corner heard reflecting 0.2 m from it
    assert possible_chamfers(RECT, MIDDLE, empty, np.array(MIDDLE), 1.0, 0.2, both) == []
    one = np.column_stack([np.full(4, 0.2), np.full(4, np.inf)])  # only the wall before each corner
    left = possible_chamfers(RECT, MIDDLE, empty, np.array(MIDDLE), 1.0, 0.2, one)
    assert sorted(c.corner for c in left) == [0, 1, 2, 3]
    for ch in left:
        before = RECT[ch.corner - 1] - RECT[ch.corner]
        a = (ch.p1 - RECT[ch.corner]) @ (before / np.linalg.norm(before))
        assert np.all(a <= 0.2 + 0.05 + 1e-9)  # each still possible one starts beside the corner on that side


def test_the_true_chamfer_stays_possible_until_a_stop_stands_in_front_of_it():
    """The room really has a wall from (6, 3.9) to (5.4, 5) (1.25 m) that none of these stops faced."""
    p1, p2 = np.array([6.0, 3.9]), np.array([5.4, 5.0])
    stops = [np.array([3.0, 2.5]), np.array([3.4, 2.3]), np.array([3.2, 2.0])]
    none = [np.zeros((0, 2))] * 3

    def corner2(stops_, images_):
        return next(
            (c for c in possible_chamfers(RECT, stops_, images_, np.array(stops_), 1.0, 0.2) if c.corner == 2), None
        )

    def covers(c) -> bool:
        near = (np.linalg.norm(c.p1 - p1, axis=1) < 0.15) & (np.linalg.norm(c.p2 - p2, axis=1) < 0.15)
        return c is not None and bool(np.any(near))

    before = corner2(stops, none)
    assert covers(before)
    goal = listening_point(before, RECT.mean(axis=0), 0.57)
    assert goal is not None
    assert np.all(goal > 0.57) and np.all(goal < RECT[2] - 0.57)  # inside, clear of the walls known
    after = corner2([*stops, goal], [*none, np.zeros((0, 2))])
    assert after is None or len(after) <= len(before) / 2  # one stop there rules most of them out
    seg = p2 - p1
    front = (p1 + p2) / 2 + 1.0 * np.array([-seg[1], seg[0]]) / np.linalg.norm(seg)  # 1 m in front of it
    assert (front - p1) @ np.array([-1.0, -0.55]) > 0  # (on the room's side)
    assert not covers(corner2([*stops, front], [*none, np.zeros((0, 2))]))


def test_a_chamfer_cannot_cut_off_a_place_the_robot_has_been():
    visited = np.array([*MIDDLE, [5.6, 4.6]])  # the robot drove deep into corner 2
    left = possible_chamfers(RECT, MIDDLE, [np.zeros((0, 2))] * 3, visited, 1.0, 0.2)
    c2 = next(c for c in left if c.corner == 2)
    inward = np.array([-1.0, -1.0])
    assert np.all(np.minimum((np.array([5.6, 4.6]) - c2.p1) @ inward, (np.array([5.6, 4.6]) - c2.p2) @ inward) <= 0.2)


def test_the_listening_point_for_a_lopsided_chamfer_stands_well_inside_its_strip_and_clear_of_the_walls():
    """A chamfer from 5 cm along one side to 1 m along the other: its strip (0.4 m wide past the
    reflection margins) runs off the corner's bisector. The robot must stand in it 0.57 m clear of
    both walls, and at least its arrival tolerance inside the strip's edges (a stop that near the
    point still hears the chamfer), or the corner is never shown free."""
    from roomhear_svc.estimation.walls import Wall
    from roomhear_svc.planning.corners import STRIP_MARGIN_M, Chamfers
    from roomhear_svc.planning.fast import ARRIVED_M

    apex = np.array([6.0, 5.0])  # the corner of x <= 6 and y <= 5
    p1, p2 = apex + [0.0, -0.05], apex + [-1.0, 0.0]
    ch = Chamfers(2, p1[None], p2[None], apex)
    walls = [Wall(0.0, 6.0), Wall(math.pi / 2, 5.0)]
    goal = listening_point(ch, RECT.mean(axis=0), 0.57, walls)
    assert goal is not None
    assert all(float(w.signed_distance(goal)[0]) <= -0.57 for w in walls)
    seg = p2 - p1
    length = float(np.linalg.norm(seg))
    t = float((goal - p1) @ seg) / length**2
    margin = STRIP_MARGIN_M / length
    assert min(t - margin, 1 - margin - t) * length >= ARRIVED_M
    assert corner2_left([goal], p1, p2) is False


def corner2_left(stops: list[np.ndarray], p1: np.ndarray, p2: np.ndarray) -> bool:
    """Whether a chamfer near p1-p2 at corner 2 of RECT is still possible after a stop at each of ``stops``."""
    left = [c for c in possible_chamfers(RECT, stops, [np.zeros((0, 2))] * len(stops), np.array(stops), 1.0, 0.2)]
    near = [np.any((np.linalg.norm(c.p1 - p1, axis=1) < 0.1) & (np.linalg.norm(c.p2 - p2, axis=1) < 0.1)) for c in left]
    return bool(any(near))


def test_an_acute_corners_chamfer_no_strip_fits_is_listened_for_from_in_front_of_the_corner():
    """A 58-degree corner and the chamfer from 1.09 m along one side to 5 cm along the other (polygon3d
    trial 140's last): the robot, 0.57 m clear of both walls, fits nowhere in its strip, so no point
    of it hears that chamfer. What rules it out is its wall heard reflecting nearer the corner; the
    nearest the robot gets is on the bisector, clear of both walls by the clearance asked for."""
    from roomhear_svc.estimation.walls import canonical, room_polygon
    from roomhear_svc.planning.corners import Chamfers, in_front_of

    half = math.radians(58.0) / 2
    u_a, u_b = np.array([1.0, 0.0]), np.array([math.cos(2 * half), math.sin(2 * half)])
    walls = [canonical(np.array([0.0, -1.0]), 0.0), canonical(np.array([-u_b[1], u_b[0]]), 0.0)]
    poly = room_polygon([*walls, canonical(np.array([1.0, 0.0]), 5.0)])
    assert poly is not None
    k = int(np.argmin(np.linalg.norm(poly.corners, axis=1)))
    assert np.linalg.norm(poly.corners[k]) < 1e-9
    ch = Chamfers(k, (1.09 * u_a)[None], (0.05 * u_b)[None], poly.corners[k].copy())
    assert listening_point(ch, poly.corners.mean(axis=0), 0.57, poly.walls) is None
    point = in_front_of(poly, k, 0.57)
    assert [float(w.signed_distance(point)[0]) for w in walls] == [
        pytest.approx(-0.57, abs=1e-9),
        pytest.approx(-0.57, abs=1e-9),
    ]
    assert float(point @ u_a) == pytest.approx(0.57 / math.tan(half))  # the nearest place to it along each wall


def test_an_acute_corner_no_strip_fits_is_listened_for_with_the_arms_drawn_in():
    """A 50-degree corner of a triangle: with the arms out the robot stands so far back from it that both
    walls reflect beyond a metre's chamfer (polygon trial 193, seed 1). The planner goes there with the
    arms drawn in, clear of both walls by the drawn-in clearance only, and moves with them in."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.estimation.walls import Wall
    from roomhear_svc.planning.base import Move, clearance
    from roomhear_svc.planning.corners import Chamfers
    from roomhear_svc.planning.fast import FastPlanner, Track

    a = math.radians(50.0)
    walls = [Wall(-math.pi / 2, 0.0), Wall(a + math.pi / 2, 0.0), Wall(0.0, 6.0)]  # y = 0, the slant, x = 6
    cfg = MissionConfig(seed=0, planner="fast")
    p = FastPlanner(cfg)
    places = [np.array([x, y]) for x, y in ((3.0, 1.0), (3.5, 1.0), (3.0, 1.5))]
    p.tracks = [Track([(s, w) for s in (1, 2, 3)], places, [0.0, 0.5, 1.0]) for w in walls]
    p._confirm()
    poly = p.map.polygon
    assert poly is not None
    k = int(np.argmin(np.linalg.norm(poly.corners, axis=1)))
    u_b = np.array([math.cos(a), math.sin(a)])
    ch = Chamfers(k, np.array([[1.09, 0.0]]), (0.05 * u_b)[None], poly.corners[k].copy())  # the one left
    assert listening_point(ch, poly.corners.mean(axis=0), clearance(cfg), poly.walls) is None
    p._chamfers_left = lambda _poly: [ch]  # type: ignore[method-assign]
    p.pose = np.array([1.8, 0.7, 0.0])
    goal = p._corner_to_check()
    assert goal is not None and p.tight
    inner = min(cfg.extensions_m)
    c = clearance(cfg, inner)
    assert c < clearance(cfg) - 0.2
    assert [float(w.signed_distance(goal)[0]) for w in walls[:2]] == [
        pytest.approx(-(c + 0.05), abs=1e-6),
        pytest.approx(-(c + 0.05), abs=1e-6),
    ]
    move = p._move(0.1, 0.0)
    assert isinstance(move, Move) and move.arms_m == inner


def test_the_robot_drives_to_a_listening_point_in_steps_and_listens_only_there_or_where_it_touched():
    """Between listening points in a closed polygon a stop hears only walls confirmed already: the
    planner asks for step after step (each a base move, at most ``step_m``) and a scan on arrival.
    A step that ends in contact found something the map lacks: the robot backs off and listens."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.estimation.walls import canonical
    from roomhear_svc.planning.base import Move, MoveResult, Scan
    from roomhear_svc.planning.fast import FastPlanner

    walls = [canonical(n, o) for n, o in (([0, -1], 0.0), ([1, 0], 6.0), ([0, 1], 5.0), ([-1, 0], 0.0))]
    cfg = MissionConfig(seed=0, planner="fast")

    def planner_at(here: list[float]) -> FastPlanner:
        pl = FastPlanner(cfg)
        pl.pose = np.array([*here, 0.0])
        pl.transit = (np.array([4.5, 3.5]), walls)
        return pl

    pl = planner_at([1.0, 1.0])
    steps = []
    action = pl._step_to(*pl.transit)
    while isinstance(action, Move):
        steps.append(math.hypot(action.dx_m, action.dy_m))
        pose = pl.pose + np.array([action.dx_m, action.dy_m, 0.0])
        action = pl.observe(MoveResult(pose, steps[-1], False))
    assert isinstance(action, Scan)
    assert np.linalg.norm(pl.pose[:2] - [4.5, 3.5]) < 0.05
    assert len(steps) == math.ceil(math.hypot(3.5, 2.5) / cfg.step_m) and max(steps) <= cfg.step_m + 1e-9
    drifting = planner_at([1.0, 1.0])  # a base whose spec lets it drift: listen before it may have by 5 cm
    drifting.cfg = MissionConfig(seed=0, planner="fast", odometry_error_frac=0.01, heading_drift_deg_per_m=0.5)
    first = drifting._step_to(*drifting.transit)
    assert isinstance(first, Move)
    moved = math.hypot(first.dx_m, first.dy_m)
    assert isinstance(
        drifting.observe(MoveResult(np.array([1.0 + first.dx_m, 1.0 + first.dy_m, 0.0]), moved, False)), Scan
    )
    touched = planner_at([1.0, 1.0])  # a step ran into something the map lacks: back off, listen there
    back = touched.observe(MoveResult(np.array([1.2, 1.1, 0.0]), 0.22, True))
    assert isinstance(back, Move) and math.hypot(back.dx_m, back.dy_m) == pytest.approx(0.4)
    towards = np.array([4.5, 3.5]) - [1.2, 1.1]
    assert np.array([back.dx_m, back.dy_m]) @ towards < 0  # the way it came
    assert isinstance(touched.observe(MoveResult(np.array([0.88, 0.86, 0.0]), 0.4, False)), Scan)
    assert touched.transit is None and not touched.transits  # and from now on after every step


def test_a_way_that_ran_into_something_is_not_tried_again_from_there_in_a_convex_room_too() -> None:
    """An L's reflex corner stands in the way to its bounding box's middle before the planner knows the room
    is not convex: a move that stopped in contact there must not be repeated from the same place."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.planning.base import Move, MoveResult, Scan
    from roomhear_svc.planning.fast import FastPlanner

    for seed in range(12):
        pl = FastPlanner(MissionConfig(seed=seed, planner="fast"))
        pl.pose = np.array([1.0, 1.0, 0.0])
        first = pl._move(0.5, 0.0)
        assert isinstance(first, Move) and not pl.plan
        assert isinstance(pl.observe(MoveResult(np.array([1.1, 1.0, 0.0]), 0.1, True)), Scan)
        for _ in range(3):
            again = pl._next_move([])
            assert isinstance(again, Move)
            assert again.dx_m / math.hypot(again.dx_m, again.dy_m) < 0.5  # not within 60 degrees of +x


PENTAGON = np.array([[0.0, 0.0], [6.0, 0.0], [7.5, 3.5], [3.0, 6.0], [-1.0, 3.0]])  # counter-clockwise, obtuse


def pentagon_walls() -> list[Wall]:
    from roomhear_svc.estimation.walls import canonical

    walls = []
    for a, b in zip(PENTAGON, np.roll(PENTAGON, -1, axis=0), strict=True):
        t = (b - a) / np.linalg.norm(b - a)
        n = np.array([t[1], -t[0]])  # outward
        off = float(n @ a)
        # two walls pass through the origin (a corner): their offset is 0 give or take rounding, whose sign
        # would flip ``canonical``'s normal inwards (it did, -5.6e-17 on numpy 2.4); the outward one is known
        walls.append(canonical(n, off) if abs(off) > 1e-9 else Wall(math.atan2(n[1], n[0]), 0.0))
    return walls


def test_before_its_walls_are_confirmed_the_robot_goes_to_check_a_corner_of_the_polygon_it_heard():
    """One stop has heard a pentagon's five walls (none confirmed: three places confirm a wall). Its obtuse
    corners each need a stop beside them to be shown free of a short wall, and those stops hear the walls
    again: the planner goes to the nearest corner's listening point now, not to the middle of the room."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.planning.base import clearance
    from roomhear_svc.planning.fast import FastPlanner, Track

    cfg = MissionConfig(seed=0, planner="fast")
    p = FastPlanner(cfg)
    here = np.array([4.5, 1.5])
    p.pose = np.array([*here, 0.0])
    p.tracks = [Track([(1, w)], [here.copy()], [0.0]) for w in pentagon_walls()]
    p.places, p.images, p.visited = [here.copy()], [np.zeros((0, 2))], [here.copy()]
    p._confirm()
    assert p.map.polygon is None  # heard from one place only
    goal = p._corner_ahead()
    assert goal is not None
    nearest = PENTAGON[int(np.argmin(np.linalg.norm(PENTAGON - here, axis=1)))]  # (6, 0): the true corner
    assert np.linalg.norm(goal - nearest) < np.linalg.norm(PENTAGON.mean(axis=0) - nearest) / 2
    assert all(-float(w.signed_distance(goal)[0]) >= clearance(cfg) - 1e-9 for w in pentagon_walls())
    assert p.corner_goal is not None and np.array_equal(p.corner_goal[1], goal)  # driven to, not stepped towards
    p.plan = True  # on a floor plan the lines' convex polygon is not the room: not there
    assert p._corner_ahead() is None
    p.plan = False
    p._chamfers_left = lambda _poly: []  # type: ignore[method-assign]  # every corner shown: as before
    assert p._corner_ahead() is None


def test_transits_resume_once_every_contact_lies_on_a_wall_of_the_map():
    """A transit ran into a wall the polygon of walls heard once lacked: the robot listened at every step
    since. Once the map has a wall where the robot touched, it transits again; a contact in the middle of
    the mapped room (something the map does not have) keeps it listening at every step."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.planning.fast import FastPlanner, Track

    def planner(contact: list[float]) -> FastPlanner:
        p = FastPlanner(MissionConfig(seed=0, planner="fast"))
        places = [np.array(q) for q in ((2.0, 2.0), (2.6, 2.0), (2.0, 2.6))]
        p.tracks = [Track([(s, w) for s in (1, 2, 3)], places, [0.0, 0.6, 1.2]) for w in pentagon_walls()]
        p._confirm()
        assert p.map.polygon is not None and len(p.map.polygon.walls) == 5
        p.contacts, p.transits = [np.array(contact)], False
        p._resume_transits()
        return p

    on_a_wall = 0.5 * (PENTAGON[1] + PENTAGON[2]) + 0.2 * np.array([-3.5, 1.5]) / math.hypot(3.5, 1.5)
    assert planner(on_a_wall.tolist()).transits
    assert not planner([3.0, 2.5]).transits
