import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.room import Room, RoomError


@pytest.mark.parametrize(
    ("corners", "field", "words"),
    [
        ([[0, 0], [1, 0]], "corners", "at least 3"),
        ([[0, 0], [0, 1], [1, 1], [1, 0]], "corners", "counter-clockwise"),
        ([[0, 0], [1, 1], [1, 0], [0, 1]], "corners", "self-intersects"),
        ([[0, 0], [1, 0], [2, 0]], "corners", "zero area"),
        ([[0, 0], [1, 0], [float("nan"), 1]], "corners", "finite"),
        ([[0, 0], [1, 0], [float("inf"), 1]], "corners", "finite"),
        ("not a room", "corners", "pairs"),
    ],
)
def test_bad_rooms_are_refused_with_the_field_named(corners, field, words):
    with pytest.raises(RoomError) as e:
        Room(corners)
    assert str(e.value).startswith(field + ":") and words in str(e.value)


@pytest.mark.parametrize(
    ("kw", "field"), [({"rt60": 0.0}, "rt60"), ({"c": float("nan")}, "c"), ({"height": 0.2}, "height")]
)
def test_bad_acoustics_are_refused(kw, field):
    with pytest.raises(RoomError, match=f"^{field}:"):
        Room.rectangle(6, 5, **kw)


def test_room_file_fields_are_checked():
    with pytest.raises(RoomError, match="^colour: unknown field"):
        Room.from_dict({"corners": [[0, 0], [1, 0], [0, 1]], "colour": "red"})
    with pytest.raises(RoomError, match="^corners: missing"):
        Room.from_dict({"rt60": 0.5})
    r = Room.from_dict({"corners": [[0, 0], [4, 0], [4, 3], [0, 3]], "rt60": 0.5, "height": 2.5})
    assert r.shoebox_dims == (4.0, 3.0) and r.rt60 == 0.5 and r.height == 2.5


def test_l_shape_is_valid_and_non_convex():
    r = Room([[0, 0], [6, 0], [6, 3], [3, 3], [3, 6], [0, 6]])
    assert not r.is_convex and r.area == pytest.approx(27.0)
    assert r.contains(np.array([[1, 5], [5, 1]])).all()
    assert not r.contains(np.array([[5, 5]]))[0]
    assert r.shoebox_dims is None


@settings(max_examples=60, deadline=None)
@given(st.integers(3, 8), st.floats(1.0, 8.0), st.integers(0, 2**31 - 1))
def test_random_convex_polygons_validate_and_reversed_ones_do_not(n, radius, seed):
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    if np.min(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) < 0.05:
        return
    pts = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    r = Room(pts)
    assert r.is_convex and r.area > 0
    assert r.contains(pts.mean(axis=0)[None])[0]  # a convex polygon holds its vertex mean
    with pytest.raises(RoomError, match="counter-clockwise"):
        Room(pts[::-1])
