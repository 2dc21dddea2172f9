"""Furniture in the simulator: finite reflectors, heard only where their reflection point is on them,
shadowing what is behind them, and in the robot's way.

Ground truth is geometry: the image of the source in a face's plane, where the line from it to a
microphone crosses that plane, and the path lengths that gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from roomhear_svc.estimation.toa import refine
from roomhear_svc.estimation.walls import Wall, room_polygon
from roomhear_svc.planning.reflectors import in_front, walls_behind
from sim import furniture
from sim.room import Room, RoomError
from sim.world import create

FS = 96_000
ROOM = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0, "rt60": 0.5}
SHELF = {"kind": "box", "center": [5.6, 2.5], "size": [0.4, 2.0, 2.0]}  # x 5.4-5.8, y 1.5-3.5, z 0-2


def _world(pieces: list, start: list[float], mic_height: float = 1.0):
    w = create({"room": {**ROOM, "furniture": pieces}, "start": start, "heading_deg": 0, "seed": 1,
                "mic_height_m": mic_height})  # fmt: skip
    w.set_arms(0.0, np.full(4, 0.5))
    return w


def _at(h: np.ndarray, path_m: float, c: float = 343.0) -> float:
    """The height of the band-limited pulse a path of ``path_m`` makes in ``h`` (interpolated: a pulse
    half a sample off the grid has samples of only 0.64 of its peak)."""
    k = int(path_m / c * FS)
    i = k - 1 + int(np.argmax(np.abs(h[k - 1 : k + 3])))
    return float(abs(refine(h, np.array([i]))[1][0]))


def _face_echo(mic: np.ndarray, src: np.ndarray, x_face: float) -> tuple[float, np.ndarray]:
    """The path off the plane x = x_face (facing -x), and where it reflects (x, y, z)."""
    img = np.array([2 * x_face - src[0], src[1], src[2]])
    t = (x_face - img[0]) / (mic[0] - img[0])
    return float(np.linalg.norm(mic - img)), img + t * (mic - img)


@pytest.mark.parametrize("y", [0.9, 1.4, 1.7, 2.5, 3.3, 3.6, 4.1])
def test_a_face_is_heard_exactly_where_its_reflection_point_falls_on_it(y):
    bare, furnished = _world([], [3.0, y]), _world([SHELF], [3.0, y])
    h0, _ = bare.render(0.04)
    h1, _ = furnished.render(0.04)
    src = np.array([3.0, y, 1.0])
    for m, mic in enumerate(furnished.mic_positions()):
        path, q = _face_echo(np.array([*mic, 1.0]), src, 5.4)
        on = 1.5 <= q[1] <= 3.5 and 0.0 <= q[2] <= 2.0
        got = _at(h1[m] - h0[m], path)  # the furniture's own arrivals (the walls' cancel out)
        want = np.sqrt(1 - furnished.room.furniture[0].absorption) / path
        if on:
            assert got == pytest.approx(want, rel=0.15), (y, m, q)
        else:
            assert got < 0.05 * want, (y, m, q)


def test_a_piece_below_the_microphones_plane_reflects_nothing_into_it():
    low = {**SHELF, "size": [0.4, 2.0, 0.8]}  # a sofa's back, under the 1 m plane: its reflection point is above it
    h0, _ = _world([], [3.0, 2.5]).render(0.04)
    h1, _ = _world([low], [3.0, 2.5]).render(0.04)
    mic = _world([low], [3.0, 2.5]).mic_positions()[0]
    path, _ = _face_echo(np.array([*mic, 1.0]), np.array([3.0, 2.5, 1.0]), 5.4)
    assert _at(h1[0] - h0[0], path) < 1e-3


def test_a_wall_behind_a_piece_is_shadowed_and_heard_beside_it():
    for y, shadowed in ((2.5, True), (0.8, False)):
        h0, _ = _world([], [3.0, y]).render(0.04)
        h1, _ = _world([SHELF], [3.0, y]).render(0.04)
        mic = _world([], [3.0, y]).mic_positions()[0]  # arm 0 points at the east wall (x = 6)
        path, _ = _face_echo(np.array([*mic, 1.0]), np.array([3.0, y, 1.0]), 6.0)
        wall = _at(h0[0], path)
        assert wall > 0.05
        assert (_at(h1[0], path) < 0.05 * wall) if shadowed else (_at(h1[0], path) == pytest.approx(wall, rel=1e-6))


def test_a_plate_reflects_from_both_sides_within_its_rectangle():
    table = furniture.parse([{"kind": "plate", "center": [2, 2], "size": [1.0, 0.6], "z_m": 0.75}],
                            Room(np.array(ROOM["corners"]), height=3.0).contains, 3.0, lambda m: 0.1)  # fmt: skip
    mics = np.array([[2.2, 2.0, 1.2], [3.0, 2.0, 1.2], [2.1, 2.1, 0.3]])
    for src, img_z in ((np.array([2.0, 2.0, 1.2]), 0.3), (np.array([2.0, 2.0, 0.3]), 1.2)):
        pos, gain, _ = furniture.images(table, src, mics)
        assert pos[0] == pytest.approx([2.0, 2.0, img_z])
        same_side = (mics[:, 2] > 0.75) == (src[2] > 0.75)
        # mic 1's reflection point lies 0.5 m along, at the rectangle's edge (x 1.5-2.5): on it
        assert list(gain[:, 0] > 0) == list(same_side)


def test_furniture_is_in_the_robots_way():
    w = _world([SHELF], [3.0, 2.5])
    out = w.move(3.0, 0.0, 0.0)  # straight at the shelf
    assert out.contact
    gap = 5.4 - w.pose[0]  # its face to the robot's centre
    assert gap == pytest.approx(w.clearance_radius(), abs=2e-3)
    with pytest.raises(ValueError, match="walls and furniture"):
        _world([SHELF], [5.2, 2.5])
    for seed in range(5):  # a drawn start keeps the arms' reach clear of it too
        w = create({"room": {**ROOM, "furniture": [SHELF]}, "seed": seed, "mic_height_m": 1.0})
        assert w.room.clear_of_furniture(w.pose[None, :2], w.clearance_radius(np.full(4, 0.5)))[0]


@pytest.mark.parametrize(
    ("piece", "message"),
    [
        ({**SHELF, "center": [5.9, 2.5]}, r"^furniture\[0\]: its footprint must lie inside the room"),
        ({**SHELF, "size": [0.4, 2.0, 3.5]}, r"^furniture\[0\].size: its top \(3.5 m\) must lie under the ceiling"),
        ({**SHELF, "kind": "sofa"}, r"^furniture\[0\].kind: one of box, plate"),
        ({**SHELF, "size": [0.4, 2.0]}, r"^furniture\[0\].size: \[w, d, h\]"),
        ({**SHELF, "colour": "red"}, r"^furniture\[0\].colour: unknown field"),
        ({**SHELF, "material": "unobtainium"}, r"^furniture\[0\].material: "),
        ({**SHELF, "yaw_deg": float("nan")}, r"^furniture\[0\].yaw_deg: a number in"),
    ],
)
def test_a_piece_the_room_cannot_hold_is_refused_naming_its_field(piece, message):
    with pytest.raises(RoomError, match=message):
        Room.from_dict({**ROOM, "furniture": [piece]})


def test_furniture_needs_a_3d_room_and_the_fast_engine():
    with pytest.raises(RoomError, match="^furniture: needs a room with a height"):
        Room.from_dict({"corners": ROOM["corners"], "furniture": [SHELF]})
    w = create({"room": {**ROOM, "furniture": [SHELF]}, "start": [3, 2.5], "engine": "pra", "mic_height_m": 1.0})
    with pytest.raises(ValueError, match="^engine: pyroomacoustics has no finite reflectors"):
        w.render(0.02)


def test_a_room_file_round_trips_its_furniture():
    room = Room.from_dict({**ROOM, "furniture": [SHELF, {"kind": "plate", "center": [2, 2], "size": [1, 0.6]}]})
    again = Room.from_dict(room.to_dict())
    assert again.furniture == room.furniture and again.furniture[1].z_m == 0.75


@pytest.mark.slow
@pytest.mark.parametrize("start", [[3.0, 2.5], [4.0, 1.0], [1.5, 1.5], [4.2, 2.5]])
def test_a_mission_maps_the_wall_behind_a_shelf_and_lists_the_shelf_as_a_reflector(start):
    """A shelf 2 m wide, 0.4 m in front of the east wall, spanning the microphones' plane: its face is heard
    as a wall from in front of it, the wall behind it through that line from beside it. The map holds the
    room's four walls, never the shelf's face; where the mission heard the face (from 1.5, 1.5 as a wall of
    its polygon first, from 4.2, 2.5 inside the polygon the wall behind had closed) it lists it as a
    reflector, on the face, over no more than the face."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.inprocess import sim_rig
    from roomhear_svc.mission import run_mission

    world = {"room": {**ROOM, "furniture": [SHELF]}, "start": start, "heading_deg": 0.0, "seed": 3,
             "mic_height_m": 1.0}  # fmt: skip
    rig = sim_rig(world, {"fidelity": "rir", "snr_db": None})
    cfg = MissionConfig(planner="fast", seed=3, space="3d", mic_height_m=1.0, max_stops=60)
    res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    assert res["success"], res["reason"]
    assert res["errors"]["shape_correct"] and res["errors"]["max_corner_error_m"] < 0.01
    face_x = 5.4 - start[0]  # the shelf's face in the start frame (heading 0: the room's axes)
    assert all(abs(w["offset_m"] - face_x) > 0.05 for w in res["walls"] if w["normal"][0] > 0.99)
    if start in ([1.5, 1.5], [4.2, 2.5]):
        assert len(res["reflectors"]) == 1
    for r in res["reflectors"]:
        assert r["normal"][0] > 0.999 and r["offset_m"] == pytest.approx(face_x, abs=0.01)
        ys = [p[1] + start[1] for p in r["heard_m"]]
        assert 1.45 <= min(ys) <= max(ys) <= 3.55  # on the face (y 1.5-3.5), no farther


