"""Render-speed benchmark: roomhear's fast acoustic path beside pyroomacoustics, flat and 3D.

One measurement = 4 RIRs at 96 kHz in a 10 m x 8 m room (3D: 3 m high, the
array 0.5 m above the floor), RT60 0.8 s, long enough for every first-order
echo (the farthest wall is < 10 m away) plus a tail: 0.1 s. pyroomacoustics
runs ShoeBox at the inverse-Sabine image order, as it is meant to be used; the
fast path renders images up to order 3 exactly and the rest as a statistical
tail. Also checks that both put the arrivals at the same times
(sinc-interpolated peak positions): first order in the flat world, first and
second order in 3D (those with no other arrival of order <= 14 within 12
samples). pyroomacoustics renders every order, and higher orders' sidelobes
under an early arrival move its peak by hundredths of a sample: the fast path
is compared holding the same images (exact to order 14), and at its default.

Run: python bench/render_speed.py [--repeats N] [--record]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pyroomacoustics as pra
from record import record  # bench/record.py, beside this script

from roomhear_svc.estimation.toa import refine
from sim.acoustics import inverse_sabine_order, render_rirs
from sim.images import image_sources, image_sources_3d, lattice, vertical_images
from sim.room import Room

Z = 0.5  # the array above the floor, 3D


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--layouts", type=int, default=20, help="random layouts for the arrival-time check")
    ap.add_argument("--record", action="store_true", help="write the figures to docs/benchmarks.md")
    args = ap.parse_args()
    lines = flat(args) + three_d(args)
    print("\n".join(lines))
    if args.record:
        record("render_speed", "\n".join(lines))


def _layout(room: Room, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random stop in the 10 x 8 m plan: the source, and four microphones at random extensions."""
    while True:
        src = rng.uniform([0.7, 0.7], [9.3, 7.3])
        ang = rng.uniform(0, 2 * np.pi) + np.arange(4) * np.pi / 2
        ext = rng.uniform(0.1, 0.5, 4)
        mics = src + np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)
        if np.all(room.contains(mics, margin=0.05)):
            return src, mics


def _peak(h: np.ndarray, t: float) -> float:
    k = int(round(t))
    return float(refine(h, np.array([k - 2 + int(np.argmax(h[k - 2 : k + 3]))]))[0][0])


def _timed(room: Room, src: np.ndarray, mics: np.ndarray, fs: float, dur: float, repeats: int, **kw: object) -> dict:
    timings: dict[str, list[float]] = {"pra": [], "fast": []}
    for engine in ("pra", "fast"):
        render_rirs(room, src, mics, fs, dur, engine, rng=np.random.default_rng(0), **kw)  # warm-up
    for engine in ("pra", "fast"):  # each engine in its own warm block
        tail_rng = np.random.default_rng(0)
        for _ in range(repeats):
            t = time.perf_counter()
            render_rirs(room, src, mics, fs, dur, engine, rng=tail_rng, **kw)
            timings[engine].append(time.perf_counter() - t)
    return timings


def _speed_lines(timings: dict, repeats: int) -> list[str]:
    med = {e: statistics.median(v) for e, v in timings.items()}
    out = [
        f"  {e:5s} median {med[e] * 1e3:8.3f} ms   min {min(timings[e]) * 1e3:8.3f} ms  ({repeats} runs)"
        for e in ("pra", "fast")
    ]
    return [*out, f"  speed-up (median pra / median fast): {med['pra'] / med['fast']:.1f}x   (target >= 20x)"]


def three_d(args: argparse.Namespace) -> list[str]:
    room = Room.rectangle(10.0, 8.0, height=3.0)
    fs, dur = 96_000, 0.1
    rng = np.random.default_rng(8)
    order = inverse_sabine_order(room)

    def layout() -> tuple[np.ndarray, np.ndarray]:
        return _layout(room, rng)

    src, mics = layout()
    reps = max(3, args.repeats // 8)  # a 3D ShoeBox render takes seconds
    kw = {"mic_height_m": Z, "air_absorption": False}
    timings = _timed(room, src, mics, fs, dur, reps, **kw)
    lines = [f"3D: room 10 x 8 x 3 m, array {Z} m above the floor, RT60 {room.rt60} s; ShoeBox order {order}"]
    lines += _speed_lines(timings, reps)
    worst, worst_default, count = 0.0, 0.0, 0
    for _ in range(args.layouts):
        src, mics = layout()
        hp = render_rirs(room, src, mics, fs, dur, "pra", **kw)
        hf = render_rirs(room, src, mics, fs, dur, "fast", exact_order=14, **kw)  # the images pra has near each
        h3 = render_rirs(room, src, mics, fs, dur, "fast", **kw)  # the default: exact to order 3
        ims = image_sources_3d(room, src, mics, Z, 2)
        every = _all_images(room, src, 14)  # every arrival that could sit under an early one
        for m in range(4):
            mic3 = np.array([*mics[m], 0.0])
            others = np.sort(np.linalg.norm(every - mic3, axis=1) / room.c * fs)
            for im in ims:
                if im.order == 0:
                    continue
                t = float(np.linalg.norm(im.position - mic3) / room.c * fs)
                if np.sum(np.abs(others - t) < 12) > 1:  # another arrival within the pulse: no peak of its own
                    continue
                ref = _peak(hp[m], t)
                worst = max(worst, abs(ref - _peak(hf[m], t)))
                worst_default = max(worst_default, abs(ref - _peak(h3[m], t)))
                count += 1
    lines.append(
        f"  first- and second-order arrivals, fast (exact to order 14) vs pra: max |difference| {worst:.4f} "
        f"samples over {count} arrivals in {args.layouts} layouts (target <= 0.01)"
    )
    lines.append(
        f"  the same, fast at its default (exact to order 3, no tail): max |difference| {worst_default:.4f} samples"
        " (higher orders' sidelobes under an early arrival)"
    )
    return lines


def _all_images(room: Room, src: np.ndarray, order: int) -> np.ndarray:
    """Every image of the 3D shoebox up to ``order`` (the plan lattice times the vertical series)."""
    assert room.shoebox_dims is not None and room.height is not None
    sign, offset, po = lattice(*room.shoebox_dims, order)
    dz, fl, ce = vertical_images(room.height, Z, order)
    pi, vi = np.nonzero(po[:, None] + (fl + ce)[None, :] <= order)
    return np.column_stack([(sign * src + offset)[pi], dz[vi]])


def flat(args: argparse.Namespace) -> list[str]:
    room = Room.rectangle(10.0, 8.0)
    fs, dur = 96_000, 0.1
    rng = np.random.default_rng(7)
    _, order = pra.inverse_sabine(room.rt60, [10.0, 8.0], c=room.c)

    def layout() -> tuple[np.ndarray, np.ndarray]:
        return _layout(room, rng)

    src, mics = layout()
    timings = _timed(room, src, mics, fs, dur, args.repeats)
    lines = [f"flat: room 10 x 8 m, RT60 {room.rt60} s, fs {fs} Hz, 4 RIRs of {dur} s; ShoeBox order {order}"]
    lines += _speed_lines(timings, args.repeats)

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
                worst = max(worst, abs(_peak(hp[m], k) - _peak(hf[m], k)))
                count += 1
    lines.append(
        f"  first-order arrivals, fast vs pra: max |difference| {worst:.4f} samples over {count} arrivals "
        f"in {args.layouts} layouts (target <= 0.01)"
    )
    return lines


if __name__ == "__main__":
    main()
