"""The hard cases that once broke while no test noticed, kept so that none breaks again unseen.

A change that makes one case better must not make another worse: one-stop ``locate`` lost walls 4-6 m
away that earlier versions found, and planner ``paper`` stopped closing convex polygons. Each case here
is asserted against what the simulator knows (the true walls, floor and height), not against an earlier
run's numbers. Their company elsewhere in the suite: planner ``paper`` on the trapezoid and the pentagon
under the default closure (tests/test_mission.py), both planners in a 3D shoebox (tests/test_room3d.py),
48 kHz through the audio server (tests/test_audio_path.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from roomhear_svc.locate import locate
from tests import helpers

FAR_ROOM, FAR_SRC = [12.0, 10.0, 3.2], np.array([6.0, 4.5, 1.1])  # every wall 4.5-6 m from the stop


@pytest.mark.parametrize("fs", [48_000, 96_000])
def test_one_stop_finds_every_wall_4_to_6_m_away_the_floor_and_the_height(fs):
    """One stop in the middle of a 12 x 10 x 3.2 m room (Habets' image method, an ideal transducer): all
    four walls within 1 cm, none that is not there, the floor and the height within 1 cm, at 48 kHz as at
    96 kHz. Their echoes come back after 26-35 ms, past the floor's and ceiling's and many of their
    combinations: the far walls are the first lost when the peak budget or the detector tightens."""
    rirs, mics = helpers.habets_stop(FAR_ROOM, FAR_SRC, rt60=0.6, length_s=0.07, fs=fs)
    out = locate(rirs, mics, fs, 343.0)
    truth = {0.0: FAR_ROOM[0] - FAR_SRC[0], 90.0: FAR_ROOM[1] - FAR_SRC[1], 180.0: FAR_SRC[0], 270.0: FAR_SRC[1]}
    found, false = set(), []
    for w in out["walls"]:
        ang = np.degrees(np.arctan2(w["normal"][1], w["normal"][0])) % 360
        hit = [a for a, d in truth.items() if abs((ang - a + 180) % 360 - 180) < 1 and abs(w["offset_m"] - d) < 0.01]
        if hit:
            found.add(hit[0])
        else:
            false.append(w)
    assert found == set(truth) and not false, (found, false)
    assert out["floor_m"] == pytest.approx(FAR_SRC[2], abs=0.01)
    assert out["height_m"] == pytest.approx(FAR_ROOM[2], abs=0.01)
