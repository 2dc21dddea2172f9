"""The 3D world: prisms with a floor and a ceiling, their images, both engines, and estimation in (x, y, |z|).

Ground truth: the simulator's own 3D images (checked against pyroomacoustics'
ShoeBox images, an independent implementation), rir-generator's 3D RIRs (Habets'
image method, another one), and the true floor, ceiling and walls.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import rir_generator

from roomhear_svc.cli import main as cli_main
from roomhear_svc.config import MissionConfig
from roomhear_svc.contracts.messages import ArmsSet, MeasureRequest
from roomhear_svc.estimation.stop import StopParams, analyse, configuration
from roomhear_svc.estimation.toa import refine
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.mission import run_mission
from sim.acoustics import render_rirs
from sim.images import image_sources_3d, vertical_images
from sim.room import Room, RoomError
from sim.world import create as create_world
from tests import helpers

FS = 96_000


def layout(room: Room, rng: np.random.Generator, ext: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = room.corners.min(axis=0) + 0.8, room.corners.max(axis=0) - 0.8
    src = rng.uniform(lo, hi)
    ang = rng.uniform(0, 2 * np.pi) + np.arange(4) * np.pi / 2
    return src, src + ext * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def peak_time(h: np.ndarray, t: float) -> float:
    k = int(round(t))
    i = k - 2 + int(np.argmax(h[k - 2 : k + 3]))
    return float(refine(h, np.array([i]))[0][0])


def test_the_images_of_a_shoebox_are_pyroomacoustics_images():
    import pyroomacoustics as pra

    room = Room.rectangle(6, 5, height=3.0)
    src, mics = layout(room, np.random.default_rng(3))
    z = 0.7
    ours = image_sources_3d(room, src, mics, z, 2)
    pr = pra.ShoeBox([6, 5, 3], fs=FS, max_order=2)
    pr.add_source([*src, z])
    pr.add_microphone_array(np.vstack([mics.T, np.full(4, z)]))
    pr.image_source_model()
    theirs = pr.sources[0].images.T - np.array([0, 0, z])  # z relative to the acoustic plane
    a = np.array(sorted(np.round([im.position for im in ours], 6).tolist()))
    b = np.array(sorted(np.round(theirs, 6).tolist()))
    assert a.shape == b.shape and np.allclose(a, b, atol=1e-6)
    kinds = {im.kind for im in ours}
    assert kinds == {"direct", "wall", "floor", "ceiling", "vertical", "mixed"}
    floor = next(im for im in ours if im.kind == "floor")
    assert np.allclose(floor.position, [*src, -2 * z]) and floor.surfaces == ("floor",)


def test_the_vertical_series_counts_each_surface():
    dz, fl, ce = vertical_images(3.0, 0.5, 3)
    got = {round(float(d), 6): (int(f), int(c)) for d, f, c in zip(dz, fl, ce, strict=True)}
    assert got == {0.0: (0, 0), -1.0: (1, 0), 5.0: (0, 1), 6.0: (1, 1), -6.0: (1, 1), -7.0: (2, 1), 11.0: (1, 2)}


@pytest.mark.parametrize(("dims", "z"), [((6, 5, 3), 0.5), ((4.2, 7.5, 2.5), 1.1), ((9, 3.5, 3.8), 0.35)])
def test_the_fast_renderers_arrivals_are_rir_generators_to_5_hundredths_of_a_sample(dims, z):
    """rir-generator (Habets, 3D): an independent image method; its arrivals and ours, order <= 2."""
    room = Room.rectangle(dims[0], dims[1], height=dims[2], rt60=0.6)
    src, mics = layout(room, np.random.default_rng(int(dims[0] * 10)))
    beta = math.sqrt(1 - room.absorptions()["walls"])
    n = int(0.04 * FS)
    ours = render_rirs(room, src, mics, FS, n / FS, "fast", exact_order=4, mic_height_m=z)
    theirs = rir_generator.generate(
        c=room.c,
        fs=FS,
        r=np.column_stack([mics, np.full(4, z)]),
        s=[*src, z],
        L=list(dims),
        beta=[beta] * 6,
        nsample=n,
        order=4,
        hp_filter=False,
    ).T
    ims = image_sources_3d(room, src, mics, z, 4)
    checked = 0
    for m in range(4):
        mic3 = np.array([*mics[m], 0.0])
        toa = sorted((np.linalg.norm(im.position - mic3) / room.c * FS, im.order) for im in ims)
        for k, (t, order) in enumerate(toa):
            if order > 2 or t > n - 60:
                continue
            gap = min(abs(t - toa[j][0]) for j in range(len(toa)) if j != k)
            if gap < 12:  # two arrivals in one pulse: neither peak is its own
                continue
            a, b = peak_time(ours[m], t), peak_time(theirs[m], t)
            assert abs(a - b) <= 0.05, (m, order, t, a, b)
            assert abs(a - t) <= 0.05
            checked += 1
    assert checked >= 12


def test_both_engines_render_the_same_3d_early_part():
    room = Room.rectangle(
        6, 5, height=3.0, materials={"walls": "hard_surface", "floor": "carpet_cotton", "ceiling": 0.3}
    )
    src, mics = layout(room, np.random.default_rng(8))
    hf = render_rirs(room, src, mics, FS, 0.03, "fast", exact_order=3, mic_height_m=0.5)
    hp = render_rirs(room, src, mics, FS, 0.03, "pra", exact_order=3, mic_height_m=0.5)
    assert np.max(np.abs(hf - hp)) < 2e-3 * np.max(np.abs(hp))


def test_surfaces_absorb_as_their_materials_say():
    room = Room.rectangle(6, 5, height=3.0, materials={"walls": 0.1, "floor": 0.5, "ceiling": 0.2})
    src, mics = layout(room, np.random.default_rng(1))
    h = render_rirs(room, src, mics, FS, 0.03, "fast", exact_order=1, mic_height_m=1.0)
    for im in image_sources_3d(room, src, mics, 1.0, 1):
        mic3 = np.array([*mics[0], 0.0])
        d = float(np.linalg.norm(im.position - mic3))
        want = {"direct": 1.0, "wall": math.sqrt(0.9), "floor": math.sqrt(0.5), "ceiling": math.sqrt(0.8)}[im.kind] / d
        k = int(round(d / room.c * FS))
        i = k - 2 + int(np.argmax(h[0, k - 2 : k + 3]))
        assert refine(h[0], np.array([i]))[1][0] == pytest.approx(want, rel=0.02)  # the pulse's interpolated height


@pytest.mark.parametrize(("height", "z"), [(3.0, 0.5), (2.5, 1.2), (4.0, 0.35)])
def test_one_stop_hears_four_walls_the_floor_and_the_ceiling_in_plane_and_through_them(height, z):
    world = {"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": height}, "start": [2.4, 1.9]}
    rig = sim_rig({**world, "heading_deg": 0.0, "seed": 2, "mic_height_m": z}, {"fidelity": "sweep", "snr_db": 50})
    prm = StopParams(max_peaks=40, space="3d", mic_height_m=0.5)  # the nominal height is only a guide
    configs = []
    for k in range(12):
        st = rig.arms.set(ArmsSet(rotation_rad=math.radians(7.5 * k), extensions_m=[0.5] * 4))
        meas = rig.audio.measure(MeasureRequest(rir_length_s=0.06, mics_m=st.mic_positions()))
        configs.append(configuration(meas.rirs, meas.mics_m, meas.fs_hz, prm, meas.t0_s))
    stop = analyse(configs, prm)
    assert stop.vertical is not None
    assert stop.vertical.floor_m == pytest.approx(z, abs=0.01)
    assert stop.vertical.ceiling_m == pytest.approx(height - z, abs=0.01)
    src = np.array(world["start"])
    walls = [im for im in rig.world.image_sources(1) if im.order == 1]
    strong = stop.strong(prm)
    k = np.arange(5)  # the true |z| family: 2kH, |2kH +- 2h|
    family = np.abs(np.concatenate([2 * k * height, 2 * k * height - 2 * z, 2 * k * height + 2 * z]))
    for im in walls:  # every wall's image found where the truth puts it, seen in plane or through floor/ceiling
        rel = im.position - src
        near = [c for c in strong if np.linalg.norm(c.position - rel) < 0.01]
        assert near, f"wall image {rel} not found"
        zs = stop.heights[near[0].members]
        off = np.min(np.abs(zs[:, None] - family[None, :]), axis=1)
        assert np.all(off < 0.01 + 0.002 * zs), (rel, zs[np.argmax(off)], np.max(off))
    true_plan = [im.position - src for im in rig.world.image_sources(3)]
    for c in strong:  # nothing else: every strong cluster is a true plan image
        assert min(np.linalg.norm(c.position - p) for p in true_plan) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("planner", ["fast", "paper"])
def test_a_3d_mission_maps_the_walls_and_the_height(planner):
    world = helpers.shoebox_world()
    rig = sim_rig(world, {"fidelity": "rir", "snr_db": None})
    cfg = MissionConfig(planner=planner, seed=1, space="3d", mic_height_m=0.5)
    res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    assert res["success"], res["reason"]
    assert res["schema"] == "roomhear.mission/2"
    assert res["errors"]["max_corner_error_m"] < 0.01
    assert res["truth"]["height_m"] == 3.0 and res["truth"]["mic_height_m"] == 0.5
    assert res["errors"]["height_cm"] < 0.2 and abs(res["height_m"] - 3.0) < 0.002
    assert abs(res["mic_height_m"] - 0.5) < 0.002


def test_a_flat_world_mission_leaves_the_height_null():
    rig = sim_rig({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "start": [2.0, 1.5], "heading_deg": 20})
    res = run_mission(rig.base, rig.arms, rig.audio, MissionConfig(planner="fast"), truth=rig.world.truth())
    assert res["success"] and res["height_m"] is None and res["mic_height_m"] is None
    assert res["truth"]["height_m"] is None and res["errors"]["height_cm"] is None


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--room", "6x5x0.5"], "--room"),
        (["--room", "6x5x3", "--mic-height", "-1"], "--mic-height"),
        (["--room", "6x5x3", "--mic-height", "1e9"], "--mic-height"),
        (["--room", "6x5x3", "--mic-height", "3.5"], "--mic-height: must lie inside the room's height"),
        (["--room", "6x5", "--mic-height", "0.5"], "--mic-height"),  # the flat world has no floor
    ],
)
def test_bad_3d_options_are_refused_with_the_field_named(args, field, capsys):
    assert cli_main(["mission", *args, "--start", "2,1.5", "--heading", "0", "--max-stops", "1"]) == 2
    err = capsys.readouterr().err
    assert field in err


@pytest.mark.parametrize(
    ("room", "field"),
    [
        ({"height": 3.0, "materials": {"walls": "no_such_thing", "floor": 0.1, "ceiling": 0.1}}, "materials"),
        ({"materials": {"walls": 0.1, "floor": 0.1, "ceiling": 0.1}}, "materials"),  # no height
        ({"height": 3.0, "materials": {"walls": 0.1, "floor": 2.0, "ceiling": 0.1}}, "materials.floor"),
        ({"height": 3.0, "rt60": 0.5, "materials": {"walls": 0.1, "floor": 0.1, "ceiling": 0.1}}, "materials"),
        ({"height": 0.4}, "height"),
    ],
)
def test_bad_room_files_name_the_field(room, field):
    with pytest.raises(RoomError, match=f"^{field}"):
        create_world({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], **room}, "start": [2, 2]})
