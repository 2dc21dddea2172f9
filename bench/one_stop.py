"""One stop through real transducers: what `roomhear locate` finds, against an ideal transducer.

RIRs by an independent image method (Habets' rir-generator, 3D shoeboxes), 12 arm configurations
at 0.4 m, each RIR convolved with a transducer pair the estimator never sees, white noise added
(peak-to-noise of the recorded direct sound). Per room, transducer, SNR and rate: the walls found
within 1 cm of the truth (of 4), walls that match none, the floor's and the height's errors, the
CPU time of the stop's analysis. The transducers: `ideal`; `model`, a loudspeaker band-pass
120 Hz-12 kHz with a 2.5 kHz resonance and a baffle edge 0.3 ms late, and a capsule with an
11 kHz resonance (tests/test_transducers.py's); `dechorate`, the direct-path pulse measured in
the dEchorate room (100 Hz-14 kHz; where the reference data is beside the checkout).

Run: python bench/one_stop.py [--record] [--plot docs/img/transducers.png]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import rir_generator
from record import main_recorded  # bench/record.py, beside this script
from scipy import signal

from roomhear_svc.estimation import transducer
from roomhear_svc.locate import locate
from sim.transducers import response

HERE = Path(__file__).resolve()
DECHORATE = HERE.parents[2] / "shared" / "reference" / "dechorate"
MODEL = {"band_hz": [120, 12_000], "order": 4, "resonance_hz": 2_500, "resonance_db": 8, "baffle_delay_s": 3e-4,
         "baffle_gain": 0.35}  # fmt: skip
CAPSULE = {"band_hz": [40, 20_000], "order": 2, "resonance_hz": 11_000, "resonance_db": 5}
ROOMS = {  # name: (size, source); "far": every wall 4-6 m from the stop
    "6x5x3": ([6.0, 5.0, 3.0], [1.5, 1.2, 1.2]),
    "10x8x3": ([10.0, 8.0, 3.0], [4.5, 3.0, 1.2]),
    "far 12x10x3.2": ([12.0, 10.0, 3.2], [6.0, 4.5, 1.1]),
}


def stop(room: list[float], src: np.ndarray, fs: int) -> tuple[np.ndarray, np.ndarray]:
    rirs, mics = [], []
    for k in range(12):
        ang = np.radians(10 * k) + np.arange(4) * np.pi / 2
        m2 = np.stack([0.4 * np.cos(ang), 0.4 * np.sin(ang)], axis=1)
        rec = np.column_stack([src[:2] + m2, np.full(4, src[2])])
        h = rir_generator.generate(c=343, fs=fs, r=rec, s=src, L=room, reverberation_time=0.6, nsample=int(0.07 * fs))
        rirs.append(h.T)
        mics.append(m2)
    return np.array(rirs), np.array(mics)


def dechorate_pulse(fs: int) -> np.ndarray | None:
    """Channel 0's direct path of the measured dEchorate RIRs, 2.5 ms from 0.4 ms before its annotation."""
    if not DECHORATE.exists():
        return None
    z, a = np.load(DECHORATE / "dechorate_rooge.npz"), np.load(DECHORATE / "dechorate_rooge_annotations.npz")
    d = int(round(float(a["direct_s"][0]) * 48_000))
    p = z["rirs"][0, d - 20 : d + 100].astype(float)
    return p if fs == 48_000 else signal.resample_poly(p, fs // 48_000, 1)


def pairs(fs: int) -> dict[str, np.ndarray]:
    out = {"ideal": np.ones(1), "model": np.convolve(response({"model": MODEL}, fs), response({"model": CAPSULE}, fs))}
    if (p := dechorate_pulse(fs)) is not None:
        out["dechorate"] = p
    return out


def score(out: dict, room: list[float], src: np.ndarray) -> tuple[int, int]:
    truth = {0.0: room[0] - src[0], 90.0: room[1] - src[1], 180.0: src[0], 270.0: src[1]}
    found, false = set(), 0
    for w in out["walls"]:
        ang = np.degrees(np.arctan2(w["normal"][1], w["normal"][0])) % 360
        hit = [a for a, d in truth.items() if abs((ang - a + 180) % 360 - 180) < 1 and abs(w["offset_m"] - d) < 0.01]
        found |= set(hit[:1])
        false += not hit
    return len(found), false


def cm(x: float | None, true: float) -> str:
    return "  -  " if x is None else f"{abs(x - true) * 100:5.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plot", help="also draw the transducers' responses and what the estimator learnt of them")
    args = ap.parse_args()
    print("room            fs     transducer  SNR    walls <=1cm  false  floor cm  height cm  CPU s  (equalised)")
    learnt: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for fs in (48_000, 96_000):
        for name, (room, s) in ROOMS.items():
            src = np.asarray(s)
            rirs, mics = stop(room, src, fs)
            for tname, pair in pairs(fs).items():
                real = signal.fftconvolve(rirs, pair[None, None, :], axes=-1)[..., : rirs.shape[-1]]
                for snr in (None, 40.0):
                    sigma = 0.0 if snr is None else float(np.abs(real).max()) / 10 ** (snr / 20)
                    noisy = real + np.random.default_rng(1).standard_normal(real.shape) * sigma
                    t = time.process_time()
                    out = locate(noisy, mics, fs, 343.0)
                    took = time.process_time() - t
                    n, false = score(out, room, src)
                    tr = out["transducer"] or {}
                    print(
                        f"{name:15s} {fs // 1000:2d}kHz  {tname:10s}  {'none' if snr is None else f'{snr:.0f} dB':6s} "
                        f"{n}/4          {false}      {cm(out['floor_m'], src[2])}     {cm(out['height_m'], room[2])}"
                        f"      {took:4.1f}   {'yes' if tr.get('equalised') else 'no'}"
                    )
                    if fs == 96_000 and name == "6x5x3" and snr == 40.0 and tname != "ideal":
                        expect = np.linalg.norm(mics, axis=-1).reshape(-1) / 343.0
                        got = transducer.learn(noisy.reshape(-1, noisy.shape[-1]), expect, fs)
                        if got is not None:
                            learnt[tname] = (pair, got.pulse)
    if args.plot:
        plot(learnt, args.plot)