# --- the mission's side: a surface in front of a parallel wall is a reflector (planning.reflectors) ---

SQUARE = room_polygon([Wall(0.0, 2.0), Wall(np.pi / 2, 2.0), Wall(np.pi, 2.0), Wall(-np.pi / 2, 2.0)])


@dataclass
class _Echo:  # a first-order echo as a planner keeps it (estimation.walls.HeardEcho)
    image: np.ndarray
    source: np.ndarray
    mics: np.ndarray
    wall: Wall


def _echo(p: np.ndarray, x_wall: float) -> _Echo:
    """The echo off the plane x = ``x_wall`` heard from ``p`` (its arms along the wall's line)."""
    img = np.array([2 * x_wall - p[0], p[1]])
    return _Echo(img, p, p + np.array([[0.0, 0.3], [0.0, -0.3], [0.0, 0.1], [0.0, -0.1]]), Wall(0.0, x_wall))


@pytest.mark.parametrize(
    ("depth", "ys", "found"),
    [
        (0.4, (-1.5, -1.0, 1.2), True),  # the wall behind heard past both ends of the shelf (y -0.5 to 0.5)
        (0.4, (-1.5, 1.2), False),  # from two places: not as often as a wall is confirmed
        (0.4, (-1.5, -1.2, -0.9), False),  # on one side only: a step of the boundary may look so (an L)
        (1.5, (-1.5, -1.0, 1.2), False),  # 1.5 m behind: the room goes on there (an L's arm), not furniture
    ],
)
def test_a_parallel_wall_heard_behind_a_polygon_wall_from_three_places_makes_it_a_reflector(depth, ys, found):
    """The polygon's east wall at x = 2, heard from in front of it over y -0.5..0.5 (a shelf's face); the
    room's wall behind it at 2 + depth, heard from stops at ``ys`` beside the shelf."""
    heard = [_echo(np.array([0.0, y]), 2.0) for y in (-0.4, 0.0, 0.4)]
    stops = [np.array([0.0, y]) for y in ys]
    loud = [np.array([[2 * (2 + depth) - p[0], p[1]]]) for p in stops]
    got = walls_behind(SQUARE, heard, stops, loud, (np.radians(2), 0.03))
    assert bool(got) is found
    if found:
        (b,) = got
        assert abs(SQUARE.walls[b.index].angle_rad) < 1e-9  # the east wall is the reflector
        assert b.wall.offset_m == pytest.approx(2 + depth) and len(b.views) == len(ys)


@pytest.mark.parametrize(
    ("x", "angle", "behind_ys", "expected"),
    [
        (1.6, 0.0, (-1.5, 1.5), True),  # 0.4 m in front, the east wall heard past both its ends
        (1.6, 0.0, (-1.5, -1.2), False),  # ... past one end only
        (0.5, 0.0, (-1.5, 1.5), False),  # 1.5 m in front
        (1.6, 0.1, (-1.5, 1.5), False),  # 6 degrees off
        (1.98, 0.0, (-1.5, 1.5), False),  # 2 cm: the wall itself
    ],
)
def test_a_surface_heard_in_front_of_a_parallel_polygon_wall_within_1_m_is_a_reflector(x, angle, behind_ys, expected):
    surface = [_echo(np.array([0.0, y]), x) for y in (-0.4, 0.4)]
    behind = [_echo(np.array([0.0, y]), 2.0) for y in behind_ys]
    w = Wall(angle, x)
    assert in_front(SQUARE, w, [*surface, *behind], (np.radians(2), 0.03)) is expected
