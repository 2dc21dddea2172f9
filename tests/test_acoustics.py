import numpy as np
import pytest

from roomhear_svc.estimation.toa import refine
from sim.acoustics import render_rirs
from sim.images import image_sources
from sim.room import Room
from tests.helpers import random_layout

FS = 96_000


def _peak_time(h: np.ndarray, t_samples: float) -> float:
    k = int(round(t_samples))
    i = k - 2 + int(np.argmax(h[k - 2 : k + 3]))
    return float(refine(h, np.array([i]))[0][0])


@pytest.mark.parametrize("engine", ["pra", "fast"])
@pytest.mark.parametrize("c", [343.0, 336.0])
def test_sample_zero_is_the_emission(engine, c):
    room = Room.rectangle(6, 5, c=c)
    src, mics = random_layout(room, np.random.default_rng(11))
    h = render_rirs(room, src, mics, FS, 0.05, engine)
    for m in range(4):
        true = np.linalg.norm(mics[m] - src) / c * FS
        assert abs(_peak_time(h[m], true) - true) < 0.01


def test_fast_engine_renders_the_same_early_arrivals_as_pyroomacoustics(room65):
    rng = np.random.default_rng(5)
    for _ in range(5):
        src, mics = random_layout(room65, rng)
        hp = render_rirs(room65, src, mics, FS, 0.06, "pra")
        hf = render_rirs(room65, src, mics, FS, 0.06, "fast")
        # until the first 4th-order image, both hold exactly the same images
        ims4 = [im for im in image_sources(room65, src, mics, 4) if im.order == 4]
        first4 = min(np.min(np.linalg.norm(im.position - mics, axis=1)) for im in ims4) / room65.c * FS
        n = int(first4) - 45
        assert n > 1000
        assert np.max(np.abs(hp[:, :n] - hf[:, :n])) < 2e-3 * np.max(np.abs(hp))


@pytest.mark.parametrize("engine", ["pra", "fast"])
def test_polygon_rooms_render_only_visible_reflections(engine):
    room = Room([[0, 0], [6, 0], [6, 3], [3, 3], [3, 6], [0, 6]])  # L shape
    src = np.array([1.0, 1.0])
    mics = np.array([[5.0, 0.8], [0.8, 5.0], [1.3, 1.0], [1.0, 1.3]])
    h = render_rirs(room, src, mics, FS, 0.08, engine, exact_order=2)
    for im in image_sources(room, src, mics, 1):
        for m in range(4):
            t = np.linalg.norm(im.position - mics[m]) / room.c * FS
            expected = 1.0 / np.linalg.norm(im.position - mics[m])
            k = int(round(t))
            got = np.max(np.abs(h[m, k - 1 : k + 2]))
            if im.visible[m]:
                assert got > 0.5 * expected
            else:
                assert got < 0.05 / np.linalg.norm(im.position - mics[m])


def test_tail_is_seeded_and_decays_like_the_full_image_model(room65):
    src, mics = random_layout(room65, np.random.default_rng(2))
    a = render_rirs(room65, src, mics, FS, 0.3, "fast", rng=np.random.default_rng(9))
    b = render_rirs(room65, src, mics, FS, 0.3, "fast", rng=np.random.default_rng(9))
    assert np.array_equal(a, b)
    full = render_rirs(room65, src, mics, FS, 0.3, "pra")
    for lo in (0.05, 0.1, 0.2):
        sl = slice(int(lo * FS), int((lo + 0.05) * FS))
        ratio_db = 10 * np.log10(np.sum(a[:, sl] ** 2) / np.sum(full[:, sl] ** 2))
        assert abs(ratio_db) < 2.0, (lo, ratio_db)
    no_tail = render_rirs(room65, src, mics, FS, 0.3, "fast")
    sl = slice(int(0.2 * FS), int(0.25 * FS))
    assert np.sum(no_tail[:, sl] ** 2) < 0.1 * np.sum(full[:, sl] ** 2)


def test_outside_points_are_refused(room65):
    with pytest.raises(ValueError, match="inside the room"):
        render_rirs(room65, np.array([7.0, 1.0]), np.array([[1.0, 1.0]]), FS, 0.01, "fast")
