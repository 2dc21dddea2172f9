"""The audio path's figures (docs/acoustics.md): the loopback check's residuals, the room in the loop's cost,
and measurements through a private PulseAudio server with the room in the loop (where its packages are).

Run: python bench/audio_path.py [--measurements N] [--record]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.signal import butter, lfilter

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from drivers.audio.quality import RecordingFault, loopback_residual  # noqa: E402
from roomhear_svc.measurement.sweep import Sweep, SweepConfig  # noqa: E402
from sim.audio_server import client_env, missing_packages  # noqa: E402
from sim.room_loop import PartitionedConvolver  # noqa: E402

FS = 48_000
WORLD = {
    "room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0, "rt60": 0.5},
    "start": [2.0, 1.5],
    "heading_deg": 20.0,
    "fs_hz": FS,
}


def residuals() -> None:
    x = Sweep(SweepConfig(fs_hz=FS)).signal
    rec = np.zeros(x.size + 14_400)
    rec[3000 : 3000 + x.size] = x
    mid = 3000 + x.size // 2
    b, a = butter(2, [20 / (FS / 2), 20_000 / (FS / 2)], "band")
    card = lfilter(b, a, rec) + 1e-4 * np.random.default_rng(0).standard_normal(rec.size)
    cases = {"wire": rec, "card-like band-pass 20 Hz-20 kHz, noise -80 dB": card}
    for k in (32, 512):
        lost = rec.copy()
        lost[mid : mid + k] = 0.0
        cases[f"{k} samples lost mid-sweep"] = lost
    cases["a buffer 256 samples late"] = np.concatenate([rec[:mid], np.zeros(256), rec[mid:]])[: rec.size]
    print(f"loopback residual, 1 s sweep at {FS} Hz (limit -35 dB):")
    for name, r in cases.items():
        print(f"  {name:48s} {loopback_residual(r, x)[1]:7.1f} dB")


def convolver_cost() -> None:
    print("room in the loop, 4 microphones, 0.5 s RIRs:")
    for fs, block in ((48_000, 512), (96_000, 1024)):
        conv = PartitionedConvolver(block)
        conv.set_filters(np.random.default_rng(1).standard_normal((4, fs // 2)))
        x = np.random.default_rng(2).standard_normal(block)
        t = time.perf_counter()
        for _ in range(200):
            conv.process(x)
        dt = (time.perf_counter() - t) / 200
        print(f"  {fs} Hz, {block}-sample blocks: {dt * 1e3:.2f} ms a block, {dt * fs / block * 100:.1f} % of a core")


def through_the_server(n: int) -> None:
    missing = missing_packages()
    if missing:
        print(f"through the server: not run (apt-get install {' '.join(missing)})")
        return
    from drivers.audio.backends.sounddevice import SoundDeviceAudio, SoundDeviceOptions
    from roomhear_svc.contracts.lifecycle import bring_up
    from roomhear_svc.contracts.messages import MeasureRequest
    from roomhear_svc.estimation.toa import refine
    from sim.world import create

    folder = tempfile.mkdtemp(prefix="roomhear-bench-")
    card = subprocess.Popen(
        [sys.executable, "-m", "sim.room_loop", "--folder", folder, "--world", json.dumps(WORLD)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert card.stdout is not None and card.stdout.readline().strip() == "ready"
        os.environ.update(client_env(folder))
        audio = SoundDeviceAudio(
            SoundDeviceOptions(device="pulse", sweep=SweepConfig(fs_hz=FS, duration_s=0.5), max_latency_s=0.3)
        )
        bring_up(audio)
        w = create(WORLD)
        mics = w.mic_positions()
        true = np.linalg.norm(mics - w.pose[:2], axis=1) / w.room.c * FS
        c, s = np.cos(-w.pose[2]), np.sin(-w.pose[2])
        req = MeasureRequest(rir_length_s=0.05, mics_m=((mics - w.pose[:2]) @ np.array([[c, -s], [s, c]]).T).tolist())
        faults, lats, errs = [], [], []
        for _ in range(n):
            try:
                m = audio.measure(req)
            except RecordingFault as exc:
                faults.append(str(exc)[:70])
                continue
            lats.append(audio.last_latency_samples)
            toa = [refine(r, np.array([int(np.argmax(np.abs(r[:200])))]))[0][0] for r in m.rirs]
            errs.append(float(np.max(np.abs(np.array(toa) + m.t0_s * FS - true))))
        print(f"through the server, {n} measurements of a 0.5 s sweep at {FS} Hz (the room 6 x 5 x 3 m, no noise):")
        print(f"  faults found: {len(faults)}" + "".join(f"\n    {f}" for f in faults))
        if lats:
            print(f"  loopback latency: {min(lats):.0f} to {max(lats):.0f} samples (a new stream each)")
            print(f"  direct paths against the truth: median {np.median(errs):.4f}, max {max(errs):.4f} samples")
    finally:
        card.terminate()
        card.wait(20)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--measurements", type=int, default=30)
    args = ap.parse_args()
    residuals()
    convolver_cost()
    through_the_server(args.measurements)


if __name__ == "__main__":
    from record import main_recorded

    main_recorded("audio_path", main)
