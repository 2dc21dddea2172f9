"""Shared test helpers."""

import numpy as np
import rir_generator

from sim.room import Room


def random_layout(room: Room, rng: np.random.Generator, ext_range=(0.1, 0.5)) -> tuple[np.ndarray, np.ndarray]:
    """A source and four microphones on the robot's cross, all well inside ``room``."""
    lo, hi = room.corners.min(axis=0), room.corners.max(axis=0)
    while True:
        src = rng.uniform(lo, hi)
        ang = rng.uniform(0, 2 * np.pi) + np.arange(4) * np.pi / 2
        ext = rng.uniform(*ext_range, 4)
        mics = src + np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)
        if room.contains(src[None], margin=0.6)[0] and np.all(room.contains(mics, margin=0.05)):
            return src, mics


def habets_stop(
    room: list[float], src: np.ndarray, n_configs: int = 12, ext: float = 0.4, rt60: float = 0.8,
    length_s: float = 0.06, fs: int = 96_000,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """One stop's RIRs by an independent image method (Habets' rir-generator, 3D): the robot's four arms
    at ``ext``, turned 10 degrees per configuration, in the source's plane. (rirs, mics)."""
    rirs, mics = [], []
    for k in range(n_configs):
        ang = np.radians(10 * k) + np.arange(4) * np.pi / 2
        m2 = np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)
        rec = np.column_stack([src[:2] + m2, np.full(4, src[2])])
        h = rir_generator.generate(
            c=343, fs=fs, r=rec, s=src, L=room, reverberation_time=rt60, nsample=int(length_s * fs)
        )
        rirs.append(h.T)
        mics.append(m2)
    return np.array(rirs), np.array(mics)


def shoebox_world(**extra: object) -> dict:
    """The 6 x 5 x 3 m room the 3D mission tests run in, from one start, the array 0.5 m up; ``extra``
    adds world options (transducers)."""
    return {
        "room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]], "height": 3.0},
        "start": [2.0, 1.5],
        "heading_deg": 20.0,
        "seed": 1,
        "mic_height_m": 0.5,
        **extra,
    }