def plot(learnt: dict[str, tuple[np.ndarray, np.ndarray]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fs = 96_000
    fig, axes = plt.subplots(len(learnt), 2, figsize=(10, 3.2 * len(learnt)), squeeze=False)
    for row, (name, (true, got)) in zip(axes, learnt.items(), strict=True):
        t0 = int(np.argmax(np.abs(true)))
        g0 = int(np.argmax(np.abs(got)))
        n = min(true.size - t0, got.size - g0, int(3e-3 * fs))
        tt = np.arange(-min(t0, g0, 48), n) / fs * 1e3
        tr = true[t0 - min(t0, g0, 48) : t0 + n] / np.abs(true).max()
        gr = got[g0 - min(t0, g0, 48) : g0 + n] / np.abs(got).max()
        sign = np.sign(float(tr @ gr)) or 1.0
        row[0].plot(tt, tr, label="the pair's response (the simulator's)")
        row[0].plot(tt, sign * gr, "--", label="learnt from the direct paths")
        row[0].set(xlabel="ms from the peak", title=f"{name}: impulse response", yticks=[])
        row[0].legend(fontsize=8)
        for x, lab in ((true, "the simulator's"), (got, "learnt")):
            f = np.fft.rfftfreq(8192, 1 / fs)
            mag = 20 * np.log10(np.abs(np.fft.rfft(x / np.linalg.norm(x), 8192)) + 1e-12)
            row[1].semilogx(f[1:], mag[1:] - mag[1:].max(), label=lab)
        row[1].set(xlabel="Hz", ylabel="dB", title=f"{name}: magnitude", xlim=(50, fs / 2), ylim=(-60, 3))
        row[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main_recorded("one_stop", main)
