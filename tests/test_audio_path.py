"""The sounddevice backend through a real audio stack: PortAudio, ALSA's pulse plugin, a private
PulseAudio server, and the simulated room in the loop (sim.room_loop), against the world's truth."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from drivers.audio.backends.sounddevice import SoundDeviceAudio, SoundDeviceOptions
from drivers.audio.quality import RecordingFault
from drivers.service import handlers
from roomhear_svc import transport
from roomhear_svc.client import run as run_remote
from roomhear_svc.config import MissionConfig, world_spec
from roomhear_svc.contracts.lifecycle import LifecycleState, NotActive, bring_up
from roomhear_svc.contracts.messages import Measurement, MeasurementWire, MeasureRequest
from roomhear_svc.estimation.toa import refine
from roomhear_svc.measurement.sweep import SweepConfig
from roomhear_svc.up import audio_env
from sim.audio_server import client_env, missing_packages
from sim.world import create as create_world
from tests.services import free_port, services

ROOT = Path(__file__).resolve().parent.parent
WORLD = {
    "room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0, "rt60": 0.5},
    "start": [2.0, 1.5],
    "heading_deg": 20.0,
    "fs_hz": 48_000,
}
FS = 48_000
SWEEP = SweepConfig(fs_hz=FS, duration_s=0.3)


def _why_not() -> str | None:
    missing = missing_packages()
    if missing:
        return f"no audio stack here: apt-get install {' '.join(missing)} (.ci/run does)"
    try:
        import sounddevice  # noqa: F401
    except (ImportError, OSError) as exc:
        return f"sounddevice does not load: {exc}"
    return None


pytestmark = [pytest.mark.audio_server, pytest.mark.skipif(_why_not() is not None, reason=str(_why_not()))]


@contextmanager
def simulated_card(folder: Path, world: dict) -> Iterator[subprocess.Popen[str]]:
    """A private server with the room in the loop for ``world``'s robot, reached by this process's PortAudio
    while the block runs (and whichever server it reached before, after)."""
    import sounddevice as sd

    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.room_loop", "--folder", str(folder), "--world", json.dumps(world)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert proc.stdout is not None
    saved = {k: os.environ.get(k) for k in client_env(folder)}
    try:
        line = proc.stdout.readline().strip()
        assert line == "ready", line
        os.environ.update(client_env(folder))
        sd._terminate()  # PortAudio lists ALSA's devices once: again, now that this server is there
        sd._initialize()
        yield proc
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        sd._terminate()
        sd._initialize()


@pytest.fixture(scope="module")
def card(tmp_path_factory: pytest.TempPathFactory) -> Iterator[subprocess.Popen[str]]:
    with simulated_card(tmp_path_factory.mktemp("card"), WORLD) as proc:
        yield proc


def backend(**options: object) -> SoundDeviceAudio:
    audio = SoundDeviceAudio(SoundDeviceOptions(device="pulse", sweep=SWEEP, max_latency_s=0.25, **options))  # type: ignore[arg-type]
    bring_up(audio)
    return audio


def truth(world: dict = WORLD) -> tuple[np.ndarray, np.ndarray]:
    """The microphones in the robot frame (what the arms report) and their direct paths' TOAs, samples."""
    w = create_world(world)
    mics = w.mic_positions()
    d = np.linalg.norm(mics - w.pose[:2], axis=1)
    c, s = np.cos(-w.pose[2]), np.sin(-w.pose[2])
    return (mics - w.pose[:2]) @ np.array([[c, -s], [s, c]]).T, d / w.room.c * w.fs_hz


def direct_toas(rirs: np.ndarray, t0_s: float, fs: float = FS) -> np.ndarray:
    """Each RIR's direct path (its first strong peak), sub-sample, shifted by the measurement's t0."""
    out = []
    for r in rirs:
        k = int(np.argmax(np.abs(r[: int(fs / 240)])))
        out.append(refine(r, np.array([k]))[0][0] + t0_s * fs)
    return np.array(out)


