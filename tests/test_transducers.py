"""Real transducers: the simulator renders through them, the estimator learns and removes them.

Ground truth is the simulator's (the response it convolves with, the rooms' walls); the estimator
never sees the response: ``locate`` gets RIRs and geometry alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from roomhear_svc.locate import locate
from sim.transducers import TransducerError, response
from sim.world import create
from tests import helpers

MODEL = {"band_hz": [120, 12_000], "order": 4, "resonance_hz": 2_500, "resonance_db": 8, "baffle_delay_s": 3e-4,
         "baffle_gain": 0.35}  # fmt: skip
CAPSULE = {"band_hz": [40, 20_000], "order": 2, "resonance_hz": 11_000, "resonance_db": 5}


def _world(engine: str, **extra):
    room = {"corners": [[0, 0], [9, 0], [9, 8], [0, 8]], "height": 4.0, "rt60": 0.5}
    opts = {"room": room, "start": [4.5, 4.0], "heading_deg": 0, "seed": 1, "engine": engine, "mic_height_m": 2.0}
    w = create({**opts, **extra})
    w.set_arms(0.0, np.full(4, 0.5))
    return w


@pytest.mark.parametrize("engine", ["fast", "pra"])
@pytest.mark.parametrize("kind", ["model", "file"])
def test_the_direct_path_of_a_rendered_rir_is_the_transducers_response_delayed(tmp_path, engine, kind):
    fs = 96_000
    spk: dict = {"model": MODEL}
    if kind == "file":
        np.savez(tmp_path / "spk.npz", ir=response({"model": MODEL}, 48_000), fs=48_000)  # resampled to 96 kHz
        spk = {"file": str(tmp_path / "spk.npz")}
    w = _world(engine, loudspeaker=spk, microphones={"model": CAPSULE})
    rirs, _ = w.render(0.03)
    pair = np.convolve(response(spk, fs), response({"model": CAPSULE}, fs))
    n = int(2e-3 * fs)  # the pair's first 2 ms: the nearest echo (a wall, 4 m away) comes 20 ms later
    mics = w.mic_positions()
    for m in range(4):
        delay = np.linalg.norm(mics[m] - w.pose[:2]) / w.room.c * fs
        start = int(delay) - 40
        f = np.fft.rfftfreq(4 * n)
        want = np.fft.irfft(np.fft.rfft(pair[:n], 4 * n) * np.exp(-2j * np.pi * f * (delay - start)), 4 * n)[:n]
        got = rirs[m, start : start + n]
        corr = float(got @ want) / (np.linalg.norm(got) * np.linalg.norm(want))
        assert corr > 0.995, (m, corr)  # the pair's response, delayed by the direct path (a fraction of a sample too)


def test_a_transducer_spec_the_simulator_cannot_build_names_the_field():
    with pytest.raises(TransducerError, match=r"^loudspeaker.model.band_hz"):
        response({"model": {"band_hz": [500, 100]}}, 96_000)
    with pytest.raises(TransducerError, match=r"^microphones\[2\].file"):
        response({"file": "/nonexistent.npz"}, 96_000, "microphones[2]")
    with pytest.raises(TransducerError, match="^loudspeaker:"):
        response("perfect", 96_000)
    with pytest.raises(TransducerError, match="^microphones: one spec, or a list of 4"):
        _world("fast", microphones=["ideal", "ideal"])


FS = 96_000


def habets_stop(room: list[float], src: np.ndarray, n_configs: int = 12, ext: float = 0.4) -> tuple[np.ndarray, ...]:
    return helpers.habets_stop(room, src, n_configs, ext, rt60=0.6, length_s=0.07, fs=FS)


def walls_within(out: dict, room: list[float], src: np.ndarray, tol_m: float = 0.01) -> tuple[set[float], int]:
    """(true wall directions found within ``tol_m``, walls that match none)."""
    truth = {0.0: room[0] - src[0], 90.0: room[1] - src[1], 180.0: src[0], 270.0: src[1]}
    found, false = set(), 0
    for w in out["walls"]:
        ang = np.degrees(np.arctan2(w["normal"][1], w["normal"][0])) % 360
        hit = [a for a, d in truth.items() if abs((ang - a + 180) % 360 - 180) < 1.0 and abs(w["offset_m"] - d) < tol_m]
        if hit:
            found.add(hit[0])
        else:
            false += 1
    return found, false


@pytest.mark.parametrize(
    ("room", "src"),
    [([6.0, 5.0, 3.0], [1.5, 1.2, 1.2]), ([10.0, 8.0, 3.0], [4.5, 3.0, 1.2])],  # the second: walls 3-5.5 m away
    ids=["near", "far"],
)
def test_locate_through_an_unknown_transducer_finds_what_it_finds_through_an_ideal_one(room, src):
    src = np.asarray(src)
    rirs, mics = habets_stop(room, src)
    pair = np.convolve(response({"model": MODEL}, FS), response({"model": CAPSULE}, FS))
    real = np.apply_along_axis(lambda h: np.convolve(h, pair)[: h.size], -1, rirs)
    real += np.random.default_rng(1).standard_normal(real.shape) * np.abs(real).max() * 1e-3  # 60 dB
    ideal_out, real_out = locate(rirs, mics, FS, 343.0), locate(real, mics, FS, 343.0)
    ideal_walls, _ = walls_within(ideal_out, room, src)
    real_walls, false = walls_within(real_out, room, src)
    assert len(ideal_walls) >= 3
    assert real_walls >= ideal_walls and false == 0
    assert real_out["floor_m"] == pytest.approx(src[2], abs=0.01)
    assert real_out["height_m"] == pytest.approx(room[2], abs=0.01)
    assert real_out["transducer"]["coherence"] > 0.9  # the direct paths agree on one pulse


def test_a_source_at_mid_height_claims_no_height():
    """Floor and ceiling equally far make the same |z| family as a ceiling twice as far: H or 1.5 H."""
    room, src = [5.0, 4.0, 3.0], np.array([2.0, 1.4, 1.5])
    out = locate(*habets_stop(room, src, n_configs=6), FS, 343.0)
    assert out["height_m"] is None and out["ceiling_m"] is None


@pytest.mark.slow
def test_a_3d_mission_through_unknown_transducers_maps_the_room():
    """The estimator before learning the transducers: 117 stops, no progress, c fitted as 323.9 m/s."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.inprocess import sim_rig
    from roomhear_svc.mission import run_mission

    world = helpers.shoebox_world(loudspeaker={"model": MODEL}, microphones={"model": CAPSULE})
    rig = sim_rig(world, {"fidelity": "rir", "snr_db": 40.0})
    cfg = MissionConfig(planner="fast", seed=1, space="3d", mic_height_m=0.5)
    res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    assert res["success"], res["reason"]
    assert res["errors"]["max_corner_error_m"] < 0.01 and res["errors"]["height_cm"] < 1.0
    assert res["c_m_s"] == pytest.approx(343.0, rel=1e-3)  # the direct paths, timed through the learnt pulse


def test_a_rig_whose_transducers_delay_every_arrival_still_measures_c_and_the_room(tmp_path):
    """A compact pulse 21 us late (a loudspeaker's group delay; nothing to divide out): the direct paths
    at the arms' shortest, 0.29 ms of flight, were looked for within 5 % of it and lost, and c absorbed
    the latency at 0.5 m alone (338.7 m/s through one such loudspeaker, the map 1 % small)."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.inprocess import sim_rig
    from roomhear_svc.mission import run_mission

    late = np.zeros(16)
    late[2] = 1.0  # 2 samples at 96 kHz
    np.savez(tmp_path / "late.npz", ir=late, fs=96_000)
    world = helpers.shoebox_world(loudspeaker={"file": str(tmp_path / "late.npz")})
    rig = sim_rig(world, {"fidelity": "rir", "snr_db": None})
    cfg = MissionConfig(planner="fast", seed=1, space="3d", mic_height_m=0.5)
    res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    assert res["success"], res["reason"]
    assert res["c_m_s"] == pytest.approx(343.0, rel=1e-4)
    assert res["errors"]["max_corner_error_m"] < 0.002
