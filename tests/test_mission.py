import json
import math

import numpy as np
import pytest

from roomhear_svc.config import MissionConfig
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from sim.room import Room
from sim.world import to_world

RECT = {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}


def mission(room: dict, seed: int, fidelity: str = "rir", engine: str = "fast", **cfg) -> tuple[dict, object]:
    rig = sim_rig({"room": room, "seed": seed, "engine": engine}, {"fidelity": fidelity})
    res = run_mission(rig.base, rig.arms, rig.audio, MissionConfig(seed=seed, **cfg), truth=rig.world.truth())
    return res, rig.world


def assert_inside(res: dict, world) -> None:
    """Every pose the robot reached lies inside the room with its footprint clear of the walls."""
    start = np.array(res["truth"]["start"])
    room = world.room
    for p in res["trajectory"]:
        xy = to_world(start, np.array(p[:2]))[0]
        assert room.contains(xy[None], margin=world.config.footprint_radius_m)[0]


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))  # the rate over 1000 starts is the README's `fixed` row
def test_paper_planner_maps_the_6x5_room_to_a_centimetre(seed):
    res, world = mission(RECT, seed)
    assert res["success"], res["reason"]
    err = res["errors"]
    assert err["shape_correct"] and err["walls_found"] == 4
    assert max(err["side_error_m"]) < 0.01
    assert sorted(np.round(res["dimensions"], 2)) == [5.0, 5.0, 6.0, 6.0]
    assert_inside(res, world)


@pytest.mark.slow
@pytest.mark.parametrize(
    "corners",
    [
        [[0, 0], [7, 0], [5.5, 4], [1, 4]],  # trapezoid
        [[0, 0], [5, 0], [6.5, 3.5], [3, 6], [-1, 3.5]],  # convex pentagon
    ],
    ids=["trapezoid", "pentagon"],
)
def test_polygon_rooms_end_with_every_corner_within_2_cm(corners):
    """The paper planner under the default closure: a success needs every corner shown reached by both its
    walls, which its walks along the walls leave unshown (the pentagon's ended a failure, every wall right to
    0.003 cm); the mission's verification takes it in front of those corners, stops counted apart."""
    res, world = mission({"corners": corners}, 1)
    assert res["success"], res["reason"]
    assert "every corner heard reached by both its walls" in res["reason"]
    assert 0 <= res["verification_stops"] < res["stops"]
    err = res["errors"]
    assert err["shape_correct"] and err["walls_found"] == len(corners)
    assert err["max_corner_error_m"] < 0.02
    assert_inside(res, world)


@pytest.mark.slow
def test_the_paper_planner_under_closure_walls_hears_every_wall_along_its_edge():
    """Closure 'walls' is the mission's rule, not planner fast's: the paper planner's walks leave stretches of
    the trapezoid's walls unheard, and the verification's stops go in front of each (beside its 69-degree
    corners too, where a stretch's middle has no place the robot fits) until every wall is heard along its
    edge; the map is the simulator's trapezoid to 1 cm."""
    corners = [[0, 0], [7, 0], [5.5, 4], [1, 4]]
    res, world = mission({"corners": corners}, 1, closure="walls")
    assert res["success"] and "every wall heard along its edge" in res["reason"], res["reason"]
    assert res["errors"]["shape_correct"] and res["errors"]["max_corner_error_m"] < 0.01
    assert 0 < res["verification_stops"] < res["stops"]
    assert_inside(res, world)