def test_the_server_is_reached_as_up_tells_its_children():
    assert audio_env("/x/y") == client_env("/x/y")


def test_the_audio_contract_on_a_real_server(card):
    audio = backend()
    mics, true = truth()
    req = MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist())
    calls: list[int] = []
    for attempt in range(1, 4):  # the rig's max_attempts: a dropout of the server's is found, then measured again
        try:
            m = audio.measure(req, started=lambda a=attempt: calls.append(a))
            break
        except RecordingFault:
            assert attempt < 3, "three faulty recordings in a row"
    assert calls == list(range(1, attempt + 1))  # told once an attempt, before its sweep played
    assert m.rirs.shape == (4, 2400) and m.fs_hz == FS and m.averages == 1
    assert abs(m.t0_s) <= 0.5 / FS
    assert np.max(np.abs(direct_toas(m.rirs, m.t0_s) - true)) < 0.05
    room = create_world(WORLD).render(0.05)[0]  # what the room in the loop plays: the world's RIRs
    for k in range(4):
        assert np.corrcoef(m.rirs[k, :2000], room[k, :2000])[0, 1] > 0.98
    with pytest.raises(ValueError, match="mics_m"):
        audio.measure(MeasureRequest(rir_length_s=0.05))
    audio.halt()
    with pytest.raises(NotActive):
        audio.measure(MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist()))
    audio.close()


def driver_measure(audio: SoundDeviceAudio, req: MeasureRequest) -> Measurement:
    """Measure as the audio driver does (a faulty recording measured again, up to the rig's 3 attempts)."""
    ok, ans = transport.handle(
        handlers("audio", audio, threading.Lock(), max_attempts=3)["measure"], req.model_dump_json().encode()
    )
    assert ok and isinstance(ans, transport.Answer), ans
    return MeasurementWire.decode(ans.payload, ans.data)


def test_at_96_khz_the_direct_paths_land_on_the_truth_too(card, tmp_path):
    world = {**WORLD, "fs_hz": 96_000}
    with simulated_card(tmp_path, world):
        audio = SoundDeviceAudio(
            SoundDeviceOptions(device="pulse", sweep=SweepConfig(fs_hz=96_000, duration_s=0.3), max_latency_s=0.25)
        )
        bring_up(audio)
        mics, true = truth(world)
        m = driver_measure(audio, MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist()))
    assert m.fs_hz == 96_000 and m.rirs.shape == (4, 4800)
    assert np.max(np.abs(direct_toas(m.rirs, m.t0_s, 96_000) - true)) < 0.05


def test_twenty_sweeps_through_the_server_land_on_the_truth(card):
    """Each measurement is a new stream at a new latency (the server's): the loopback measures it, and
    after compensation every direct path is on the world's truth. Twenty sweeps in one stream share
    one latency to the tenth of a sample, or the average is refused."""
    audio = backend()
    mics, true = truth()
    req = MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist())
    latencies, errors = [], []
    for _ in range(20):
        m = driver_measure(audio, req)
        latencies.append(audio.last_latency_samples)
        errors.append(np.max(np.abs(direct_toas(m.rirs, m.t0_s) - true)))
    assert max(errors) < 0.05, errors
    assert min(latencies) > 0
    m = driver_measure(audio, req.model_copy(update={"averages": 20}))
    assert m.averages == 20 and len(audio.sweep_latencies_samples) == 20
    assert np.ptp(audio.sweep_latencies_samples) <= 0.1
    assert np.max(np.abs(direct_toas(m.rirs, m.t0_s) - true)) < 0.05


def pause_at(card: subprocess.Popen[str], times_s: list[float]) -> None:
    """Pause the room (SIGUSR1: for 0.2 s, longer than the server's buffers) at these times from now."""

    def run() -> None:
        t0 = time.monotonic()
        for t in times_s:
            time.sleep(max(0.0, t0 + t - time.monotonic()))
            card.send_signal(signal.SIGUSR1)

    threading.Thread(target=run, daemon=True).start()


