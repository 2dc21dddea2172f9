import json

import numpy as np
import pytest
import rir_generator

from roomhear_svc.cli import main
from roomhear_svc.locate import LocateInputError, load_npz, locate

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
    rirs, mics = [], []
    for k in range(n_configs):
        ang = np.radians(10 * k) + np.arange(4) * np.pi / 2
        m2 = np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)
        rec = np.column_stack([SRC[:2] + m2, np.full(4, SRC[2])])
        h = rir_generator.generate(c=343, fs=FS, r=rec, s=SRC, L=ROOM, reverberation_time=0.8, nsample=int(0.06 * FS))
        rirs.append(h.T)
        mics.append(m2)
    return {"rirs": np.array(rirs), "mics": np.array(mics), "fs": FS}


def test_locate_finds_the_walls_of_a_habets_room_and_nothing_else(tmp_path):
    data = habets_stop()
    path = tmp_path / "stop.npz"
    np.savez(path, **data)
    out_path = tmp_path / "walls.json"
    assert main(["locate", "--rirs", str(path), "--out", str(out_path)]) == 0
    out = json.loads(out_path.read_text())
    assert out["schema"] == "roomhear.locate/1"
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
        ({"mics": np.zeros((2, 4, 3))}, "mics"),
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
