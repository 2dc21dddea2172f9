"""Render-speed benchmark: roomhear's fast acoustic path beside pyroomacoustics.

One measurement = 4 RIRs at 96 kHz in a 10 m x 8 m room, RT60 0.8 s, long
enough for every first-order echo (the farthest wall is < 10 m away) plus a
tail: 0.1 s. pyroomacoustics runs ShoeBox at the inverse-Sabine image order,
as it is meant to be used; the fast path renders images up to order 3 exactly
and the rest as a statistical tail. Also checks that both put the
first-order arrivals at the same times (sinc-interpolated peak positions).

Run: python bench/render_speed.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pyroomacoustics as pra

from roomhear_svc.estimation.toa import refine
from sim.acoustics import render_rirs
from sim.images import image_sources
from sim.room import Room


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--layouts", type=int, default=20, help="random layouts for the arrival-time check")
    args = ap.parse_args()
    room = Room.rectangle(10.0, 8.0)
    fs, dur = 96_000, 0.1
    rng = np.random.default_rng(7)
    _, order = pra.inverse_sabine(room.rt60, [10.0, 8.0], c=room.c)

    def layout() -> tuple[np.ndarray, np.ndarray]:
        while True:
            src = rng.uniform([0.7, 0.7], [9.3, 7.3])
            ang = rng.uniform(0, 2 * np.pi) + np.arange(4) * np.pi / 2
            ext = rng.uniform(0.1, 0.5, 4)
            mics = src + np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)
            if np.all(room.contains(mics, margin=0.05)):
                return src, mics

    src, mics = layout()
    timings: dict[str, list[float]] = {"pra": [], "fast": []}
    for engine in ("pra", "fast"):
        render_rirs(room, src, mics, fs, dur, engine, rng=np.random.default_rng(0))  # warm-up
    for engine in ("pra", "fast"):  # each engine in its own warm block
        tail_rng = np.random.default_rng(0)
        for _ in range(args.repeats):
            t = time.perf_counter()
            render_rirs(room, src, mics, fs, dur, engine, rng=tail_rng)
            timings[engine].append(time.perf_counter() - t)
    med = {e: statistics.median(v) for e, v in timings.items()}
    print(f"room 10 x 8 m, RT60 {room.rt60} s, fs {fs} Hz, 4 RIRs of {dur} s; pyroomacoustics ShoeBox order {order}")
    for e in ("pra", "fast"):
        print(f"  {e:5s} median {med[e] * 1e3:7.3f} ms   min {min(timings[e]) * 1e3:7.3f} ms  ({args.repeats} runs)")
    print(f"  speed-up (median pra / median fast): {med['pra'] / med['fast']:.1f}x   (target >= 20x)")

    worst = 0.0
    count = 0
    for _ in range(args.layouts):
        src, mics = layout()
        hp = render_rirs(room, src, mics, fs, dur, "pra")
        hf = render_rirs(room, src, mics, fs, dur, "fast", rng=np.random.default_rng(1))
        for im in image_sources(room, src, mics, 1):
            if im.order != 1:
                continue
            for m in range(4):
                k = int(round(np.linalg.norm(im.position - mics[m]) / room.c * fs))
                a, _ = refine(hp[m], np.array([k - 2 + int(np.argmax(hp[m, k - 2 : k + 3]))]))
                b, _ = refine(hf[m], np.array([k - 2 + int(np.argmax(hf[m, k - 2 : k + 3]))]))
                worst = max(worst, abs(float(a[0] - b[0])))
                count += 1
    print(
        f"  first-order arrivals, fast vs pra: max |difference| {worst:.4f} samples over {count} arrivals "
        f"in {args.layouts} layouts (target <= 0.01)"
    )


if __name__ == "__main__":
    main()
