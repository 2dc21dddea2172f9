"""Shared test helpers."""

import numpy as np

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
