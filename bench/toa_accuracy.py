"""TOA accuracy benchmark against the simulator's truth (6 x 5 m, RT60 0.8 s, 96 kHz).

1. Sweep round trip at a recording SNR of 40 dB: correlation of the deconvolved
   RIR with the rendered one over the first 60 ms, and the direct-path TOA error.
2. Isolated first-order echoes (no other arrival, of any order up to 12, within
   1 ms) at random source/microphone layouts: TOA error on pyroomacoustics RIRs
   handed on directly ("rir") and through the whole sweep chain ("sweep").

Run: python bench/toa_accuracy.py [--layouts N]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import signal

from roomhear_svc.estimation.toa import direct_index, pick
from roomhear_svc.measurement.sweep import Sweep, deconvolve
from sim.acoustics import direct_peak, render_rirs
from sim.images import lattice
from sim.room import Room

FS = 96_000


def layout(room: Room, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    while True:
        src = rng.uniform([0, 0], room.shoebox_dims)
        ang = rng.uniform(0, 2 * np.pi) + np.arange(4) * np.pi / 2
        ext = rng.uniform(0.1, 0.5, 4)
        mics = src + np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)
        if room.contains(src[None], margin=0.6)[0] and np.all(room.contains(mics, margin=0.05)):
            return src, mics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--layouts", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    room = Room.rectangle(6.0, 5.0)
    sweep = Sweep()
    rng = np.random.default_rng(args.seed)
    corr, direct_err = [], []
    errs: dict[str, list[float]] = {"rir": [], "sweep": []}
    sign, offset, order = lattice(6.0, 5.0, 12)
    for i in range(args.layouts):
        src, mics = layout(room, rng)
        h = render_rirs(room, src, mics, FS, 0.07, "pra")
        rec = signal.oaconvolve(h, sweep.signal[None, :], axes=1)
        sigma = sweep.config.amplitude * direct_peak(room, src, mics) / 10 ** (40 / 20)
        rec += np.random.default_rng(1000 + i).standard_normal(rec.shape) * sigma[:, None]
        est = deconvolve(rec, sweep, h.shape[1])
        pos = sign * src + offset
        n60 = int(0.06 * FS)
        for m in range(4):
            corr.append(np.corrcoef(est[m, :n60], h[m, :n60])[0, 1])
            true_d = np.linalg.norm(mics[m] - src) / room.c
            arr = pick(est[m], FS, max_peaks=40)
            d = direct_index(arr, true_d, 1e-4)
            direct_err.append(abs(arr.toa_s[d] - true_d) * FS if d is not None else np.inf)
            toa = np.linalg.norm(pos - mics[m], axis=1) / room.c
            for name, rir in (("rir", h[m]), ("sweep", est[m])):
                a = arr if name == "sweep" else pick(rir, FS, max_peaks=40)
                for k in np.flatnonzero((order == 1) & (toa < 0.058)):
                    if np.min(np.abs(np.delete(toa, k) - toa[k])) < 1e-3:
                        continue
                    j = int(np.argmin(np.abs(a.toa_s - toa[k])))
                    errs[name].append(abs(a.toa_s[j] - toa[k]) * FS)
    corr_a, de = np.array(corr), np.array(direct_err)
    print(f"6 x 5 m, RT60 0.8 s, 96 kHz, {args.layouts} random layouts x 4 microphones, 1 s sweep 20 Hz-48 kHz")
    print(f"sweep round trip at 40 dB recording SNR (RIR peak-to-noise {40 + sweep.processing_gain_db:.1f} dB):")
    print(f"  correlation over 60 ms: min {corr_a.min():.5f}  median {np.median(corr_a):.5f}   (target >= 0.99)")
    print(f"  direct-path TOA error: median {np.median(de):.4f}  max {de.max():.4f} samples   (target <= 0.05)")
    for name, e in errs.items():
        e_a = np.array(e)
        hit = e_a[e_a < 2.0]
        print(
            f"isolated first-order echoes, {name:5s}: n {e_a.size}, missed {e_a.size - hit.size};"
            f" error median {np.median(e_a):.4f}  p95 {np.percentile(e_a, 95):.4f} samples (misses included;"
            f" targets <= 0.05, <= 0.2); picked ones: max {hit.max():.4f}"
        )


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import main_recorded  # bench/record.py, beside this script

    main_recorded("toa_accuracy", main)