def _to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = float(np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_only_a_success_under_closure_walls_is_verified_and_the_result_says_what_was_not():
    """Closure evidence is the fast mode: its success shows every corner, not every wall along its edge, so
    it is marked unverified (in the result and the picture's title); under walls the same room is verified.
    Both maps are the simulator's 6 x 5 m room to 1 cm."""
    from roomhear_svc.plots import verdict

    for closure, verified in (("evidence", False), ("walls", True)):
        res, _ = mission(RECT, 1, planner="fast", closure=closure)
        assert res["success"] and res["errors"]["max_corner_error_m"] < 0.01, res["reason"]
        assert res["verified"] is verified
        assert verdict(res) == ("" if verified else "UNVERIFIED: ")
        assert res["unshown_corners"] == []  # both closures show every corner
        if verified:
            assert res["unheard_stretches"] == []
        else:  # what it did not verify: stretches over 1 m, each on one of the true room's walls
            assert res["unheard_stretches"]
            room = np.asarray(res["truth"]["corners"])
            for x0, y0, x1, y1 in res["unheard_stretches"]:
                assert math.dist((x0, y0), (x1, y1)) > 1.0
                for p in (np.array([x0, y0]), np.array([x1, y1])):
                    assert (
                        min(_to_segment(p, a, b) for a, b in zip(room, np.roll(room, -1, axis=0), strict=True)) < 0.01
                    )
    failed, _ = mission(RECT, 1, planner="fast", closure="walls", max_stops=1)
    assert not failed["success"] and failed["verified"] is False and verdict(failed).startswith("FAILED")


def test_same_seed_same_mission():
    """Planner fast draws from its seed too (its moves); the paper planner's seeds run in the tests above."""
    a, _ = mission(RECT, 7, planner="fast")
    b, _ = mission(RECT, 7, planner="fast")
    for r in (a, b):
        r.pop("compute_time_s")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c, _ = mission(RECT, 8, planner="fast")
    assert c["truth"]["start"] != a["truth"]["start"]


@pytest.mark.slow
def test_sweep_fidelity_on_pyroomacoustics_reaches_the_same_map():
    res, _ = mission(RECT, 2, fidelity="sweep", engine="pra", rotations=12, rotation_step_deg=10)
    assert res["success"], res["reason"]
    assert max(res["errors"]["side_error_m"]) < 0.01


def test_a_mission_out_of_budget_says_why_and_keeps_its_partial_map():
    full, _ = mission(RECT, 3)
    budget = full["walls"][1]["confirmations"][-1]["stop"]  # the stop that confirmed the second wall
    res, _ = mission(RECT, 3, max_stops=budget)
    assert not res["success"]
    assert res["reason"].startswith("step budget")
    assert res["reason"].endswith(f"{len(res['walls'])} walls confirmed, whose lines close no polygon")
    assert res["stops"] == budget and res["corners"] == []
    assert res["walls"] == full["walls"][: len(res["walls"])] and len(res["walls"]) >= 2  # nothing confirmed is lost


def test_the_base_stops_at_contact_and_says_so():
    rig = sim_rig({"room": RECT, "seed": 0, "start": [1.0, 2.5], "heading_deg": 180.0}, {})
    from roomhear_svc.contracts.messages import ArmsSet, BaseMove

    rig.arms.set(ArmsSet(rotation_rad=0.0, extensions_m=[0.5] * 4))
    out = rig.base.move(BaseMove(dx_m=0.5, dy_m=0.0))  # towards x = 0, only 1 m away
    assert out.contact and out.travelled_m < 0.5
    x = rig.world.pose[0]
    assert x == pytest.approx(rig.world.clearance_radius(), abs=2e-3)
    assert Room.rectangle(6, 5).contains(rig.world.mic_positions()).all()


def test_arms_drawn_in_before_a_move_let_the_base_go_nearer_a_wall_than_they_reach_out():
    """A move that asks for the arms in (``Move.arms_m``: a listening place beside a short wall) gets there:
    the mission draws them in (``Acquirer.draw_in``) before the base moves; with the arms out it stops at
    contact. Drawing them in costs rig time, once."""
    from roomhear_svc.contracts.messages import ArmsSet
    from roomhear_svc.mission import Acquirer, Counters
    from roomhear_svc.planning.base import Finish, MapState, Move, MoveResult, clearance

    class OneMove:  # a planner that drives 0.5 m ahead, towards x = 0 from 0.8 m, and stops
        def __init__(self, arms: float | None) -> None:
            self.map, self.arms = MapState(), arms
            self.result: MoveResult | None = None

        def start(self) -> Move:
            return Move(0.5, 0.0, arms_m=self.arms)

        def observe(self, obs: MoveResult) -> Finish:
            self.result = obs
            return Finish(False, "one move")

    cfg = MissionConfig(seed=0)
    for arms in (None, 0.15):
        rig = sim_rig({"room": RECT, "seed": 0, "start": [0.8, 2.5], "heading_deg": 180.0}, {})
        rig.arms.set(ArmsSet(rotation_rad=0.0, extensions_m=[0.5] * 4))
        planner = OneMove(arms)
        run_mission(rig.base, rig.arms, rig.audio, cfg, planner=planner)  # type: ignore[arg-type]
        assert planner.result is not None and planner.result.contact == (arms is None)
        assert rig.world.pose[0] == pytest.approx(0.3 if arms else clearance(cfg) - 0.05, abs=2e-3)
        assert rig.arms.state().extensions_m == [arms or 0.5] * 4
    rig = sim_rig({"room": RECT, "seed": 0, "start": [0.8, 2.5], "heading_deg": 180.0}, {})
    rig.arms.set(ArmsSet(rotation_rad=0.0, extensions_m=[0.5] * 4))
    k = Counters()
    acq = Acquirer(rig.arms, rig.audio, cfg, k)
    acq.draw_in(0.15)
    spent = k.rig_time_s
    acq.draw_in(0.15)
    assert spent > 0 and k.rig_time_s == spent


def test_a_move_asked_to_face_its_way_ends_facing_it_and_turns_once():
    """A base turns to face its way, drives, and turns back to its heading; a move that ends facing its
    way saves the turn back (and, the next step the same way, the turn to face): rig time counts it."""
    import math

    from roomhear_svc.mission import MissionLog, drive
    from roomhear_svc.planning.base import Move

    cfg = MissionConfig(seed=0)
    for face in (False, True):
        rig = sim_rig({"room": RECT, "seed": 0, "start": [3.0, 2.5], "heading_deg": 30.0}, {})
        log = MissionLog()
        first = drive(rig.base, Move(0.0, 0.4, face=face), log, cfg, None)
        again = drive(rig.base, Move(0.0, 0.4, face=face), log, cfg, None)
        assert np.hypot(*again.pose[:2]) == pytest.approx(0.8, abs=1e-6)  # both moves went 0.4 m along start-frame y
        turn = math.pi / 2  # along y of the start frame: a quarter turn from the start heading
        assert again.pose[2] == pytest.approx(turn if face else 0.0, abs=1e-9) and first.pose[2] == again.pose[2]
        turns = turn if face else 4 * turn  # facing: one turn in all; keeping the heading: out and back, twice
        assert log.counters.rig_time_s == pytest.approx(
            2 * cfg.rig_time.base(0.4, 0.0) + cfg.rig_time.base(0.0, turns) - cfg.rig_time.base(0.0, 0.0)
        )


def test_a_batch_is_taken_at_the_crosses_it_asks_for_turning_the_turret_least():
    """The four arms repeat every 90 degrees: a batch may be taken at equivalent orientations, in either
    order, so it starts near where the turret stopped. The microphones must land where the batch asked."""
    from itertools import pairwise

    from roomhear_svc.contracts.messages import ArmsState
    from roomhear_svc.planning.fast import BATCH_DEG, turret_path

    def places(deg: float) -> set[tuple[float, float]]:
        mics = ArmsState(rotation_rad=np.radians(deg), extensions_m=[0.5] * 4).mic_positions()
        return {(round(x, 9) + 0.0, round(y, 9) + 0.0) for x, y in mics}

    for at in (0.0, 60.0, 73.0, 149.0, -200.0, 265.0):
        for offset in (0.0, 15.0, 44.0, 89.0):
            asked = [d + offset for d in BATCH_DEG]
            path = turret_path(asked, at)
            assert sorted(map(sorted, map(places, path))) == sorted(map(sorted, map(places, asked)))
            assert max(abs(a) for a in path) <= 270.0  # inside the arms' contract, with room to spare
            travel = abs(path[0] - at) + sum(abs(b - a) for a, b in pairwise(path))
            assert travel <= abs(asked[0] - at) + 60.0 + 1e-9  # never more than the asked order
            if abs(at) <= 180.0:  # not against the span: some equivalent batch has an end within 30 degrees
                assert travel <= 30.0 + 60.0 + 1e-9
