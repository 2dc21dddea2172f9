"""The array's own calibration from its direct paths: the air's speed of sound, and each microphone's
offset along its arm.

Pure estimation, beside the mission that feeds it: a mission keeps every direct path it heard
(``DirectPath``) and refits after each arm setting.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from roomhear_svc.estimation.toa import direct_index, pick


class DirectPath(NamedTuple):
    """One microphone's direct path: its distance and direction from the loudspeaker (the arms'
    encoders), which microphone, and the TOA heard. A tuple, so a mission's state keeps it as JSON."""

    distance_m: float
    ux: float
    uy: float
    mic: float
    toa_s: float


LATENCY_MAX_S = 1e-4  # a rig's transducers may delay every arrival by up to this (3.4 cm of path)


def direct_paths(rirs: np.ndarray, mics: np.ndarray, fs: float, t0_s: float, c_nominal: float) -> list[DirectPath]:
    """Each microphone's direct path, where one is found near where the geometry puts it.

    The arms' encoders give each microphone's distance and direction from the
    loudspeaker, so its direct path times the air's real speed of sound (a 1 % error
    of c would scale the whole map by 1 %). It is looked for within 10 % of c, and up
    to ``LATENCY_MAX_S`` later: a transducer's latency (``array_fit``) is not 10 % of a
    flight of 0.3 ms at the arms' shortest, and a search that ended there lost the
    calibration sweep's every direct path through a loudspeaker 19 us late.
    """
    out = []
    for m in range(rirs.shape[0]):
        d = float(np.linalg.norm(mics[m]))
        guess = d / c_nominal
        late = guess * 1.1 + LATENCY_MAX_S - t0_s
        arr = pick(rirs[m], fs, max_peaks=3, t_min_s=max(guess * 0.9 - t0_s, 0.0), t_max_s=late)
        i = direct_index(arr, guess - t0_s + LATENCY_MAX_S / 2, 0.05 * guess + LATENCY_MAX_S / 2)
        if i is not None:
            u = np.asarray(mics[m], dtype=float) / d
            out.append(DirectPath(d, float(u[0]), float(u[1]), float(m), float(arr.toa_s[i] + t0_s)))
    return out


OUTLIER_S = 1e-6  # a direct path this far off the fit (0.1 sample at 96 kHz, 5 sigma) is left out of a refit
LATENCY_MIN_S = 5e-6  # a fitted latency under this (1.7 mm of path) is dropped
LATENCY_SPREAD_M = 0.1  # direct paths this far apart in length before a latency is fitted beside c
MOUNT_PRIOR_M = 0.002  # how far a microphone may sit from where the arm's geometry puts it (1-sigma)
TOA_SIGMA_S = 2e-7  # a direct path's TOA at any usable SNR (0.02 sample at 96 kHz)


def speed_of_sound(rows: Sequence[Sequence[float]]) -> float | None:
    """c from the direct paths (``array_fit``'s; None without any)."""
    fit = array_fit(rows)
    return fit.c_m_s if fit is not None else None


@dataclass(frozen=True)
class ArrayFit:
    c_m_s: float
    along_m: dict[int, float]  # each microphone's offset along its arm (metres, + outwards)
    latency_s: float = 0.0  # what every path's recorded time has beyond its flight: an arrival at t came at t - this

    def corrected(self, mics: np.ndarray) -> np.ndarray:
        """The nominal positions (robot frame) moved along their arms by the fitted offsets."""
        d = np.linalg.norm(mics, axis=1)
        along = np.array([self.along_m.get(m, 0.0) for m in range(len(mics))])
        return mics * (1 + along / d)[:, None]


def array_fit(rows: Sequence[Sequence[float]], latency: bool = True) -> ArrayFit | None:
    """c from the direct paths, with each microphone's offset along its arm fitted beside it.

    A capsule 1 mm off its nominal place along the arm is 1 mm nearer or farther:
    at 0.5 m that is 0.2 % of c, and the median of ``d / toa`` over four microphones
    keeps a bias of that order (1 cm over a 9 m wall). Its TOA is
    ``(d + a_m) / c`` (an offset across the arm changes it by ``e^2 / 2d``, nothing),
    linear in ``1/c`` and ``a_m / c``; direct paths at two extensions separate them
    (the mission's first sweep is at the shortest), the offsets held near zero by
    their prior. The trilateration then uses the corrected positions; the offsets
    across the arms no direct path can see. Too few rows: the median, no offsets.

    A latency ``L`` common to every channel is fitted beside them, without a prior: a
    transducer's group delay (a loudspeaker's high-pass puts its pulse's peak 20 us
    after the sound left, 7 mm of path) is in every recorded time, the echoes' too.
    Left out, the offsets' prior pushes it into c: 1.3 % low through one such
    loudspeaker, and a map 1 % too small. ``(d + a_m) / c + L`` separates the three:
    the slope over the extensions is c, the mean intercept the latency, the rest the
    mounting. The echoes' times are then taken less ``L``.
    """
    if not rows:
        return None
    r = np.asarray(rows, dtype=float)
    med = float(np.median(r[:, 0] / r[:, 4]))
    mics = sorted({int(m) for m in r[:, 3]})
    if r.shape[0] < 4 * len(mics) + 4:
        return ArrayFit(med, {})
    col = {m: 1 + k for k, m in enumerate(mics)}
    n = r.shape[0]
    spread = float(np.ptp(r[:, 0]))
    free = latency and spread >= LATENCY_SPREAD_M  # one extension alone cannot tell a latency from c
    a = np.zeros((n + len(mics), 1 + len(mics) + int(free)))
    b = np.zeros(a.shape[0])
    a[:n, 0], b[:n] = r[:, 0], r[:, 4]
    if free:
        a[:n, -1] = 1.0
    a[np.arange(n), 1 + np.searchsorted(mics, r[:, 3].astype(int))] = 1.0  # the column of col[m]
    lam = TOA_SIGMA_S / (MOUNT_PRIOR_M / med)  # prior rows: a_m / c ~ 0 within MOUNT_PRIOR_M
    for j in range(len(mics)):
        a[n + j, 1 + j] = lam
    x = np.linalg.lstsq(a, b, rcond=None)[0]
    res = np.abs(a[:n] @ x - b[:n])
    far = res > max(OUTLIER_S, 5 * 1.4826 * float(np.median(res)))
    if far.any() and (~far).sum() >= 4 * len(mics) + 4:  # a direct path picked on the wrong lobe: without it
        keep = np.r_[~far, np.ones(len(mics), dtype=bool)]
        x = np.linalg.lstsq(a[keep], b[keep], rcond=None)[0]
    if free and abs(float(x[-1])) < LATENCY_MIN_S:  # none to speak of: the fit without it, the offsets' prior alone
        return array_fit(rows, latency=False)
    if x[0] <= 0:
        return ArrayFit(med, {})
    lat_s = float(x[-1]) if free else 0.0
    return ArrayFit(float(1.0 / x[0]), {m: float(x[col[m]] / x[0]) for m in mics}, lat_s)
