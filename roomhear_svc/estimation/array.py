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


def direct_paths(rirs: np.ndarray, mics: np.ndarray, fs: float, t0_s: float, c_nominal: float) -> list[DirectPath]:
    """Each microphone's direct path, where one is found near where the geometry puts it.

    The arms' encoders give each microphone's distance and direction from the
    loudspeaker, so its direct path times the air's real speed of sound (a 1 % error
    of c would scale the whole map by 1 %).
    """
    out = []
    for m in range(rirs.shape[0]):
        d = float(np.linalg.norm(mics[m]))
        guess = d / c_nominal
        arr = pick(rirs[m], fs, max_peaks=3, t_min_s=max(guess * 0.9 - t0_s, 0.0), t_max_s=guess * 1.1 - t0_s)
        i = direct_index(arr, guess - t0_s, 0.05 * guess)
        if i is not None:
            u = np.asarray(mics[m], dtype=float) / d
            out.append(DirectPath(d, float(u[0]), float(u[1]), float(m), float(arr.toa_s[i] + t0_s)))
    return out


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

    def corrected(self, mics: np.ndarray) -> np.ndarray:
        """The nominal positions (robot frame) moved along their arms by the fitted offsets."""
        d = np.linalg.norm(mics, axis=1)
        along = np.array([self.along_m.get(m, 0.0) for m in range(len(mics))])
        return mics * (1 + along / d)[:, None]


def array_fit(rows: Sequence[Sequence[float]]) -> ArrayFit | None:
    """c from the direct paths, with each microphone's offset along its arm fitted beside it.

    A capsule 1 mm off its nominal place along the arm is 1 mm nearer or farther:
    at 0.5 m that is 0.2 % of c, and the median of ``d / toa`` over four microphones
    keeps a bias of that order (1 cm over a 9 m wall). Its TOA is
    ``(d + a_m) / c`` (an offset across the arm changes it by ``e^2 / 2d``, nothing),
    linear in ``1/c`` and ``a_m / c``; direct paths at two extensions separate them
    (the mission's first sweep is at the shortest), the offsets held near zero by
    their prior. The trilateration then uses the corrected positions; the offsets
    across the arms no direct path can see. Too few rows: the median, no offsets.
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
    a = np.zeros((n + len(mics), 1 + len(mics)))
    b = np.zeros(a.shape[0])
    a[:n, 0], b[:n] = r[:, 0], r[:, 4]
    a[np.arange(n), 1 + np.searchsorted(mics, r[:, 3].astype(int))] = 1.0  # the column of col[m]
    lam = TOA_SIGMA_S / (MOUNT_PRIOR_M / med)  # prior rows: a_m / c ~ 0 within MOUNT_PRIOR_M
    for j in range(len(mics)):
        a[n + j, 1 + j] = lam
    x = np.linalg.lstsq(a, b, rcond=None)[0]
    if x[0] <= 0:
        return ArrayFit(med, {})
    return ArrayFit(float(1.0 / x[0]), {m: float(x[col[m]] / x[0]) for m in mics})
