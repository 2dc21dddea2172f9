import json
from pathlib import Path

import numpy as np
import pytest
import rir_generator

from roomhear_svc.cli import main
from roomhear_svc.locate import LocateInputError, load_npz, locate
from tests import helpers

FS = 96_000
ROOM = [5.0, 4.0, 3.0]
SRC = np.array([2.0, 1.4, 1.5])
# walls of that room in the source-centred frame: (outward normal angle, distance)
TRUE = {0.0: 3.0, 90.0: 2.6, 180.0: 2.0, 270.0: 1.4}


def true_angle(w: dict) -> float:
    """The true wall direction this estimate is (within half a degree), or fail."""
    ang = np.degrees(np.arctan2(w["normal"][1], w["normal"][0])) % 360
    for a in TRUE:
        if abs((ang - a + 180) % 360 - 180) < 0.5:
            return a
    raise AssertionError(f"a wall that is not there: {w}")


def habets_stop(n_configs: int = 12, ext: float = 0.4) -> dict:
    rirs, mics = helpers.habets_stop(ROOM, SRC, n_configs, ext, fs=FS)
    return {"rirs": rirs, "mics": mics, "fs": FS}


def test_locate_finds_the_walls_of_a_habets_room_and_nothing_else(tmp_path):
    data = habets_stop()
    path = tmp_path / "stop.npz"
    np.savez(path, **data)
    out_path = tmp_path / "walls.json"
    assert main(["locate", "--rirs", str(path), "--out", str(out_path)]) == 0
    out = json.loads(out_path.read_text())
    assert out["schema"] == "roomhear.locate/2"
    found = {}
    for w in out["walls"]:
        found[true_angle(w)] = w["offset_m"]
    assert set(found) == set(TRUE)  # all four first-order echoes reach all four microphones here
    for ang, off in found.items():
        assert abs(off - TRUE[ang]) < 0.01
    supports = [w["support"] for w in out["walls"]]
    assert supports == sorted(supports, reverse=True)


def test_locate_reads_c_and_t0():
    data = habets_stop(6)
    shifted = np.concatenate([np.zeros((6, 4, 48)), data["rirs"]], axis=2)  # recording started 0.5 ms early
    out = locate(shifted, data["mics"], FS, c=343.0, t0=-48 / FS)
    assert len(out["walls"]) == 4
    for w in out["walls"]:
        assert abs(w["offset_m"] - TRUE[true_angle(w)]) < 0.01


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"rirs": np.zeros((2, 3, 100))}, "rirs"),
        ({"mics": np.zeros((2, 4, 5))}, "mics"),
        ({"fs": np.array(-5.0)}, "fs"),
        ({"c": np.array(1000.0)}, "c"),
        ({"t0": np.array([1.0, 2.0])}, "t0"),
    ],
)
def test_bad_locate_input_names_the_field(tmp_path, patch, field):
    data = {"rirs": np.zeros((2, 4, 100)), "mics": np.zeros((2, 4, 2)), "fs": np.array(48000.0), **patch}
    path = tmp_path / "bad.npz"
    np.savez(path, **data)
    with pytest.raises(LocateInputError, match=f"^{field}:"):
        load_npz(path)
    missing = tmp_path / "missing.npz"
    np.savez(missing, rirs=np.zeros((1, 4, 100)))
    with pytest.raises(LocateInputError, match="^mics: missing"):
        load_npz(missing)


def test_locate_hears_the_floor_and_the_ceiling_of_a_habets_room():
    src = np.array([2.0, 1.4, 1.1])  # 1.1 m above the floor, 1.9 m below the 3 m ceiling
    rirs, mics = [], []
    for k in range(12):
        ang = np.radians(10 * k) + np.arange(4) * np.pi / 2
        m2 = np.stack([0.4 * np.cos(ang), 0.4 * np.sin(ang)], axis=1)
        rec = np.column_stack([src[:2] + m2, np.full(4, src[2])])
        rirs.append(rir_generator.generate(c=343, fs=FS, r=rec, s=src, L=ROOM, reverberation_time=0.8, nsample=5760).T)
        mics.append(m2)
    out = locate(np.array(rirs), np.array(mics), FS)
    assert out["floor_m"] == pytest.approx(1.1, abs=0.01)
    assert out["ceiling_m"] == pytest.approx(1.9, abs=0.01)
    assert out["height_m"] == pytest.approx(3.0, abs=0.01)


# --- any geometry ----------------------------------------------------------------------------
BOX = np.array([5.7, 6.0, 2.4])
TRUE_PLANES = {  # kind, outward normal, offset along it (the frame's origin at a corner, z up)
    "west": ("wall", [-1, 0, 0], 0.0),
    "east": ("wall", [1, 0, 0], BOX[0]),
    "south": ("wall", [0, -1, 0], 0.0),
    "north": ("wall", [0, 1, 0], BOX[1]),
    "floor": ("floor", [0, 0, -1], 0.0),
    "ceiling": ("ceiling", [0, 0, 1], BOX[2]),
}


def scattered(seed: int, fs: float = 48_000.0) -> dict:
    """Twelve microphones anywhere in the room around a loudspeaker, as a measurement campaign has them."""
    rng = np.random.default_rng(seed)
    src = rng.uniform([1.5, 1.5, 1.0], BOX - [1.5, 1.5, 1.0])
    mics = rng.uniform([0.5, 0.5, 0.6], BOX - [0.5, 0.5, 0.6], (12, 3))
    h = rir_generator.generate(c=343, fs=fs, r=mics, s=src, L=BOX, reverberation_time=0.5, nsample=int(0.06 * fs))
    return {"rirs": h.T, "mics": mics, "source": src, "fs": fs}


