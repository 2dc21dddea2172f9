"""Rooms that are not convex: never a confident wrong map (issue 20's first rule)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roomhear_svc.config import MissionConfig
from roomhear_svc.estimation.walls import Wall
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from roomhear_svc.planning.base import clearance
from roomhear_svc.planning.fast import CONTACT_SLACK_M, FastPlanner, Track

L_ROOM = {"corners": [[0, 0], [6, 0], [6, 3], [3.2, 3], [3.2, 5], [0, 5]]}


def closed_box() -> FastPlanner:
    """A fast planner holding a 6 x 4 m box, every wall heard from three places."""
    p = FastPlanner(MissionConfig(planner="fast"))
    box = [Wall(0.0, 3.0), Wall(math.pi / 2, 2.0), Wall(math.pi, 3.0), Wall(-math.pi / 2, 2.0)]
    places = [np.array([x, y]) for x, y in ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5))]
    p.tracks = [Track([(s, w) for s in (1, 2, 3)], places, [0.0, 0.5, 1.0]) for w in box]
    p._confirm()
    assert p.map.polygon is not None
    return p


def test_a_contact_the_walls_of_the_map_explain_leaves_it_closed_and_one_they_do_not_opens_it():
    p = closed_box()
    near = 3.0 - clearance(p.cfg)  # stopped by the wall at x = 3, as the footprint reaches it
    p.contacts = [np.array([near, 0.0]), np.array([0.0, 2.0 - clearance(p.cfg) - CONTACT_SLACK_M / 2])]
    assert p._unresolved() == ""
    p.contacts.append(np.array([1.0, 0.5]))  # bumped into something 1.5 m inside every wall
    why = p._unresolved()
    assert "contact at (1.00, 0.50) m" in why and "corners" not in why


def test_a_corner_its_tries_could_not_show_free_is_named_and_the_room_stays_unresolved():
    p = closed_box()
    p.unchecked = [(60, 40)]  # the corner (3, 2), as the planner keys corners (5 cm)
    assert "corners at (3.00, 2.00) m" in p._unresolved()


@pytest.mark.slow
def test_the_l_shaped_room_of_issue_20_is_not_reported_as_its_bounding_rectangle():
    """The mission that reported a 6 x 5 m rectangle for an L (30 m^2 for 24.4 m^2) as a success: now a
    failure naming what the evidence leaves open, with the walls it did confirm, all of them real."""
    world = {"room": L_ROOM, "seed": 4, "engine": "fast", "start": [1.5, 1.5], "heading_deg": 10.0}
    rig = sim_rig(world, {"fidelity": "rir"})
    res = run_mission(rig.base, rig.arms, rig.audio, MissionConfig(seed=4, planner="fast"), truth=rig.world.truth())
    assert not res["success"]
    assert res["reason"].startswith("room not closed: ") and "not shown free" in res["reason"]
    truth = rig.world.truth()
    start = np.asarray(truth["start_pose"])
    corners = np.asarray(L_ROOM["corners"], dtype=float)
    sides = [(corners[i], corners[(i + 1) % len(corners)]) for i in range(len(corners))]
    assert res["walls"]
    for w in res["walls"]:  # each confirmed wall lies on a real wall's line (start frame -> room frame)
        n = np.asarray(w["normal"])
        c, s = math.cos(start[2]), math.sin(start[2])
        n_room = np.array([c * n[0] - s * n[1], s * n[0] + c * n[1]])
        offset_room = w["offset_m"] + float(n_room @ start[:2])
        on = [
            abs(float(n_room @ a) - offset_room) < 0.01 and abs(float(n_room @ b) - offset_room) < 0.01
            for a, b in sides
        ]
        assert any(on), w


def test_neighbouring_walls_too_nearly_parallel_to_tell_from_one_wall_heard_twice_leave_it_unresolved():
    p = closed_box()
    assert p._unresolved() == ""
    twice = Wall(math.radians(1.5), 3.025)  # the wall at x = 3 again, turned, crossing it at y = 1: drift, or a corner
    p.tracks.append(Track([(s, twice) for s in (4, 5, 6)], [np.array([x, 1.0]) for x in (0.0, 0.5, 1.0)], [2, 3, 4]))
    p._confirm()
    assert len(p.map.polygon.walls) == 5
    assert "turn by 1.5 degrees only" in p._unresolved()
