"""Times of arrival from RIRs: peak picking with band-limited sub-sample refinement.

A sampled RIR is band-limited, so the arrival time of a pulse is the maximum of
its sinc interpolant, not of the samples. A parabola through three samples is
biased by up to ~0.1 sample for a sinc pulse; a few Newton steps on the sinc
interpolant itself reach ~0.001 sample for the same price.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

HALF_WIDTH = 48  # samples each side of a peak used by the interpolant


def _sinc_derivs(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sinc(u), sinc'(u), sinc''(u) for normalised sinc, stable at u = 0."""
    pu = np.pi * u
    small = np.abs(u) < 1e-4
    us = np.where(small, 1.0, u)
    s = np.sinc(u)
    c = np.cos(pu)
    d1 = np.where(small, -(np.pi**2) * u / 3.0, (c - s) / us)
    d2 = np.where(small, -(np.pi**2) / 3.0 + np.pi**4 * u * u / 10.0, (-(pu**2) * s - 2.0 * c + 2.0 * s) / us**2)
    return s, d1, d2


def parabolic_peak(y: np.ndarray, i: int) -> float:
    """The vertex of the parabola through ``y[i - 1 : i + 2]``: a peak's position to a fraction of a sample
    (``refine`` does better for one RIR's arrivals; this serves correlations and envelopes)."""
    if i <= 0 or i >= y.size - 1:
        return float(i)
    ym, y0, yp = y[i - 1], y[i], y[i + 1]
    den = ym - 2 * y0 + yp
    return float(i + (0.5 * (ym - yp) / den if abs(den) > 1e-300 else 0.0))


def refine(h: np.ndarray, idx: np.ndarray, iterations: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Sub-sample positions and heights of the maxima of the sinc interpolant of ``h`` near ``idx``.

    Starts from the parabolic estimate and takes Newton steps on the derivative,
    staying within half a sample of the parabola's vertex. Vectorised over peaks.
    """
    h = np.asarray(h, dtype=float)
    idx = np.asarray(idx, dtype=np.int64)
    if idx.size == 0:
        return np.zeros(0), np.zeros(0)
    n = h.shape[0]
    off = np.arange(-HALF_WIDTH, HALF_WIDTH + 1)
    pos = idx[:, None] + off[None, :]
    valid = (pos >= 0) & (pos < n)
    vals = np.where(valid, h[np.clip(pos, 0, n - 1)], 0.0)
    ym, y0, yp = (vals[:, HALF_WIDTH + k] for k in (-1, 0, 1))
    den = ym - 2 * y0 + yp
    delta = np.where(np.abs(den) > 1e-300, 0.5 * (ym - yp) / np.where(den == 0, 1, den), 0.0)
    t = np.clip(delta, -0.5, 0.5)
    start = t.copy()
    for _ in range(iterations):
        _, d1, d2 = _sinc_derivs(t[:, None] - off[None, :])
        g = np.sum(vals * d1, axis=1)
        hcurv = np.sum(vals * d2, axis=1)
        step = np.where(hcurv < 0, -g / np.where(hcurv == 0, -1, hcurv), 0.0)
        t = np.clip(t + step, start - 0.5, start + 0.5)
    s, _, _ = _sinc_derivs(t[:, None] - off[None, :])
    return idx + t, np.sum(vals * s, axis=1)


@dataclass(frozen=True)
class Arrivals:
    """Picked arrivals of one RIR: times in seconds (ascending) and interpolated heights."""

    toa_s: np.ndarray
    amplitude: np.ndarray


def pick(
    h: np.ndarray,
    fs: float,
    max_peaks: int = 20,
    t_min_s: float = 0.0,
    t_max_s: float | None = None,
    rel_threshold: float = 0.01,
    min_separation_s: float = 1.0e-4,
    sidelobes: np.ndarray | None = None,
) -> Arrivals:
    """The ``max_peaks`` strongest positive peaks of one RIR, refined, in time order.

    ``rel_threshold`` is relative to the largest peak in the window: weaker
    maxima are sidelobes or noise. ``min_separation_s`` keeps one maximum per
    pulse (a band-limited pulse at 96 kHz has its main lobe ~2 samples wide).
    ``sidelobes`` (an equalised RIR's, ``Transducer.sidelobes``): a peak is kept only if it stands
    ``SIDELOBE_MARGIN`` times above the sidelobes of every stronger one kept, strongest first.
    """
    h = np.asarray(h, dtype=float)
    lo = max(0, int(np.floor(t_min_s * fs)))
    hi = h.shape[0] if t_max_s is None else min(h.shape[0], int(np.ceil(t_max_s * fs)) + 1)
    seg = h[lo:hi]
    if seg.size < 3 or np.max(seg) <= 0:
        return Arrivals(np.zeros(0), np.zeros(0))
    dist = int(round(min_separation_s * fs))
    peaks, props = signal.find_peaks(seg, height=rel_threshold * float(np.max(seg)), distance=max(1, dist))
    if sidelobes is not None:
        # the arrivals before the window (the direct path above all) leave sidelobes inside it
        every, got = signal.find_peaks(h[:hi], height=rel_threshold * float(np.max(seg)), distance=max(1, dist))
        kept = _above_sidelobes(every, got["peak_heights"], sidelobes)
        peaks = kept[kept >= lo] - lo
        props = {"peak_heights": seg[peaks]}
    if peaks.size > max_peaks:
        strongest = np.argsort(props["peak_heights"])[::-1][:max_peaks]
        peaks = np.sort(peaks[strongest])
    t, a = refine(h, peaks + lo)
    return Arrivals(t / fs, a)


SIDELOBE_MARGIN = 2.0  # a peak twice a stronger arrival's predicted sidelobe there is an arrival of its own


def _above_sidelobes(peaks: np.ndarray, heights: np.ndarray, lobes: np.ndarray) -> np.ndarray:
    """The peaks that stand above the sidelobes of the stronger ones kept (a CLEAN without the subtraction)."""
    order = np.argsort(heights)[::-1]
    kept: list[int] = []
    for i in order:
        if kept:
            lag = np.abs(peaks[kept] - peaks[i])
            floor = heights[kept] * np.where(lag < lobes.size, lobes[np.minimum(lag, lobes.size - 1)], 0.0)
            if heights[i] <= SIDELOBE_MARGIN * float(floor.max()):
                continue
        kept.append(int(i))
    return np.sort(peaks[kept])


def direct_index(arrivals: Arrivals, expected_s: float, tolerance_s: float) -> int | None:
    """Index of the direct path: the strongest arrival within ``tolerance_s`` of the geometric TOA."""
    near = np.flatnonzero(np.abs(arrivals.toa_s - expected_s) <= tolerance_s)
    if near.size == 0:
        return None
    return int(near[np.argmax(arrivals.amplitude[near])])