@pytest.mark.slow
# one layout (20 s each): with cells fitted in index order a higher-order "ceiling" stood in for this one
@pytest.mark.parametrize("seed", [5])  # seeds 1-10 pass
def test_any_geometry_finds_four_walls_the_floor_and_the_ceiling_within_a_centimetre_and_nothing_else(seed):
    d = scattered(seed)
    given = d["source"] + [0.03, -0.02, 0.02]  # the source as a tape measure has it
    out = locate(d["rirs"], d["mics"], d["fs"], c=343.0, source=given)
    assert np.linalg.norm(np.array(out["source_fit"]["position"]) - d["source"]) < 0.01
    resolved = [p for p in out["planes"] if p["resolved"]]
    matched = set()
    for p in resolved:
        n = np.array(p["normal"])
        name, (kind, tn, off) = max(TRUE_PLANES.items(), key=lambda kv: float(n @ np.array(kv[1][1])))
        assert np.degrees(np.arccos(min(1.0, float(n @ np.array(tn))))) < 1.0, (name, p)
        assert abs(float(np.array(tn) @ np.array(p["point"])) - off) < 0.01, (name, p)
        assert p["kind"] == kind
        matched.add(name)
    assert matched == set(TRUE_PLANES) and len(resolved) == 6


def test_any_geometry_refuses_bad_layouts_with_the_field_named(tmp_path):
    d = scattered(1)
    line = np.column_stack([np.linspace(1, 4, 12), np.full(12, 2.0), np.full(12, 1.2)])
    cases = [
        ({**d, "mics": line}, "mics: the microphones are collinear"),
        ({**d, "rirs": d["rirs"][:8]}, "rirs: must be 12 x samples"),
        ({k: v for k, v in d.items() if k != "source"}, "source: missing"),
        ({**d, "source": [1.0, 2.0]}, "source: must be"),
        ({**d, "mics": np.column_stack([d["mics"][:, :2], np.full(12, d["source"][2])])}, "in one plane"),
    ]
    for i, (data, msg) in enumerate(cases):
        path = tmp_path / f"bad{i}.npz"
        np.savez(path, **data)
        with pytest.raises(LocateInputError, match=msg):
            load_npz(path)


DECHORATE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dechorate"


DECHORATE_TRUTH = {  # outward normal, offset along it, from the room's size
    "floor": ([0, 0, -1], None),  # offset 0 (None: the plane through the origin)
    "ceiling": ([0, 0, 1], 2),
    "west": ([-1, 0, 0], None),
    "east": ([1, 0, 0], 0),
    "south": ([0, -1, 0], None),
    "north": ([0, 1, 0], 1),
}


@pytest.fixture(scope="module")
def dechorate() -> tuple[dict, dict]:
    if not DECHORATE.exists():
        pytest.skip(f"the measured RIRs are not beside this checkout ({DECHORATE})")
    z = dict(np.load(DECHORATE / "dechorate_rooge.npz"))
    out = locate(z["rirs"].astype(float), z["mics"], float(z["fs"]), float(z["c"]), source=z["source_nominal"])
    return z, out


def _dechorate_errors(z: dict, out: dict) -> list[tuple[str, float, float]]:
    """(surface, foot's distance from it, tilt) of each resolved plane, against the nearest true surface."""
    errs = []
    for p in out["planes"]:
        if not p["resolved"]:
            continue
        n = np.array(p["normal"])
        name, (tn, axis) = max(DECHORATE_TRUTH.items(), key=lambda kv: float(n @ np.array(kv[1][0])))
        off = 0.0 if axis is None else float(z["room"][axis])
        err = abs(float(np.array(tn) @ np.array(p["point"])) - off)
        errs.append((name, err, float(np.degrees(np.arccos(min(1.0, float(n @ np.array(tn))))))))
    return errs


@pytest.mark.slow
def test_dechorate_reports_no_plane_off_by_more_than_5_cm_as_resolved(dechorate):
    z, out = dechorate
    assert out["planes"], "locate found no candidate plane at all"
    for name, err, tilt in _dechorate_errors(z, out):
        assert err <= 0.05, (name, err, tilt)  # a resolved plane is a finding: never a wrong one


@pytest.mark.slow
def test_dechorate_the_ceiling_within_1_cm_the_floor_within_5_cm_the_source_within_15_mm_and_no_wall(dechorate):
    """The gravity prior's planes, scored over all twelve channels: the floor comes late and weak
    through its absorbing panels, and no channel picks its echo; no wall stands out of its background."""
    z, out = dechorate
    assert np.linalg.norm(np.array(out["source_fit"]["position"]) - z["source"]) < 0.015
    found = {}
    for name, err, tilt in _dechorate_errors(z, out):
        assert name in ("floor", "ceiling"), (name, err, tilt)  # no wall, no other plane resolved
        found[name] = err
    assert found["ceiling"] <= 0.01 and found["floor"] <= 0.05
    walls = [g for g in out["gravity"] if g["kind"] == "wall"]
    assert walls and not any(g["resolved"] for g in walls)  # listed, with their scores and margins
