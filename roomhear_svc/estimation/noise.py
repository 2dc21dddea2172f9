"""How noisy a measurement is, and how many sweeps to average for the echoes to stand out.

Peak picking needs an echo well above the noise of its own RIR: at 30 dB
direct-peak-to-noise a wall 5 m away is ~3 dB above the noise RMS, where the
strongest noise samples of a 0.1 s RIR reach ~12 dB. Sweeps repeated without
moving share the room's response and differ only in noise, so the mean of
``M`` of them has its noise ``sqrt(M)`` times lower: the same coherent gain a
back-projection over ``M`` configurations would give, for the same rig time.

The noise is read where nothing has arrived yet: before the earliest direct
path (less the pre-ringing of a band-limited arrival). It is expressed as the
source level at 1 m over the noise RMS, a property of the device and the room,
not of the extension the arms happen to have.
"""

from __future__ import annotations

import math

import numpy as np

PRE_RINGING_S = 6.0e-4  # a band-limited arrival rises this long before its peak (sinc of 40 taps at 96 kHz: 0.42 ms)
MIN_WINDOW = 32  # samples of silence needed for a noise estimate


def level_db(rirs: np.ndarray, mics: np.ndarray, fs: float, t0_s: float, c_m_s: float) -> float | None:
    """Source level at 1 m over the noise RMS (dB), the median over the microphones; None without a quiet window."""
    rirs = np.atleast_2d(np.asarray(rirs, dtype=float))
    dist = np.linalg.norm(np.asarray(mics, dtype=float), axis=1)
    n = int((float(np.min(dist)) / c_m_s - t0_s - PRE_RINGING_S) * fs)
    if n < MIN_WINDOW:
        return None
    out = []
    for m in range(rirs.shape[0]):
        sigma = float(np.sqrt(np.mean(rirs[m, :n] ** 2)))
        k = int(round((dist[m] / c_m_s - t0_s) * fs))
        lo, hi = max(k - 3, 0), min(k + 4, rirs.shape[1])
        peak = float(np.max(np.abs(rirs[m, lo:hi]))) if hi > lo else 0.0
        if peak <= 0:
            continue
        out.append(math.inf if sigma == 0 else 20 * math.log10(peak * dist[m] / sigma))
    return float(np.median(out)) if out else None


def repeats(level: float | None, target_db: float, max_repeats: int) -> int:
    """Sweeps to average for the mean to reach ``target_db`` (1 when the level is unknown or enough)."""
    if level is None or level >= target_db:
        return 1
    return int(min(max_repeats, math.ceil(10 ** ((target_db - level) / 10))))
