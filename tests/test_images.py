import itertools
import operator

import numpy as np
import pyroomacoustics as pra
import pytest

from sim.images import image_sources, lattice, mirror
from sim.room import Room


def test_first_order_images_are_mirrors_of_the_source(room65):
    src = np.array([2.0, 1.5])
    ims = [im for im in image_sources(room65, src, src[None] + 0.2, 1) if im.order == 1]
    got = sorted(tuple(np.round(im.position, 9)) for im in ims)
    assert got == sorted([(2.0, -1.5), (10.0, 1.5), (2.0, 8.5), (-2.0, 1.5)])
    assert all(im.visible.all() for im in ims)


def test_tree_and_lattice_and_pyroomacoustics_agree_on_a_rectangle(room65):
    src = np.array([1.3, 3.1])
    mics = src + np.array([[0.3, 0.0], [0.0, 0.3], [-0.3, 0.0], [0.0, -0.3]])
    tree = image_sources(room65, src, mics, 3)
    assert all(im.visible.all() for im in tree)  # every image of a rectangle is valid everywhere
    sign, offset, order = lattice(6.0, 5.0, 3)
    lat = sign * src + offset
    key = lambda p: (round(p[0], 7), round(p[1], 7))  # noqa: E731
    assert sorted(map(key, (im.position for im in tree))) == sorted(map(key, lat))
    pr = pra.ShoeBox([6.0, 5.0], fs=16000, max_order=3)
    pr.add_source(src)
    pr.add_microphone_array(mics.T)
    pr.image_source_model()
    theirs = np.asarray(pr.sources[0].images.T, dtype=float)  # float32 inside pyroomacoustics
    assert theirs.shape == lat.shape
    s1, s2 = theirs[np.lexsort(np.round(theirs, 3).T)], lat[np.lexsort(np.round(lat, 3).T)]
    assert np.allclose(s1, s2, atol=1e-4)


def test_visibility_in_an_l_shaped_room():
    r = Room([[0, 0], [6, 0], [6, 3], [3, 3], [3, 6], [0, 6]])
    src = np.array([1.0, 1.0])
    mics = np.array([[5.0, 1.0], [1.0, 5.0]])
    ims = {im.walls: im for im in image_sources(r, src, mics, 1)}
    # wall 1 (x = 6, y in 0..3): its image (11, 1) is heard at (5, 1), not behind the inner corner
    assert ims[(1,)].visible.tolist() == [True, False]
    # wall 4 (y = 6, x in 0..3): the mirror of the above
    assert ims[(4,)].visible.tolist() == [False, True]
    # the direct path is never blocked here, but a point round the corner is occluded
    assert image_sources(r, np.array([5.0, 2.0]), np.array([[2.0, 5.0], [1.0, 1.0]]), 0)[0].visible.tolist() == [
        False,
        True,
    ]


def test_mirror_is_an_involution():
    rng = np.random.default_rng(3)
    a, b, p = rng.normal(size=(3, 2))
    assert np.allclose(mirror(mirror(p, a, b), a, b), p)
    assert np.dot(mirror(p, a, b) - p, b - a) == pytest.approx(0.0, abs=1e-12)


def _crosses(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Where segment p->q crosses segment a->b strictly inside p->q, or None: one pair, plain floats."""
    r, s = q - p, b - a
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) < 1e-15:
        return None
    t = ((a - p)[0] * s[1] - (a - p)[1] * s[0]) / den
    u = ((a - p)[0] * r[1] - (a - p)[1] * r[0]) / den
    return p + t * r if 1e-9 < t < 1 - 1e-9 and -1e-12 <= u <= 1 + 1e-12 else None


def _image(room: Room, source: np.ndarray, walls: tuple[int, ...]) -> np.ndarray:
    for w in walls:
        source = mirror(source, *room.walls[w])
    return source


def _traced(room: Room, source: np.ndarray, walls: tuple[int, ...], mic: np.ndarray) -> bool:
    """One microphone's path back through ``walls`` to the source, one segment test at a time."""
    chain = [source]
    for w in walls:
        if (chain[-1] - room.walls[w, 0]) @ room.wall_normals()[w] <= 1e-12:
            return False  # behind the wall: no such reflection
        chain.append(mirror(chain[-1], *room.walls[w]))
    point, prev = mic, None
    for k in range(len(walls), 0, -1):
        w = walls[k - 1]
        hit = _crosses(point, chain[k], *room.walls[w])
        if hit is None:
            return False
        others = [v for v in range(room.n_walls) if v not in (w, prev)]
        if any(_crosses(point, hit, *room.walls[v]) is not None for v in others):
            return False
        point, prev = hit, w
    return not any(_crosses(point, source, *room.walls[v]) is not None for v in range(room.n_walls) if v != prev)


def test_visibility_of_every_image_at_once_is_the_path_traced_image_by_image():
    """``image_sources`` traces all images of an order in array operations; each image's visibility
    must be what tracing its path segment by segment says, in a room that hides some of them (an image
    two wall sequences reach, as in a right-angled corner, is heard if either path is clear)."""
    room = Room(np.array([[0, 0], [6, 0], [6, 3], [3.2, 3], [3.2, 5], [0, 5]], dtype=float))
    rng = np.random.default_rng(3)
    walls = range(room.n_walls)
    sequences = {
        k: [s for s in itertools.product(walls, repeat=k) if all(map(operator.ne, s, s[1:]))] for k in (1, 2, 3)
    }
    seen = hidden = 0
    for source in ([1.5, 1.5], [4.5, 1.0], [1.0, 4.0]):
        src = np.array(source)
        mics = src + rng.uniform(-0.5, 0.5, size=(4, 2))
        for im in image_sources(room, src, mics, 3)[1:]:
            same = [s for s in sequences[im.order] if np.allclose(_image(room, src, s), im.position)]
            for m, vis in zip(mics, im.visible, strict=True):
                assert vis == any(_traced(room, src, s, m) for s in same), (source, im.walls)
                seen, hidden = seen + vis, hidden + (not vis)
    assert seen > 50 and hidden > 50
