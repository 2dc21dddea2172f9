import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roomhear_svc.estimation.clusters import cluster
from roomhear_svc.estimation.images import common_images, solve_triple
from roomhear_svc.estimation.stop import StopAnalysis, StopParams, analyse, configuration, first_order_candidates
from roomhear_svc.estimation.walls import (
    Wall,
    approx_equal,
    canonical,
    reflective_point_ok,
    room_polygon,
    to_local,
    transform,
    wall_from_image,
)
from roomhear_svc.evaluation import true_walls
from sim.images import image_sources
from sim.room import Room
from sim.world import World, WorldConfig, mic_offsets


def cross(ext=0.4, rot=0.3):
    return mic_offsets(rot, np.full(4, ext))


def test_linear_system_solves_exact_ranges():
    mics = cross()
    img = np.array([3.2, -1.7])
    r = np.linalg.norm(img - mics, axis=1)
    assert np.allclose(solve_triple(mics[:3], r[None, :3]), img, atol=1e-9)


def test_common_images_finds_true_images_among_clutter():
    rng = np.random.default_rng(0)
    mics = mic_offsets(0.1, np.array([0.5, 0.3, 0.45, 0.2]))
    images = np.array([[3.0, 0.5], [-2.0, 1.0], [0.7, -4.4], [6.0, 6.0]])
    ranges = []
    for k in range(4):
        true = np.linalg.norm(images - mics[k], axis=1)
        ranges.append(np.concatenate([true, rng.uniform(1.0, 15.0, 16)]))  # 20 peaks, 16 of them clutter
    got = common_images(ranges, mics).positions
    for im in images:
        assert np.min(np.linalg.norm(got - im, axis=1)) < 1e-6
    assert got.shape[0] <= images.shape[0] + 2  # clutter rarely survives the fourth microphone


def test_clusters_count_configurations_and_sort_by_support():
    pts = np.array([[1.0, 0.0], [1.001, 0.0], [1.0, 0.001], [5.0, 5.0], [5.0, 5.001]])
    ids = np.array([0, 1, 1, 0, 2])
    cl = cluster(pts, ids, 0.02)
    assert [c.support for c in cl] == [2, 2]
    assert cl[0].distance_m < cl[1].distance_m  # same support: nearer first
    assert len(cl[0].members) == 3


def test_wall_from_image_and_frames_round_trip():
    w = wall_from_image(np.array([4.0, 0.0]), np.zeros(2))
    assert w.offset_m == pytest.approx(2.0) and w.angle_rad == pytest.approx(0.0)
    pose = np.array([1.0, -2.0, 0.7])
    back = to_local(transform(w, pose), pose)
    assert back.offset_m == pytest.approx(w.offset_m) and back.angle_rad == pytest.approx(w.angle_rad)


def test_approx_equal_keeps_parallel_opposite_walls_apart():
    a = Wall(0.0, 2.0)
    assert approx_equal(a, Wall(math.radians(1), 2.01))
    assert not approx_equal(a, Wall(math.pi, 2.0))  # the opposite wall at the same distance
    assert not approx_equal(a, Wall(0.0, 2.2))


def test_reflective_point_rejects_a_second_order_image_once_its_last_wall_is_known(room65):
    src = np.array([2.0, 1.5])
    mics = src + cross()
    ims = {im.walls: im for im in image_sources(room65, src, mics, 2)}
    first = ims[(1,)]  # x = 6
    second = ims[(0, 1)]  # y = 0 then x = 6
    w1 = wall_from_image(first.position, src)
    assert reflective_point_ok(first.position, mics, src, [])
    assert reflective_point_ok(second.position, mics, src, [])  # nothing known: it looks like a wall
    assert not reflective_point_ok(second.position, mics, src, [w1])
    assert reflective_point_ok(ims[(0,)].position, mics, src, [w1])


def test_theorem_1_on_a_rectangle():
    corners = np.array([[-2.0, -1.0], [4.0, -1.0], [4.0, 4.0], [-2.0, 4.0]])
    walls = true_walls(corners)
    assert room_polygon(walls[:3]) is None  # an open U
    poly = room_polygon(walls)
    assert poly is not None
    assert sorted(np.round(poly.sides, 9)) == [5.0, 5.0, 6.0, 6.0]
    assert poly.area == pytest.approx(30.0)


