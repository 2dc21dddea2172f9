"""Planes scored over every channel at once, under the gravity prior: horizontal floor and ceiling,
vertical walls.

Per-channel peak picking fails on measured RIRs: an echo that sits in the tail of an earlier
arrival, or comes late and weak through an absorbing panel, is no peak of its channel, and a plane
whose echoes are not picked is never hypothesised. Here a plane is a hypothesis that predicts every
channel's lag (its image's distance to each microphone), and its score is the sum, over all
channels, of each channel's echo strength at that lag: the envelope of the RIR, with the
loudspeaker's pulse divided out (``transducer``), over its local background (a running median, plus
the direct path's predicted sidelobes, which would otherwise pass for echoes near it). A matched
filter in plane space: no channel needs to hear the echo above its noise for the sum to.

The gravity prior (the frame's z axis up; a rig stands level): the floor and the ceiling are
horizontal, searched as one height each below and above the source at 1 mm; the walls are vertical,
searched over their normal's direction (0.5 degrees) and distance (5 mm). A plane is ``resolved`` only
when its score is ``MARGIN`` times the best competing hypothesis of its kind (more than 10 cm away,
or for a wall, more than 10 degrees, within 45 degrees of it); everything else is a candidate, listed
with its score and margin. The margin was set once, on simulated layouts (rir-generator rooms, the
microphones scattered, 10 layouts: true floors and ceilings at 2.0-2.7, no false candidate above 1.22),
with headroom, and is the same for every input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage, signal

from roomhear_svc.estimation import transducer

MARGIN = 1.4  # a resolved plane scores 40 % above every competitor of its kind
BACKGROUND_S = 5e-3  # half-width of the running median a channel's envelope is measured against
DIRECT_GUARD_S = 3e-4  # after each direct path, no echo is scored (its main lobe)
NEAR_M, NEAR_DEG, BAND_DEG = 0.10, 10.0, 45.0  # a competitor is this far away (distance, angle) ...
H_STEP_M, W_STEP_M, W_STEP_DEG = 0.001, 0.005, 0.5
SEARCH_M = (0.2, 3.0)  # floor and ceiling: this far below or above the source
WALL_M = (0.2, 8.0)
SECTOR_DEG = 30.0  # a wall candidate is listed for every sector of direction


@dataclass(frozen=True)
class Scored:
    """One plane hypothesis at its best: ``normal`` out of the room, ``point`` its foot from the source."""

    kind: str  # floor, ceiling, wall
    normal: np.ndarray
    point: np.ndarray
    distance_m: float
    score: float
    margin: float  # score over the best competitor's
    support: int = 0  # channels whose echo strength at its lag stands out of their background (2x)

    @property
    def resolved(self) -> bool:
        return self.margin >= MARGIN

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "normal": self.normal.tolist(),
            "point": self.point.tolist(),
            "offset_m": float(self.normal @ self.point),
            "distance_m": self.distance_m,
            "score": self.score,
            "margin": self.margin,
            "resolved": self.resolved,
            "support": self.support,
        }


def strengths(h: np.ndarray, direct_s: np.ndarray, fs: float) -> tuple[np.ndarray, float, transducer.Transducer | None]:
    """Each channel's echo strength over time (its whitened envelope over its background), and the time
    of sample 0 (the transducer's offset). ``h``: band-passed RIRs, channels x samples, sample 0 at the
    emission; ``direct_s``: each channel's direct-path time."""
    tr = transducer.learn(h, direct_s, fs)
    offset = 0.0
    if tr is not None and tr.needed:
        h, offset = tr.equalise(h), tr.offset_s
    lobes = tr.sidelobes() if tr is not None else np.ones(1)
    env = np.abs(signal.hilbert(h, axis=-1))
    win = int(round(BACKGROUND_S * fs))
    bg = ndimage.median_filter(env, size=(1, 2 * win + 1), mode="nearest") + 1e-12
    n = np.arange(env.shape[1])
    for k in range(env.shape[0]):
        d = (direct_s[k] - offset) * fs
        lag = np.abs(n - d).astype(int)
        bg[k] += (
            2
            * env[k, int(np.clip(round(d), 0, env.shape[1] - 1))]
            * np.where(lag < lobes.size, lobes[np.minimum(lag, lobes.size - 1)], 0.0)
        )
    st = env / bg
    for k in range(st.shape[0]):
        st[k, : max(0, int((direct_s[k] + DIRECT_GUARD_S - offset) * fs))] = 0.0
    return st, offset, tr


def _scorer(st: np.ndarray, mics: np.ndarray, fs: float, c: float, offset: float):  # noqa: ANN202 - a closure
    grid = np.arange(st.shape[1])

    def score(images: np.ndarray) -> np.ndarray:
        r = np.linalg.norm(images[:, None, :] - mics[None, :, :], axis=2)
        idx = (r / c - offset) * fs
        out = np.zeros(images.shape[0])
        for k in range(mics.shape[0]):
            out += np.interp(idx[:, k], grid, st[k], left=0.0, right=0.0)
        return out

    return score


def _horizontal(score, source: np.ndarray, below: bool) -> Scored:  # noqa: ANN001
    lo, hi = SEARCH_M
    hs = (
        np.arange(source[2] - hi, source[2] - lo, H_STEP_M)
        if below
        else np.arange(source[2] + lo, source[2] + hi, H_STEP_M)
    )
    sc = score(np.column_stack([np.full(hs.size, source[0]), np.full(hs.size, source[1]), 2 * hs - source[2]]))
    i = int(np.argmax(sc))
    away = np.abs(hs - hs[i]) > NEAR_M
    comp = float(sc[away].max()) if away.any() else 0.0
    normal = np.array([0.0, 0.0, -1.0 if below else 1.0])
    point = np.array([source[0], source[1], hs[i]])
    return Scored("floor" if below else "ceiling", normal, point, abs(float(hs[i] - source[2])), float(sc[i]),
                  float(sc[i]) / max(comp, 1e-12))  # fmt: skip


def _walls(score, source: np.ndarray) -> list[Scored]:  # noqa: ANN001
    """The best wall hypothesis in every ``SECTOR_DEG`` of direction (so that every wall of a room is
    listed, heard or not), strongest first, one per wall: a sector's best that is another's neighbour
    is that one's."""
    th = np.radians(np.arange(0.0, 360.0, W_STEP_DEG))
    ds = np.arange(WALL_M[0], WALL_M[1], W_STEP_M)
    s = np.zeros((th.size, ds.size))
    for a, t in enumerate(th):
        n = np.array([math.cos(t), math.sin(t), 0.0])
        s[a] = score(source[None, :] + 2 * ds[:, None] * n[None, :])
    deg = np.degrees(th)
    best: list[tuple[float, int, int]] = []
    for lo in np.arange(0.0, 360.0, SECTOR_DEG):
        rows = np.flatnonzero((deg >= lo) & (deg < lo + SECTOR_DEG))
        r, col = np.unravel_index(int(np.argmax(s[rows])), (rows.size, ds.size))
        best.append((float(s[rows[r], col]), int(rows[r]), int(col)))
    out: list[Scored] = []
    for val, i, j in sorted(best, reverse=True):
        if val <= 0 or any(
            abs((deg[i] - math.degrees(math.atan2(p.normal[1], p.normal[0])) + 180) % 360 - 180) <= NEAR_DEG
            and abs(ds[j] - p.distance_m) <= 3 * NEAR_M
            for p in out
        ):
            continue
        dang = np.abs((deg[:, None] - deg[i] + 180) % 360 - 180)
        near = (dang <= NEAR_DEG) & (np.abs(ds[None, :] - ds[j]) <= NEAR_M)
        band = (dang <= BAND_DEG) & ~near
        comp = float(s[band].max()) if band.any() else 0.0
        n = np.array([math.cos(th[i]), math.sin(th[i]), 0.0])
        out.append(Scored("wall", n, source + ds[j] * n, float(ds[j]), val, val / max(comp, 1e-12)))
    return out


def gravity_planes(
    h: np.ndarray, mics: np.ndarray, source: np.ndarray, direct_s: np.ndarray, fs: float, c: float
) -> list[Scored]:
    """The floor, the ceiling and the wall candidates, each with its score and margin (``h``: band-passed
    RIRs, sample 0 at the emission; ``source``: as the direct paths place it)."""
    st, offset, _ = strengths(h, direct_s, fs)
    score = _scorer(st, mics, fs, c, offset)
    found = [_horizontal(score, source, True), _horizontal(score, source, False), *_walls(score, source)]
    return [replace(p, support=_support(st, mics, fs, c, offset, 2 * p.point - source)) for p in found]


def _support(st: np.ndarray, mics: np.ndarray, fs: float, c: float, offset: float, image: np.ndarray) -> int:
    idx = (np.linalg.norm(mics - image, axis=1) / c - offset) * fs
    at = [np.interp(idx[k], np.arange(st.shape[1]), st[k], left=0.0, right=0.0) for k in range(mics.shape[0])]
    return int(np.sum(np.array(at) >= 2.0))