def test_a_dropout_is_detected_measured_again_and_reported_when_it_persists(card, caplog):
    """The room paused mid-sweep: the device flags nothing, the loopback shows it. The driver measures
    again, and only the good recording leaves it; a dropout in every attempt is reported."""
    audio = backend()
    mics, _ = truth()
    published: list[bytes] = []
    verbs = handlers("audio", audio, threading.Lock(), max_attempts=3, publish_rirs=lambda h, d: published.append(d))
    body = MeasureRequest(rir_length_s=0.05, mics_m=mics.tolist()).model_dump_json().encode()
    pause_at(card, [0.3])  # inside the first attempt's sweep (after a 0.1 s lead-in and ~0.1 s of latency, 0.3 s)
    ok, _ = transport.handle(verbs["measure"], body)
    # the room's pause reaches the robot as silence the server filled: found as a gap, or by the loopback's fit
    found = ("samples of exact silence inside the recording", "the loopback is not the sweep played")
    assert ok and "attempt 1/3: xrun: channel 0: " in caplog.text and any(f in caplog.text for f in found)
    assert len(published) == 1
    time.sleep(0.5)
    pause_at(card, [0.35 + 0.35 * k for k in range(15)])  # one in every attempt
    ok, err = transport.handle(verbs["measure"], body)
    assert not ok and b'"recording_fault"' in err and b"(3 attempts)" in err
    assert len(published) == 1


def test_a_device_that_is_not_there_or_too_narrow_is_named_and_nothing_plays(card):
    import sounddevice as sd

    names = [d["name"] for d in sd.query_devices()]
    assert "pulse" in names
    for options, error in (
        ({"device": "Scarlett 18i8 USB"}, r"device: no audio device named 'Scarlett 18i8 USB' \(there are: .*'pulse'"),
        ({"device": "pulse", "mic_channels": [1, 2, 3, 40]}, r"mic_channels: channel 40 is past the device's 32 input"),
    ):
        audio = SoundDeviceAudio(SoundDeviceOptions(sweep=SWEEP, **options))  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=error):
            audio.configure()
        assert audio.lifecycle == LifecycleState.UNCONFIGURED and audio.seq == 0


@pytest.mark.slow
@pytest.mark.services
def test_a_fast_mission_on_the_simulated_sound_card_through_up(tmp_path):
    """deploy/rigs/sim-audio.toml: every sweep played, recorded and timed by PortAudio through the server."""
    world = {
        "room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0, "rt60": 0.5},
        "start": [2.0, 1.5],
        "heading_deg": 20.0,
        "seed": 1,
        "mic_height_m": 0.5,
    }
    with services(world, {"snr_db": 40.0}, rig="deploy/rigs/sim-audio.toml", db=str(tmp_path / "map.sqlite")) as ep:
        res = run_remote(ep, MissionConfig(planner="fast", seed=1, **world_spec(world)))
    assert res["success"], res["reason"]
    err = res["errors"]
    assert err["shape_correct"] and err["max_corner_error_m"] < 0.01
    assert abs(err["height_cm"]) < 1.0


def test_up_refuses_a_simulated_sound_card_without_its_packages_and_starts_no_driver(
    tmp_path, monkeypatch, capfd, caplog
):
    from roomhear_svc.contracts.rig import load_rig
    from roomhear_svc.up import up

    monkeypatch.setenv("PATH", str(tmp_path))  # no pulseaudio, pacat or parec on it
    rig_path = str(ROOT / "deploy/rigs/sim-audio.toml")
    ep = f"tcp/127.0.0.1:{free_port()}"
    rc = up(
        rig_path,
        load_rig(rig_path),
        ep,
        {"room": {"corners": WORLD["room"]["corners"]}},
        {},
        ":memory:",
        announce=False,
    )
    err = capfd.readouterr().err
    assert rc == 1
    assert (
        "needs Debian packages that are not installed" in err and "apt-get install pulseaudio pulseaudio-utils" in err
    )
    said = [r.getMessage() for r in caplog.records if r.name == "roomhear.up"]
    assert said == ["sim did not come up (sim exit code 2)"]  # the world alone was started: no driver ran
