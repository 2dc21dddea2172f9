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


def test_occlusion_tests_every_wall_at_once_as_one_segment_test_each():
    """``_occluded`` tests all walls in one array operation; it must say what ``_hit`` wall by wall says,
    for segments that cross walls, end on them, run along them and stay inside."""
    from sim.images import _hit, _occluded

    room = Room(np.array([[0, 0], [6, 0], [6, 3], [3.2, 3], [3.2, 5], [0, 5]], dtype=float))
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 7, size=(400, 2))
    q = rng.uniform(-1, 7, size=(400, 2))
    q[:50] = p[:50] + [1.0, 0.0]  # some along the walls' directions
    p[50:80, 1] = 3.0  # on the reflex wall's line
    for skip in ((), (2,), (2, 3)):
        loop = np.zeros(len(p), dtype=bool)
        for w in range(room.n_walls):
            if w not in skip:
                loop |= _hit(p, q, room.walls[w, 0], room.walls[w, 1])[0]
        assert np.array_equal(_occluded(room, p, q, skip), loop)
        assert 0 < loop.sum() < len(p)