def test_a_line_beyond_a_wall_keeps_theorem_1_open_unless_redundant_lines_are_dropped():
    """A higher-order image's bisector parallel to a true wall and beyond it owns no edge.

    Theorem 1 as written then never closes (the paper planner's "no progress" failures);
    with ``drop_redundant`` the line is left out and the true rectangle comes back.
    """
    corners = np.array([[-2.0, -1.0], [4.0, -1.0], [4.0, 4.0], [-2.0, 4.0]])
    walls = true_walls(corners)
    beyond = canonical(walls[1].normal, walls[1].offset_m + 1.3)
    assert room_polygon([*walls, beyond]) is None
    poly = room_polygon([*walls, beyond], drop_redundant=True)
    assert poly is not None
    assert not any(w is beyond for w in poly.walls)
    assert np.max(np.min(np.linalg.norm(poly.corners[:, None] - corners[None], axis=2), axis=1)) < 1e-9


@settings(max_examples=80, deadline=None)
@given(st.integers(3, 8), st.integers(0, 2**31 - 1))
def test_theorem_1_recovers_random_convex_polygons(n, seed):
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
    if np.min(gaps) < 0.2 or np.max(gaps) > np.pi - 0.2:
        return
    corners = rng.uniform(2, 8) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    walls = true_walls(corners)
    order = rng.permutation(n)
    poly = room_polygon([walls[i] for i in order])
    assert poly is not None
    d = np.linalg.norm(poly.corners[:, None] - corners[None], axis=2)
    assert np.all(np.min(d, axis=1) < 1e-6) and poly.corners.shape[0] == n


def one_stop(room: Room, seed: int, prm: StopParams) -> tuple[World, StopAnalysis]:
    """A stop of 12 arm orientations at 0.5 m, at the world's start pose."""
    world = World(WorldConfig(room=room, seed=seed))
    cfgs = []
    for k in range(12):
        world.set_arms(math.radians(10 * k), np.full(4, 0.5))
        rirs, _ = world.render(0.1)
        cfgs.append(configuration(rirs, mic_offsets(world.rotation_rad, world.extensions_m), 96_000, prm))
    return world, analyse(cfgs, prm)


def test_one_stop_hears_every_first_order_image_of_a_rectangle(room65):
    """The consistency rule finds all four walls at one stop at most poses (simulator truth)."""
    prm = StopParams()
    found = 0
    for seed in range(6):
        world, stop = one_stop(room65, seed, prm)
        got = first_order_candidates(stop, prm)
        c, s = math.cos(world.pose[2]), math.sin(world.pose[2])
        truth = [(im.position - world.pose[:2]) @ np.array([[c, -s], [s, c]]) for im in world.image_sources(1)[1:]]
        for cl, _ in got:  # everything reported is a true first-order image, to the millimetre
            assert min(np.linalg.norm(cl.position - t) for t in truth) < 1e-3
        found += len(got) == 4
    assert found >= 5


def test_a_wall_heard_again_is_kept_though_the_map_has_it_a_centimetre_nearer(room65):
    """The reflective-point test does not hold a known wall against its own echo: the map's estimate
    of a wall may sit nearer than this stop's view, and the echo's reflection points then lie "beyond"
    it. Higher-order images stay rejected: everything reported is first order (simulator truth)."""
    prm = StopParams()
    _, stop = one_stop(room65, 0, prm)
    fresh = first_order_candidates(stop, prm)
    assert len(fresh) == 4
    nearer = [Wall(w.angle_rad, w.offset_m - 0.01) for _, w in fresh]  # the map has each 1 cm nearer
    again = first_order_candidates(stop, prm, nearer)
    assert sorted(cl.support for cl, _ in again) == sorted(cl.support for cl, _ in fresh)
    for cl, _ in again:
        assert min(np.linalg.norm(cl.position - f.position) for f, _ in fresh) < 1e-9
