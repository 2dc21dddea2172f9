import numpy as np

from drivers.audio.backends.sim import SimAudio, SimAudioOptions
from roomhear_svc.contracts.lifecycle import bring_up
from roomhear_svc.contracts.messages import MeasureRequest
from roomhear_svc.estimation.toa import direct_index, pick, refine
from sim.acoustics import _pulses, render_rirs
from sim.images import lattice
from sim.room import Room
from sim.world import World, WorldConfig
from tests.helpers import random_layout

FS = 96_000


def test_sinc_refinement_finds_fractional_delays():
    delays = np.linspace(300.0, 301.0, 41)[None, :]
    for d in delays[0]:
        h = _pulses(1, 800, np.array([[d]]), np.ones((1, 1)))[0]
        t, a = refine(h, np.array([int(np.argmax(h))]))
        assert abs(t[0] - d) < 0.01
        assert abs(a[0] - 1.0) < 0.02  # the Hann window costs ~1 % of height between samples


def _isolated_first_order_errors(room: Room, layouts: int, seed: int) -> np.ndarray:
    """TOA errors (samples) of first-order echoes with no other arrival within 1 ms, on pyroomacoustics RIRs."""
    rng = np.random.default_rng(seed)
    dims = room.shoebox_dims
    errors = []
    for _ in range(layouts):
        src, mics = random_layout(room, rng)
        h = render_rirs(room, src, mics, FS, 0.06, "pra")
        sign, offset, order = lattice(dims[0], dims[1], 12)
        pos = sign * src + offset
        for m in range(4):
            toa = np.linalg.norm(pos - mics[m], axis=1) / room.c
            arr = pick(h[m], FS, max_peaks=40)
            for k in np.flatnonzero((order == 1) & (toa < 0.058)):
                others = np.delete(toa, k)
                if np.min(np.abs(others - toa[k])) < 1e-3:
                    continue
                j = int(np.argmin(np.abs(arr.toa_s - toa[k])))
                errors.append((arr.toa_s[j] - toa[k]) * FS)
    return np.abs(np.array(errors))


def test_isolated_first_order_echoes_are_picked_to_a_twentieth_of_a_sample(room65):
    err = _isolated_first_order_errors(room65, 110, seed=1)
    assert err.size >= 100
    assert np.median(err) <= 0.05
    assert np.percentile(err, 95) <= 0.2


def test_direct_path_is_found_from_geometry_through_the_sweep_chain(room65):
    world = World(WorldConfig(room=room65, start=(2.0, 2.0), heading_rad=0.3, engine="pra"))
    world.set_arms(0.2, np.array([0.12, 0.25, 0.37, 0.5]))
    audio = SimAudio(world, SimAudioOptions(fidelity="sweep", snr_db=40.0))
    bring_up(audio)
    meas = audio.measure(MeasureRequest(rir_length_s=0.05))
    true_mics = world.mic_positions()
    for m in range(4):
        arr = pick(meas.rirs[m], FS)
        expected = np.linalg.norm(meas.mics_m[m]) / room65.c
        d = direct_index(arr, expected, 1e-4)
        true = np.linalg.norm(true_mics[m] - world.pose[:2]) / room65.c
        assert d is not None and abs(arr.toa_s[d] - true) * FS < 0.05
    assert direct_index(pick(meas.rirs[0], FS), 0.04, 1e-5) is None
